"""Speed augmentation: a training trial replayed as if its surgeon had worked faster or slower.

Why: surgeons differ mostly in pace (mean gesture length 3.3 s for user D, 7.0 s for user I on
Suturing), and a forecaster trained on a few users learns their pace: on unseen users it
predicts the changes too early (slow users) or too late (fast ones). A copy of each training
trial at ``speed`` s shows the same motions over ``1 / s`` of the time.

The copy samples the trial at every ``speed``-th frame: kinematic columns and tool-tip positions
are interpolated linearly between the two nearest frames, velocities are multiplied by
``speed`` (the same path covered in less time), every other column (context states, one-hot
blocks, video features) and the labels take the nearest frame.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from surgact.errors import ConfigError


def check_speeds(speeds: Sequence[float]) -> list[float]:
    """The speed factors of ``task.datamodule.speed_augment``, checked."""
    out = []
    for s in speeds:
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not 0.25 <= s <= 4.0:
            raise ConfigError(
                f"task.datamodule.speed_augment={list(speeds)}: each speed must be a number in "
                f"[0.25, 4] (e.g. [0.8, 1.25]), got {s!r}"
            )
        if s == 1.0:
            raise ConfigError(
                f"task.datamodule.speed_augment={list(speeds)}: 1 is the trial itself; list "
                "only the other speeds"
            )
        out.append(float(s))
    return out


def warp_trial(trial, speed: float, kinematic: np.ndarray, velocity: np.ndarray):
    """A copy of the ``PreparedTrial`` at ``speed`` (> 1: faster, fewer frames), raw features.

    ``kinematic`` / ``velocity``: ``[D]`` bool column flags (``features.kinematic_columns``).
    """
    n = len(trial.labels)
    source = np.arange(0.0, n - 1 + 1e-9, speed)
    lo = np.floor(source).astype(np.int64)
    hi = np.minimum(lo + 1, n - 1)
    w = (source - lo)[:, None].astype(np.float32)
    nearest = np.minimum(np.rint(source).astype(np.int64), n - 1)
    features = trial.features[nearest].copy()
    linear = (1.0 - w) * trial.features[lo] + w * trial.features[hi]
    features[:, kinematic] = linear[:, kinematic]
    features[:, velocity] *= np.float32(speed)
    positions = None
    if trial.positions is not None:
        positions = ((1.0 - w) * trial.positions[lo] + w * trial.positions[hi]).astype(np.float32)
    return dataclasses.replace(
        trial,
        name=f"{trial.name}@speed{speed:g}",
        features=features.astype(np.float32),
        labels=trial.labels[nearest],
        positions=positions,
    )
