"""Feature groups: which columns of a Trial feed the model.

A feature group is a list of parts in the paper's notation (``k14``, ``c``, ``vspatial``, ...).
``g`` (the observation window's gestures) is an input of the prediction model only; it is not a
frame feature and is handled by the prediction windows. ``c`` is the annotated COMPASS context (an
oracle: people labeled it after the fact); ``ci`` is the context *inferred* by a context
recognizer (``Trial.inferred_context``, filled per fold by
``surgact.experiment.tasks.inferred_context``),
one-hot per state variable and left unscaled (``categorical_columns``). ``kgeo`` is the tools'
motion geometry computed from the 76 kinematic columns with the past only
(``surgact.data.kinematic_geometry``); a live stream computes it frame by frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from surgact.data import jigsaws_format, kinematic_geometry
from surgact.data.compass import context_classes, context_one_hot
from surgact.data.source import VIDEO_MODALITIES
from surgact.data.trial import Trial
from surgact.errors import ConfigError

KINEMATIC_PARTS: dict[str, tuple[int, ...]] = {
    "k76": jigsaws_format.K76,
    "k38": jigsaws_format.K38,
    "k14": jigsaws_format.K14,
}
GEOMETRY_PART = "kgeo"  # computed from the 76 columns, past frames only
# width of every part computed from the kinematics alone (what a live system has)
KINEMATIC_WIDTHS: dict[str, int] = {
    **{part: len(columns) for part, columns in KINEMATIC_PARTS.items()},
    GEOMETRY_PART: kinematic_geometry.WIDTH,
}
CONTEXT_PART, INFERRED_CONTEXT_PART = "c", "ci"
FRAME_PARTS = (*KINEMATIC_WIDTHS, CONTEXT_PART, INFERRED_CONTEXT_PART, *VIDEO_MODALITIES)
CATEGORICAL_PARTS = (INFERRED_CONTEXT_PART,)  # one-hot blocks: never standardized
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
    if CONTEXT_PART in parts and INFERRED_CONTEXT_PART in parts:
        raise ConfigError(f"features.parts {parts}: c (annotated) or ci (inferred), not both")
    return parts


def context_recognizer_parts(parts: Sequence[str]) -> list[str]:
    """The features a group's context recognizer sees: its kinematic and video parts (what a
    live system has), or ``k14`` when the group has none."""
    inputs = [p for p in validate_parts(parts) if p in KINEMATIC_WIDTHS or p in VIDEO_MODALITIES]
    return inputs or ["k14"]


def modalities_for(parts: Sequence[str]) -> set[str]:
    """The source modalities a feature group needs (kinematics are always loaded)."""
    needed = {"kinematics"}
    for part in validate_parts(parts):
        if part in (CONTEXT_PART, INFERRED_CONTEXT_PART):  # ci: the recognizer's training labels
            needed.add("context")
        elif part in VIDEO_MODALITIES:
            needed.add(part)
    if INFERRED_CONTEXT_PART in parts:
        needed |= modalities_for(context_recognizer_parts(parts))
    return needed


def _block(trial: Trial, part: str) -> np.ndarray:
    if part in KINEMATIC_PARTS:
        return trial.kinematics[:, list(KINEMATIC_PARTS[part])]
    if part == GEOMETRY_PART:
        return kinematic_geometry.kinematic_geometry(trial.kinematics)
    if part == CONTEXT_PART:
        if trial.context is None:
            raise ConfigError(f"feature 'c' requested but {trial.name} has no context loaded")
        return trial.context
    if part == INFERRED_CONTEXT_PART:
        if trial.inferred_context is None:
            raise ConfigError(
                f"feature 'ci' requested but {trial.name} has no inferred context (the fold "
                "runner fills it with the fold's context recognizer)"
            )
        return context_one_hot(trial.inferred_context, context_classes([trial.surgical_task]))
    if part not in trial.video:
        raise ConfigError(f"feature '{part}' requested but {trial.name} has no {part}")
    return trial.video[part]


def frame_features(trial: Trial, parts: Sequence[str]) -> np.ndarray:
    """``[T, D]`` float32 matrix of the trial's frame features, parts concatenated in order."""
    blocks = [_block(trial, part) for part in validate_parts(parts) if part != GESTURE_PART]
    return np.concatenate([b.astype(np.float32, copy=False) for b in blocks], axis=1)


def categorical_columns(trial: Trial, parts: Sequence[str]) -> np.ndarray:
    """``[D]`` bool: which columns of ``frame_features(trial, parts)`` are one-hot categories."""
    flags = []
    for part in validate_parts(parts):
        if part == GESTURE_PART:
            continue
        width = (
            sum(len(c) for c in context_classes([trial.surgical_task]))
            if part == INFERRED_CONTEXT_PART
            else _block(trial, part).shape[1]
        )
        flags.append(np.full(width, part in CATEGORICAL_PARTS))
    return np.concatenate(flags)


def trajectory_targets(trial: Trial) -> np.ndarray:
    """``[T, 6]`` tool-tip positions in metres: left x, y, z then right x, y, z."""
    return trial.kinematics[:, list(jigsaws_format.TOOLTIP_POSITIONS)].astype(
        np.float32, copy=False
    )
