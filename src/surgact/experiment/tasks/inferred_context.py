"""Inferred context (feature part ``ci``): the fold's own context recognizer labels the frames.

A feature group with ``ci`` (``k14_ci``, ``k14_g_ci``, ...) never sees the annotated COMPASS
states as inputs. Per LOUO fold with test user ``U``:

* the **test trials** are labeled by the fold's context model, trained on the training users
  (validation on their trials, like every model of the fold);
* the **training users' trials** (what the downstream model trains and validates on) get
  *out-of-fold* labels: inner folds over the training users only, each labeled by a context model
  trained on the other training users. So the downstream model learns on realistic, noisy context
  (in-sample labels would be near perfect), and ``U`` influences none of it.

Checkpoints live in ``task.context.dir`` (default ``<output_dir>/context/<features>/folds``):
``fold_<U>/checkpoints/best.ckpt`` and ``fold_<U>/inner_<users>/checkpoints/best.ckpt``. A missing
one is trained first (the log says so); one of another task, feature set, fold or data, or one that
saw a trial it is asked to label, is refused (the rules of ``task.gestures=recognized``).
"""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from surgact.data.features import INFERRED_CONTEXT_PART, context_recognizer_parts
from surgact.data.folds import users_of
from surgact.data.trial import Trial
from surgact.errors import ConfigError
from surgact.experiment.run_folder import RunFolder, best_checkpoint_in
from surgact.experiment.sub_run import sub_run_config
from surgact.utils.files import write_once
from surgact.utils.provenance import json_safe

log = logging.getLogger(__name__)


def settings(cfg: DictConfig) -> dict[str, Any]:
    """``task.context`` with its defaults (features: the group's kinematic and video parts)."""
    given = OmegaConf.to_container(cfg.task.get("context") or {}, resolve=True)
    assert isinstance(given, dict)
    parts = given.get("features") or context_recognizer_parts(list(cfg.features.parts))
    return {
        "dir": given.get("dir"),
        "features": [str(p) for p in parts],
        "task": given.get("task", "context"),
        "model": given.get("model", "context"),
        "inner_folds": given.get("inner_folds"),
        "overrides": [str(o) for o in given.get("overrides") or []],
    }


def context_dir(cfg: DictConfig) -> Path:
    s = settings(cfg)
    if s["dir"]:
        return Path(s["dir"])
    return RunFolder(cfg.output_dir).nested("context", "_".join(s["features"])).folds


def inner_groups(train_users: list[str], inner_folds: int | None) -> list[list[str]]:
    """The training users split into inner folds: one per user (None) or ``inner_folds`` groups."""
    if inner_folds is None:  # else >= 2, checked by the preflight
        return [[u] for u in train_users]
    k = min(inner_folds, len(train_users))
    return [[str(u) for u in g] for g in np.array_split(np.asarray(train_users), k)]


def context_config(cfg: DictConfig, out_dir: Path) -> DictConfig:
    """The config of the context recognizer: this run's with ``task.context``'s task and model
    groups and features (:func:`surgact.experiment.sub_run.sub_run_config`), then
    ``task.context.overrides`` (dotlist, e.g. ``[trainer.max_epochs=30]``)."""
    s = settings(cfg)
    overrides = OmegaConf.from_dotlist(s["overrides"])
    return sub_run_config(
        cfg, s["task"], s["model"], s["features"], out_dir, overrides, chosen_by="task.context"
    )


def check_context_meta(
    meta: dict[str, Any] | None,
    path: Path,
    parts: list[str],
    user: str,
    data_hash: str,
    forbidden: list[str],
    module: str | None = None,
) -> None:
    """Refuse a context checkpoint of another task, model (``module``: its LightningModule class,
    when given), feature set, fold or data, or one that was trained or validated on a
    ``forbidden`` trial (those it labels and the outer test user's)."""

    def refuse(problem: str) -> None:
        raise ConfigError(f"context checkpoint {path}: {problem}; refusing to use it")

    if not meta:
        refuse("no surgact meta (features, fold) in it")
    if meta.get("task") != "context":
        refuse(f"it is a {meta.get('task')!r} checkpoint, not a context one")
    if module and meta.get("module", module) != module:
        refuse(f"it is a {meta.get('module')} model, task.context.model builds {module}")
    if list(meta.get("features", [])) != parts:
        refuse(f"trained on features {meta.get('features')}, this run needs {parts}")
    if meta.get("held_out") != user:
        refuse(f"it belongs to fold {meta.get('held_out')!r}, this is fold {user!r}")
    seen = set(meta.get("train_trials", [])) | set(meta.get("val_trials", []))
    if seen & set(forbidden):
        refuse(f"it was trained on trial(s) it must not see: {sorted(seen & set(forbidden))}")
    if meta.get("data_hash") != data_hash:
        refuse(f"trained on data {str(meta.get('data_hash'))[:12]}, this data is {data_hash[:12]}")


def _inside_run(cfg: DictConfig, folder: Path) -> bool:
    """Whether ``folder`` lies inside this run's ``output_dir`` (links resolved)."""
    root = Path(str(cfg.output_dir)).resolve()
    real = folder.resolve()
    return real == root or root in real.parents


def _labels(
    cfg: DictConfig,
    trials: list[Trial],
    held_out: str,
    fold_dir: Path,
    labeled: list[Trial],
    data_hash: str,
    unseen: list[str],
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Labels of ``labeled`` by the context model trained on ``trials`` minus ``held_out``'s
    (``fold_dir/checkpoints/best.ckpt``, trained there when missing), which must have seen
    neither them nor the ``unseen`` trials (the outer fold's test trials)."""
    from surgact.experiment.checkpoints import load_context_checkpoint
    from surgact.experiment.fold_resume import resume_checkpoint
    from surgact.experiment.tasks import context

    path = best_checkpoint_in(fold_dir)
    trained = not path.is_file() or resume_checkpoint(path.parent) is not None  # interrupted
    ctx_cfg = context_config(cfg, fold_dir.parent)
    if trained and not _inside_run(cfg, fold_dir):
        raise ConfigError(
            f"task.context.dir={settings(cfg)['dir']}: {fold_dir.name} has no finished context "
            "model there, and a run writes only into its own folder; finish them with the run "
            "that made that folder, or leave task.context.dir unset (trained in this run)"
        )
    if trained:
        log.info("training context model %s first (features %s)", path, ctx_cfg.features.name)
        result = context.run_fold(ctx_cfg, trials, held_out, fold_dir, data_hash)
        record = json.dumps(json_safe(result), indent=2)  # written once, as the outer folds'
        write_once(fold_dir.with_suffix(".json"), record, root=fold_dir.parent)
        if not path.is_file():
            raise ConfigError(
                f"context model {fold_dir} kept no checkpoint at {path} (is "
                "task.datamodule.val none, or the checkpoint callback off?): ci needs one"
            )
    module = load_context_checkpoint(path)
    meta = dict(module.hparams.get("meta") or {}) or None
    parts = settings(cfg)["features"]
    forbidden = sorted({t.name for t in labeled} | set(unseen))
    target = str(ctx_cfg.model.get("_target_", ""))
    check_context_meta(meta, path, parts, held_out, data_hash, forbidden, target)
    classes = [int(c) for c in cfg.data.classes]
    states = context.recognize_context(module, meta, labeled, classes)
    truth = {t.name: context.true_states(t) for t in labeled if t.context is not None}
    info: dict[str, Any] = {"checkpoint": str(path), "trained_now": trained}
    if len(truth) == len(labeled):
        scored = context.score_states(states, truth)
        info["metrics"] = {k: scored[k] for k in ("acc", "f1", "edit")}
    return states, info


def with_inferred_context(
    cfg: DictConfig, trials: list[Trial], user: str, data_hash: str
) -> tuple[list[Trial], dict[str, Any]]:
    """Copies of ``trials`` with ``inferred_context`` filled for fold ``user`` (test trials by the
    fold's model, training users' trials out of fold), and what was used. Trials whose inferred
    context is already filled (a recognition model trained inside this fold) are returned as
    they are."""
    if INFERRED_CONTEXT_PART not in cfg.features.parts:
        return trials, {}
    if all(t.inferred_context is not None for t in trials):
        return trials, {}
    root = context_dir(cfg)
    fold_dir = RunFolder.of_folds(root).fold_dir(user)
    test = [t for t in trials if t.user == user]
    test_names = [t.name for t in test]
    states, info = _labels(cfg, trials, user, fold_dir, test, data_hash, test_names)
    outer = [t for t in trials if t.user != user]
    train_users = users_of(outer)
    info["inner"] = {}
    for group in inner_groups(train_users, settings(cfg)["inner_folds"]):
        # the inner "test user" is the group's first user; the others of the group are left out
        rest = [t for t in outer if t.user == group[0] or t.user not in group]
        inner_dir = fold_dir / f"inner_{''.join(group)}"
        labeled = [t for t in outer if t.user in group]
        inner_states, inner_info = _labels(
            cfg, rest, group[0], inner_dir, labeled, data_hash, test_names
        )
        states.update(inner_states)
        info["inner"]["".join(group)] = inner_info
    filled = []
    for t in trials:
        full = np.zeros((t.n_frames, 5), dtype=np.int64)
        full[t.labeled_mask()] = states[t.name]
        filled.append(dataclasses.replace(t, inferred_context=full))
    if "metrics" in info:
        log.info(
            "fold %s: inferred test context with %s (acc %.1f)",
            user,
            info["checkpoint"],
            info["metrics"]["acc"],
        )
    return filled, info


def record(info: dict[str, Any], metrics: dict[str, float]) -> dict[str, Any]:
    """What a downstream checkpoint's meta carries about its ci (the fold's context model), and
    ``context_acc`` (the test trials' inferred-context accuracy) added to ``metrics``."""
    if not info:
        return {}
    if "metrics" in info:
        metrics["context_acc"] = info["metrics"]["acc"]
    return {"context_checkpoint": info["checkpoint"]}
