"""JIGSAWS: the kinematics column map, file parsers and the ``JigsawsSource`` trial source.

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

import hashlib
import re
import warnings
from collections.abc import Collection, Iterable
from pathlib import Path

import numpy as np

from surgact.data import compass
from surgact.data.cache import ArrayCache
from surgact.data.source import MODALITIES, VIDEO_MODALITIES
from surgact.data.trial import UNLABELED, Trial
from surgact.errors import ConfigError, DataError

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

GESTURES = frozenset(range(1, 16))  # G1..G15 exist in JIGSAWS overall
SKILLS = ("N", "I", "E")
_GESTURE = re.compile(r"^G(\d+)$")


def _read_bytes(path: Path, what: str) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise DataError(path, f"{what} file not found") from None
    except IsADirectoryError:
        raise DataError(path, f"expected a {what} file, found a folder") from None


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
    finite = np.isfinite(values)
    if not finite.all():
        row, col = np.argwhere(~finite)[0]
        raise DataError(
            path, f"line {row + 1}: non-finite value {values[row, col]} in column {col + 1}"
        )
    return values.astype(np.float32)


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
        if len(tokens) != 3 or not tokens[0].isdigit() or not tokens[1].isdigit():
            raise DataError(path, f"{where}: expected 'start end Gk', got {line.strip()!r}")
        start, end = int(tokens[0]), int(tokens[1])
        m = _GESTURE.match(tokens[2])
        if m is None or int(m[1]) not in allowed:
            raise DataError(
                path,
                f"{where}: unknown gesture label {tokens[2]!r} (allowed "
                f"{', '.join(f'G{g}' for g in sorted(allowed))})",
            )
        if start < 1:
            raise DataError(path, f"{where}: start frame {start} < 1 (frames are 1-based)")
        if end < start:
            raise DataError(path, f"{where}: end frame {end} < start frame {start}")
        if end > n_frames:
            raise DataError(
                path,
                f"{where}: transcript references frame {end} but the kinematics have only "
                f"{n_frames} frames",
            )
        if prev is not None and start <= prev[1]:
            kind = "unsorted" if start < prev[0] else "overlapping"
            raise DataError(
                path,
                f"{where}: {kind} segments: {start}-{end} starts before the previous segment "
                f"{prev[0]}-{prev[1]} ends",
            )
        labels[start - 1 : end] = int(m[1])
        prev = (start, end)
        n_segments += 1
    if n_segments == 0:
        raise DataError(path, "transcript has no segments")
    return labels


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


class JigsawsSource:
    """JIGSAWS trials of one task, with optional COMPASS context and video features.

    Args:
        root: folder containing ``<task>/`` (``kinematics/AllGestures``, ``transcriptions``,
            ``meta_file_<task>.txt``).
        task: JIGSAWS task name.
        compass_root: COMPASS root (containing ``Datasets/dV``); needed for ``context``.
        video: video modality -> feature folder (handed to ``surgact.data.video.attach_video``).
        video_tolerance: frames by which video features may differ in length from kinematics.
        cache_dir: folder caching the parsed kinematics as ``.npy`` (``surgact.data.cache``);
            None parses the text files every time. Results and fingerprints do not depend on it.

    The trial list comes from the transcriptions folder; a kinematics file without a transcript
    is ignored, a transcript without kinematics is skipped with a warning.
    """

    def __init__(
        self,
        root: str,
        task: str = "Suturing",
        compass_root: str | None = None,
        video: dict[str, str | None] | None = None,
        video_tolerance: int = 5,
        cache_dir: str | None = None,
    ) -> None:
        self.root = Path(root)
        self.task = task
        self.compass_root = None if compass_root is None else Path(compass_root)
        self.video = dict(video or {})
        self.video_tolerance = video_tolerance
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self._cache = None if cache_dir is None else ArrayCache(cache_dir, N_COLUMNS)
        self._name = re.compile(rf"^{re.escape(task)}_([A-Z])(\d{{3}})$")

    # -- layout ---------------------------------------------------------------------------
    @property
    def task_dir(self) -> Path:
        return self.root / self.task

    def kinematics_path(self, name: str) -> Path:
        return self.task_dir / "kinematics" / "AllGestures" / f"{name}.txt"

    def transcript_path(self, name: str) -> Path:
        return self.task_dir / "transcriptions" / f"{name}.txt"

    @property
    def meta_path(self) -> Path:
        return self.task_dir / f"meta_file_{self.task}.txt"

    def _check_modalities(self, modalities: Collection[str]) -> list[str]:
        mods = list(dict.fromkeys(modalities))
        unknown = [m for m in mods if m not in MODALITIES]
        if unknown:
            raise ConfigError(f"unknown modality {unknown[0]!r}; known: {', '.join(MODALITIES)}")
        if "context" in mods:
            if self.compass_root is None:
                raise ConfigError(
                    "feature c needs data.compass_root (the COMPASS folder containing "
                    "Datasets/dV); it is not set"
                )
            cdir = compass.context_dir(self.compass_root, self.task)
            if not cdir.is_dir():
                raise DataError(cdir, "COMPASS context folder not found (check data.compass_root)")
        for m in mods:
            if m in VIDEO_MODALITIES and not self.video.get(m):
                raise ConfigError(
                    f"feature {m} needs data.video.{m} (a folder of per-trial {m} features); "
                    "no video features ship with the JIGSAWS kinematics"
                )
        return mods

    def trial_names(self) -> list[str]:
        """Names of the usable trials (transcript and kinematics present), sorted."""
        if not self.root.is_dir():
            raise DataError(self.root, "JIGSAWS data root not found")
        if not self.task_dir.is_dir():
            raise DataError(self.task_dir, f"task folder {self.task!r} not found in the data root")
        tdir = self.task_dir / "transcriptions"
        if not tdir.is_dir():
            raise DataError(tdir, "transcriptions folder not found")
        names: list[str] = []
        for path in sorted(tdir.glob("*.txt")):
            if self._name.match(path.stem) is None:
                warnings.warn(f"{path}: not a {self.task} trial name, ignored", stacklevel=2)
                continue
            if not self.kinematics_path(path.stem).is_file():
                warnings.warn(
                    f"{path.stem}: transcript present but kinematics file "
                    f"{self.kinematics_path(path.stem)} missing; trial skipped",
                    stacklevel=2,
                )
                continue
            names.append(path.stem)
        if not names:
            raise DataError(tdir, "no usable trial (transcript + kinematics) found")
        return names

    # -- TrialSource ----------------------------------------------------------------------
    def needs_fold(self, modalities: Collection[str]) -> bool:
        """True when a requested modality is stored per LOUO fold (V_Seg PCA ``fold_<U>/``)."""
        if "vseg" not in modalities or not self.video.get("vseg"):
            return False
        from surgact.data.video import vseg_folds

        return bool(vseg_folds(Path(str(self.video["vseg"]))))

    def load(self, modalities: Collection[str], fold: str | None = None) -> list[Trial]:
        """Load and validate every usable trial with the requested modalities, sorted by name.

        ``fold`` picks the per-fold V_Seg projection (fit without that test user) when the
        V_Seg root holds ``fold_<U>`` folders.
        """
        mods = self._check_modalities(modalities)
        names = self.trial_names()
        meta = read_meta(self.meta_path) if self.meta_path.is_file() else {}
        trials: list[Trial] = []
        for name in names:
            kin_path, tr_path = self.kinematics_path(name), self.transcript_path(name)
            kin = (read_kinematics(kin_path) if self._cache is None
                   else self._cache.load(kin_path, read_kinematics))  # fmt: skip
            trial = Trial(
                name=name,
                user=self._name.match(name).group(1),  # type: ignore[union-attr]
                kinematics=kin,
                gestures=read_transcript(tr_path, kin.shape[0]),
                skill=meta[name][0] if name in meta else None,
                sources={"kinematics": str(kin_path), "gestures": str(tr_path)},
            )
            if name in meta:
                trial.sources["meta"] = str(self.meta_path)
            if "context" in mods:
                assert self.compass_root is not None
                cpath = compass.context_path(self.compass_root, self.task, name)
                if not cpath.is_file():
                    raise DataError(cpath, f"context file for trial {name} not found")
                trial.context = compass.read_context(cpath, trial.n_frames)
                trial.sources["context"] = str(cpath)
            trials.append(trial)
        for m in mods:
            if m in VIDEO_MODALITIES:
                from surgact.data.video import attach_video

                attach_video(
                    trials,
                    m,
                    self.video[m],
                    tolerance=self.video_tolerance,
                    fold=fold if m == "vseg" else None,
                )
        return trials

    def input_files(self, modalities: Collection[str]) -> list[Path]:
        """Every input file the requested modalities read (video features excluded)."""
        mods = self._check_modalities(modalities)
        files: list[Path] = []
        for name in self.trial_names():
            files += [self.kinematics_path(name), self.transcript_path(name)]
            if "context" in mods:
                assert self.compass_root is not None
                files.append(compass.context_path(self.compass_root, self.task, name))
        if self.meta_path.is_file():
            files.append(self.meta_path)
        return files

    def fingerprint(self, modalities: Collection[str]) -> str:
        """sha256 over the names and bytes of every input file, in sorted order.

        Names are taken relative to their data root (``jigsaws:``, ``compass:``, ``<video>:``
        prefixes) so the digest does not depend on where the data lives.
        """
        mods = self._check_modalities(modalities)
        entries: list[tuple[str, Path]] = []
        for path in self.input_files(mods):
            if path.is_relative_to(self.root):
                entries.append((f"jigsaws:{path.relative_to(self.root).as_posix()}", path))
            else:
                assert self.compass_root is not None
                entries.append((f"compass:{path.relative_to(self.compass_root).as_posix()}", path))
        video_mods = [m for m in mods if m in VIDEO_MODALITIES]
        if video_mods:
            from surgact.data.video import video_files, vseg_folds

            names = self.trial_names()
            for m in video_mods:
                vroot = Path(str(self.video[m]))
                folds: list[str | None] = [*vseg_folds(vroot)] if m == "vseg" else []
                for fold in folds or [None]:
                    for name, path in video_files(m, vroot, names, fold=fold).items():
                        if path is None:
                            raise DataError(vroot, f"no {m} feature file for trial {name}")
                        entries.append((f"{m}:{path.relative_to(vroot).as_posix()}", path))
        digest = hashlib.sha256()
        for rel, path in sorted(entries):
            try:
                size = path.stat().st_size
            except FileNotFoundError:
                raise DataError(path, "input file not found") from None
            digest.update(f"{rel}\0{size}\0".encode())
            with path.open("rb") as fh:
                while chunk := fh.read(1 << 20):
                    digest.update(chunk)
        if video_mods:
            digest.update(f"video_tolerance={self.video_tolerance}\0".encode())
        return digest.hexdigest()
