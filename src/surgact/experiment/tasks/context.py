"""Context recognition on one fold: the five COMPASS states of every frame from the frame
features a live system has (kinematics, video), trained on the fold's training users only.

Same protocol as gesture recognition: validation trials of the training users choose the epoch,
test trials are cut into tumbling 1 s windows and stitched back, the scored frames are those
inside the gesture transcript (the timeline every other task uses). Metrics per state variable:
accuracy, macro-F1, edit score (``surgact.metrics.ContextMetrics``), and their means. A
sequence model (``model=context_offline``, ``SequenceDataModule``) labels whole trials from
their first frame instead of windows; its scored frames are the same.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from omegaconf import DictConfig

from surgact.data import windows
from surgact.data.compass import CONTEXT_CLASSES, CONTEXT_NAMES, Classes, context_indices
from surgact.data.datamodule import FoldDataModule, PreparedTrial, prepare_trials
from surgact.data.trial import Trial
from surgact.errors import ConfigError
from surgact.experiment.tasks.common import (
    build_datamodule,
    build_module,
    build_trainer,
    checkpoint_meta,
    fit_and_restore_best,
    fold_split,
    log_final,
    score_trials,
    window_latency,
)
from surgact.metrics import ContextMetrics
from surgact.models.context_offline import OfflineContextModule


def context_metrics(classes: Classes = CONTEXT_CLASSES) -> ContextMetrics:
    return ContextMetrics(CONTEXT_NAMES, [len(c) for c in classes])


def true_states(trial: Trial, classes: Classes = CONTEXT_CLASSES) -> np.ndarray:
    """The annotated states' class indices ``[T, 5]`` of a trial's labeled frames."""
    assert trial.context is not None
    where = trial.sources.get("context")
    return context_indices(trial.context[trial.labeled_mask()], where, classes)


def score_states(
    predictions: dict[str, np.ndarray],
    targets: dict[str, np.ndarray],
    classes: Classes = CONTEXT_CLASSES,
) -> dict[str, float]:
    """ContextMetrics over the trials of one fold (percent)."""
    return score_trials(context_metrics(classes), predictions, targets)


@torch.inference_mode()
def recognize_context(
    module: L.LightningModule, meta: dict[str, Any], trials: list[Trial], classes: list[int]
) -> dict[str, np.ndarray]:
    """State class indices ``[T, 5]`` of every labeled frame of each trial, as the offline
    evaluation computes them (normalized with the checkpoint's scaler, tumbling windows plus
    the tail window, stitched)."""
    mean, scale = np.asarray(meta["scaler_mean"]), np.asarray(meta["scaler_scale"])
    size = int(meta["window"])
    out = {}
    states = tuple(tuple(c) for c in meta.get("context_classes", CONTEXT_CLASSES))
    for t in prepare_trials(trials, list(meta["features"]), classes, context_classes=states):
        if len(t.labels) < size:
            raise ConfigError(
                f"{t.name}: {len(t.labels)} labeled frames, fewer than one context window ({size})"
            )
        t.features = ((t.features - mean) / scale).astype(np.float32)
        out.update(trial_states(module, [t], size))
    return out


@torch.inference_mode()
def trial_states(
    module: L.LightningModule, trials: list[PreparedTrial], window: int
) -> dict[str, np.ndarray]:
    """State class indices ``[T, 5]`` of normalized trials: a sequence model over each whole
    trial, a window model over its tumbling windows (plus the tail window), stitched."""
    out = {}
    for t in trials:
        if isinstance(module, OfflineContextModule):
            out[t.name] = module.frame_predictions(torch.from_numpy(t.features)[None])[0].numpy()
            continue
        starts = windows.eval_starts(len(t.labels), window)
        states = module.frame_predictions(torch.from_numpy(windows.cut(t.features, starts, window)))
        out[t.name] = windows.stitch(states.numpy(), starts, len(t.labels))
    return out


def validation_metrics(module: L.LightningModule, dm: FoldDataModule) -> dict[str, float]:
    """``val_acc``, ``val_f1``, ``val_edit`` of the restored model on the validation trials of
    the training users, scored like the test trials (empty without validation trials)."""
    if not dm.val_trials:
        return {}
    predictions = dm.predict_trials(module.frame_predictions, split="val")
    scores = score_states(
        predictions, {t.name: t.labels for t in dm.val_trials}, dm.context_classes
    )
    return {f"val_{k}": scores[k] for k in ("acc", "f1", "edit")}


def state_counts(dm: FoldDataModule) -> list[list[int]]:
    """Training frames per state of each variable (for a class-balanced loss)."""
    labels = np.concatenate([t.labels for t in dm.train_set.trials])
    return [
        np.bincount(labels[:, j], minlength=len(c)).tolist()
        for j, c in enumerate(dm.context_classes)
    ]


def run_fold(
    cfg: DictConfig, trials: list[Trial], user: str, fold_dir: Path, data_hash: str
) -> dict[str, Any]:
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    dm = build_datamodule(cfg, trials, user, "context")
    meta = {
        **checkpoint_meta(cfg, dm, data_hash, "context"),
        "window": dm.window,
        "context_names": list(CONTEXT_NAMES),
        "context_classes": [list(c) for c in dm.context_classes],
    }
    offered = {  # what a sequence model also takes: a class-balanced loss, validation metrics
        "class_counts": lambda: state_counts(dm),
        "val_metrics": lambda: context_metrics(dm.context_classes),
    }
    module = build_module(
        cfg,
        dm,
        offered,
        in_dim=dm.n_features,
        n_classes=[len(c) for c in dm.context_classes],
        meta=meta,
    )
    trainer, loggers = build_trainer(cfg, fold_dir, user, validated=dm.val_set is not None)
    module, choice = fit_and_restore_best(trainer, module, dm)

    stitched = dm.predict_trials(module.frame_predictions)
    targets = {t.name: t.labels for t in dm.test_trials}
    metrics = score_states(stitched, targets, dm.context_classes)
    metrics.update(validation_metrics(module, dm))
    if cfg.latency_windows and not isinstance(module, OfflineContextModule):
        # (the bounded-future network streams by frame blocks: surgact bench latency --run)
        metrics["ms_per_window"] = window_latency(module, dm, int(cfg.latency_windows))
    log_final(loggers, cfg, metrics, {})
    return {
        "held_out": user,
        "metrics": metrics,
        "model_selection": choice,
        "fold": fold_split(dm),
        "context_names": list(CONTEXT_NAMES),
        "context_classes": [list(c) for c in dm.context_classes],
        "predictions": {
            name: {"pred": stitched[name].tolist(), "target": targets[name].tolist()}
            for name in targets
        },
    }
