"""A pushed frame's feature vector, from the dict forms the streaming API accepts.

``{"features": vector}``: the vector itself. ``{"k14": ..., "c": ...}``: one entry per frame
part, each copied at its offset. ``{"kinematics": row, ...}``: the 76 raw kinematic columns plus
an entry for each non-kinematic part; the kinematic parts are computed: ``k14`` / ``k38`` /
``k76`` by column selection, ``kgeo`` frame by frame from the frames since ``reset()``
(:class:`~surgact.data.kinematic_geometry.GeometryStream`, equal bit for bit to the offline
features), the tool-tip positions taken from the raw columns. Part offsets are found on the
first frame; nothing is allocated per frame after it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from surgact.data import jigsaws_format
from surgact.data.features import GEOMETRY_PART, KINEMATIC_PARTS, KINEMATIC_WIDTHS
from surgact.data.kinematic_geometry import GeometryStream
from surgact.errors import ConfigError


class FrameInputs:
    """Fills feature rows of ``parts`` (a run's frame parts, ``in_dim`` values in all)."""

    def __init__(self, parts: Sequence[str], in_dim: int) -> None:
        self.parts, self.in_dim = list(parts), int(in_dim)
        self._offsets: dict[bool, list[tuple[str, int, int]]] = {}  # raw kinematics or not
        self._columns = {p: np.asarray(c, dtype=np.int64) for p, c in KINEMATIC_PARTS.items()}
        self._tooltips = np.asarray(jigsaws_format.TOOLTIP_POSITIONS, dtype=np.int64)
        self._positions = np.zeros(len(self._tooltips), dtype=np.float32)
        self._geometry = GeometryStream() if GEOMETRY_PART in self.parts else None

    def reset(self) -> None:
        """A new recording: the geometry's history starts again."""
        if self._geometry is not None:
            self._geometry.reset()

    def fill(self, row: np.ndarray, frame: Mapping[str, np.ndarray]) -> np.ndarray | None:
        """Write the frame's feature vector into ``row`` (float32 ``[in_dim]``); return the 6
        tool-tip positions: ``frame["positions"]``, else those of the raw columns, else None."""
        if "features" in frame:
            row[:] = frame["features"]
            return frame.get("positions")
        raw = "kinematics" in frame
        if raw not in self._offsets:
            self._offsets[raw] = self._part_offsets(frame, raw)
        if not raw:
            for part, a, b in self._offsets[raw]:
                row[a:b] = frame[part]
            return frame.get("positions")
        kinematics = np.asarray(frame["kinematics"], dtype=np.float32)
        if kinematics.shape != (jigsaws_format.N_COLUMNS,):
            raise ConfigError(
                f"frame 'kinematics' holds shape {kinematics.shape}, not the "
                f"{jigsaws_format.N_COLUMNS} raw columns"
            )
        for part, a, b in self._offsets[raw]:
            if part == GEOMETRY_PART:
                assert self._geometry is not None
                self._geometry.push(kinematics, row[a:b])
            elif part in KINEMATIC_PARTS:
                np.take(kinematics, self._columns[part], out=row[a:b])
            else:
                row[a:b] = frame[part]
        if "positions" in frame:
            return frame["positions"]
        return np.take(kinematics, self._tooltips, out=self._positions)

    def _part_offsets(
        self, frame: Mapping[str, np.ndarray], raw: bool
    ) -> list[tuple[str, int, int]]:
        computed = KINEMATIC_WIDTHS if raw else {}
        missing = [p for p in self.parts if p not in computed and p not in frame]
        if missing:
            raise ConfigError(f"frame has no {missing} entry (parts {self.parts})")
        widths = [computed.get(p) or np.asarray(frame[p]).size for p in self.parts]
        ends = np.cumsum(widths).tolist()
        if ends[-1] != self.in_dim:
            raise ConfigError(f"frame parts hold {ends[-1]} values, not {self.in_dim}")
        return list(zip(self.parts, [0, *ends[:-1]], ends, strict=True))
