"""Prediction on one fold: gestures + tool-tip trajectories of the next second, with baselines.

Gesture source (``task.gestures``): ``gt`` feeds the ground-truth observed gestures everywhere;
``recognized`` (end to end) trains and validates on ground truth and, at test time, feeds the
gestures that the recognition model *of the same fold* produced for the test trials: each
observation window labeled at 30 Hz from its own frames and the past only
(``window_recognition``), then downsampled exactly like the ground truth.
Training on ground truth is the paper's end-to-end evaluation and the default
(``task.training_gestures=truth``); ``recognized_in_sample`` trains on the fold recognizer's own
labels of the training trials (in sample: it trained on them), ``recognized_crossfit`` on labels
of recognizers each trained on the other training users (:func:`training_observed`).

Scoring (``forecast_scores``): per test trial, the 10 Hz steps ``obs .. S-1`` (every step that
has a full second of past), each predicted by exactly one evaluation window; gesture metrics per
trial on that timeline, trajectory errors pooled over the same steps; the change-aware scores on
the windows. Baselines are scored on the same steps from the same windows (and the same observed
gestures as the model). The fold JSON's ``validation`` holds the window scores of the chosen
model on the validation trials (training users): what model choices are made on.
"""

from __future__ import annotations

import hashlib
import logging
import shutil
from pathlib import Path
from typing import Any

import lightning as L
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from surgact.data.datamodule import FoldDataModule
from surgact.data.features import GESTURE_PART
from surgact.data.folds import PROTOCOLS
from surgact.data.forecast import WindowGestures, history_of
from surgact.data.trial import Trial
from surgact.errors import ConfigError
from surgact.experiment.run_folder import RunFolder
from surgact.experiment.sub_run import sub_run_config
from surgact.experiment.tasks.common import (
    build_datamodule,
    build_trainer,
    checkpoint_meta,
    fit_and_restore_best,
    fold_split,
    log_final,
    score_sequences,
)
from surgact.experiment.tasks.forecast_scores import (
    change_gate,
    score,
    validation_scores,
    window_outputs,
)
from surgact.experiment.tasks.inferred_context import record as record_context
from surgact.experiment.tasks.inferred_context import with_inferred_context
from surgact.experiment.tasks.prediction_reuse import reused_model
from surgact.experiment.tasks.window_recognition import observed_accuracy, recognize_windows
from surgact.utils.figures import timeline_figure, trajectory_figure
from surgact.utils.latency import measure_latency

log = logging.getLogger(__name__)

GESTURE_SOURCES = ("gt", "recognized")
RIGHT_TOOL_XZ = (3, 5)  # columns x2, z2 of trajectory_targets (right tool)


# ----- the recognition model of the same fold (end-to-end mode) --------------------------------
def recognition_parts(parts: list[str]) -> list[str]:
    """Frame features of a prediction group: its parts without ``g``."""
    return [p for p in parts if p != GESTURE_PART]


def recognition_dir(cfg: DictConfig) -> Path:
    """Folder holding ``fold_<user>/checkpoints/best.ckpt`` of the recognition runs."""
    configured = cfg.task.get("recognition", {}).get("dir")
    return Path(configured) if configured else own_recognition_dir(cfg)


def recognition_overrides(cfg: DictConfig) -> list[str]:
    """``task.recognition.overrides``: a dotlist over the recognizer's model (``model.*``)."""
    overrides = [str(o) for o in cfg.task.get("recognition", {}).get("overrides") or []]
    bad = [o for o in overrides if not o.startswith("model.")]
    if bad:
        raise ConfigError(
            f"task.recognition.overrides={overrides}: overrides of the recognizer's model only "
            f"(model.*): {bad}"
        )
    return overrides


def own_recognition_dir(cfg: DictConfig) -> Path:
    """This run's own recognition folder: ``<output_dir>/recognition/<parts>/folds``, or
    ``<parts>_<model>`` for a ``task.recognition.model`` other than ``recognition``, with a key
    of ``task.recognition.overrides`` when there are some (another setting, another folder)."""
    name = "_".join(recognition_parts(list(cfg.features.parts)))
    model = str(cfg.task.get("recognition", {}).get("model", "recognition"))
    if model != "recognition":
        name = f"{name}_{model}"
    overrides = recognition_overrides(cfg)
    if overrides:
        name = f"{name}_{hashlib.sha256(repr(overrides).encode()).hexdigest()[:8]}"
    return RunFolder(cfg.output_dir).nested("recognition", name).folds


def recognition_checkpoint(cfg: DictConfig, user: str, folds: Path | None = None) -> Path:
    return RunFolder.of_folds(folds or recognition_dir(cfg)).best_checkpoint(user)


def check_recognition_meta(
    meta: dict[str, Any] | None,
    path: Path,
    parts: list[str],
    classes: list[int],
    user: str,
    data_hash: str,
    test_trials: list[str],
    protocol: str = "louo",
    module: str | None = None,
) -> None:
    """Refuse a recognition checkpoint of another fold, protocol, feature set, class set,
    dataset or (``module``: the class ``task.recognition.model`` builds) model."""

    def refuse(problem: str) -> None:
        raise ConfigError(f"recognition checkpoint {path}: {problem}; refusing to use it")

    if not meta:
        refuse("no surgact meta (features, classes, fold) in it")
    if meta.get("task") != "recognition":
        refuse(f"it is a {meta.get('task')!r} checkpoint, not a recognition one")
    if list(meta.get("features", [])) != parts:
        refuse(f"trained on features {meta.get('features')}, this run needs {parts}")
    if [int(c) for c in meta.get("classes", [])] != classes:
        refuse(f"trained on classes {meta.get('classes')}, this run uses {classes}")
    if meta.get("held_out") != user:
        refuse(f"it belongs to fold {meta.get('held_out')!r}, this is fold {user!r}")
    if meta.get("fold_protocol", "louo") != protocol:
        refuse(f"it is a {meta.get('fold_protocol', 'louo')} fold, this run is {protocol}")
    seen = set(meta.get("train_trials", [])) | set(meta.get("val_trials", []))
    if seen & set(test_trials):
        refuse(f"it was trained on test trial(s) {sorted(seen & set(test_trials))}")
    if meta.get("data_hash") != data_hash:
        refuse(f"trained on data {str(meta.get('data_hash'))[:12]}, this data is {data_hash[:12]}")
    have = meta.get("module") or "surgact.models.recognition.RecognitionModule"
    if module is not None and have != module:
        refuse(f"it is a {have} model, task.recognition.model builds a {module}")


def has_setting(cfg: DictConfig, key: str) -> bool:
    """Whether the dotted ``key`` is a setting of ``cfg`` (its value may be null)."""
    parent, _, leaf = key.rpartition(".")
    node = OmegaConf.select(cfg, parent) if parent else cfg
    return isinstance(node, DictConfig) and leaf in node


def recognition_config(cfg: DictConfig, out_dir: Path) -> DictConfig:
    """The config of the fold's recognizer: this run's with ``task.recognition``'s task and model
    groups and the frame features (:func:`surgact.experiment.sub_run.sub_run_config`), then
    ``task.recognition.trainer`` (if given) over the trainer and ``task.recognition.overrides``
    over the model (settings it has only: another model's are refused)."""
    rec = cfg.task.get("recognition", {})
    task, model = str(rec.get("task", "recognition")), str(rec.get("model", "recognition"))
    parts = recognition_parts(list(cfg.features.parts))
    last = {"trainer": rec.trainer} if rec.get("trainer") else {}
    composed = sub_run_config(cfg, task, model, parts, out_dir, last, chosen_by="task.recognition")
    overrides = recognition_overrides(cfg)
    foreign = [o for o in overrides if not has_setting(composed, o.split("=", 1)[0])]
    if foreign:
        raise ConfigError(
            f"task.recognition.overrides: {foreign} not settings of task.recognition.model="
            f"{model} (with another model, set task.recognition.overrides=[] or its own)"
        )
    merged = OmegaConf.merge(composed, OmegaConf.from_dotlist(overrides))
    assert isinstance(merged, DictConfig)
    return merged


def check_real_time(rec_cfg: DictConfig) -> None:
    """Refuse, before training it, a ``recognition_offline`` recognizer of the whole trial
    (:func:`recognizer_problems`, the preflight, refuses it before the run starts)."""
    target = str(rec_cfg.model.get("_target_", ""))
    if target.startswith("surgact.models.recognition_offline.") and (
        rec_cfg.model.net.get("future") is None
    ):
        raise ConfigError(
            "task.recognition.model=recognition_offline: model.net.future is null (the whole "
            "trial, not real time); end-to-end prediction needs a finite future: "
            "\"task.recognition.overrides=['model.net.future=0']\", or task.recognition.dir of "
            "such a run"
        )


def recognizer_problems(cfg: DictConfig) -> list[str]:
    """The preflight's rule (config only) of an end-to-end run's recognizer: overrides of its
    model only, and, trained here (no ``task.recognition.dir``), a real-time one."""
    if cfg.task.get("name") != "prediction":
        return []
    training_gestures(cfg)
    if cfg.task.get("gestures") != "recognized":
        return []
    recognition_overrides(cfg)
    if cfg.task.get("recognition", {}).get("dir"):
        return []  # the checkpoints decide (window_recognition.check_bounded_offline)
    check_real_time(recognition_config(cfg, Path(".")))  # the folder is not read
    return []


def ensure_recognition_checkpoint(
    cfg: DictConfig, trials: list[Trial], user: str, data_hash: str
) -> tuple[Path, bool]:
    """The fold's recognition checkpoint; trains it first when missing. Returns (path, trained).

    A folder given with ``task.recognition.dir`` is only read: when it lacks the fold's
    checkpoint, the model is trained into this run's own recognition folder instead."""
    path = recognition_checkpoint(cfg, user)
    if path.is_file():
        return path, False
    folds = own_recognition_dir(cfg)
    if recognition_dir(cfg) != folds:
        own = recognition_checkpoint(cfg, user, folds)
        log.warning(
            "fold %s: task.recognition.dir has no %s; using this run's own %s (the given "
            "folder is only read, never written)",
            user,
            path,
            own,
        )
        if own.is_file():
            return own, False
        path = own
    return train_recognizer(cfg, trials, user, RunFolder.of_folds(folds), data_hash), True


def train_recognizer(
    cfg: DictConfig, trials: list[Trial], user: str, nested: RunFolder, data_hash: str
) -> Path:
    """Train a recognizer of ``task.recognition``'s config on ``trials`` with ``user`` held out,
    into ``nested`` (its fold record and ``fold_<user>/checkpoints/best.ckpt``, returned)."""
    from surgact.experiment.tasks import recognition

    path = nested.best_checkpoint(user)
    rec_cfg = recognition_config(cfg, nested.root)
    check_real_time(rec_cfg)
    log.info(
        "training recognition model for fold %s first (features %s) -> %s",
        user,
        rec_cfg.features.name,
        path,
    )
    result = recognition.run_fold(rec_cfg, trials, user, nested.fold_dir(user), data_hash)
    record = {"config": OmegaConf.to_container(rec_cfg, resolve=True), "data_hash": data_hash}
    nested.write_fold(user, {**record, **result})
    saved = result["model_selection"].get("checkpoint")
    if not saved or not Path(saved).is_file():
        raise ConfigError(
            f"recognition for fold {user} kept no checkpoint (is task.datamodule.val none?): "
            f"end-to-end prediction needs {path}"
        )
    if Path(saved).resolve() != path.resolve():
        shutil.copyfile(saved, path)
    return path


# ----- the observed gestures of the training trials (task.training_gestures) --------------------
TRAINING_GESTURES = ("truth", "recognized_in_sample", "recognized_crossfit")


def training_gestures(cfg: DictConfig) -> tuple[str, int]:
    """``task.training_gestures`` and ``task.crossfit_groups``, checked (``ConfigError``)."""
    mode = str(cfg.task.get("training_gestures", "truth"))
    if mode not in TRAINING_GESTURES:
        raise ConfigError(f"task.training_gestures={mode!r}: choose one of {TRAINING_GESTURES}")
    groups = cfg.task.get("crossfit_groups", 3)
    if mode == "truth":
        return mode, 0
    if cfg.task.get("gestures") != "recognized":
        raise ConfigError(
            f"task.training_gestures={mode}: for end-to-end runs only (task.gestures=recognized, "
            f"whose task.recognition recognizer labels the training trials)"
        )
    if mode == "recognized_crossfit" and (
        isinstance(groups, bool) or not isinstance(groups, int) or groups < 2
    ):
        raise ConfigError(
            f"task.crossfit_groups={groups!r}: an integer >= 2 (the groups of training users, "
            f"each labeled by a recognizer trained on the other groups)"
        )
    return mode, int(groups) if mode == "recognized_crossfit" else 0


def crossfit_groups(users: list[str], k: int) -> list[list[str]]:
    """The fold's training users (fold ids of its protocol) in ``k`` groups: sorted, dealt in
    turn (``users[i::k]``)."""
    ordered = sorted(users)
    if k > len(ordered):
        raise ConfigError(
            f"task.crossfit_groups={k}: more groups than the fold's {len(ordered)} training "
            f"users {ordered}"
        )
    return [ordered[i::k] for i in range(k)]


def crossfit_folder(cfg: DictConfig, user: str, k: int) -> RunFolder:
    """Where the cross-fit recognizers of fold ``user`` live: ``<output_dir>/recognition/
    <the fold recognizer's folder name>_crossfit<k>_<user>``, one fold per group, filed as the
    group's first user (the user it holds out)."""
    name = RunFolder.of_folds(own_recognition_dir(cfg)).root.name
    return RunFolder(cfg.output_dir).nested("recognition", f"{name}_crossfit{k}_{user}")


def label_accuracy(labels: dict[str, Any], truth: dict[str, Any]) -> float:
    """Accuracy (%) of the training trials' recognized labels, every labeled frame."""
    hits = sum(int((labels[n] == truth[n]).sum()) for n in labels)
    return 100.0 * hits / max(sum(len(truth[n]) for n in labels), 1)


def training_observed(
    cfg: DictConfig,
    trials: list[Trial],
    user: str,
    data_hash: str,
    mode: str,
    k: int,
    fold_checkpoint: Path,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The observed gestures of the fold's training-user trials (``task.training_gestures``):
    ``recognized_in_sample``: the fold's own recognizer (``fold_checkpoint``) labels them;
    ``recognized_crossfit``: the training users in ``k`` groups (:func:`crossfit_groups`), each
    labeled by a recognizer with the fold recognizer's config trained on the other training
    users only (never on the group or the fold's test user), trained once and cached
    (:func:`crossfit_folder`). Each trial labeled whole by the recognizer's offline labeling
    (``window_recognition.recognized_timelines``). Returns (labels, info)."""
    from surgact.experiment.checkpoints import load_recognition_checkpoint
    from surgact.experiment.tasks.window_recognition import recognized_timelines

    parts = recognition_parts(list(cfg.features.parts))
    classes = [int(c) for c in cfg.data.classes]
    protocol = str(cfg.get("fold_protocol", "louo"))
    of = PROTOCOLS[protocol]
    test = [t.name for t in trials if of(t) == user]
    target = str(recognition_config(cfg, Path(cfg.output_dir)).model._target_)
    others = sorted({of(t) for t in trials} - {user})
    if mode == "recognized_in_sample":
        plan = [(others, fold_checkpoint, user, None)]
    else:
        nested = crossfit_folder(cfg, user, k)
        plan = [(g, nested.best_checkpoint(g[0]), g[0], nested) for g in crossfit_groups(others, k)]
    labels: dict[str, Any] = {}
    truth: dict[str, Any] = {}
    groups = []
    for group, path, held, nested in plan:
        labeled = [t for t in trials if of(t) in group]
        trained = False
        if nested is not None:
            seen = [t for t in trials if of(t) not in group and of(t) != user]
            if not path.is_file():
                subset = [*seen, *(t for t in labeled if of(t) == held)]
                train_recognizer(cfg, subset, held, nested, data_hash)
                trained = True
        module = load_recognition_checkpoint(path)
        meta = dict(module.hparams.get("meta") or {}) or None
        unseen = test if nested is None else [*test, *(t.name for t in labeled)]
        check_recognition_meta(
            meta, path, parts, classes, held, data_hash, unseen, protocol, target
        )
        assert meta is not None
        if nested is not None and set(meta.get("train_trials", [])) != {t.name for t in seen}:
            raise ConfigError(
                f"cross-fit recognizer {path}: trained on other trials than the fold's training "
                f"users outside group {group}; refusing to use it (remove its folder)"
            )
        own, own_truth = recognized_timelines(module, meta, labeled, classes)
        labels.update(own)
        truth.update(own_truth)
        groups.append(
            {
                "users": list(group),
                "checkpoint": str(path),
                "trained_now": trained,
                "label_acc": label_accuracy(own, own_truth),
            }
        )
    info = {"mode": mode, "groups": groups, "label_acc": label_accuracy(labels, truth)}
    log.info(
        "fold %s: training observed gestures %s (labels %.1f %% right)",
        user,
        mode,
        info["label_acc"],
    )
    return labels, info


def recognized_gestures(
    cfg: DictConfig, trials: list[Trial], user: str, data_hash: str
) -> tuple[dict[str, WindowGestures], dict[str, Any]]:
    """Recognized gestures of the fold's test trials by the same fold's recognition model, each
    observation window labeled from its own frames and the past (``window_recognition``)."""
    from surgact.experiment.checkpoints import load_recognition_checkpoint

    path, trained = ensure_recognition_checkpoint(cfg, trials, user, data_hash)
    parts = recognition_parts(list(cfg.features.parts))
    classes = [int(c) for c in cfg.data.classes]
    protocol = str(cfg.get("fold_protocol", "louo"))
    test = [t for t in trials if PROTOCOLS[protocol](t) == user]  # the fold's held-out trials
    # one-line errors for a corrupt file or weights that do not fit; meta checked below
    module = load_recognition_checkpoint(path)
    meta = dict(module.hparams.get("meta") or {}) or None
    target = str(recognition_config(cfg, Path(cfg.output_dir)).model._target_)
    check_recognition_meta(
        meta, path, parts, classes, user, data_hash, [t.name for t in test], protocol, target
    )
    dm_cfg = cfg.task.datamodule
    factor, obs, pred = int(dm_cfg.downsample), int(dm_cfg.obs), int(dm_cfg.pred)
    recognized, truth = recognize_windows(module, meta, test, classes, factor, obs, pred)
    rec_metrics = score_sequences({k: v.timeline for k, v in recognized.items()}, truth)
    rec_metrics["observed_acc"] = observed_accuracy(recognized, truth)
    info = {"checkpoint": str(path), "trained_now": trained, "test_metrics": rec_metrics}
    log.info(
        "fold %s: recognized test gestures with %s (acc %.1f; in the observation windows %.1f)",
        user,
        path,
        rec_metrics["acc"],
        rec_metrics["observed_acc"],
    )
    return recognized, info


# ----- the prediction fold -----------------------------------------------------------------------
def prediction_meta(
    cfg: DictConfig, dm: FoldDataModule, data_hash: str, source: str, rec: dict[str, Any]
) -> dict[str, Any]:
    assert dm.target_scaler is not None
    return {
        **checkpoint_meta(cfg, dm, data_hash, "prediction"),
        "downsample": dm.downsample,
        "obs": dm.obs,
        "pred": dm.pred,
        "gestures": source,
        "recognition_checkpoint": rec.get("checkpoint"),
    }


def fold_figures(
    cfg: DictConfig, dm: FoldDataModule, stitched: dict, names: list[str]
) -> dict[str, Any]:
    figures = {}
    cols = list(RIGHT_TOOL_XZ)
    for t in dm.test_trials:
        title = f"{t.name} ({cfg.features.name}, {cfg.task.get('gestures', 'gt')} gestures)"
        figures[f"trajectory/{t.name}"] = trajectory_figure(
            t.positions[:, cols] * 1000.0,
            stitched["positions"][t.name][:, cols] * 1000.0,
            ["x2 (right tool)", "z2 (right tool)"],
            title,
            fps=30 / dm.downsample,
        )
        figures[f"timeline/{t.name}"] = timeline_figure(
            t.labels, stitched["gestures"][t.name], names, title, fps=30 / dm.downsample
        )
    return figures


# Metrics of an end-to-end run that are also reported with ground-truth observed gestures.
GT_VIEW_KEYS = (
    "acc",
    "edit",
    "f1@10",
    "f1@25",
    "f1@50",
    "rmse_mean",
    "mae_mean",
    "baseline_last_acc",
    "baseline_last_edit",
    "baseline_last_f1@10",
    "baseline_last_f1@50",
    "change_acc",
    "changed_acc",
    "change_time_err_ms",
    "baseline_last_change_acc",
    "baseline_last_change_time_err_ms",
)
GATED_VIEW_KEYS = ("acc", "edit", "f1@10", "change_acc", "changed_acc", "change_time_err_ms")


def run_fold(
    cfg: DictConfig, trials: list[Trial], user: str, fold_dir: Path, data_hash: str
) -> dict[str, Any]:
    source = cfg.task.get("gestures", "gt")
    if source not in GESTURE_SOURCES:
        raise ConfigError(f"task.gestures={source!r}: choose one of {GESTURE_SOURCES}")
    if source == "recognized" and GESTURE_PART not in cfg.features.parts:
        raise ConfigError(
            f"task.gestures=recognized needs the observed gestures as input: features "
            f"{cfg.features.name} has no 'g' part (use e.g. features=k14_g)"
        )
    trials, ctx_info = with_inferred_context(cfg, trials, user, data_hash)  # feature part ci
    ctx_metrics: dict[str, float] = {}
    ctx_meta = record_context(ctx_info, ctx_metrics)
    mode, groups = training_gestures(cfg)
    observed, rec_info = None, {}
    if source == "recognized":
        observed, rec_info = recognized_gestures(cfg, trials, user, data_hash)
    train_observed, train_info = None, {}
    if mode != "truth":
        train_observed, train_info = training_observed(
            cfg, trials, user, data_hash, mode, groups, Path(rec_info["checkpoint"])
        )
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    dm = build_datamodule(
        cfg,
        trials,
        user,
        "prediction",
        test_observed_gestures=observed,
        train_observed_gestures=train_observed,
    )
    ts = dm.target_scaler
    trainer, loggers = build_trainer(cfg, fold_dir, user, validated=dm.val_set is not None)
    if cfg.task.get("model_dir"):  # a finished run's models (trained on ground truth too)
        module, choice = reused_model(cfg, Path(cfg.task.model_dir), user, dm, data_hash)
    else:
        module = instantiate(cfg.model)(
            in_dim=dm.n_features,
            n_classes=len(dm.classes),
            obs=dm.obs,
            pred=dm.pred,
            use_gestures=GESTURE_PART in cfg.features.parts,
            target_mode=ts.mode,
            target_mean=ts.mean.tolist(),
            target_std=ts.std.tolist(),
            meta={
                **prediction_meta(cfg, dm, data_hash, source, rec_info),
                **ctx_meta,
                **({"training_gestures": mode} if train_info else {}),
            },
        )
        module, choice = fit_and_restore_best(trainer, module, dm)

    gate = change_gate(cfg.task.get("change_gate"), module, dm)  # chosen on validation
    metrics, stitched = score(dm, window_outputs(module, dm), gate)
    validation = validation_scores(module, dm, gate)
    if cfg.latency_windows:
        first = [t[:1] for t in dm.test_set.tensors]
        history = history_of(first)
        timing = measure_latency(
            lambda: module(first[0], first[1], history), n_runs=int(cfg.latency_windows)
        )
        head = dict(list(metrics.items())[:5])  # acc, edit, f1@10/25/50 stay first
        metrics = {**head, "ms_per_window": timing["p50_ms"], **metrics}
    metrics.update(ctx_metrics)
    if train_info:
        metrics["training_observed_acc"] = train_info["label_acc"]
    if rec_info:
        metrics["recognition_acc"] = rec_info["test_metrics"]["acc"]
        metrics["recognition_observed_acc"] = rec_info["test_metrics"]["observed_acc"]
        # The model was trained on ground-truth gestures either way: score it with them too,
        # so one end-to-end run gives both settings of the paper's Table II.
        gt_dm = build_datamodule(
            cfg,
            trials,
            user,
            "prediction",
            test_observed_gestures=None,
            train_observed_gestures=train_observed,
        )
        gt_metrics, _ = score(gt_dm, window_outputs(module, gt_dm), gate)
        gated_keys = [f"gated_{k}" for k in GATED_VIEW_KEYS] if gate is not None else []
        metrics.update({f"gt_{k}": gt_metrics[k] for k in (*GT_VIEW_KEYS, *gated_keys)})

    names = [f"G{g}" for g in dm.classes]
    figures = fold_figures(cfg, dm, stitched, names) if cfg.figures else {}
    log_final(loggers, cfg, metrics, figures)
    return {
        "held_out": user,
        "metrics": metrics,
        "model_selection": choice,
        "validation": validation,
        "fold": {**fold_split(dm), "test_scored": [t.name for t in dm.test_trials]},
        "gestures": source,
        "recognition": rec_info,
        **({"training_gestures": train_info} if train_info else {}),
        **({"context": ctx_info} if ctx_info else {}),
        "scoring": {
            "rate_hz": 30 / dm.downsample,
            "obs": dm.obs,
            "pred": dm.pred,
            "scored_steps": f"downsampled steps {dm.obs}..end of each test trial",
        },
        "predictions": {
            t.name: {
                "pred": stitched["gestures"][t.name].tolist(),
                "target": t.labels.tolist(),
                "positions_pred_mm": (stitched["positions"][t.name] * 1000.0).round(3).tolist(),
                "positions_true_mm": (t.positions * 1000.0).round(3).tolist(),
            }
            for t in dm.test_trials
        },
        "classes": [int(c) for c in dm.classes],
    }
