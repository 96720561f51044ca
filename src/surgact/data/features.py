"""Feature groups: which columns of a Trial feed the model.

A feature group is a list of parts in the paper's notation (``k14``, ``c``, ``vspatial``, ...).
``g`` (the observation window's gestures) is an input of the prediction model only; it is not a
frame feature and is handled by the prediction windows.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from surgact.data import jigsaws_format
from surgact.data.source import VIDEO_MODALITIES
from surgact.data.trial import Trial
from surgact.errors import ConfigError

KINEMATIC_PARTS: dict[str, tuple[int, ...]] = {
    "k76": jigsaws_format.K76,
    "k38": jigsaws_format.K38,
    "k14": jigsaws_format.K14,
}
FRAME_PARTS = (*KINEMATIC_PARTS, "c", *VIDEO_MODALITIES)
GESTURE_PART = "g"
ALL_PARTS = (*FRAME_PARTS, GESTURE_PART)


def validate_parts(parts: Sequence[str]) -> list[str]:
    """Check a feature group's parts; return them as a list."""
    parts = list(parts)
    if not parts:
        raise ConfigError("features.parts is empty: name at least one of " + ", ".join(ALL_PARTS))
    unknown = [p for p in parts if p not in ALL_PARTS]
    if unknown:
        raise ConfigError(
            f"features.parts: unknown part(s) {unknown}; known parts are {', '.join(ALL_PARTS)}"
        )
    if len(set(parts)) != len(parts):
        raise ConfigError(f"features.parts lists a part twice: {parts}")
    if not any(p in FRAME_PARTS for p in parts):
        raise ConfigError(f"features.parts {parts} has no frame feature (only gestures)")
    return parts


def modalities_for(parts: Sequence[str]) -> set[str]:
    """The source modalities a feature group needs (kinematics are always loaded)."""
    needed = {"kinematics"}
    for part in validate_parts(parts):
        if part == "c":
            needed.add("context")
        elif part in VIDEO_MODALITIES:
            needed.add(part)
    return needed


def frame_features(trial: Trial, parts: Sequence[str]) -> np.ndarray:
    """``[T, D]`` float32 matrix of the trial's frame features, parts concatenated in order."""
    blocks: list[np.ndarray] = []
    for part in validate_parts(parts):
        if part in KINEMATIC_PARTS:
            blocks.append(trial.kinematics[:, list(KINEMATIC_PARTS[part])])
        elif part == "c":
            if trial.context is None:
                raise ConfigError(f"feature 'c' requested but {trial.name} has no context loaded")
            blocks.append(trial.context)
        elif part in VIDEO_MODALITIES:
            if part not in trial.video:
                raise ConfigError(f"feature '{part}' requested but {trial.name} has no {part}")
            blocks.append(trial.video[part])
    return np.concatenate([b.astype(np.float32, copy=False) for b in blocks], axis=1)


def trajectory_targets(trial: Trial) -> np.ndarray:
    """``[T, 6]`` tool-tip positions in metres: left x, y, z then right x, y, z."""
    return trial.kinematics[:, list(jigsaws_format.TOOLTIP_POSITIONS)].astype(
        np.float32, copy=False
    )
