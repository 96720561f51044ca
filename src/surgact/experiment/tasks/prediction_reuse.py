"""Score a finished prediction run's models instead of training them (``task.model_dir``).

At the default ``task.training_gestures=truth`` the prediction model trains on ground-truth
gestures in every mode, so the models of a ``task.gestures=gt`` run are the ones an end-to-end
run with the same settings would train: with
``task.model_dir=<that run>/folds`` an end-to-end run (or a rescoring) loads each fold's chosen
model and only recognizes and scores. Refused, one line, unless that fold's record shows the
same training settings (:data:`TRAINING_KEYS`), the same fold split and the same data.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
from omegaconf import DictConfig, ListConfig, OmegaConf

from surgact.errors import ConfigError, DataError
from surgact.experiment.checkpoints import load_module
from surgact.experiment.config_key import ABSENT_DEFAULTS
from surgact.experiment.run_folder import RunFolder
from surgact.experiment.tasks.common import fold_split

# What decides the trained model (display-only trainer settings aside).
TRAINING_KEYS = (
    "model",
    "trainer",
    "callbacks",
    "task.datamodule",
    "features.parts",
    "data.classes",
    "seed",
    "fold_protocol",
    "task.training_gestures",
    "task.crossfit_groups",
)
DISPLAY_ONLY = ("enable_progress_bar", "enable_model_summary", "log_every_n_steps")


def _setting(cfg: DictConfig, key: str) -> Any:
    # a training key added after runs were recorded: what its absence meant
    value = OmegaConf.select(cfg, key, default=ABSENT_DEFAULTS.get(key))
    if isinstance(value, (DictConfig, ListConfig)):
        value = OmegaConf.to_container(value, resolve=True)
    if key == "trainer" and isinstance(value, dict):
        value = {k: v for k, v in value.items() if k not in DISPLAY_ONLY}
    return value


def reused_model(
    cfg: DictConfig, folds: Path, user: str, dm: Any, data_hash: str
) -> tuple[L.LightningModule, dict[str, Any]]:
    """The fold's chosen model of the run in ``folds`` (eval mode) and its model selection."""
    from surgact.models.prediction import PredictionModule

    run = RunFolder.of_folds(folds)
    record_path, checkpoint = run.fold_record(user), run.inside(run.best_checkpoint(user))
    for path in (record_path, checkpoint):
        if not path.is_file():
            raise ConfigError(f"task.model_dir: no {path} (fold {user} of that run not finished?)")

    def refuse(problem: str) -> None:
        raise ConfigError(f"task.model_dir: {record_path}: {problem}; refusing to reuse its model")

    try:
        record = run.read_fold(user)
    except DataError as error:
        raise ConfigError(f"task.model_dir: {error}") from None
    if record.get("data_hash") != data_hash:
        refuse(f"trained on data {str(record.get('data_hash'))[:12]}, this is {data_hash[:12]}")
    saved = OmegaConf.create(record.get("config") or {})
    for key in TRAINING_KEYS:
        have, want = _setting(saved, key), _setting(cfg, key)
        if have != want:
            refuse(f"trained with {key}={have}, this run has {want}")
    for split, names in fold_split(dm).items():
        if list(record.get("fold", {}).get(split, [])) != list(names):
            refuse(f"its {split} trials differ from this fold's")
    module = load_module(PredictionModule, checkpoint)
    meta = dict(module.hparams.get("meta") or {})
    if meta.get("held_out") != user or meta.get("data_hash") != data_hash:
        refuse(f"its checkpoint {checkpoint} is of fold {meta.get('held_out')!r} or other data")
    return module, {**record.get("model_selection", {}), "reused": str(checkpoint)}
