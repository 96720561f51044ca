"""The offline teacher of distillation (``model.distill.teacher``): per LOUO fold, a
``model=recognition_offline`` network of the student's data, features and fold (by default the
whole-trial recipe, ``model.net.future=null``; the overrides may make it another, e.g. a seed
ensemble with a bounded future), trained on that fold's training users only and cached, so that
every student run with the same teacher config reuses it.

The teacher's config is this run's with ``task=recognition model=recognition_offline`` composed
again (:func:`surgact.experiment.sub_run.sub_run_config`: the recipe as on the command line),
then ``model.distill.teacher`` (a dotlist of overrides of ``model.*``), distillation off, and the
student's validation split (``task.datamodule.val``: the teacher never trains on a trial the
student validates on). The teacher keeps its last epoch (no early stopping, no checkpoint chosen
on ``val/*``): its validation trials are the student's, so nothing of the teacher is chosen on
the trials that score the student. Its key is a hash of
what decides the teacher (model, features, data, data module, trainer, seed, the data hash);
its folds live in ``<model.distill.dir>/<key>/folds/fold_<U>`` (``teacher.json`` beside them:
the key's config). A missing fold is trained first (the log says so); a cached one of another
fold, data or features, or one that saw a trial of the fold's test user, is refused.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from torch import nn

from surgact.data.trial import Trial
from surgact.errors import ConfigError
from surgact.experiment.config_key import NOT_IN_CONFIG_KEY
from surgact.experiment.run_folder import RunFolder, best_checkpoint_in
from surgact.experiment.sub_run import sub_run_config
from surgact.utils.provenance import write_json_atomic

log = logging.getLogger(__name__)
# the sections of the teacher's config that decide what it learns (its key)
KEY_SECTIONS = ("model", "features", "data", "task", "trainer", "seed")
# trainer settings that change what a fit shows, not what it learns (not in a run's key either)
DISPLAY_ONLY = tuple(k.split(".", 1)[1] for k in NOT_IN_CONFIG_KEY if k.startswith("trainer."))
# the teacher's epoch kept (in its key: a teacher chosen otherwise is another teacher)
KEPT = "last"


def enabled(cfg: DictConfig) -> bool:
    distill = cfg.model.get("distill") or {}
    return distill.get("teacher") is not None and bool(distill.get("weight"))


def teacher_config(cfg: DictConfig, data_hash: str) -> tuple[DictConfig, str]:
    """The teacher's config (its output folder: the key's, under ``model.distill.dir``) and
    its key."""
    distill = cfg.model.distill
    overrides = [str(o) for o in distill.teacher]
    bad = [o for o in overrides if not o.startswith("model.")]
    if bad:
        raise ConfigError(
            f"model.distill.teacher={overrides}: overrides of the teacher's model only "
            f"(model.*): {bad}"
        )
    last = OmegaConf.from_dotlist([*overrides, "model.distill.teacher=null"])
    # the student's validation split: the teacher trains on the student's training trials only
    last.task = {"datamodule": {"val": cfg.task.datamodule.get("val")}}
    # ... and keeps its last epoch: nothing of it is chosen on the student's validation trials
    last.callbacks = {"model_checkpoint": {"monitor": None}, "early_stopping": None}
    parts = [str(p) for p in cfg.features.parts]
    teacher = sub_run_config(
        cfg, "recognition", "recognition_offline", parts, Path("."), last, chosen_by="model.distill"
    )
    decided = OmegaConf.to_container(OmegaConf.masked_copy(teacher, KEY_SECTIONS), resolve=True)
    assert isinstance(decided, dict)
    for name in DISPLAY_ONLY:  # e.g. the progress bar, off in fold workers: the same teacher
        decided["trainer"].pop(name, None)
    decided["data_hash"] = data_hash
    decided["kept"] = KEPT
    text = json.dumps(decided, sort_keys=True, default=str)
    key = hashlib.sha256(text.encode()).hexdigest()[:12]
    teacher.output_dir = str(Path(str(distill.dir)) / key)
    return teacher, key


def fold_teacher(
    cfg: DictConfig, trials: list[Trial], user: str, data_hash: str, run_fold: Callable[..., Any]
) -> tuple[nn.Module, dict[str, Any]]:
    """The fold's teacher network (eval mode, frozen), trained first by ``run_fold`` (the
    recognition task's fold runner) when it is not cached, and what was used (checkpoint, key,
    whether it was trained now)."""
    from surgact.experiment.checkpoints import load_module
    from surgact.experiment.fold_resume import resume_checkpoint
    from surgact.models.recognition_offline import OfflineRecognitionModule

    teacher_cfg, key = teacher_config(cfg, data_hash)
    folder = RunFolder(teacher_cfg.output_dir)
    fold_dir = folder.fold_dir(user)
    path = best_checkpoint_in(fold_dir)
    trained = not path.is_file() or resume_checkpoint(path.parent) is not None  # interrupted
    if trained:
        log.info("fold %s: training the offline teacher %s first", user, fold_dir)
        folder.root.mkdir(parents=True, exist_ok=True)
        write_json_atomic(folder.root / "teacher.json", {"key": key, "config": _plain(teacher_cfg)})
        result = run_fold(teacher_cfg, trials, user, fold_dir, data_hash)
        write_json_atomic(folder.fold_record(user), result)
        if not path.is_file():
            raise ConfigError(f"offline teacher {fold_dir} kept no checkpoint at {path}")
    module = load_module(OfflineRecognitionModule, path)
    meta = dict(module.hparams.get("meta") or {})
    check_teacher_meta(meta, path, cfg, user, data_hash, [t.name for t in trials if t.user == user])
    info = {"checkpoint": str(path), "key": key, "trained_now": trained}
    return module.net, info


def check_teacher_meta(
    meta: dict[str, Any],
    path: Path,
    cfg: DictConfig,
    user: str,
    data_hash: str,
    test_trials: list[str],
) -> None:
    """Refuse a teacher of another fold, features or data, or one that was trained or validated
    on a trial of the fold's test user."""

    def refuse(problem: str) -> None:
        raise ConfigError(f"offline teacher {path}: {problem}; refusing to use it")

    if meta.get("task") != "recognition":
        refuse(f"a {meta.get('task')!r} checkpoint, not recognition")
    if meta.get("held_out") != user:
        refuse(f"it belongs to fold {meta.get('held_out')!r}, this is fold {user!r}")
    if list(meta.get("features", [])) != list(cfg.features.parts):
        refuse(f"trained on features {meta.get('features')}, this run reads {cfg.features.parts}")
    if meta.get("data_hash") != data_hash:
        refuse(f"trained on data {str(meta.get('data_hash'))[:12]}, this is {data_hash[:12]}")
    seen = set(meta.get("train_trials", [])) | set(meta.get("val_trials", []))
    if seen & set(test_trials):
        refuse(f"it saw the test user's trial(s) {sorted(seen & set(test_trials))}")


def _plain(cfg: DictConfig) -> dict[str, Any]:
    out = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(out, dict)
    return {k: v for k, v in out.items() if k != "hydra"}
