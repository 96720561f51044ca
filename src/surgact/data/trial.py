"""The Trial: one recorded demonstration, all modalities aligned frame by frame at 30 Hz."""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from surgact.errors import DataError

FPS = 30
UNLABELED = 0  # gesture id for frames outside every transcript segment

# A JIGSAWS trial name, ``<Task>_<user letter><3-digit trial number>``, in ASCII only: Python's
# ``\d`` and ``str.isdigit`` also take other scripts' digits (``Suturing_C\u0660\u0660\u0661``
# would be read as trial C001 and given its context).
TRIAL_NAME = re.compile(
    r"^(?P<surgical_task>[A-Za-z_]+)_(?P<user>[A-Z])(?P<number>[0-9]{3})$", re.ASCII
)
# What a trial name looks like in any script: a name of this form that is not a TRIAL_NAME is
# refused (rather than ignored as a stray file).
_LOOKS_LIKE_TRIAL = re.compile(r"^(?P<surgical_task>\w+)_(?P<user>\w)(?P<number>\d{3})$")


def trial_name_match(name: str, surgical_task: str | None = None) -> re.Match[str] | None:
    """The parts (``surgical_task``, ``user``, ``number``) of a JIGSAWS trial name in ASCII, of
    ``surgical_task`` if given; None for any other name."""
    match = TRIAL_NAME.match(name)
    if match is None or surgical_task is not None and match["surgical_task"] != surgical_task:
        return None
    return match


def misnamed_trial(name: str) -> bool:
    """Whether ``name`` has a trial name's form in some script but is no ASCII trial name (e.g.
    non-ASCII digits or letters)."""
    return TRIAL_NAME.match(name) is None and _LOOKS_LIKE_TRIAL.match(name) is not None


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
    def surgical_task(self) -> str:
        """The JIGSAWS task, from the name (``Suturing_B001`` -> ``Suturing``)."""
        return self.name.rsplit("_", 1)[0]

    @property
    def supertrial(self) -> str:
        """The trial number (``Suturing_B001`` -> ``1``): the leave-one-supertrial-out fold key."""
        number = self.name.rsplit("_", 1)[-1][1:]
        return str(int(number)) if number.isascii() and number.isdigit() else number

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


# A near-copy: the same number of frames and every value equal within these tolerances (a
# recording re-printed with 6 significant digits differs by < 5e-6 relative, < 1e-4 absolute).
COPY_RTOL = 1e-5
COPY_ATOL = 1e-4


def same_recordings(kinematics: Mapping[str, np.ndarray]) -> list[list[str]]:
    """Groups (sorted) of names whose kinematics are one recording: the same shape and every
    value equal within ``COPY_ATOL`` / ``COPY_RTOL`` (an exact copy, or one re-printed with
    fewer digits), e.g. a test trial copied under another user's name (a leak across folds).
    Only trials of the same length are compared."""
    by_shape: dict[tuple[int, ...], list[str]] = {}
    for name, array in kinematics.items():
        by_shape.setdefault(tuple(np.shape(array)), []).append(name)
    groups: list[list[str]] = []
    for names in by_shape.values():
        left = sorted(names)
        while len(left) > 1:
            first = np.asarray(kinematics[left[0]], dtype=np.float64)
            same = [
                n
                for n in left[1:]
                if np.allclose(first, kinematics[n], rtol=COPY_RTOL, atol=COPY_ATOL, equal_nan=True)
            ]
            if same:
                groups.append([left[0], *same])
            left = [n for n in left[1:] if n not in same]
    return sorted(groups)


def duplicates_problem(names: Sequence[str]) -> str:
    """The one line naming a recording found under several names (files or trial names)."""
    return (
        f"identical kinematics under different trial names: {' = '.join(names)} (equal within "
        f"{COPY_ATOL:g}: one recording filed twice would leak between training and test users; "
        "remove the copy)"
    )


def refuse_duplicate_recordings(trials: Sequence[Trial]) -> None:
    """DataError naming the files when two trials hold the same kinematics (or near-copies:
    :func:`same_recordings`)."""
    where = {t.name: t.sources.get("kinematics", t.name) for t in trials}
    groups = same_recordings({t.name: t.kinematics for t in trials})
    if groups:
        problem = "; ".join(duplicates_problem([where[n] for n in group]) for group in groups)
        raise DataError(None, problem)
