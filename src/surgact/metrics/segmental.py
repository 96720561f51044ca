"""Frame-wise and segmental metrics for surgical gesture recognition.

Definitions (Lea et al., 2016/2017; the conventions of the common MS-TCN evaluation):

* A *segment* is a maximal run of identical consecutive frame labels, written
  ``(label, start, end)`` with ``end`` exclusive.
* **Edit score**: ``(1 - lev(P, T) / max(|P|, |T|)) * 100`` where ``P``/``T`` are the
  label sequences of the predicted / ground-truth segments and ``lev`` is the
  Levenshtein distance (unit cost insert / delete / substitute).  Two empty sequences
  score 100.
* **Segmental F1@k**: each predicted segment, in temporal order, is compared with the
  ground-truth segments of the *same label*; the one with the highest IoU is taken
  (the earliest on ties).  The prediction is a true positive when ``IoU >= overlap``
  (inclusive, as in the MS-TCN code) and that ground-truth segment has not been matched
  yet, otherwise a false positive.  ``fn = #GT segments - tp``.  A prediction that does
  not overlap any same-label ground-truth segment (IoU 0) is always a false positive,
  also for ``overlap == 0``.

The pure functions take 1-D integer label sequences (numpy arrays, torch tensors or
lists).  The :class:`torchmetrics.Metric` classes take **one sequence per** ``update``
(one trial's stitched frame labels) and aggregate over sequences: accuracy pools frames,
edit score averages per-sequence scores, F1 pools ``tp/fp/fn`` counts.

Frames whose *target* equals ``ignore_index`` (padding) are excluded everywhere: from
both counts of the accuracy, and dropped from both sequences before segmentation for the
segmental metrics (so padding should sit at the ends of a sequence; ignored frames in
the middle would join the segments on either side).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torchmetrics import Metric, MetricCollection

Labels = np.ndarray | Tensor | Sequence[int]
Segment = tuple[int, int, int]

__all__ = [
    "EditScore",
    "FrameAccuracy",
    "SegmentalF1",
    "WindowAccuracy",
    "WindowEditScore",
    "edit_score",
    "f1_counts",
    "f1_from_counts",
    "levenshtein",
    "segmentation_metrics",
    "to_segments",
    "window_edit_score",
    "window_labels",
    "window_metrics",
]


def _as_numpy(labels: Labels, name: str = "labels") -> np.ndarray:
    """Convert a 1-D label sequence to a numpy int64 array."""
    if isinstance(labels, Tensor):
        arr = labels.detach().cpu().numpy()
    else:
        arr = np.asarray(labels)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D label sequence, got shape {tuple(arr.shape)}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.equal(np.mod(arr, 1), 0)):
            raise ValueError(f"{name} must hold integer labels, got dtype {arr.dtype}")
    return arr.astype(np.int64, copy=False)


def _check_pair(pred: Labels, target: Labels) -> tuple[np.ndarray, np.ndarray]:
    """Convert ``pred``/``target`` to numpy and check they have the same length."""
    p, t = _as_numpy(pred, "pred"), _as_numpy(target, "target")
    if p.shape != t.shape:
        raise ValueError(f"pred and target lengths differ: {p.shape[0]} vs {t.shape[0]}")
    return p, t


def _drop_ignored(
    pred: np.ndarray, target: np.ndarray, ignore_index: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """Remove frames whose target is ``ignore_index`` from both sequences."""
    if ignore_index is None:
        return pred, target
    keep = target != ignore_index
    return pred[keep], target[keep]


def to_segments(labels: Labels) -> list[Segment]:
    """Split a frame label sequence into ``(label, start, end_exclusive)`` runs."""
    arr = _as_numpy(labels)
    if arr.size == 0:
        return []
    change = np.flatnonzero(arr[1:] != arr[:-1]) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change, [arr.size]))
    return [(int(arr[s]), int(s), int(e)) for s, e in zip(starts, ends, strict=True)]


def levenshtein(a: Sequence[int], b: Sequence[int]) -> int:
    """Levenshtein distance between two label sequences (unit costs)."""
    prev = list(range(len(b) + 1))
    for i, x in enumerate(a, start=1):
        cur = [i] + [0] * len(b)
        for j, y in enumerate(b, start=1):
            cur[j] = min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (x != y))
        prev = cur
    return prev[-1]


def edit_score(pred: Labels, target: Labels) -> float:
    """Segmental edit score in [0, 100] (100 = same segment label order)."""
    p = [s[0] for s in to_segments(pred)]
    t = [s[0] for s in to_segments(target)]
    denom = max(len(p), len(t))
    if denom == 0:
        return 100.0
    return (1.0 - levenshtein(p, t) / denom) * 100.0


def window_labels(labels: Labels, window: int) -> np.ndarray:
    """Majority label of each tumbling ``window``-frame window (lowest label on ties)."""
    if window <= 0:
        raise ValueError(f"window must be a positive number of frames, got {window}")
    arr = _as_numpy(labels)
    out = np.empty((arr.size + window - 1) // window, dtype=np.int64)
    for i, start in enumerate(range(0, arr.size, window)):
        values, counts = np.unique(arr[start : start + window], return_counts=True)
        out[i] = values[np.argmax(counts)]  # np.unique sorts: argmax takes the lowest on ties
    return out


def window_edit_score(pred: Labels, target: Labels, window: int) -> float:
    """Edit score in [0, 100] over the window label sequences (not over segments)."""
    p = window_labels(pred, window).tolist()
    t = window_labels(target, window).tolist()
    denom = max(len(p), len(t))
    if denom == 0:
        return 100.0
    return (1.0 - levenshtein(p, t) / denom) * 100.0


def f1_counts(pred: Labels, target: Labels, overlap: float) -> tuple[int, int, int]:
    """Segmental ``(tp, fp, fn)`` at IoU threshold ``overlap`` (``IoU >= overlap``)."""
    if not 0.0 <= overlap <= 1.0:
        raise ValueError(f"overlap must lie in [0, 1], got {overlap}")
    p_segs, t_segs = to_segments(pred), to_segments(target)
    matched = [False] * len(t_segs)
    tp = fp = 0
    for label, ps, pe in p_segs:
        best_iou, best_j = 0.0, -1
        for j, (tl, ts, te) in enumerate(t_segs):
            if tl != label:
                continue
            inter = min(pe, te) - max(ps, ts)
            if inter <= 0:
                continue
            iou = inter / (max(pe, te) - min(ps, ts))
            if iou > best_iou:
                best_iou, best_j = iou, j
        if best_j >= 0 and best_iou >= overlap and not matched[best_j]:
            matched[best_j] = True
            tp += 1
        else:
            fp += 1
    return tp, fp, len(t_segs) - tp


def f1_from_counts(tp: float, fp: float, fn: float) -> float:
    """F1 = 2PR/(P+R) in percent; 0 when precision or recall is undefined or both are 0."""
    if tp + fp == 0 or tp + fn == 0:
        return 0.0
    precision, recall = tp / (tp + fp), tp / (tp + fn)
    if precision + recall == 0:
        return 0.0
    return 2.0 * precision * recall / (precision + recall) * 100.0


class _SequenceMetric(Metric):
    """Common settings of the per-sequence label metrics."""

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    def __init__(self, ignore_index: int | None = -100, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.ignore_index = ignore_index

    def _prepare(self, pred: Tensor, target: Tensor) -> tuple[np.ndarray, np.ndarray]:
        p, t = _check_pair(pred, target)
        return _drop_ignored(p, t, self.ignore_index)


class FrameAccuracy(_SequenceMetric):
    """Frame-wise accuracy in percent, pooled over all frames of all sequences.

    It counts what torchmetrics' ``MulticlassAccuracy(average="micro", ignore_index=...)``
    counts, but needs no class count and divides in float64 (torchmetrics divides in float32,
    which changes the last float32 digit of some recorded accuracies)."""

    def __init__(self, ignore_index: int | None = -100, **kwargs: Any) -> None:
        super().__init__(ignore_index=ignore_index, **kwargs)
        self.add_state("correct", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("total", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, pred: Tensor, target: Tensor) -> None:
        """Add one sequence (1-D label tensors of equal length)."""
        p, t = self._prepare(pred, target)
        self.correct += int((p == t).sum())
        self.total += int(t.size)

    def compute(self) -> Tensor:
        """Return ``100 * correct / total`` (0 before any valid frame)."""
        if self.total == 0:
            return torch.tensor(0.0)
        return (self.correct.double() / self.total * 100.0).float()


class EditScore(_SequenceMetric):
    """Mean of the per-sequence segmental edit scores, in percent."""

    def __init__(self, ignore_index: int | None = -100, **kwargs: Any) -> None:
        super().__init__(ignore_index=ignore_index, **kwargs)
        self.add_state(
            "score_sum", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum"
        )
        self.add_state("count", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, pred: Tensor, target: Tensor) -> None:
        """Add one sequence (1-D label tensors of equal length)."""
        p, t = self._prepare(pred, target)
        self.score_sum += edit_score(p, t)
        self.count += 1

    def compute(self) -> Tensor:
        """Return the mean edit score over sequences (0 before any update)."""
        if self.count == 0:
            return torch.tensor(0.0)
        return (self.score_sum / self.count).float()


class SegmentalF1(_SequenceMetric):
    """Segmental F1@overlap in percent, from ``tp/fp/fn`` pooled over sequences."""

    def __init__(self, overlap: float, ignore_index: int | None = -100, **kwargs: Any) -> None:
        super().__init__(ignore_index=ignore_index, **kwargs)
        if not 0.0 <= overlap <= 1.0:
            raise ValueError(f"overlap must lie in [0, 1], got {overlap}")
        self.overlap = float(overlap)
        for name in ("tp", "fp", "fn"):
            self.add_state(name, default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, pred: Tensor, target: Tensor) -> None:
        """Add one sequence (1-D label tensors of equal length)."""
        p, t = self._prepare(pred, target)
        tp, fp, fn = f1_counts(p, t, self.overlap)
        self.tp += tp
        self.fp += fp
        self.fn += fn

    def compute(self) -> Tensor:
        """Return ``2PR / (P + R) * 100`` (0 when undefined)."""
        return torch.tensor(f1_from_counts(int(self.tp), int(self.fp), int(self.fn)))


class WindowAccuracy(_SequenceMetric):
    """Accuracy of the window labels in percent, pooled over the windows of all sequences."""

    def __init__(self, window: int, ignore_index: int | None = -100, **kwargs: Any) -> None:
        super().__init__(ignore_index=ignore_index, **kwargs)
        self.window = int(window)
        self.add_state("correct", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("total", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, pred: Tensor, target: Tensor) -> None:
        """Add one sequence (1-D frame label tensors of equal length)."""
        p, t = self._prepare(pred, target)
        pw, tw = window_labels(p, self.window), window_labels(t, self.window)
        self.correct += int((pw == tw).sum())
        self.total += int(tw.size)

    def compute(self) -> Tensor:
        """Return ``100 * correct / total`` (0 before any window)."""
        if self.total == 0:
            return torch.tensor(0.0)
        return (self.correct.double() / self.total * 100.0).float()


class WindowEditScore(_SequenceMetric):
    """Mean over sequences of the window-sequence edit score, in percent."""

    def __init__(self, window: int, ignore_index: int | None = -100, **kwargs: Any) -> None:
        super().__init__(ignore_index=ignore_index, **kwargs)
        self.window = int(window)
        self.add_state(
            "score_sum", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum"
        )
        self.add_state("count", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, pred: Tensor, target: Tensor) -> None:
        """Add one sequence (1-D frame label tensors of equal length)."""
        p, t = self._prepare(pred, target)
        self.score_sum += window_edit_score(p, t, self.window)
        self.count += 1

    def compute(self) -> Tensor:
        """Return the mean over sequences (0 before any update)."""
        if self.count == 0:
            return torch.tensor(0.0)
        return (self.score_sum / self.count).float()


def window_metrics(window: int, ignore_index: int | None = -100) -> MetricCollection:
    """Collection with keys ``window_acc`` and ``window_edit`` (the public code's scoring)."""
    metrics: dict[str, Metric] = {
        "window_acc": WindowAccuracy(window, ignore_index=ignore_index),
        "window_edit": WindowEditScore(window, ignore_index=ignore_index),
    }
    return MetricCollection(metrics, compute_groups=False)


def segmentation_metrics(
    overlaps: Sequence[float] = (0.10, 0.25, 0.50), ignore_index: int | None = -100
) -> MetricCollection:
    """Collection with keys ``acc``, ``edit`` and ``f1@10``, ``f1@25``, ``f1@50``.

    ``compute_groups`` is disabled on purpose: torchmetrics would otherwise merge F1
    metrics whose states happen to be equal after the first update (e.g. a perfect
    first sequence), making every threshold report the same value afterwards.
    """
    metrics: dict[str, Metric] = {
        "acc": FrameAccuracy(ignore_index=ignore_index),
        "edit": EditScore(ignore_index=ignore_index),
    }
    for ov in overlaps:
        metrics[f"f1@{round(ov * 100):d}"] = SegmentalF1(ov, ignore_index=ignore_index)
    return MetricCollection(metrics, compute_groups=False)
