"""Per-frame HistGradientBoosting baseline on one fold (``model=recognition_hgb``).

Same feature group, fold split and scaler (fit on the training split) as the deep models: the
datamodule builds them. Every labeled frame is classified on its own (no temporal context), so
the "stitched" trial timeline is the per-frame prediction itself. The number of boosting
iterations is chosen on the validation trials (training users only); the test user only scores.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
from hydra.utils import instantiate
from omegaconf import DictConfig
from threadpoolctl import threadpool_limits

from surgact.data.datamodule import FoldDataModule, PreparedTrial, prepare_trials
from surgact.data.trial import Trial
from surgact.experiment.tasks.common import (
    build_datamodule,
    build_loggers,
    recognition_result,
    score_sequences,
)
from surgact.models.baselines import choose_iterations
from surgact.utils.latency import measure_latency

log = logging.getLogger(__name__)


def scaled_trials(dm: FoldDataModule, trials: list[Trial], names: list[str]) -> list[PreparedTrial]:
    """The named trials' labeled frames, normalized with the fold's (training-split) scaler."""
    assert dm.scaler is not None
    by_name = {t.name: t for t in trials}
    prepared = prepare_trials([by_name[n] for n in names], dm.parts, dm.classes)
    for t in prepared:
        t.features = dm.scaler.transform(t.features).astype(np.float32)
    return prepared


def _frames(split: list[PreparedTrial], stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    return (
        np.concatenate([t.features[::stride] for t in split]),
        np.concatenate([t.labels[::stride] for t in split]),
    )


def run_fold(
    cfg: DictConfig, trials: list[Trial], user: str, fold_dir: Path, data_hash: str
) -> dict[str, Any]:
    dm = build_datamodule(cfg, trials, user, "recognition")
    model = cfg.model
    stride = int(model.frame_stride)  # ranges: surgact.models.baselines.HGBSchema
    train = scaled_trials(dm, trials, list(dm.fold.train))
    val = scaled_trials(dm, trials, list(dm.fold.val))
    test = scaled_trials(dm, trials, list(dm.fold.test))
    x, y = _frames(train, stride)
    loggers = build_loggers(cfg, user)
    with threadpool_limits(limits=cfg.get("threads") or None):
        if val:
            x_val, y_val = _frames(val)
            n_iter, curve = choose_iterations(model, x, y, x_val, y_val)
            for logger in loggers:
                for stage, acc in enumerate(curve, start=1):
                    logger.log_metrics({"val/acc": acc}, step=stage)
            choice = {
                "selected": "best_val",
                "monitor": "val_acc",
                "best_score": curve[n_iter - 1],
                "best_iteration": n_iter,
                "iterations_run": len(curve),
            }
        else:
            n_iter = int(model.max_iter)
            choice = {"selected": "last", "iterations_run": n_iter}
        log.info("fold %s: HGB with %d iterations (%s)", user, n_iter, choice["selected"])
        clf = instantiate(model.classifier, max_iter=n_iter).fit(x, y)
        predict = clf.predict
        stitched = {t.name: predict(t.features).astype(np.int64) for t in test}
        targets = {t.name: t.labels for t in test}
        metrics = score_sequences(stitched, targets, window=dm.window)
        if val:
            val_pred = {t.name: predict(t.features).astype(np.int64) for t in val}
            val_scores = score_sequences(val_pred, {t.name: t.labels for t in val}, dm.window)
            metrics.update({f"val_{k}": v for k, v in val_scores.items()})
        if cfg.latency_windows:  # one 1 s window of frames, classified at once
            example = test[0].features[: dm.window]
            timing = measure_latency(lambda: predict(example), n_runs=int(cfg.latency_windows))
            metrics["ms_per_window"] = timing["p50_ms"]

    return recognition_result(loggers, cfg, dm, user, metrics, choice, stitched, targets)
