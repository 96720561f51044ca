"""The one windowing module: tumbling / strided windows, 30 -> 10 Hz, stitching back.

Evaluation uses tumbling windows; the frames left after the last full window are covered by one
extra window aligned to the trial's end, and stitching keeps, for every frame, the prediction of
the first window that covers it. So every labeled frame of a test trial is scored exactly once.
"""

from __future__ import annotations

import numpy as np

from surgact.errors import ConfigError


def train_starts(n_frames: int, size: int, stride: int) -> np.ndarray:
    """Start indices of full windows of ``size`` frames every ``stride`` frames."""
    if size <= 0 or stride <= 0:
        raise ConfigError(f"window size and stride must be positive (got {size}, {stride})")
    if n_frames < size:
        return np.zeros(0, dtype=np.int64)
    return np.arange(0, n_frames - size + 1, stride, dtype=np.int64)


def eval_starts(n_frames: int, size: int) -> np.ndarray:
    """Tumbling windows plus, when frames remain, one window ending at the last frame."""
    starts = train_starts(n_frames, size, size)
    if len(starts) and starts[-1] + size < n_frames:
        starts = np.append(starts, n_frames - size)
    return starts


def cut(array: np.ndarray, starts: np.ndarray, size: int) -> np.ndarray:
    """Stack ``array[s:s+size]`` for every start: ``[N, size, ...]``."""
    if len(starts) == 0:
        return np.zeros((0, size, *array.shape[1:]), dtype=array.dtype)
    index = starts[:, None] + np.arange(size)[None, :]
    return array[index]


def stitch(window_values: np.ndarray, starts: np.ndarray, n_frames: int) -> np.ndarray:
    """Put per-window outputs ``[N, size, ...]`` back on the trial timeline ``[n_frames, ...]``.

    Each frame takes its value from the first window (in start order) that covers it. Raises when
    some frame is covered by no window.
    """
    size = window_values.shape[1]
    out = np.zeros((n_frames, *window_values.shape[2:]), dtype=window_values.dtype)
    filled = np.zeros(n_frames, dtype=bool)
    for values, start in zip(window_values, starts, strict=True):
        frames = np.arange(start, start + size)
        new = ~filled[frames]
        out[frames[new]] = values[new]
        filled[frames] = True
    if not filled.all():
        raise ValueError(f"stitch: {int((~filled).sum())} of {n_frames} frames are not covered")
    return out


def downsample(array: np.ndarray, factor: int) -> np.ndarray:
    """Keep every ``factor``-th frame, starting with the first (30 Hz -> 10 Hz for factor 3)."""
    if factor < 1:
        raise ConfigError(f"downsample factor must be >= 1 (got {factor})")
    return array[::factor]


def forecast_starts(n_steps: int, obs: int, pred: int, stride: int) -> np.ndarray:
    """Starts of (observation, prediction) window pairs: obs steps, then the next pred steps."""
    if obs <= 0 or pred <= 0 or stride <= 0:
        raise ConfigError(f"obs, pred and stride must be positive (got {obs}, {pred}, {stride})")
    if n_steps < obs + pred:
        return np.zeros(0, dtype=np.int64)
    return np.arange(0, n_steps - obs - pred + 1, stride, dtype=np.int64)


def forecast_eval_starts(n_steps: int, obs: int, pred: int) -> np.ndarray:
    """Evaluation pairs whose prediction windows tile steps ``obs .. n_steps-1`` of a trial.

    Stride ``pred``; when steps remain after the last full pair, one more pair ends at the last
    step. Pair ``s`` predicts steps ``s+obs .. s+obs+pred-1``, i.e. indices ``s .. s+pred-1`` of
    the scored timeline (which starts at step ``obs``), so :func:`stitch` with these starts and
    ``n_steps - obs`` frames puts the predictions back, each step scored once.
    """
    starts = forecast_starts(n_steps, obs, pred, pred)
    if len(starts) and starts[-1] + obs + pred < n_steps:
        starts = np.append(starts, n_steps - obs - pred)
    return starts
