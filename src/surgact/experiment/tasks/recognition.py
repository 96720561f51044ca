"""Recognition on one fold: train, pick the epoch on validation, score the stitched test trials."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
import torch
from omegaconf import DictConfig

from surgact.data.datamodule import FoldDataModule
from surgact.data.trial import Trial
from surgact.experiment.tasks import teacher
from surgact.experiment.tasks.common import (
    build_datamodule,
    build_module,
    build_trainer,
    checkpoint_meta,
    fit_and_restore_best,
    recognition_result,
    score_sequences,
    window_latency,
)
from surgact.experiment.tasks.inferred_context import record as record_context
from surgact.experiment.tasks.inferred_context import with_inferred_context
from surgact.experiment.tasks.stream_eval import choose_decoder
from surgact.metrics import segmentation_metrics
from surgact.models.recognition_offline import OfflineRecognitionModule


def validation_metrics(module: L.LightningModule, dm: FoldDataModule) -> dict[str, float]:
    """``val_<metric>`` of the restored model on the validation trials (training users), scored
    like the test trials (on each trial's timeline); empty without validation trials."""
    if not dm.val_trials:
        return {}
    stitched = dm.predict_trials(module.frame_predictions, split="val")
    targets = {t.name: t.labels for t in dm.val_trials}
    scores = score_sequences(stitched, targets, window=dm.window)
    return {f"val_{k}": v for k, v in scores.items()}


def run_fold(
    cfg: DictConfig, trials: list[Trial], user: str, fold_dir: Path, data_hash: str
) -> dict[str, Any]:
    trials, ctx_info = with_inferred_context(cfg, trials, user, data_hash)  # feature part ci
    distilled: dict[str, Any] = {}
    if teacher.enabled(cfg):  # the fold's offline teacher, cached: before the student's seed
        teacher_net, distilled["teacher"] = teacher.fold_teacher(
            cfg, trials, user, data_hash, run_fold
        )
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    dm = build_datamodule(cfg, trials, user, "recognition")
    ctx_metrics: dict[str, float] = {}
    meta = {
        **checkpoint_meta(cfg, dm, data_hash, "recognition"),
        "window": dm.window,
        **record_context(ctx_info, ctx_metrics),
        **distilled,
    }
    module = build_module(
        cfg,
        dm,
        {"val_metrics": segmentation_metrics},
        in_dim=dm.n_features,
        n_classes=len(dm.classes),
        meta=meta,
    )
    if distilled:
        module.set_teacher(teacher_net)
    trainer, loggers = build_trainer(cfg, fold_dir, user, validated=dm.val_set is not None)
    module, choice = fit_and_restore_best(trainer, module, dm)

    targets = {t.name: t.labels for t in dm.test_trials}
    decoding: dict[str, Any] = {}
    if "decoder" in cfg.model:  # labels through an online decoder (chosen on validation)
        probs = dm.predict_trials(lambda x: torch.softmax(module(x), dim=-1))
        stitched = {name: p.argmax(1) for name, p in probs.items()}
        metrics = {**score_sequences(stitched, targets, window=dm.window), **ctx_metrics}
        kind, params = str(cfg.model.decoder), cfg.model.get("decoder_params")
        decoder, tried = choose_decoder(kind, module, dm, params)
        if decoder.kind != "none":
            decoded = {name: decoder.decode(p) for name, p in probs.items()}
            scores = score_sequences(decoded, targets, window=dm.window)
            metrics.update({f"decoded_{k}": v for k, v in scores.items()})
            metrics["decoder_lag_ms"] = decoder.lag_ms
            decoding = {"chosen": decoder.describe(), "validation": tried}
    else:
        stitched = dm.predict_trials(module.frame_predictions)
        metrics = {**score_sequences(stitched, targets, window=dm.window), **ctx_metrics}
    metrics.update(validation_metrics(module, dm))

    # the offline network (whole trial or bounded future) has no live window to time
    if cfg.latency_windows and not isinstance(module, OfflineRecognitionModule):
        metrics["ms_per_window"] = window_latency(module, dm, int(cfg.latency_windows))

    return recognition_result(
        loggers,
        cfg,
        dm,
        user,
        metrics,
        choice,
        stitched,
        targets,
        decoder=decoding,
        context=ctx_info,
    )
