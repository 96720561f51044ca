"""COMPASS context labels for JIGSAWS trials: trial-name mapping and the context-file parser.

COMPASS (Hutchinson et al., IJCARS 2023) renames the JIGSAWS trials: subject letters B..I become
``S02``..``S09`` and trial numbers ``001``..``005`` become ``T01``..``T05``, so
``Suturing_B001`` is ``Suturing_S02_T01``. Context files live at
``<compass_root>/Datasets/dV/<Task>/transcriptions/<Task>_S<ss>_T<tt>.txt`` and hold one row
every 10 frames: ``frame left_holding left_contact right_holding right_contact needle_state``.
Frames are 0-based (frame ``f`` is kinematics row ``f``); each row's state holds until the next.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from surgact.data import jigsaws_format
from surgact.data.jigsaws_surgical_tasks import SurgicalTaskSpec, surgical_task_spec
from surgact.data.problems import Problems
from surgact.data.trial import trial_name_match
from surgact.errors import DataError
from surgact.utils.files import read_regular

CONTEXT_NAMES = ("left_holding", "left_contact", "right_holding", "right_contact", "needle_state")
N_CONTEXT = len(CONTEXT_NAMES)
ROW_STEP = 10  # one context row every 10 frames
# The state values each task allows come from the per-task table
# (surgact.data.jigsaws_surgical_tasks).

# The states of each variable in class-index order: state ``CONTEXT_CLASSES[j][i]`` is class
# ``i`` of variable ``j``. States are categories (one-hot / class indices), never numbers to scale.
Classes = tuple[tuple[int, ...], ...]


def context_classes(surgical_tasks: Sequence[str] = ("Suturing",)) -> Classes:
    """The states of each variable in class-index order for data of ``surgical_tasks``: per
    variable the union of the tasks' states (``jigsaws_surgical_tasks``), so one index space
    serves every task."""
    specs = [surgical_task_spec(t) for t in surgical_tasks]
    return tuple(
        tuple(sorted(set().union(*(s.context_states[j] for s in specs)))) for j in range(N_CONTEXT)
    )


CONTEXT_CLASSES: Classes = context_classes(("Suturing",))  # the default (Suturing) space
CONTEXT_WIDTH = sum(len(c) for c in CONTEXT_CLASSES)  # one-hot width of the five variables

SUBJECTS = "BCDEFGHI"  # JIGSAWS subject letters; COMPASS S02..S09 in this order
_COMPASS_NAME = re.compile(
    r"^(?P<surgical_task>.+)_S(?P<subject>[0-9]{2})_T(?P<trial>[0-9]{2})$", re.ASCII
)


def jigsaws_to_compass(name: str) -> str:
    """``Suturing_B001`` -> ``Suturing_S02_T01``; DataError for a name outside B..I / 001..099."""
    m = trial_name_match(name)
    if m is None or m["user"] not in SUBJECTS or not 1 <= int(m["number"]) <= 99:
        raise DataError(None, f"not a JIGSAWS trial name (<Task>_<B..I><NNN>): {name!r}")
    subject = SUBJECTS.index(m["user"]) + 2
    return f"{m['surgical_task']}_S{subject:02d}_T{int(m['number']):02d}"


def compass_to_jigsaws(name: str) -> str:
    """``Suturing_S02_T01`` -> ``Suturing_B001``; DataError for a subject outside S02..S09."""
    m = _COMPASS_NAME.match(name)
    if m is None or not 2 <= int(m["subject"]) <= 1 + len(SUBJECTS) or int(m["trial"]) < 1:
        raise DataError(None, f"not a COMPASS trial name (<Task>_S02..S09_T<tt>): {name!r}")
    user = SUBJECTS[int(m["subject"]) - 2]
    return f"{m['surgical_task']}_{user}{int(m['trial']):03d}"


def context_dir(compass_root: str | Path, surgical_task: str) -> Path:
    """The folder holding the context files of ``surgical_task``."""
    return Path(compass_root) / "Datasets" / "dV" / surgical_task / "transcriptions"


def context_path(compass_root: str | Path, surgical_task: str, trial_name: str) -> Path:
    """Expected context file of a JIGSAWS-named trial."""
    return context_dir(compass_root, surgical_task) / f"{jigsaws_to_compass(trial_name)}.txt"


def _parse_rows(
    text: str, spec: SurgicalTaskSpec, problems: Problems
) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Parse and validate rows; returns frames ``[R]``, states ``[R, 5]``, 1-based line numbers.

    A row with a bad shape or value is left out (when collecting problems) so later rows are
    still checked.
    """
    frames: list[int] = []
    states: list[list[int]] = []
    line_nos: list[int] = []
    previous: int | None = None  # frame of the previous row, even of one left out
    for line_no, line in enumerate(text.splitlines(), start=1):
        tokens = line.split()
        if not tokens:
            continue
        frame_token = tokens[0]
        if len(tokens) != 1 + N_CONTEXT:
            problems.add(
                f"line {line_no}: expected 6 columns (frame + {N_CONTEXT} states), "
                f"got {len(tokens)}"
            )
            previous = (
                int(frame_token) if frame_token.isascii() and frame_token.isdigit() else previous
            )
            continue
        try:
            values = [int(t) for t in tokens]
        except ValueError:
            problems.add(f"line {line_no}: non-integer value in {line.strip()!r}")
            previous = (
                int(frame_token) if frame_token.isascii() and frame_token.isdigit() else previous
            )
            continue
        frame, row = values[0], values[1:]
        if previous is not None and frame <= previous:
            kind = "duplicate" if frame == previous else "unsorted"
            problems.add(f"line {line_no}: {kind} frame {frame} (previous row is frame {previous})")
            continue
        if previous is not None and frame != previous + ROW_STEP:
            problems.add(
                f"line {line_no}: frame {frame} leaves a gap (expected one row every "
                f"{ROW_STEP} frames, next is {previous + ROW_STEP})"
            )
        previous = frame
        bad = False
        for name, value, allowed in zip(spec.context_names, row, spec.context_states, strict=True):
            if value not in allowed:
                problems.add(
                    f"line {line_no}: {name} = {value} is not a known state of {spec.name} "
                    f"(allowed {sorted(allowed)})"
                )
                bad = True
        frames.append(frame)
        states.append([0] * N_CONTEXT if bad else row)
        line_nos.append(line_no)
    return np.asarray(frames, np.int64), np.asarray(states, np.int64), line_nos


def _check(
    path: Path, n_frames: int, surgical_task: str, collect: bool, used_frames: int | None = None
) -> tuple[np.ndarray, Problems]:
    problems = Problems(path, collect)
    if n_frames < 1:
        raise DataError(path, f"cannot align context to {n_frames} kinematic frames")
    try:
        text = jigsaws_format.strip_bom(read_regular(path, "context")).decode("ascii")
    except FileNotFoundError:
        raise DataError(path, "context file not found") from None
    except UnicodeDecodeError as err:
        raise DataError(path, f"not an ASCII text file ({err})") from None
    frames, states, line_nos = _parse_rows(text, surgical_task_spec(surgical_task), problems)
    if not len(frames):
        problems.add("context file has no rows")
        return np.zeros((n_frames, N_CONTEXT), np.int64), problems
    if frames[0] != 0:
        problems.add(f"line {line_nos[0]}: first row is frame {frames[0]}, expected 0")
    last = int(frames[-1])
    need = n_frames if used_frames is None else min(used_frames, n_frames)
    if last < need - ROW_STEP:
        what = (
            f"the kinematics have {n_frames} frames"
            if need == n_frames
            else f"the transcript labels frames up to {need}"
        )
        problems.add(
            f"context rows end at frame {last} but {what} "
            f"(rows must cover them to within {ROW_STEP} frames; "
            f"{need - 1 - last} frames uncovered)"
        )
    idx = np.maximum(np.searchsorted(frames, np.arange(n_frames), side="right") - 1, 0)
    return states[idx], problems


def read_context(
    path: str | Path, n_frames: int, surgical_task: str = "Suturing", used_frames: int | None = None
) -> np.ndarray:
    """Read a COMPASS context file, forward-filled to ``[n_frames, 5]`` int64.

    Rows past the kinematics end are validated, then ignored. Raises DataError (file + line) on a
    wrong column count, a non-integer value, an unsorted/duplicate/skipped frame or a state the
    task's COMPASS definition does not have (``jigsaws_surgical_tasks``); and when the first row
    is not
    frame 0 or the last row is more than 10 frames before the end of the frames that are used:
    ``used_frames`` (the transcript's last labelled frame + 1; an unlabelled tail after it is
    never trained or scored) or, when None, the kinematics end.
    """
    return _check(Path(path), n_frames, surgical_task, collect=False, used_frames=used_frames)[0]


def context_rows(path: str | Path) -> tuple[int, int]:
    """Number of rows and the last row's frame of an already validated context file."""
    text = read_regular(path, "context").decode("ascii", "replace")
    rows = [line.split() for line in text.splitlines() if line.split()]
    return len(rows), int(rows[-1][0])


def context_problems(
    path: str | Path, n_frames: int, surgical_task: str = "Suturing", used_frames: int | None = None
) -> list[str]:
    """Every problem ``read_context`` would raise for this file (the first of them), as lines
    ``<file>: <problem>``; empty when the file is clean."""
    return _check(Path(path), n_frames, surgical_task, collect=True, used_frames=used_frames)[
        1
    ].found


def context_indices(
    states: np.ndarray, source: str | Path | None = None, classes: Classes = CONTEXT_CLASSES
) -> np.ndarray:
    """COMPASS states ``[T, 5]`` -> class indices ``[T, 5]`` (``classes``: see
    ``context_classes``)."""
    states = np.asarray(states)
    out = np.empty(states.shape, dtype=np.int64)
    for j, (name, states_j) in enumerate(zip(CONTEXT_NAMES, classes, strict=True)):
        lookup = {state: i for i, state in enumerate(states_j)}
        try:
            out[:, j] = [lookup[int(v)] for v in states[:, j]]
        except KeyError as err:
            raise DataError(
                source, f"{name} = {err.args[0]} is not a known state (allowed {list(states_j)})"
            ) from None
    return out


def context_one_hot(indices: np.ndarray, classes: Classes = CONTEXT_CLASSES) -> np.ndarray:
    """Class indices ``[T, 5]`` -> ``[T, sum of state counts]`` float32, one block per variable
    (``CONTEXT_WIDTH`` for the default classes)."""
    indices = np.asarray(indices, dtype=np.int64)
    out = np.zeros((len(indices), sum(len(c) for c in classes)), dtype=np.float32)
    offset = 0
    for j, states_j in enumerate(classes):
        out[np.arange(len(indices)), offset + indices[:, j]] = 1.0
        offset += len(states_j)
    return out
