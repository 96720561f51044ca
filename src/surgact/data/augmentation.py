"""Gesture-keeping augmentation of the whole-trial training crops (``SequenceDataModule``).

One crop at a time, training crops only (validation and test trials are never touched). On the
crop's RAW features (before the fold's scaler), in this order:

* ``hand_inversion``: with this probability, the two hands swapped and the workspace mirrored
  (:func:`surgact.data.jigsaws_format.hand_inversion`, the one column map) in every kinematic
  part (``k14``, ``k38``, ``k76``); it refuses parts it cannot invert (``kgeo``, the per-hand
  COMPASS states ``c`` / ``ci``, video);
* ``speed``: the crop resampled in time by a factor ``f`` drawn log-uniformly from
  ``[1/(1+speed), 1+speed]`` (``f`` > 1: faster, ``len / f`` frames): numeric columns linearly
  interpolated, labels and category columns (``c``, ``ci``) taken from the nearest frame, the k14
  linear velocities multiplied by ``f``;
* ``arm_scale``: each arm's k14 positions (about that arm's mean over the crop) and linear
  velocities multiplied by its own factor, uniform in ``[1 - arm_scale, 1 + arm_scale]``;
* ``rotation_deg``: one rigid rotation of the workspace, an angle uniform in
  ``[-rotation_deg, rotation_deg]`` about an axis drawn uniformly from the sphere (the JIGSAWS
  frame has no axis known to be vertical), applied to both tools' positions (about their common
  mean over the crop) and linear velocities, so distances and speeds are kept;

then the scaler, then ``noise``: Gaussian noise of ``noise`` standard deviations on every
standardized numeric column (not the category columns).

Rotation, per-arm scaling and the velocities of a speed change act on the k14 part only, so they
need it and refuse the parts whose geometry they would leave untransformed (``k38``, ``k76``:
rotation matrices and their own velocities; ``kgeo``: geometry computed from them). Every draw
comes from torch's random generator of the process that loads the crop, the one the crop's start
is drawn from (seeded per fold, saved and restored on resume), and only for the settings that
are on: with every setting 0 the crops are what they are without augmentation.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any

import numpy as np
import torch

from surgact.config import Bounds
from surgact.data import jigsaws_format
from surgact.data.features import GESTURE_PART, KINEMATIC_PARTS
from surgact.errors import ConfigError

K14 = "k14"
# parts whose geometry the k14 transforms would leave as it was (inconsistent with k14)
UNTRANSFORMED_GEOMETRY = ("k38", "k76", "kgeo")
# offsets inside the k14 part: per arm (left, right) position x, y, z and linear velocity
ARM_POSITIONS = ((0, 1, 2), (7, 8, 9))
ARM_VELOCITIES = ((3, 4, 5), (10, 11, 12))
# the settings that transform the k14 geometry (speed: its velocities)
K14_SETTINGS = ("rotation_deg", "speed", "arm_scale")

Standardize = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class CropColumns:
    """The roles of a crop's columns: where the k14 part starts (None: absent) and which columns
    hold category codes or one-hot categories (``c``, ``ci``)."""

    width: int
    k14: int | None = None
    categorical: tuple[int, ...] = ()
    # (part, first column) of every kinematic part (k14, k38, k76: their JIGSAWS columns)
    kinematic: tuple[tuple[str, int], ...] = ()

    def positions(self, arm: int) -> list[int]:
        """Columns of one arm's tool position x, y, z (0: left, 1: right)."""
        return self._k14_columns(ARM_POSITIONS[arm])

    def velocities(self, arm: int) -> list[int]:
        """Columns of one arm's linear velocity x, y, z."""
        return self._k14_columns(ARM_VELOCITIES[arm])

    @property
    def numeric(self) -> np.ndarray:
        """``[width]`` bool: the columns that are quantities (not categories)."""
        mask = np.ones(self.width, dtype=bool)
        mask[list(self.categorical)] = False
        return mask

    def _k14_columns(self, offsets: Sequence[int]) -> list[int]:
        if self.k14 is None:
            raise ConfigError("the features have no k14 part")
        return [self.k14 + i for i in offsets]


def refusal(settings: Mapping[str, Any], parts: Sequence[str]) -> str | None:
    """Why ``settings`` (of ``task.datamodule.augmentation``) cannot augment features of
    ``parts``, as one line; None if they can."""
    if settings.get("hand_inversion"):
        frame = [p for p in parts if p != GESTURE_PART]
        others = [p for p in frame if p not in KINEMATIC_PARTS]
        if others or not frame:
            return (
                f"task.datamodule.augmentation.hand_inversion={settings['hand_inversion']} "
                f"swaps and mirrors the arms' kinematic columns ({list(KINEMATIC_PARTS)}): "
                f"features {list(parts)} hold {others or 'none of them'}, which it cannot invert"
            )
    wanted = [k for k in K14_SETTINGS if settings.get(k)]
    if not wanted:
        return None
    named = ", ".join(f"task.datamodule.augmentation.{k}={settings[k]}" for k in wanted)
    if K14 not in parts:
        return f"{named} transforms the k14 tool motion: features {list(parts)} have no k14 part"
    clash = [p for p in parts if p in UNTRANSFORMED_GEOMETRY]
    if clash:
        return (
            f"{named} transforms the k14 part only: features {list(parts)} also hold {clash}, "
            "whose geometry it would leave as it was (use a group of k14 with c, ci or video "
            "parts, or set it to 0)"
        )
    return None


def inversion_columns(columns: CropColumns) -> tuple[np.ndarray, np.ndarray]:
    """``(source [width], sign [width])`` of hand inversion over a crop's columns: every column
    of a kinematic part taken from its mirrored column of the other hand in the same part
    (:func:`surgact.data.jigsaws_format.hand_inversion`), every other column kept."""
    source_of, sign_of = jigsaws_format.hand_inversion()
    source = np.arange(columns.width)
    sign = np.ones(columns.width)
    for part, start in columns.kinematic:
        local = {c: i for i, c in enumerate(KINEMATIC_PARTS[part])}
        for i, c in enumerate(KINEMATIC_PARTS[part]):
            source[start + i] = start + local[source_of[c]]
            sign[start + i] = sign_of[c]
    return source, sign


def invert_hands(x: np.ndarray, columns: CropColumns) -> np.ndarray:
    """``x [T, F]`` with the two hands swapped and mirrored (:func:`inversion_columns`); a new
    array of ``x``'s dtype. Applied twice, the crop as it was."""
    source, sign = inversion_columns(columns)
    return (x[:, source] * sign).astype(x.dtype)


def rotation_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """``[3, 3]`` rotation by ``angle`` radians about ``axis`` (any length > 0; Rodrigues)."""
    u = np.asarray(axis, dtype=np.float64)
    u = u / np.linalg.norm(u)
    k = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def rotate(x: np.ndarray, columns: CropColumns, matrix: np.ndarray) -> np.ndarray:
    """Both tools' positions (about their common mean over the crop) and linear velocities of
    ``x [T, F]`` rotated by ``matrix``; a new array of ``x``'s dtype."""
    out = x.astype(np.float64)
    positions = columns.positions(0) + columns.positions(1)
    velocities = columns.velocities(0) + columns.velocities(1)
    points = out[:, positions].reshape(len(x), 2, 3)
    centre = points.reshape(-1, 3).mean(axis=0)
    out[:, positions] = ((points - centre) @ matrix.T + centre).reshape(len(x), 6)
    out[:, velocities] = (out[:, velocities].reshape(len(x), 2, 3) @ matrix.T).reshape(len(x), 6)
    return out.astype(x.dtype)


def scale_arms(x: np.ndarray, columns: CropColumns, factors: Sequence[float]) -> np.ndarray:
    """Each arm's positions (about its mean over the crop) and linear velocities of ``x`` scaled
    by its factor (``factors``: left, right); a new array of ``x``'s dtype."""
    out = x.astype(np.float64)
    for arm, factor in enumerate(factors):
        p, v = columns.positions(arm), columns.velocities(arm)
        centre = out[:, p].mean(axis=0)
        out[:, p] = (out[:, p] - centre) * factor + centre
        out[:, v] *= factor
    return out.astype(x.dtype)


def resample(
    x: np.ndarray, labels: np.ndarray, columns: CropColumns, factor: float
) -> tuple[np.ndarray, np.ndarray]:
    """The crop played ``factor`` times as fast: frames at times ``0, f, 2f, ... <= T - 1``
    (``floor((T - 1) / f) + 1`` of them); numeric columns linearly interpolated, category columns
    and ``labels`` (``[T]`` or ``[T, V]``) from the nearest frame, k14 linear velocities (if
    present) multiplied by ``factor``. Factor 1 returns the crop as it is."""
    if factor == 1.0:
        return x, labels
    n = len(x)
    times = np.minimum(np.arange(int((n - 1) / factor) + 1) * factor, n - 1)
    before = np.floor(times).astype(np.int64)
    after = np.minimum(before + 1, n - 1)
    weight = (times - before)[:, None]
    nearest = np.minimum(np.floor(times + 0.5).astype(np.int64), n - 1)
    source = x.astype(np.float64)
    out = source[before] + weight * (source[after] - source[before])
    categorical = list(columns.categorical)
    out[:, categorical] = source[nearest][:, categorical]
    if columns.k14 is not None:
        velocities = columns.velocities(0) + columns.velocities(1)
        out[:, velocities] *= factor
    return out.astype(x.dtype), labels[nearest]


def _uniform(generator: torch.Generator | None, n: int = 1) -> np.ndarray:
    """``n`` draws uniform in [-1, 1) from ``generator`` (None: torch's default one)."""
    return (2.0 * torch.rand(n, generator=generator, dtype=torch.float64) - 1.0).numpy()


class CropAugmentation:
    """The augmentation of the training crops (``task.datamodule.augmentation``; see the module
    docstring): every setting 0 is off."""

    def __init__(
        self,
        rotation_deg: Annotated[float, Bounds(ge=0.0, le=180.0)],
        # speed 9: crops 10x longer or shorter; a larger factor only allocates
        speed: Annotated[float, Bounds(ge=0.0, le=9.0)],
        arm_scale: Annotated[float, Bounds(ge=0.0, lt=1.0)],
        noise: Annotated[float, Bounds(ge=0.0, le=100.0)],
        hand_inversion: Annotated[float, Bounds(ge=0.0, le=1.0)],
    ) -> None:
        """``rotation_deg``: the largest workspace rotation (degrees); ``speed``: factors in
        ``[1/(1+speed), 1+speed]``; ``arm_scale``: per-arm factors ``1 ± arm_scale``;
        ``noise``: standard deviations of Gaussian noise on the standardized numeric columns;
        ``hand_inversion``: the probability that a crop's hands are swapped and mirrored."""
        settings = {"rotation_deg": rotation_deg, "speed": speed, "arm_scale": arm_scale}
        for name, value in {**settings, "noise": noise}.items():
            if not value >= 0:
                raise ConfigError(f"task.datamodule.augmentation.{name}={value}: must be >= 0")
        if rotation_deg > 180 or arm_scale >= 1 or speed > 9 or noise > 100:
            raise ConfigError(
                f"task.datamodule.augmentation: rotation_deg={rotation_deg} (at most 180), "
                f"arm_scale={arm_scale} (below 1), speed={speed} (at most 9), noise={noise} "
                "(at most 100)"
            )
        self.rotation_deg = float(rotation_deg)
        self.speed = float(speed)
        self.arm_scale = float(arm_scale)
        self.noise = float(noise)
        if not 0 <= hand_inversion <= 1:
            raise ConfigError(
                f"task.datamodule.augmentation.hand_inversion={hand_inversion}: a probability "
                "in [0, 1]"
            )
        self.hand_inversion = float(hand_inversion)

    @property
    def active(self) -> bool:
        """Whether any setting is on."""
        active = self.rotation_deg or self.speed or self.arm_scale or self.noise
        return bool(active or self.hand_inversion)

    def settings(self) -> dict[str, float]:
        return {
            "rotation_deg": self.rotation_deg,
            "speed": self.speed,
            "arm_scale": self.arm_scale,
            "noise": self.noise,
            "hand_inversion": self.hand_inversion,
        }

    def check_parts(self, parts: Sequence[str]) -> None:
        """Raise a one-line :class:`ConfigError` if a setting cannot augment ``parts``."""
        problem = refusal(self.settings(), parts)
        if problem:
            raise ConfigError(problem)

    def raw(
        self,
        x: np.ndarray,
        labels: np.ndarray,
        columns: CropColumns,
        generator: torch.Generator | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Hand inversion, speed change, per-arm scaling and rotation of a raw crop ``x [T, F]``
        and its labels (the settings that are on, in that order)."""
        if self.hand_inversion:
            draw = float(torch.rand(1, generator=generator, dtype=torch.float64)[0])
            if draw < self.hand_inversion:
                x = invert_hands(x, columns)
        if self.speed:
            factor = math.exp(float(_uniform(generator)[0]) * math.log1p(self.speed))
            x, labels = resample(x, labels, columns, factor)
        if self.arm_scale:
            x = scale_arms(x, columns, 1.0 + self.arm_scale * _uniform(generator, 2))
        if self.rotation_deg:
            axis = torch.randn(3, generator=generator, dtype=torch.float64).numpy()
            angle = math.radians(self.rotation_deg * float(_uniform(generator)[0]))
            x = rotate(x, columns, rotation_matrix(axis, angle))
        return x, labels

    def add_noise(
        self, x: np.ndarray, columns: CropColumns, generator: torch.Generator | None = None
    ) -> np.ndarray:
        """``x`` (standardized) plus ``noise`` standard normal draws on the numeric columns."""
        if not self.noise:
            return x
        numeric = np.flatnonzero(columns.numeric)
        draws = torch.randn(len(x), len(numeric), generator=generator, dtype=torch.float64)
        out = x.copy()
        out[:, numeric] = (out[:, numeric] + self.noise * draws.numpy()).astype(x.dtype)
        return out

    def crop(
        self,
        x: np.ndarray,
        labels: np.ndarray,
        columns: CropColumns,
        standardize: Standardize,
        generator: torch.Generator | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """A raw training crop augmented: :meth:`raw`, then ``standardize`` (the fold's scaler,
        float32 out), then :meth:`add_noise`."""
        x, labels = self.raw(x, labels, columns, generator)
        return self.add_noise(standardize(x), columns, generator), labels

    def __repr__(self) -> str:
        inner = ", ".join(f"{k}={v}" for k, v in self.settings().items())
        return f"CropAugmentation({inner})"
