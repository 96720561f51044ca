"""JIGSAWS file formats: the kinematics column map, and the kinematics, transcript and meta parsers.

Column map (0-based indices into the 76 kinematic columns). Following the JIGSAWS readme:
columns 1-19 (1-based) are the left master (MTM-L), 20-38 the right master (MTM-R), 39-57 the
LEFT patient-side arm (PSM1, "slave left") and 58-76 the RIGHT patient-side arm (PSM2). Each
arm has position xyz (3), rotation matrix R11..R33 (9), linear velocity xyz (3), rotational
velocity xyz (3) and gripper angle (1).

Note: the COMPASS-converted CSVs (used by the paper's public code) label the patient-side arms
the other way round: JIGSAWS columns 58-76 as ``PSML_*`` and 39-57 as ``PSMR_*``. surgact uses the
JIGSAWS convention everywhere, so trajectory target ``x1 y1 z1`` is the JIGSAWS-left PSM (columns
39-41) and ``x2 y2 z2`` the JIGSAWS-right PSM (columns 58-60).
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Collection, Iterable, Sequence
from pathlib import Path

import numpy as np

from surgact.data.problems import Problems
from surgact.data.trial import UNLABELED, duplicates_problem, same_recordings
from surgact.errors import ConfigError, DataError
from surgact.utils.files import read_regular

N_COLUMNS = 76
_ARMS = ("mtm_left", "mtm_right", "psm_left", "psm_right")
_ARM_FIELDS = (
    ("pos_x", "pos_y", "pos_z")
    + tuple(f"rot_r{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3))
    + ("lin_vel_x", "lin_vel_y", "lin_vel_z", "rot_vel_x", "rot_vel_y", "rot_vel_z")
    + ("gripper_angle",)
)
_ARM_WIDTH = len(_ARM_FIELDS)  # 19
COLUMNS: tuple[str, ...] = tuple(f"{arm}_{f}" for arm in _ARMS for f in _ARM_FIELDS)
_INDEX = {name: i for i, name in enumerate(COLUMNS)}


def column_index(name: str) -> int:
    """0-based index of a column name such as ``psm_left_pos_x``."""
    try:
        return _INDEX[name]
    except KeyError:
        raise ConfigError(f"unknown kinematics column {name!r}") from None


def _arm_cols(arm: str, fields: Iterable[str]) -> tuple[int, ...]:
    return tuple(_INDEX[f"{arm}_{f}"] for f in fields)


_K14_FIELDS = ("pos_x", "pos_y", "pos_z", "lin_vel_x", "lin_vel_y", "lin_vel_z", "gripper_angle")
K76: tuple[int, ...] = tuple(range(N_COLUMNS))
K38: tuple[int, ...] = tuple(range(2 * _ARM_WIDTH, N_COLUMNS))
K14: tuple[int, ...] = _arm_cols("psm_left", _K14_FIELDS) + _arm_cols("psm_right", _K14_FIELDS)
TOOLTIP_POSITIONS: tuple[int, ...] = _arm_cols("psm_left", ("pos_x", "pos_y", "pos_z")) + _arm_cols(
    "psm_right", ("pos_x", "pos_y", "pos_z")
)
TRAJECTORY_NAMES = ("x1", "y1", "z1", "x2", "y2", "z2")

# Hand inversion (swap the two hands and mirror the workspace, an augmentation): every column
# takes the same field of the other hand (MTM-L <-> MTM-R, PSM1 <-> PSM2), mirrored in the
# plane x = 0: x of positions and linear velocities negated, the rotation matrix R -> M R M
# (M = diag(-1, 1, 1): R12, R13, R21, R31 negated) and the rotational velocity, a pseudovector,
# -> -M w (its y and z negated); the gripper angle kept.
_OTHER_HAND = {"mtm_left": "mtm_right", "mtm_right": "mtm_left"}
_OTHER_HAND |= {"psm_left": "psm_right", "psm_right": "psm_left"}
_MIRRORED_FIELDS = frozenset(
    {"pos_x", "lin_vel_x", "rot_r12", "rot_r13", "rot_r21", "rot_r31", "rot_vel_y", "rot_vel_z"}
)


def hand_inversion() -> tuple[tuple[int, ...], tuple[float, ...]]:
    """For each of the 76 columns, the column it is taken from when the hands are swapped and
    mirrored, and its sign (``inverted[:, i] = sign[i] * x[:, source[i]]``); an involution."""
    source, sign = [], []
    for name in COLUMNS:
        arm = next(a for a in _ARMS if name.startswith(f"{a}_"))
        field = name[len(arm) + 1 :]
        source.append(_INDEX[f"{_OTHER_HAND[arm]}_{field}"])
        sign.append(-1.0 if field in _MIRRORED_FIELDS else 1.0)
    return tuple(source), tuple(sign)


GESTURES = frozenset(range(1, 16))  # G1..G15 exist in JIGSAWS overall
SKILLS = ("N", "I", "E")
_GESTURE = re.compile(r"^G(\d+)$")
BOM = b"\xef\xbb\xbf"


# Kinematics are trained on as float32: a value beyond its range would become inf there.
FLOAT32_MAX = float(np.finfo(np.float32).max)


def _non_finite(value: float) -> str:
    if np.isfinite(value):
        return f"value {value} overflows float32 (|x| > {FLOAT32_MAX:.3g})"
    return f"non-finite value {value}"


def strip_bom(data: bytes) -> bytes:
    """``data`` without a leading UTF-8 byte-order mark (written by some Windows editors)."""
    return data[len(BOM) :] if data.startswith(BOM) else data


def _read_bytes(path: Path, what: str) -> bytes:
    """The file's bytes, a byte-order mark stripped; DataError if missing or not a regular file
    (a folder, FIFO, socket or device: refused, never read)."""
    return strip_bom(read_regular(path, what))


def _locate_bad_kinematics(path: Path, lines: list[bytes]) -> DataError:
    """Slow path: the first line whose values do not parse as floats."""
    for line_no, line in enumerate(lines, start=1):
        for token in line.split():
            try:
                float(token)
            except ValueError:
                bad = token.decode("ascii", "replace")
                return DataError(path, f"line {line_no}: non-numeric value {bad!r}")
    return DataError(path, "could not parse the kinematics as numbers")


def read_kinematics(path: str | Path) -> np.ndarray:
    """Read a JIGSAWS kinematics file (one frame per line, 76 values) as ``[T, 76]`` float32.

    Raises DataError naming the file (and the first bad line) when the file is missing or empty,
    a line has a column count other than 76, the last line is truncated, a value is not numeric,
    or a value is NaN/inf.
    """
    path = Path(path)
    data = _read_bytes(path, "kinematics")
    lines = data.rstrip().splitlines()
    if not lines:
        raise DataError(path, "kinematics file is empty")
    counts = [len(line.split()) for line in lines]
    if any(c != N_COLUMNS for c in counts):
        bad = next(i for i, c in enumerate(counts) if c != N_COLUMNS)
        line_no = bad + 1
        if bad == len(lines) - 1 and not data.endswith(b"\n"):
            problem = f"truncated last line ({counts[bad]} of {N_COLUMNS} values, no line end)"
        elif counts[bad] == 0:
            problem = "empty line"
        else:
            problem = f"{counts[bad]} columns, expected {N_COLUMNS}"
        raise DataError(path, f"line {line_no}: {problem}")
    n_values = len(lines) * N_COLUMNS
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # numpy warns (not raises) on unparsable text
            values = np.fromstring(data.decode("ascii"), dtype=np.float64, sep=" ")
    except (ValueError, UnicodeDecodeError, DeprecationWarning):
        raise _locate_bad_kinematics(path, lines) from None
    if values.size != n_values:
        raise _locate_bad_kinematics(path, lines)
    values = values.reshape(len(lines), N_COLUMNS)
    finite = np.isfinite(values) & (np.abs(values) <= FLOAT32_MAX)
    if not finite.all():
        row, col = np.argwhere(~finite)[0]
        problem = _non_finite(values[row, col])
        raise DataError(path, f"line {row + 1}: {problem} in column {col + 1}")
    return values.astype(np.float32)


def _transcript(
    path: Path, n_frames: int, gestures: Collection[int] | None, problems: Problems
) -> np.ndarray:
    allowed = GESTURES if gestures is None else frozenset(gestures)
    text = _read_bytes(path, "transcript").decode("ascii", "replace")
    labels = np.full(n_frames, UNLABELED, dtype=np.int64)
    prev: tuple[int, int] | None = None
    n_segments = 0
    for line_no, line in enumerate(text.splitlines(), start=1):
        tokens = line.split()
        if not tokens:
            continue
        where = f"line {line_no}"
        if len(tokens) != 3 or not all(t.isascii() and t.isdigit() for t in tokens[:2]):
            problems.add(f"{where}: expected 'start end Gk', got {line.strip()!r}")
            continue
        start, end = int(tokens[0]), int(tokens[1])
        m = _GESTURE.match(tokens[2])
        known = m is not None and int(m[1]) in allowed
        if not known:
            problems.add(
                f"{where}: unknown gesture label {tokens[2]!r} (allowed "
                f"{', '.join(f'G{g}' for g in sorted(allowed))})"
            )
        if start < 1:
            problems.add(f"{where}: start frame {start} < 1 (frames are 1-based)")
            continue
        if end < start:
            problems.add(f"{where}: end frame {end} < start frame {start}")
            continue
        if end > n_frames:
            problems.add(
                f"{where}: transcript references frame {end} but the kinematics have only "
                f"{n_frames} frames"
            )
        if prev is not None and start <= prev[1]:
            kind = "unsorted" if start < prev[0] else "overlapping"
            problems.add(
                f"{where}: {kind} segments: {start}-{end} starts before the previous segment "
                f"{prev[0]}-{prev[1]} ends"
            )
        if known and m is not None:
            labels[start - 1 : min(end, n_frames)] = int(m[1])
        prev = (start, end)
        n_segments += 1
    if n_segments == 0:
        problems.add("transcript has no segments")
    return labels


def read_transcript(
    path: str | Path, n_frames: int, gestures: Collection[int] | None = None
) -> np.ndarray:
    """Read a gesture transcript (``start end Gk`` lines, 1-based inclusive) as ``[n_frames]``.

    Frame ``f`` (1-based) is array index ``f - 1``; frames outside every segment get
    ``UNLABELED``. ``gestures`` restricts the allowed ids (default G1..G15). Raises DataError (file
    + line) on a malformed line, an unknown gesture, ``start < 1``, ``end < start``, a frame beyond
    ``n_frames``, and unsorted or overlapping segments.
    """
    path = Path(path)
    return _transcript(path, n_frames, gestures, Problems(path, collect=False))


def transcript_problems(
    path: str | Path, n_frames: int, gestures: Collection[int] | None = None
) -> tuple[np.ndarray, list[str]]:
    """The labels as far as they parse, and every problem ``read_transcript`` would raise."""
    path = Path(path)
    problems = Problems(path, collect=True)
    return _transcript(path, n_frames, gestures, problems), problems.found


def transcript_segments(path: str | Path) -> int:
    """Number of segments (non-empty lines) of a transcript."""
    text = _read_bytes(Path(path), "transcript").decode("ascii", "replace")
    return sum(1 for line in text.splitlines() if line.split())


def transcript_lines(path: str | Path) -> list[tuple[int, int, int]]:
    """``(start, end, gesture)`` of every well-formed ``start end Gk`` line of a transcript
    (1-based inclusive frames); malformed lines are left to :func:`transcript_problems`."""
    text = _read_bytes(Path(path), "transcript").decode("ascii", "replace")
    lines = []
    for line in text.splitlines():
        tokens = line.split()
        if len(tokens) == 3 and tokens[0].isdigit() and tokens[1].isdigit():
            m = _GESTURE.match(tokens[2])
            if m is not None:
                lines.append((int(tokens[0]), int(tokens[1]), int(m[1])))
    return lines


def duplicate_kinematics(paths: Sequence[Path]) -> list[str]:
    """One problem per recording found under several trial names (the same kinematics values, or
    a near-copy: :func:`surgact.data.trial.same_recordings`); files that do not parse are
    skipped (their own problems are reported)."""
    arrays = {}
    for path in paths:
        try:
            arrays[str(path)] = read_kinematics(path)
        except DataError:
            continue
    return [duplicates_problem(group) for group in same_recordings(arrays)]


def kinematics_problems(path: str | Path) -> tuple[int, list[str]]:
    """Frames (lines) of a kinematics file and every problem ``read_kinematics`` would raise:
    each line with a wrong column count, a non-numeric or a non-finite value."""
    path = Path(path)
    data = _read_bytes(path, "kinematics")
    lines = data.rstrip().splitlines()
    problems = Problems(path, collect=True)
    if not lines:
        problems.add("kinematics file is empty")
    for line_no, line in enumerate(lines, start=1):
        tokens = line.split()
        if len(tokens) != N_COLUMNS:
            if line_no == len(lines) and not data.endswith(b"\n"):
                problems.add(
                    f"line {line_no}: truncated last line ({len(tokens)} of "
                    f"{N_COLUMNS} values, no line end)"
                )
            elif not tokens:
                problems.add(f"line {line_no}: empty line")
            else:
                problems.add(f"line {line_no}: {len(tokens)} columns, expected {N_COLUMNS}")
        for col, token in enumerate(tokens, start=1):
            try:
                value = float(token)
            except ValueError:
                bad = token.decode("ascii", "replace")
                problems.add(f"line {line_no}: non-numeric value {bad!r}")
                continue
            if not (np.isfinite(value) and abs(value) <= FLOAT32_MAX):
                problems.add(f"line {line_no}: {_non_finite(value)} in column {col}")
    return len(lines), problems.found


def read_meta(path: str | Path) -> dict[str, tuple[str, float]]:
    """Read a JIGSAWS meta file: trial name -> (skill level N/I/E, GRS total).

    Tab separated, CRLF, with blank fields (``name, '', skill, grs, '', items...``); blank fields
    and blank lines are skipped.
    """
    path = Path(path)
    text = _read_bytes(path, "meta").decode("ascii", "replace")
    meta: dict[str, tuple[str, float]] = {}
    for line_no, line in enumerate(text.splitlines(), start=1):
        fields = [f.strip() for f in line.split("\t") if f.strip()]
        if not fields:
            continue
        if len(fields) < 3:
            raise DataError(path, f"line {line_no}: expected 'name skill GRS ...', got {line!r}")
        name, skill, grs = fields[:3]
        if skill not in SKILLS:
            raise DataError(path, f"line {line_no}: unknown skill level {skill!r} (N, I or E)")
        try:
            score = float(grs)
        except ValueError:
            raise DataError(path, f"line {line_no}: GRS total {grs!r} is not a number") from None
        if name in meta:
            raise DataError(path, f"line {line_no}: trial {name} listed twice")
        meta[name] = (skill, score)
    return meta
