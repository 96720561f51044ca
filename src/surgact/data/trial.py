"""The Trial: one recorded demonstration, all modalities aligned frame by frame at 30 Hz."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from surgact.errors import DataError

FPS = 30
UNLABELED = 0  # gesture id for frames outside every transcript segment


@dataclass
class Trial:
    """One trial of one user.

    Attributes:
        name: JIGSAWS trial name, e.g. ``Suturing_B001``.
        user: the user (subject) letter, e.g. ``B``.
        kinematics: ``[T, 76]`` float array, JIGSAWS column order (``jigsaws_format.COLUMNS``).
        gestures: ``[T]`` int array of gesture ids (``k`` for ``Gk``), ``UNLABELED`` (0) where
            no transcript segment covers the frame.
        context: ``[T, 5]`` int array of COMPASS states, or ``None`` when not loaded.
        inferred_context: ``[T, 5]`` int array of COMPASS state *class indices* recognized by a
            context model (feature part ``ci``; ``compass.CONTEXT_CLASSES``), or ``None``.
            Filled per fold; frames outside the transcript segments hold 0 and are never used.
        video: modality name (``vres``, ``vspatial``, ``vseg``) -> ``[T, D]`` float array.
        skill: JIGSAWS skill level (``N``, ``I``, ``E``) when known.
        sources: modality -> the file it was read from (for error messages and check-data).
        error_labels: the executional-error labels of its gesture segments (modality
            ``errors``, :mod:`surgact.data.error_labels`), by start frame; ``None`` when not
            loaded or when the trial has no label.
    """

    name: str
    user: str
    kinematics: np.ndarray
    gestures: np.ndarray
    context: np.ndarray | None = None
    video: dict[str, np.ndarray] = field(default_factory=dict)
    inferred_context: np.ndarray | None = None
    skill: str | None = None
    sources: dict[str, str] = field(default_factory=dict)
    error_labels: list[Any] | None = None  # SegmentLabel (error_labels imports this module)

    @property
    def task(self) -> str:
        """The JIGSAWS task, from the name (``Suturing_B001`` -> ``Suturing``)."""
        return self.name.rsplit("_", 1)[0]

    @property
    def supertrial(self) -> str:
        """The trial number (``Suturing_B001`` -> ``1``): the leave-one-supertrial-out fold key."""
        number = self.name.rsplit("_", 1)[-1][1:]
        return str(int(number)) if number.isdigit() else number

    @property
    def n_frames(self) -> int:
        return int(self.kinematics.shape[0])

    def labeled_mask(self) -> np.ndarray:
        return self.gestures != UNLABELED

    @property
    def used_frames(self) -> int:
        """Frames a run trains or scores on: up to the last labelled frame (0 if none). An
        unlabelled tail after it is never used, so other modalities need not cover it."""
        labeled = np.flatnonzero(self.gestures != UNLABELED)
        return int(labeled[-1]) + 1 if len(labeled) else 0


def kinematics_digest(kinematics: np.ndarray) -> str:
    """sha256 of a trial's kinematics values (float32, C order): equal for equal recordings,
    whatever their file name, user or formatting."""
    array = np.ascontiguousarray(kinematics, dtype=np.float32)
    return hashlib.sha256(f"{array.shape}".encode() + array.tobytes()).hexdigest()


def duplicate_recordings(digests: Mapping[str, str]) -> list[list[str]]:
    """Groups (sorted) of names whose kinematics digests are equal: one recording filed under
    several names, e.g. a test trial copied under another user's name (a leak across folds)."""
    by_digest: dict[str, list[str]] = {}
    for name, digest in digests.items():
        by_digest.setdefault(digest, []).append(name)
    return sorted(sorted(names) for names in by_digest.values() if len(names) > 1)


def duplicates_problem(names: Sequence[str]) -> str:
    """The one line naming a recording found under several names (files or trial names)."""
    return (
        f"identical kinematics under different trial names: {' = '.join(names)} (one recording "
        "filed twice would leak between training and test users; remove the copy)"
    )


def refuse_duplicate_recordings(trials: Sequence[Trial]) -> None:
    """DataError naming the files when two trials hold identical kinematics."""
    where = {t.name: t.sources.get("kinematics", t.name) for t in trials}
    groups = duplicate_recordings({t.name: kinematics_digest(t.kinematics) for t in trials})
    if groups:
        problem = "; ".join(duplicates_problem([where[n] for n in group]) for group in groups)
        raise DataError(None, problem)
