"""Prediction windows: 30 -> 10 Hz trials, (observation, prediction) pairs, target scaling.

A pair starting at 10 Hz step ``s`` observes steps ``s .. s+obs-1`` (features and gestures) and
targets steps ``s+obs .. s+obs+pred-1`` (gestures and tool-tip positions): the target starts
right after the observation window. Every array here is on the downsampled (10 Hz) timeline.

Besides the window itself, a pair carries the causal gesture history at its last observed step
``e = s+obs-1``, from the observed-gesture sequence (ground truth or recognized) of the whole
trial up to ``e``: ``elapsed`` (steps since the current observed gesture began, itself included)
``past`` (the labels of the :data:`PAST_SEGMENTS` segments before the current one, the most
recent first, ``-1`` where the trial has fewer) and ``pace`` (the mean length in steps of the
trial's completed segments, those before the current one; 0 where there is none yet: how fast
this surgeon works, seen online). ``g_cur`` is the *ground-truth* gesture at ``e``
(for the change-aware scores, never a model input).

Observed gestures given per observation window (:class:`WindowGestures`, e.g. recognized window
by window in end-to-end runs) replace a test trial's observed sequence in its evaluation pairs:
pair ``s`` observes the labels given to its own span of frames ``factor*s .. factor*(s+obs)-1``
(:func:`eval_spans`), and its history is the trial's causal timeline before the span followed by
those labels, so nothing a pair observes depends on a frame after its observation span.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import TensorDataset

from surgact.data import windows
from surgact.errors import ConfigError, DataError

# Order of the tensors in every prediction batch.
FIELDS = (
    "x_obs",
    "g_obs",
    "g_fut",
    "y_fut",
    "pos_obs",
    "pos_fut",
    "g_cur",
    "elapsed",
    "past",
    "pace",
)
INT_FIELDS = ("g_obs", "g_fut", "g_cur", "elapsed", "past")
# Past gesture segments carried by every pair (a model may use fewer).
PAST_SEGMENTS = 4
TARGET_MODES = ("offset", "absolute")


@dataclass
class ForecastTrial:
    """One trial at 10 Hz: inputs, gesture targets and raw tool-tip positions (metres)."""

    name: str
    user: str
    features: np.ndarray  # [S, D] float32, normalized
    labels: np.ndarray  # [S] int64 ground-truth class indices (targets)
    observed: np.ndarray  # [S] int64 class indices given as observed gestures (gt or recognized)
    positions: np.ndarray  # [S, 6] float32 tool-tip positions, metres
    source: str
    # [N, obs] observed gestures of each evaluation pair (:class:`WindowGestures`), or None
    observed_windows: np.ndarray | None = None


@dataclass
class WindowGestures:
    """Observed gestures of one trial given window by window (30 Hz class indices).

    ``windows[i]`` labels the frames of the observation span ``i`` of :func:`eval_spans`, from
    those frames and the past only. ``timeline`` labels every frame; a pair's history reads it
    before the pair's span only, so a frame's label there may use frames up to (not after) the
    end of any span that follows it (tumbling windows from the trial's start, as long as a
    window is no longer than a span).
    """

    timeline: np.ndarray  # [T]
    windows: np.ndarray  # [N, obs * factor]
    starts: np.ndarray  # [N] first frame of each span


def eval_spans(n_frames: int, factor: int, obs: int, pred: int) -> tuple[np.ndarray, int]:
    """First frames (30 Hz) and length of the observation spans of a trial's evaluation pairs
    (:func:`windows.forecast_eval_starts` on the downsampled timeline)."""
    starts = windows.forecast_eval_starts(n_steps(n_frames, factor), obs, pred)
    return starts * factor, obs * factor


def n_steps(n_frames: int, factor: int) -> int:
    """Length of a ``n_frames`` sequence after :func:`windows.downsample` by ``factor``."""
    return -(-n_frames // factor)


def downsample_trial(
    prepared, factor: int, observed: np.ndarray | WindowGestures | None = None
) -> ForecastTrial:
    """A ``PreparedTrial`` (30 Hz, labeled frames) -> :class:`ForecastTrial`.

    ``observed`` (30 Hz class indices, same length as the trial, or :class:`WindowGestures`)
    replaces the ground truth as the observed-gesture input; it is downsampled exactly like the
    ground truth.
    """
    if prepared.positions is None:
        raise ValueError(f"{prepared.name}: prepared trial has no tool-tip positions")
    per_window = None
    if isinstance(observed, WindowGestures):
        per_window = np.asarray(observed.windows, dtype=np.int64)[:, ::factor]
        observed = observed.timeline
    if observed is None:
        observed = prepared.labels
    elif len(observed) != len(prepared.labels):
        raise DataError(
            prepared.source,
            f"{prepared.name}: {len(observed)} observed gestures for {len(prepared.labels)} frames",
        )
    return ForecastTrial(
        name=prepared.name,
        user=prepared.user,
        features=windows.downsample(prepared.features, factor),
        labels=windows.downsample(prepared.labels, factor),
        observed=windows.downsample(np.asarray(observed, dtype=np.int64), factor),
        positions=windows.downsample(prepared.positions, factor),
        source=prepared.source,
        observed_windows=per_window,
    )


def drop_short(prepared: Sequence, factor: int, obs: int, pred: int) -> list:
    """Skip (with a warning naming it) every trial with fewer than ``obs + pred`` 10 Hz steps.

    Raises ``DataError`` when some user is left without any trial.
    """
    kept, dropped = [], []
    for t in prepared:
        steps = n_steps(len(t.labels), factor)
        if steps < obs + pred:
            warnings.warn(
                f"{t.name}: {steps} steps after downsampling by {factor}, fewer than "
                f"obs + pred = {obs + pred}; skipping it (source {t.source})",
                stacklevel=2,
            )
            dropped.append(t)
        else:
            kept.append(t)
    left = {t.user for t in kept}
    for user in sorted({t.user for t in dropped} - left):
        names = [t.name for t in dropped if t.user == user]
        raise DataError(
            dropped[0].source if dropped else None,
            f"no trial of user {user} is long enough for obs + pred = {obs + pred} steps at "
            f"1/{factor} of the frame rate (too short: {names})",
        )
    return kept


def gesture_history(
    observed: np.ndarray, ends: np.ndarray, n_past: int = PAST_SEGMENTS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(elapsed [N], past [N, n_past], pace [N])`` of the observed sequence at the steps
    ``ends`` (see the module docstring)."""
    change = np.flatnonzero(observed[1:] != observed[:-1]) + 1
    seg_starts = np.concatenate(([0], change)).astype(np.int64)
    seg_labels = observed[seg_starts]
    segment = np.searchsorted(seg_starts, ends, side="right") - 1  # segment holding each end
    elapsed = ends - seg_starts[segment] + 1
    back = segment[:, None] - 1 - np.arange(n_past)[None, :]
    past = np.where(back >= 0, seg_labels[np.clip(back, 0, None)], -1)
    # segments 0 .. segment-1 are complete: together they span steps 0 .. seg_starts[segment]-1
    pace = np.where(segment > 0, seg_starts[segment] / np.maximum(segment, 1), 0.0)
    return elapsed.astype(np.int64), past.astype(np.int64), pace.astype(np.float32)


def history_of(batch: Sequence[torch.Tensor]) -> dict[str, torch.Tensor]:
    """The gesture-history inputs of a prediction batch (tensors in :data:`FIELDS` order)."""
    return {name: batch[FIELDS.index(name)] for name in ("elapsed", "past", "pace")}


def first_change(future: torch.Tensor, current: torch.Tensor) -> torch.Tensor:
    """First step of ``future [N, P]`` that differs from ``current [N]`` (P if none)."""
    steps = future.shape[1]
    index = torch.arange(steps, device=future.device).expand_as(future)
    later = torch.full_like(index, steps)
    return torch.where(future != current[:, None], index, later).min(dim=1).values


def window_history(
    t: ForecastTrial, starts: np.ndarray, g_obs: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`gesture_history` of each pair from the timeline before it and its own labels."""
    obs = g_obs.shape[1]
    history = [
        gesture_history(np.concatenate([t.observed[:s], labels]), np.array([s + obs - 1]))
        for s, labels in zip(starts, g_obs, strict=True)
    ]
    if not history:
        return (
            np.zeros(0, dtype=np.int64),
            np.zeros((0, PAST_SEGMENTS), dtype=np.int64),
            np.zeros(0, dtype=np.float32),
        )
    return tuple(np.concatenate([h[i] for h in history]) for i in range(3))


def pair_arrays(
    t: ForecastTrial, starts: np.ndarray, obs: int, pred: int, per_window: bool = False
) -> dict[str, np.ndarray]:
    """The raw (un-normalized targets) arrays of the pairs starting at ``starts``; with
    ``per_window``, the observed gestures are ``t.observed_windows`` (one row per start)."""
    future = starts + obs
    if per_window:
        g_obs = t.observed_windows
        if g_obs is None or g_obs.shape != (len(starts), obs):
            raise ValueError(f"{t.name}: observed gestures for {len(starts)} windows needed")
        elapsed, past, pace = window_history(t, starts, g_obs)
    else:
        g_obs = windows.cut(t.observed, starts, obs)
        elapsed, past, pace = gesture_history(t.observed, future - 1)
    return {
        "x_obs": windows.cut(t.features, starts, obs),
        "g_obs": g_obs,
        "g_fut": windows.cut(t.labels, future, pred),
        "pos_obs": windows.cut(t.positions, starts, obs),
        "pos_fut": windows.cut(t.positions, future, pred),
        "g_cur": t.labels[future - 1],
        "elapsed": elapsed,
        "past": past,
        "pace": pace,
    }


def regression_target(pos_fut: np.ndarray, pos_obs: np.ndarray, mode: str) -> np.ndarray:
    """Un-normalized regression target: future positions, or offsets from the last observed."""
    if mode == "absolute":
        return pos_fut
    if mode == "offset":
        return pos_fut - pos_obs[:, -1:, :]
    raise ConfigError(f"datamodule.trajectory_target={mode!r}: choose one of {TARGET_MODES}")


@dataclass
class TargetScaler:
    """Per-coordinate mean / std of the regression target, fit on training pairs only."""

    mode: str
    mean: np.ndarray  # [6]
    std: np.ndarray  # [6]

    @classmethod
    def fit(cls, pairs: Sequence[Mapping[str, np.ndarray]], mode: str) -> TargetScaler:
        values = np.concatenate(
            [regression_target(p["pos_fut"], p["pos_obs"], mode) for p in pairs]
        ).reshape(-1, 6)
        std = values.std(axis=0)
        return cls(mode, values.mean(axis=0), np.where(std > 1e-12, std, 1.0))

    def transform(self, pos_fut: np.ndarray, pos_obs: np.ndarray) -> np.ndarray:
        target = regression_target(pos_fut, pos_obs, self.mode)
        return ((target - self.mean) / self.std).astype(np.float32)


def build_pairs(
    trials: Sequence[ForecastTrial], obs: int, pred: int, stride: int | None
) -> list[dict[str, np.ndarray]]:
    """Pairs of every trial: training starts every ``stride`` steps, or evaluation starts
    (:func:`windows.forecast_eval_starts`) when ``stride`` is None. Adds ``starts``."""
    out = []
    for t in trials:
        n = len(t.labels)
        if stride is None:
            starts = windows.forecast_eval_starts(n, obs, pred)
        else:
            starts = windows.forecast_starts(n, obs, pred, stride)
        per_window = stride is None and t.observed_windows is not None
        out.append({**pair_arrays(t, starts, obs, pred, per_window), "starts": starts})
    return out


def to_dataset(pairs: Sequence[Mapping[str, np.ndarray]], scaler: TargetScaler) -> TensorDataset:
    """Concatenate pairs into a TensorDataset whose tensors follow :data:`FIELDS`."""
    cat = {k: np.concatenate([p[k] for p in pairs]) for k in FIELDS if k != "y_fut"}
    cat["y_fut"] = scaler.transform(cat["pos_fut"], cat["pos_obs"])
    tensors = []
    for name in FIELDS:
        value = cat[name]
        dtype = np.int64 if name in INT_FIELDS else np.float32
        tensors.append(torch.from_numpy(np.ascontiguousarray(value, dtype=dtype)))
    return TensorDataset(*tensors)


def baseline_last_gesture(g_obs: np.ndarray, pred: int) -> np.ndarray:
    """Naive gestures ``[N, pred]``: the last observed gesture continues."""
    return np.repeat(g_obs[:, -1:], pred, axis=1)


def baseline_still(pos_obs: np.ndarray, pred: int) -> np.ndarray:
    """Naive trajectory ``[N, pred, 6]``: the tool stays at its last observed position."""
    return np.repeat(pos_obs[:, -1:, :], pred, axis=1)


def baseline_constant_velocity(pos_obs: np.ndarray, pred: int) -> np.ndarray:
    """Naive trajectory ``[N, pred, 6]``: the last observed step's displacement repeats."""
    velocity = pos_obs[:, -1, :] - pos_obs[:, -2, :]
    steps = np.arange(1, pred + 1, dtype=pos_obs.dtype)[None, :, None]
    return pos_obs[:, -1:, :] + steps * velocity[:, None, :]
