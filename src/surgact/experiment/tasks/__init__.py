"""Per-task fold runners: train on a fold, restore the validation-chosen model, evaluate."""

from __future__ import annotations

from collections.abc import Callable

from surgact.errors import ConfigError
from surgact.models.baselines import HGB_MODEL  # registers its config schema
from surgact.utils.registry import TASK_MODULES

TASKS = tuple(TASK_MODULES)  # the learning tasks: those the registry has models for


def fold_runner(task: str, model: str | None = None) -> Callable:
    """The ``run_fold`` of a task, or of a model that is no LightningModule (by ``model.name``,
    e.g. ``recognition_hgb``; which task it serves is the registry's rule, checked by the
    preflight). Imported late: it pulls in Lightning."""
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
