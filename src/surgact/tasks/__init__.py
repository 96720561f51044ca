"""Per-task fold runners: train on a fold, restore the validation-chosen model, evaluate."""
