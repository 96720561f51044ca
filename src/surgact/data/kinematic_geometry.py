"""Feature part ``kgeo``: the tools' motion geometry, computed from the 76 kinematic columns
with the past only, so a live system computes it frame by frame.

Per patient-side tool (``psm_left`` then ``psm_right``, 18 values each, 36 in all):

- ``rot6_*``: the rotation in a continuous form, the first two columns of the rotation matrix
  (``R11 R21 R31 R12 R22 R32``);
- ``rel_pos_*`` / ``rel_vel_*``: the other tool's position and velocity relative to this one,
  in this tool's frame (``R^T (p_other - p)``, ``R^T (v_other - v)``);
- ``speed``, ``acceleration``, ``jerk``: magnitudes of the tool tip's derivatives;
- ``gripper_velocity``: the gripper angle's rate;
- ``curvature`` ``|v x a| / |v|^3`` and ``torsion`` ``(v x a) . j / |v x a|^2`` of the tool-tip
  path (1/m). A still tool has ``v x a = 0`` and gets 0; the denominators are floored
  (``SPEED_FLOOR``, ``CROSS_FLOOR``) and the values clamped (``CURVATURE_MAX``, ``TORSION_MAX``)
  so that a nearly still tool gives finite values.

Derivatives are backward differences over ``LAG`` frames (``v_t = (p_t - p_{t-LAG}) fps / LAG``,
the same again for ``a`` and ``j``): the value at frame ``t`` uses frames ``t - 3 LAG .. t``
only. At 30 Hz, 1-frame differences of the recorded positions are dominated by sampling noise
(successive 1-frame accelerations are anti-correlated); over 5 frames they are smooth. Before the
first frame the tool is taken to be still at its first pose (the first frame repeated).

One formula serves both forms: :func:`kinematic_geometry` over a trial's ``[T, 76]`` array
(numpy columns) and :class:`GeometryStream` frame by frame (Python floats, the last ``HISTORY``
frames kept). Both are IEEE double arithmetic in the same order, so they agree bit for bit.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from surgact.data import jigsaws_format
from surgact.errors import ConfigError

FPS = 30.0
LAG = 5  # frames per backward difference (1/6 s at 30 Hz)
HISTORY = 3 * LAG + 1  # frames a value depends on (jerk: three differences)
SPEED_FLOOR = 1e-3  # m/s: curvature's denominator |v|^3 uses at least this speed
CROSS_FLOOR = 1e-5  # m^2/s^3: torsion's denominator |v x a|^2 uses at least this |v x a|
CURVATURE_MAX = 2000.0  # 1/m (a 0.5 mm radius)
TORSION_MAX = 2000.0  # 1/m, either sign

TOOLS = ("psm_left", "psm_right")
_PER_TOOL = (
    *(f"rot6_{i}" for i in range(6)),
    "rel_pos_x",
    "rel_pos_y",
    "rel_pos_z",
    "rel_vel_x",
    "rel_vel_y",
    "rel_vel_z",
    "speed",
    "acceleration",
    "jerk",
    "gripper_velocity",
    "curvature",
    "torsion",
)
NAMES: tuple[str, ...] = tuple(f"{tool}_{name}" for tool in TOOLS for name in _PER_TOOL)
WIDTH = len(NAMES)  # 36

_POSITIONS = [[jigsaws_format.column_index(f"{t}_pos_{a}") for a in "xyz"] for t in TOOLS]
_ROTATIONS = [
    [jigsaws_format.column_index(f"{t}_rot_r{i}{j}") for i in "123" for j in "123"] for t in TOOLS
]
_GRIPPERS = [jigsaws_format.column_index(f"{t}_gripper_angle") for t in TOOLS]
# the columns a value depends on: both tools' positions and grippers (+ rotations at t only)
_TRACKED = [c for t in range(2) for c in (*_POSITIONS[t], _GRIPPERS[t])]
_take_tracked = operator.itemgetter(*_TRACKED)  # x y z gripper of the left tool, then the right
_take_rotations = [operator.itemgetter(*_ROTATIONS[t]) for t in range(2)]

Vec = tuple[Any, Any, Any]  # three components: numpy columns [T] or floats


def _sub(a: Vec, b: Vec) -> Vec:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _scaled(a: Vec, s: float) -> Vec:
    return (a[0] * s, a[1] * s, a[2] * s)


def _dot(a: Vec, b: Vec) -> Any:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _in_frame(rot: Sequence[Any], d: Vec) -> Vec:
    """``R^T d`` for ``rot`` = R11 R12 R13 R21 ... R33 (row-major)."""
    return (
        rot[0] * d[0] + rot[3] * d[1] + rot[6] * d[2],
        rot[1] * d[0] + rot[4] * d[1] + rot[7] * d[2],
        rot[2] * d[0] + rot[5] * d[1] + rot[8] * d[2],
    )


def _derivatives(p: Sequence[Vec]) -> tuple[Vec, Vec, Vec]:
    """Velocity, acceleration and jerk at ``t`` from positions at ``t, t-LAG, t-2LAG, t-3LAG``."""
    rate = FPS / LAG
    v0, v1, v2 = (
        _scaled(_sub(p[0], p[1]), rate),
        _scaled(_sub(p[1], p[2]), rate),
        _scaled(_sub(p[2], p[3]), rate),
    )
    a0, a1 = _scaled(_sub(v0, v1), rate), _scaled(_sub(v1, v2), rate)
    return v0, a0, _scaled(_sub(a0, a1), rate)


def curvature_torsion(
    v: Vec, a: Vec, j: Vec, sqrt: Callable, lower: Callable, upper: Callable
) -> tuple[Any, Any]:
    """Curvature and torsion (floored denominators, clamped) from the first three derivatives;
    ``sqrt``/``lower``/``upper``: ``math.sqrt``/``max``/``min`` or their numpy forms."""
    c = _cross(v, a)
    c_norm = sqrt(_dot(c, c))
    speed = lower(sqrt(_dot(v, v)), SPEED_FLOOR)
    curvature = upper(c_norm / (speed * speed * speed), CURVATURE_MAX)
    c_floor = lower(c_norm, CROSS_FLOOR)
    torsion = lower(upper(_dot(c, j) / (c_floor * c_floor), TORSION_MAX), -TORSION_MAX)
    return curvature, torsion


def _geometry(
    positions: Sequence[Sequence[Vec]],
    grippers: Sequence[Sequence[Any]],
    rotations: Sequence[Sequence[Any]],
    sqrt: Callable,
    lower: Callable,
    upper: Callable,
) -> list[Any]:
    """The ``WIDTH`` values, in ``NAMES`` order. ``positions[tool][k]``: the tool tip at
    ``t - k LAG`` (k = 0..3); ``grippers[tool][k]`` (k = 0, 1); ``rotations[tool]``: R at ``t``."""
    motion = [_derivatives(positions[tool]) for tool in range(2)]
    out: list[Any] = []
    for tool, other in ((0, 1), (1, 0)):
        rot = rotations[tool]
        v, a, j = motion[tool]
        out += [rot[0], rot[3], rot[6], rot[1], rot[4], rot[7]]
        out += _in_frame(rot, _sub(positions[other][0], positions[tool][0]))
        out += _in_frame(rot, _sub(motion[other][0], v))
        out += [sqrt(_dot(v, v)), sqrt(_dot(a, a)), sqrt(_dot(j, j))]
        out.append((grippers[tool][0] - grippers[tool][1]) * (FPS / LAG))
        out += curvature_torsion(v, a, j, sqrt, lower, upper)
    return out


def _check(kinematics: np.ndarray, what: str) -> None:
    if kinematics.ndim != 2 or kinematics.shape[1] != jigsaws_format.N_COLUMNS:
        raise ConfigError(
            f"kgeo needs the {jigsaws_format.N_COLUMNS} kinematic columns; "
            f"{what} has shape {tuple(kinematics.shape)}"
        )


def kinematic_geometry(kinematics: np.ndarray) -> np.ndarray:
    """``[T, WIDTH]`` float32 ``kgeo`` of a trial's ``[T, 76]`` kinematics (past frames only)."""
    _check(kinematics, "the trial's kinematics")
    k = np.asarray(kinematics, dtype=np.float64)
    T, pad = len(k), HISTORY - 1
    k = np.concatenate([np.repeat(k[:1], pad, axis=0), k])  # still at the first pose before

    def at(col: int, lag: int) -> np.ndarray:
        return k[pad - lag : pad - lag + T, col]

    positions = [[tuple(at(c, m * LAG) for c in _POSITIONS[t]) for m in range(4)] for t in range(2)]
    grippers = [[at(_GRIPPERS[t], m * LAG) for m in range(2)] for t in range(2)]
    rotations = [[at(c, 0) for c in _ROTATIONS[t]] for t in range(2)]
    values = _geometry(positions, grippers, rotations, np.sqrt, np.maximum, np.minimum)
    return np.stack(values, axis=1).astype(np.float32)


class GeometryStream:
    """``kgeo`` frame by frame: ``push(frame)`` (the 76 raw columns of the next frame) returns
    that frame's values, equal to the row of :func:`kinematic_geometry` over the frames pushed
    since ``reset()``. Keeps the tracked columns of the last ``HISTORY`` frames."""

    def __init__(self) -> None:
        self._ring: list[tuple[float, ...]] = [()] * HISTORY
        self._out = np.zeros(WIDTH, dtype=np.float32)
        self.reset()

    def reset(self) -> None:
        """Forget the past (a new recording)."""
        self._n = 0

    def push(self, frame: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """This frame's ``WIDTH`` values, written into ``out`` (float32) when given."""
        if frame.shape != (jigsaws_format.N_COLUMNS,):
            raise ConfigError(
                f"kgeo needs the {jigsaws_format.N_COLUMNS} kinematic columns; "
                f"a pushed frame has shape {tuple(frame.shape)}"
            )
        row = frame.tolist()
        tracked = _take_tracked(row)
        if self._n == 0:  # still at the first pose before the first frame
            self._ring[:] = [tracked] * HISTORY
        else:
            self._ring[self._n % HISTORY] = tracked
        n, ring = self._n, self._ring
        past = (
            tracked,
            ring[(n - LAG) % HISTORY],
            ring[(n - 2 * LAG) % HISTORY],
            ring[(n - 3 * LAG) % HISTORY],
        )
        self._n += 1
        positions = ([p[0:3] for p in past], [p[4:7] for p in past])
        grippers = ((past[0][3], past[1][3]), (past[0][7], past[1][7]))
        rotations = (_take_rotations[0](row), _take_rotations[1](row))
        values = _geometry(positions, grippers, rotations, math.sqrt, max, min)
        target = self._out if out is None else out
        target[:] = values
        return target
