"""Per-task fold runners: train on a fold, restore the validation-chosen model, evaluate."""

from __future__ import annotations

from collections.abc import Callable

from surgact.errors import ConfigError
from surgact.models.baselines import HGB_MODEL  # registers its config schema

TASKS = ("recognition", "prediction", "context", "errors")


def fold_runner(task: str, model: str | None = None) -> Callable:
    """The ``run_fold`` of a task, or of a model that is no LightningModule (by ``model.name``,
    e.g. ``recognition_hgb``). Imported late: it pulls in Lightning."""
    if model == HGB_MODEL and task != "recognition":
        raise ConfigError(f"model={HGB_MODEL}: a recognition model, not for task={task!r}")
    if model == HGB_MODEL:
        from surgact.experiment.tasks.baselines import run_fold
    elif task == "recognition":
        from surgact.experiment.tasks.recognition import run_fold
    elif task == "prediction":
        from surgact.experiment.tasks.prediction import run_fold
    elif task == "context":
        from surgact.experiment.tasks.context import run_fold
    elif task == "errors":
        from surgact.experiment.tasks.errors import run_fold
    else:
        raise ConfigError(f"task.name={task!r}: choose one of {TASKS}")
    return run_fold
