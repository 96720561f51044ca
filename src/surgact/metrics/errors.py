"""Scores of executional-error detection (``task=errors``): one place for all of them.

Segment scores (torchmetrics): AUROC of P(erroneous), and at a decision threshold F1 of the
erroneous class and balanced accuracy (the mean of the two classes' recalls), pooled over the
segments given and per gesture and per error mode (``G3/auc``, ``mode/attempts/auc``: a mode's
segments are those rated for it, its positives those with that mode). A group with one class
only has no AUROC or balanced accuracy (NaN).

Online scores (:func:`alarm_scores`): a gesture is flagged once its probability reaches the
alarm threshold at some frame before its end; the share of erroneous gestures flagged
(``flagged``), the share of normal gestures flagged (``false_alarms``), and the time from the
gesture's start to the alarm (``alarm_ms``, ``alarm_share`` of the gesture's length; means over
the flagged erroneous gestures).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torchmetrics import MetricCollection
from torchmetrics.classification import BinaryAUROC, BinaryF1Score, MulticlassRecall

from surgact.data.trial import FPS

ERROR_METRICS = ("auc", "f1", "bacc")
ALARM_METRICS = ("flagged", "false_alarms", "alarm_ms", "alarm_share")


def _collection(threshold: float) -> MetricCollection:
    return MetricCollection(
        {
            "auc": BinaryAUROC(),
            "f1": BinaryF1Score(threshold=threshold),
            "bacc": MulticlassRecall(num_classes=2, average="macro"),
        }
    )


def binary_scores(prob: np.ndarray, label: np.ndarray, threshold: float) -> dict[str, float]:
    """``auc``, ``f1`` (erroneous class) and ``bacc`` of one group of segments."""
    prob, label = np.asarray(prob, np.float64), np.asarray(label, np.int64)
    if len(label) == 0:
        return {k: math.nan for k in ERROR_METRICS}
    metric = _collection(threshold)
    p = torch.as_tensor(prob, dtype=torch.float32)
    y = torch.as_tensor(label)
    metric["f1"].update(p, y)
    if not 0 < label.sum() < len(label):  # one class only: no AUROC, no balanced accuracy
        return {"auc": math.nan, "f1": float(metric["f1"].compute()), "bacc": math.nan}
    metric["auc"].update(p, y)
    metric["bacc"].update((p >= threshold).long(), y)
    return {k: float(v) for k, v in metric.compute().items()}


def error_scores(
    prob: np.ndarray,
    label: np.ndarray,
    threshold: float,
    gestures: np.ndarray,
    modes: Mapping[str, np.ndarray] | None = None,
) -> dict[str, float]:
    """Pooled scores, then ``G<k>/<metric>`` per gesture and ``mode/<m>/<metric>`` per mode
    (``modes``: mode -> per-segment 0/1, -1 where not rated)."""
    prob, label, gestures = np.asarray(prob), np.asarray(label), np.asarray(gestures)
    out = binary_scores(prob, label, threshold)
    out["n_segments"] = float(len(label))
    out["error_share"] = float(label.mean()) if len(label) else math.nan
    for g in sorted(set(gestures.tolist())):
        pick = gestures == g
        for k, v in binary_scores(prob[pick], label[pick], threshold).items():
            out[f"G{g}/{k}"] = v
    for mode, rated in (modes or {}).items():
        rated = np.asarray(rated)
        pick = rated >= 0
        for k, v in binary_scores(prob[pick], rated[pick], threshold).items():
            out[f"mode/{mode}/{k}"] = v
    return out


def best_f1_threshold(prob: np.ndarray, label: np.ndarray) -> float:
    """The threshold of highest F1 (erroneous class) on the given segments (training users'
    only: the caller's duty); ties: the highest threshold. 0.5 when there is no positive."""
    prob, label = np.asarray(prob, np.float64), np.asarray(label, np.int64)
    if label.sum() == 0 or len(label) == 0:
        return 0.5
    best, best_f1 = 0.5, -1.0
    for t in np.unique(prob):
        pred = prob >= t
        tp = float((pred & (label == 1)).sum())
        f1 = 2 * tp / (pred.sum() + label.sum())
        if f1 >= best_f1:
            best, best_f1 = float(t), f1
    return best


def first_alarm(prob: np.ndarray, threshold: float) -> int | None:
    """The first frame (0-based within the gesture) whose probability reaches the threshold."""
    hit = np.flatnonzero(np.asarray(prob) >= threshold)
    return int(hit[0]) if len(hit) else None


def alarm_scores(
    traces: Sequence[np.ndarray], labels: Sequence[int], threshold: float
) -> dict[str, float]:
    """Online alarm scores of gestures, each its probability trace over its frames."""
    flagged, normal_flagged, ms, share = 0, 0, [], []
    n_err = sum(1 for y in labels if y)
    n_norm = len(labels) - n_err
    for trace, y in zip(traces, labels, strict=True):
        at = first_alarm(trace, threshold)
        if at is None:
            continue
        if y:
            flagged += 1
            ms.append(at * 1000.0 / FPS)
            share.append((at + 1) / len(trace))
        else:
            normal_flagged += 1
    return {
        "flagged": flagged / n_err if n_err else math.nan,
        "false_alarms": normal_flagged / n_norm if n_norm else math.nan,
        "alarm_ms": float(np.mean(ms)) if ms else math.nan,
        "alarm_share": float(np.mean(share)) if share else math.nan,
    }


def alarm_threshold(
    traces: Sequence[np.ndarray], labels: Sequence[int], max_false_alarms: float
) -> float:
    """The lowest alarm threshold whose share of normal gestures flagged is at most
    ``max_false_alarms`` on the given gestures (training users' only: the caller's duty)."""
    peaks = np.array([float(np.max(t)) for t, y in zip(traces, labels, strict=True) if not y])
    if len(peaks) == 0:
        return 0.5
    # a normal gesture is flagged when its peak reaches the threshold
    allowed = int(math.floor(max_false_alarms * len(peaks)))
    ranked = np.sort(peaks)[::-1]
    if allowed >= len(ranked):
        return float(np.nextafter(0.0, 1.0))
    return float(np.nextafter(ranked[allowed], 1.0))


def pooled_scores(records: Sequence[Mapping[str, object]]) -> dict[str, float]:
    """Scores over the segments of several folds (the fold files' ``segments``): AUROC of the
    probabilities, F1 and balanced accuracy of each fold's own decisions (``pred``, at the
    threshold its training users chose); per gesture (``G<k>/...``) and mode (``mode/<m>/...``)
    as :func:`error_scores`."""
    prob = np.array([float(r["prob"]) for r in records])  # type: ignore[arg-type]
    pred = np.array([int(r["pred"]) for r in records])  # type: ignore[call-overload]
    label = np.array([int(r["label"]) for r in records])  # type: ignore[call-overload]
    gestures = np.array([int(r["gesture"]) for r in records])  # type: ignore[call-overload]
    names = sorted({m for r in records for m in (r.get("modes") or {})})  # type: ignore[union-attr]
    modes = {
        m: np.array([int((r.get("modes") or {}).get(m, -1)) for r in records])  # type: ignore[union-attr]
        for m in names
    }
    decided = error_scores(pred.astype(float), label, 0.5, gestures, modes)
    ranked = error_scores(prob, label, 0.5, gestures, modes)
    return {k: (ranked[k] if k.endswith("auc") else v) for k, v in decided.items()}
