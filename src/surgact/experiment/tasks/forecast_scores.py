"""Scores of a prediction fold: the model and the naive baselines on the test (or validation)
windows, on the stitched trial timelines and around gesture changes.

Stitched scores: per test trial, the 10 Hz steps ``obs .. S-1``, each predicted by exactly one
evaluation window; gesture metrics per trial on that timeline, trajectory errors pooled over the
same steps. Change-aware scores (``surgact.metrics.transitions``): on the evaluation windows
themselves (the last window of a trial, aligned to its end, may overlap the one before).
"""

from __future__ import annotations

from typing import Any

import lightning as L
import numpy as np
import torch

from surgact.data import forecast
from surgact.data.datamodule import FoldDataModule
from surgact.errors import ConfigError
from surgact.experiment.tasks.common import score_sequences, score_trials
from surgact.metrics import TrajectoryErrors, TransitionScores


def trajectory_metrics(
    pred: dict[str, np.ndarray], true: dict[str, np.ndarray]
) -> dict[str, float]:
    """RMSE / MAE (mm) and MAPE (%) per coordinate, pooled over every scored step."""
    return score_trials(TrajectoryErrors(), pred, true)


@torch.inference_mode()
def window_outputs(
    module: L.LightningModule, dm: FoldDataModule, loader: Any = None
) -> dict[str, np.ndarray]:
    """Model and baseline outputs of every test window (or of ``loader``'s), in loader order,
    with the windows' true futures (``target``) and ground-truth current gestures (``current``)."""
    keep = {"g_obs": 1, "target": 2, "pos_obs": 4, "current": 6}
    gestures, positions, change, kept = [], [], [], {k: [] for k in keep}
    for batch in dm.test_dataloader() if loader is None else loader:
        logits, y = module(batch[0], batch[1], forecast.history_of(batch))
        gestures.append(logits.argmax(-1))
        positions.append(module.to_metres(y, batch[4]))
        # the model's probability that the future leaves the last observed gesture
        last = batch[1][:, -1:, None].expand(-1, logits.shape[1], 1)
        change.append((1.0 - logits.softmax(-1).gather(-1, last).squeeze(-1)).amax(1))
        for name, index in keep.items():
            kept[name].append(batch[index])
    windows_ = {k: torch.cat(v).numpy() for k, v in kept.items()}
    return {
        "gestures": torch.cat(gestures).numpy(),
        "positions": torch.cat(positions).numpy(),
        "p_change": torch.cat(change).numpy(),
        "last": forecast.baseline_last_gesture(windows_["g_obs"], dm.pred),
        "still": forecast.baseline_still(windows_["pos_obs"], dm.pred),
        "cv": forecast.baseline_constant_velocity(windows_["pos_obs"], dm.pred),
        "target": windows_["target"],
        "current": windows_["current"],
    }


def gated(outputs: dict[str, np.ndarray], threshold: float) -> np.ndarray:
    """The change gate: the model's gestures where its change probability exceeds
    ``threshold``, else "the last observed gesture continues" (whole windows)."""
    return np.where(outputs["p_change"][:, None] > threshold, outputs["gestures"], outputs["last"])


GATE_GRID = np.round(np.arange(0.0, 1.0001, 0.05), 2)


def change_gate(setting: Any, module: L.LightningModule, dm: FoldDataModule) -> float | None:
    """``task.change_gate``: null (off), a threshold, or ``auto``: the threshold of
    :data:`GATE_GRID` with the best window accuracy on the validation pairs (training users;
    ties: the lower one)."""
    if setting is None:
        return None
    if setting != "auto":
        if not isinstance(setting, (int, float)) or not 0.0 <= float(setting) <= 1.0:
            raise ConfigError(f"task.change_gate={setting!r}: null, auto or a number in [0, 1]")
        return float(setting)
    if dm.val_set is None:
        raise ConfigError("task.change_gate=auto chooses on validation: set task.datamodule.val")
    outputs = window_outputs(module, dm, dm.val_dataloader())
    acc = [float((gated(outputs, t) == outputs["target"]).mean()) for t in GATE_GRID]
    return float(GATE_GRID[int(np.argmax(acc))])


def validation_scores(
    module: L.LightningModule, dm: FoldDataModule, gate: float | None = None
) -> dict[str, float]:
    """Window accuracy and change-aware scores of the chosen model (and, with a change gate,
    of the gated model: ``gated_*``) and of "the last observed gesture continues" on the
    validation pairs (training users only): what model choices use."""
    if dm.val_set is None:
        return {}
    outputs = window_outputs(module, dm, dm.val_dataloader())
    out = {}
    kinds = [("", "gestures"), ("baseline_last_", "last")]
    if gate is not None:
        outputs["gated"] = gated(outputs, gate)
        kinds.append(("gated_", "gated"))
    for prefix, key in kinds:
        acc = float((outputs[key] == outputs["target"]).mean() * 100.0)
        step_ms = 1000.0 * dm.downsample / 30
        out.update(
            {
                f"{prefix}acc": acc,
                **{prefix + k: v for k, v in transition_metrics(outputs, key, step_ms).items()},
            }
        )
    return out


WINDOW_ONLY = ("target", "current", "p_change")  # window_outputs entries that are not stitched


def transition_metrics(
    outputs: dict[str, np.ndarray], key: str, step_ms: float
) -> dict[str, float]:
    """Change-aware scores of the gestures ``outputs[key]`` on the test windows."""
    metric = TransitionScores(outputs["target"].shape[1], step_ms=step_ms)
    metric.update(*(torch.as_tensor(outputs[k]) for k in (key, "target", "current")))
    return {k: float(v) for k, v in metric.compute().items()}


def score(
    dm: FoldDataModule, outputs: dict[str, np.ndarray], gate: float | None = None
) -> tuple[dict[str, float], dict]:
    """Metrics of the model and the baselines: on the stitched test timelines, and the
    change-aware scores (``surgact.metrics.transitions``) on the test windows; with a change
    gate, also those of the gated model (``gated_*``, threshold ``change_gate``)."""
    if gate is not None:
        outputs = {**outputs, "gated": gated(outputs, gate)}
    stitched = {k: dm.stitch_test(v) for k, v in outputs.items() if k not in WINDOW_ONLY}
    labels = {t.name: t.labels for t in dm.test_trials}
    true_pos = {t.name: t.positions for t in dm.test_trials}
    model_g = score_sequences(stitched["gestures"], labels)
    model_t = trajectory_metrics(stitched["positions"], true_pos)
    last = score_sequences(stitched["last"], labels)
    still = trajectory_metrics(stitched["still"], true_pos)
    cv = trajectory_metrics(stitched["cv"], true_pos)
    step_ms = 1000.0 * dm.downsample / 30
    model_c = transition_metrics(outputs, "gestures", step_ms)
    last_c = transition_metrics(outputs, "last", step_ms)
    metrics = {**model_g}
    # headline columns first (the results table shows the first ones)
    for key, value in (
        ("rmse_mean", model_t["rmse_mean"]),
        ("baseline_last_acc", last["acc"]),
        ("change_acc", model_c["change_acc"]),
        ("baseline_last_change_acc", last_c["change_acc"]),
        ("change_time_err_ms", model_c["change_time_err_ms"]),
        ("baseline_last_change_time_err_ms", last_c["change_time_err_ms"]),
        ("baseline_still_rmse_mean", still["rmse_mean"]),
        ("baseline_cv_rmse_mean", cv["rmse_mean"]),
    ):
        metrics[key] = value
    metrics.update({k: v for k, v in model_t.items() if k != "rmse_mean"})
    metrics.update(model_c)
    metrics.update({f"baseline_last_{k}": v for k, v in last.items()})
    metrics.update({f"baseline_last_{k}": v for k, v in last_c.items()})
    for prefix, values in (("baseline_still_", still), ("baseline_cv_", cv)):
        metrics.update({prefix + k: v for k, v in values.items() if k != "mape_excluded"})
    if gate is not None:
        metrics["change_gate"] = gate
        gated_g = score_sequences(stitched["gated"], labels)
        gated_c = transition_metrics(outputs, "gated", step_ms)
        metrics.update({f"gated_{k}": v for k, v in {**gated_g, **gated_c}.items()})
    return metrics, stitched
