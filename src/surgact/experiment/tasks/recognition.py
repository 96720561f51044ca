"""Recognition on one fold: train, pick the epoch on validation, score the stitched test trials."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig

from surgact.data.datamodule import LOUODataModule
from surgact.data.sequences import SequenceDataModule
from surgact.data.trial import Trial
from surgact.experiment.tasks.common import (
    build_trainer,
    checkpoint_meta,
    fit_and_restore_best,
    recognition_result,
    score_sequences,
    window_latency,
)
from surgact.experiment.tasks.inferred_context import record as record_context
from surgact.experiment.tasks.inferred_context import with_inferred_context
from surgact.experiment.tasks.stream_eval import choose_decoder, trial_probabilities
from surgact.metrics import segmentation_metrics


def build_datamodule(cfg: DictConfig, trials: list[Trial], user: str) -> LOUODataModule:
    dm = instantiate(cfg.task.datamodule)(
        trials=trials,
        parts=list(cfg.features.parts),
        classes=list(cfg.data.classes),
        test_user=user,
        seed=cfg.seed,
        protocol=cfg.get("fold_protocol", "louo"),
    )
    dm.setup("fit")
    return dm


def validation_metrics(module: L.LightningModule, dm: LOUODataModule) -> dict[str, float]:
    """``val_<metric>`` of the restored model on the validation trials (training users), scored
    like the test trials (stitched per-frame timeline, or whole trials for a sequence model);
    empty without validation trials."""
    if not dm.val_trials:
        return {}
    with torch.inference_mode():
        if isinstance(dm, SequenceDataModule):
            stitched = {
                t.name: module.frame_predictions(torch.from_numpy(t.features)[None])[0].numpy()
                for t in dm.val_trials
            }
        else:
            outputs = [module.frame_predictions(x) for x, _ in dm.val_eval_dataloader()]
            stitched = dm.stitch_val(torch.cat(outputs).numpy())
    targets = {t.name: t.labels for t in dm.val_trials}
    scores = score_sequences(stitched, targets, window=dm.window)
    return {f"val_{k}": v for k, v in scores.items()}


def run_fold(
    cfg: DictConfig, trials: list[Trial], user: str, fold_dir: Path, data_hash: str
) -> dict[str, Any]:
    trials, ctx_info = with_inferred_context(cfg, trials, user, data_hash)  # feature part ci
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    dm = build_datamodule(cfg, trials, user)
    sequences = isinstance(dm, SequenceDataModule)
    extra = {}
    if sequences:  # what the sequence model needs to know about its input columns
        extra = {
            "categorical": dm.categorical,
            "position_columns": dm.position_columns,
            "val_metrics": segmentation_metrics(),
        }
    ctx_metrics: dict[str, float] = {}
    module = instantiate(cfg.model)(
        in_dim=dm.n_features,
        n_classes=len(dm.classes),
        meta={
            **checkpoint_meta(cfg, dm, data_hash, "recognition"),
            "window": dm.window,
            **record_context(ctx_info, ctx_metrics),
        },
        **extra,
    )
    trainer, loggers = build_trainer(cfg, fold_dir, user, validated=dm.val_set is not None)
    module, choice = fit_and_restore_best(trainer, module, dm)

    targets = {t.name: t.labels for t in dm.test_trials}
    decoding: dict[str, Any] = {}
    if sequences:  # whole trials: one label per frame on the trial's own timeline
        probs = trial_probabilities(module, dm.test_sequences)
        stitched = {name: p.argmax(1) for name, p in probs.items()}
        metrics = {**score_sequences(stitched, targets, window=dm.window), **ctx_metrics}
        kind, params = str(cfg.model.get("decoder", "none")), cfg.model.get("decoder_params")
        decoder, tried = choose_decoder(kind, module, dm, params)
        if decoder.kind != "none":
            decoded = {name: decoder.decode(p) for name, p in probs.items()}
            scores = score_sequences(decoded, targets, window=dm.window)
            metrics.update({f"decoded_{k}": v for k, v in scores.items()})
            metrics["decoder_lag_ms"] = decoder.lag_ms
            decoding = {"chosen": decoder.describe(), "validation": tried}
    else:
        with torch.inference_mode():
            outputs = [module.frame_predictions(x) for x, _ in dm.test_dataloader()]
        stitched = dm.stitch_test(torch.cat(outputs).numpy())
        metrics = {**score_sequences(stitched, targets, window=dm.window), **ctx_metrics}
    metrics.update(validation_metrics(module, dm))

    causality = getattr(module, "causality", None)
    if cfg.latency_windows and causality != "offline":  # an offline model has no live window
        metrics["ms_per_window"] = window_latency(module, dm, int(cfg.latency_windows))

    return recognition_result(
        loggers, cfg, dm, user, metrics, choice, stitched, targets,
        decoder=decoding, context=ctx_info, causality=causality,
    )  # fmt: skip
