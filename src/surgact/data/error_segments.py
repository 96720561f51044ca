"""The data of ``task=errors``: the labelled gesture segments of one fold.

Segments come from the transcript boundaries of each trial's error labels
(:mod:`surgact.data.error_labels`). Per fold (``surgact.data.folds``: the same folds and
validation split as every task), the frame features of the feature group are standardized with a
scaler fit on the training trials' labelled frames only, then each segment gives

* ``x``: its frames resampled to ``length`` steps (segment mode: the whole segment is seen);
* ``summary``: per-feature statistics of its frames and its duration (the gradient-boosting
  baseline's inputs);
* ``frames``: its frames as they came (the online mode, frame by frame).

The online mode reads whole trials instead (:class:`ErrorTrial`): every frame's features, the
current gesture, the time since the gesture began, and the label of the gesture it belongs to.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import lightning as L
import numpy as np
import torch
from sklearn.preprocessing import StandardScaler
from torch.utils.data import DataLoader, Dataset, TensorDataset

from surgact.data.datamodule import fit_scaler
from surgact.data.error_labels import SegmentLabel, error_modes
from surgact.data.features import GESTURE_PART, categorical_columns, frame_features, validate_parts
from surgact.data.folds import Fold, make_fold
from surgact.data.trial import FPS, Trial
from surgact.errors import ConfigError

SUMMARY_STATS = ("mean", "std", "min", "max", "first", "last")
MODE_UNRATED = -1  # a mode not rated for a segment (masked out of the loss and the metrics)


@dataclass
class Segment:
    """One labelled gesture segment of a trial, its frames standardized."""

    trial: str
    user: str
    label: SegmentLabel
    frames: np.ndarray  # [n, D] float32
    modes: np.ndarray  # [M] 0/1, MODE_UNRATED where not rated

    @property
    def duration_s(self) -> float:
        return self.label.n_frames / FPS


@dataclass
class ErrorTrial:
    """A whole trial for the online mode: frame features and, per frame, the segment it is in."""

    name: str
    features: np.ndarray  # [T, D] float32, standardized
    gesture: np.ndarray  # [T] gesture class index (-1 outside labelled segments)
    elapsed: np.ndarray  # [T] seconds since the current segment began (0 outside)
    target: np.ndarray  # [T] 0/1 label of the current segment, -1 outside labelled segments
    segments: list[SegmentLabel] = field(default_factory=list)


def resample(frames: np.ndarray, length: int) -> np.ndarray:
    """``[n, D]`` frames linearly interpolated to ``[length, D]`` (over the whole segment)."""
    n = frames.shape[0]
    if n == 1:
        return np.repeat(frames, length, axis=0)
    at = np.linspace(0.0, n - 1.0, length)
    lo = np.floor(at).astype(int)
    hi = np.minimum(lo + 1, n - 1)
    w = (at - lo)[:, None]
    return (frames[lo] * (1.0 - w) + frames[hi] * w).astype(np.float32)


def frames_summary(frames: np.ndarray) -> np.ndarray:
    """Per-feature mean, std, min, max, first and last value of ``[n, D]`` frames, then their
    duration (s)."""
    f = frames
    stats = [f.mean(0), f.std(0), f.min(0), f.max(0), f[0], f[-1]]
    return np.concatenate([*stats, [len(f) / FPS]]).astype(np.float32)


QUANTILES = (10, 25, 50, 75, 90)


def extra_summary(frames: np.ndarray, stats: Sequence[str]) -> np.ndarray:
    """``frames_summary`` of ``[n, D]`` frames, then each of ``stats`` in order (errors_hgb's
    ``model.linear_stats``, segment mode only: they need the whole segment, or all its frames
    kept, so no running statistic of the stream's push computes them): ``quantiles``, the
    per-feature 10/25/50/75/90 % quantiles ``[5 * D]`` (quantile-major); ``thirds``, the
    per-feature mean of the segment's first, middle and last third ``[3 * D]`` (frames
    ``[0, n // 3)``, ``[n // 3, 2n // 3)``, ``[2n // 3, n)``; a third of no frame takes the
    nearest frame)."""
    out = [frames_summary(frames)]
    n = len(frames)
    for stat in stats:
        if stat == "quantiles":
            out.append(np.percentile(frames, QUANTILES, axis=0).ravel())
        elif stat == "thirds":
            cuts = [0, n // 3, 2 * n // 3, n]
            firsts = [min(a, n - 1) for a in cuts[:3]]
            out += [
                frames[a : max(b, a + 1)].mean(0) for a, b in zip(firsts, cuts[1:], strict=True)
            ]
        else:
            raise ConfigError(f"model.linear_stats: {stat!r}; choose quantiles or thirds")
    return np.concatenate(out).astype(np.float32)


def summary_inputs(summaries: np.ndarray, heads: np.ndarray, n_heads: int) -> np.ndarray:
    """The errors_hgb classifier's inputs ``[N, 6D + 1 + n_heads]``: each row of
    :func:`frames_summary` ``[N, 6D + 1]`` then the one-hot of its gesture's head ``[N]``."""
    onehot = (np.asarray(heads)[:, None] == np.arange(n_heads)[None]).astype(np.float32)
    return np.concatenate([summaries, onehot], axis=1)


def trailing_inputs(
    windows: Sequence[np.ndarray], since: Sequence[int], heads: Sequence[int], n_heads: int
) -> np.ndarray:
    """errors_hgb online's inputs with ``model.trailing_window`` ``[N, 6D + 1 + n_heads]`` (the
    layout of :func:`summary_inputs`): per row the :func:`frames_summary` of the last frames up
    to the push (``windows[i]`` ``[k, D]``, the trailing window, whatever gesture they were
    recognized as), its duration column replaced by the frames since the current gesture began
    (``since[i]``, in s), then the one-hot of the gesture's head. The fold runner's training
    rows and traces and the stream's stage all build their rows here."""
    rows = np.stack([frames_summary(w) for w in windows])
    rows[:, -1] = np.asarray(since, np.float64) / FPS
    return summary_inputs(rows, np.asarray(heads), n_heads)


def summary_features(segment: Segment) -> np.ndarray:
    """:func:`frames_summary` of a whole segment (its duration: the label's frames)."""
    return frames_summary(segment.frames)


class ErrorDataModule(L.LightningDataModule):
    """The labelled segments (and trials) of one fold for ``task=errors`` (the fold of
    ``surgact.data.folds`` and the scaler of ``surgact.data.datamodule.fit_scaler``, as every
    learning task's).

    ``gestures``: the gesture ids given a head, in order (the data's labelled gestures);
    ``modes``: the error modes rated in the data (a head each per gesture). Trials without error
    labels are left out of every split. The scaler is fit on the training trials only.
    """

    task: ClassVar[str] = "errors"

    def __init__(
        self,
        trials: Sequence[Trial],
        parts: Sequence[str],
        classes: Sequence[int],
        held_out: str,
        length: int = 48,
        batch_size: int = 32,
        eval_batch_size: int = 256,
        val: str = "trial",
        seed: int = 0,
        num_workers: int = 0,
        protocol: str = "louo",
        sequences: bool = False,
        chunk: int | None = 900,
    ) -> None:
        super().__init__()
        labelled = [t for t in trials if t.error_labels]
        if not labelled:
            raise ConfigError(
                "task=errors needs error labels: none of the trials has any (data.errors_root; "
                "the synthetic data has them)"
            )
        self.parts = [p for p in validate_parts(parts) if p != GESTURE_PART]
        self.classes = list(classes)
        self.length = int(length)
        self.batch_size = int(batch_size)
        self.eval_batch_size = int(eval_batch_size)
        self.num_workers = int(num_workers)
        self.seed = int(seed)
        self.sequences = bool(sequences)
        self.chunk = None if chunk is None else int(chunk)
        self._trials = {t.name: t for t in labelled}
        self.fold: Fold = make_fold(labelled, held_out, val, protocol)
        every = [s for t in labelled for s in t.error_labels or []]
        self.gestures = sorted({s.gesture for s in every})
        self.modes = error_modes(every)
        self.scaler: StandardScaler | None = None
        self._built = False

    @property
    def held_out(self) -> str:
        return self.fold.held_out

    @property
    def n_features(self) -> int:
        return len(self.scaler.mean_) if self.scaler is not None else 0

    # -- building ---------------------------------------------------------------------------
    def _labelled_frames(self, trial: Trial) -> np.ndarray:
        feats = frame_features(trial, self.parts)
        return feats[trial.labeled_mask()]

    def setup(self, stage: str | None = None) -> None:
        if self._built:
            return
        train = [self._trials[n] for n in self.fold.train]
        self.scaler = fit_scaler(
            [self._labelled_frames(t) for t in train], categorical_columns(train[0], self.parts)
        )
        self.splits = {
            name: [self._trials[n] for n in names]
            for name, names in (
                ("train", self.fold.train),
                ("val", self.fold.val),
                ("test", self.fold.test),
            )
        }
        self.segments = {k: self._segments(v) for k, v in self.splits.items()}
        self._built = True

    def scaled(self, trial: Trial) -> np.ndarray:
        assert self.scaler is not None
        return self.scaler.transform(frame_features(trial, self.parts)).astype(np.float32)

    def _segments(self, trials: Sequence[Trial]) -> list[Segment]:
        out = []
        for t in trials:
            feats = self.scaled(t)
            for s in t.error_labels or []:
                if s.gesture not in self.gestures:
                    continue
                modes = np.array([s.modes.get(m, MODE_UNRATED) for m in self.modes], np.int64)
                out.append(Segment(t.name, t.user, s, feats[s.start - 1 : s.end], modes))
        return out

    def error_trials(self, split: str) -> list[ErrorTrial]:
        """The split's trials frame by frame (online mode)."""
        out = []
        index = {g: i for i, g in enumerate(self.gestures)}
        for t in self.splits[split]:
            n = t.n_frames
            gesture = np.full(n, -1, np.int64)
            elapsed = np.zeros(n, np.float32)
            target = np.full(n, -1, np.float32)
            kept = []
            for s in t.error_labels or []:
                if s.gesture not in index:
                    continue
                gesture[s.start - 1 : s.end] = index[s.gesture]
                elapsed[s.start - 1 : s.end] = np.arange(s.n_frames) / FPS
                target[s.start - 1 : s.end] = s.erroneous
                kept.append(s)
            out.append(ErrorTrial(t.name, self.scaled(t), gesture, elapsed, target, kept))
        return out

    # -- tensors ------------------------------------------------------------------------------
    def tensors(self, split: str) -> TensorDataset:
        """``x [N, length, D]``, ``log duration [N]``, gesture index ``[N]``, label ``[N]``, modes
        ``[N, M]`` of a split's segments."""
        segs = self.segments[split]
        index = {g: i for i, g in enumerate(self.gestures)}
        d = self.n_features
        x = (
            np.stack([resample(s.frames, self.length) for s in segs])
            if segs
            else np.zeros((0, self.length, d))
        )
        return TensorDataset(
            torch.as_tensor(x, dtype=torch.float32),
            torch.as_tensor([np.log(s.duration_s) for s in segs], dtype=torch.float32),
            torch.as_tensor([index[s.label.gesture] for s in segs], dtype=torch.long),
            torch.as_tensor([s.label.erroneous for s in segs], dtype=torch.float32),
            torch.as_tensor(
                np.stack([s.modes for s in segs]) if segs else np.zeros((0, len(self.modes))),
                dtype=torch.long,
            ),
        )

    def summaries(self, split: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Summary features ``[N, 6D + 1]``, gesture ids ``[N]`` and labels ``[N]`` of a split."""
        segs = self.segments[split]
        return (
            np.stack([summary_features(s) for s in segs]),
            np.array([s.label.gesture for s in segs]),
            np.array([s.label.erroneous for s in segs]),
        )

    def _generator(self) -> torch.Generator:
        return torch.Generator().manual_seed(self.seed)

    def _dataset(self, split: str, training: bool) -> Dataset:
        if self.sequences:
            return TrialCrops(self.error_trials(split), self.chunk if training else None, self.seed)
        return self.tensors(split)

    def train_dataloader(self) -> DataLoader:
        return DataLoader(
            self._dataset("train", True),
            batch_size=self.batch_size if not self.sequences else 1,
            shuffle=True,
            generator=self._generator(),
            num_workers=self.num_workers,
        )

    def val_dataloader(self) -> DataLoader | list:
        if not self.fold.val:
            return []
        size = self.eval_batch_size if not self.sequences else 1
        return DataLoader(
            self._dataset("val", False), batch_size=size, num_workers=self.num_workers
        )

    @property
    def val_set(self) -> Any:
        return self.fold.val or None

    def model_inputs(self) -> dict[str, Any]:
        return {"gestures": list(self.gestures), "modes": list(self.modes)}


class TrialCrops(Dataset):
    """Whole trials (``chunk`` None) or one random crop of ``chunk`` frames of each, for the
    online mode: features, gesture index, elapsed seconds, label (-1: not scored)."""

    def __init__(self, trials: list[ErrorTrial], chunk: int | None, seed: int) -> None:
        self.trials, self.chunk, self.seed = trials, chunk, seed

    def __len__(self) -> int:
        return len(self.trials)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, ...]:
        t = self.trials[i]
        start, stop = 0, len(t.features)
        if self.chunk is not None and stop > self.chunk:
            start = int(torch.randint(0, stop - self.chunk + 1, ()).item())
            stop = start + self.chunk
        return (
            torch.from_numpy(t.features[start:stop]),
            torch.from_numpy(t.gesture[start:stop]),
            torch.from_numpy(t.elapsed[start:stop]),
            torch.from_numpy(t.target[start:stop]),
        )
