"""Released video-feature formats (V_Spatial ``.mat``, V_Res ``.npy``, V_Seg ``.csv``), alignment.

Each modality has one explicit on-disk format and frame rate (``FORMATS``); nothing is guessed
from the data. Rows are time in every format.

``vspatial``
    Spatial CNN features of Lea et al. (2016), one MATLAB ``.mat`` file per trial holding the
    ``[T, 128]`` matrix in variable ``A`` at 10 Hz. The release is organised in split folders
    (``<root>/Split_1/...``); the root is searched recursively for a file whose stem is
    ``<Task>_<U><NNN>_capture1`` or ``..._capture2`` (capture1 preferred). Each split's CNN was
    trained without that split's test user, so when a trial's copies differ between split
    folders the features of a LOUO fold must come from the split that held out its test user:
    ``JigsawsSource(vspatial_splits={user: split folder})`` (``data.vspatial_splits``) gives
    that map, and differing copies without it are refused (a copy from another split would come
    from a CNN trained on the test user). Identical copies are read from the first path.
``vres``
    ResNet50 features, ``<root>/<Task>_<U><NNN>_Left.npy`` or ``..._Right.npy``, ``[T, 2048]`` at
    30 Hz (one row per video frame). The preferred camera is tried first, then the other one.
``vseg``
    PCA components of segmentation masks, ``<root>/<Task>_<U><NNN>.csv`` at 10 Hz: one row per
    frame, one column per component, comma separated, no index column. The header row is
    optional: the first row is a header iff one of its fields does not parse as a number.
    Per-fold projections written by ``surgact.extract.seg_pca`` live in ``<root>/fold_<U>/``;
    for such a root ``fold=<U>`` (the held-out user) must be given, so that the PCA used was fit
    without that user.

10 Hz features are brought to the kinematics rate (30 Hz) by holding each row for 3 frames.
The video and kinematics of a JIGSAWS trial differ by a few frames: ``attach_video`` truncates
every array of the trial to the shorter length when they differ by at most ``tolerance`` frames
(setting ``data.video_tolerance``) and refuses beyond it.
"""

from __future__ import annotations

import csv
import hashlib
import logging
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from surgact.data.trial import FPS, Trial
from surgact.errors import ConfigError, DataError
from surgact.utils.files import check_regular, read_regular

logger = logging.getLogger(__name__)

TOLERANCE_SETTING = "data.video_tolerance"
CAMERAS = ("Left", "Right")


@dataclass(frozen=True)
class VideoFormat:
    """The released on-disk format of one video modality."""

    modality: str
    width: int  # feature columns
    fps: int  # rows per second as stored
    suffix: str  # file extension
    description: str

    @property
    def repeat(self) -> int:
        """How many kinematic frames each stored row is held for."""
        return FPS // self.fps


FORMATS: dict[str, VideoFormat] = {
    "vspatial": VideoFormat("vspatial", 128, 10, ".mat", "Spatial CNN (Lea et al.), .mat var A"),
    "vres": VideoFormat("vres", 2048, 30, ".npy", "ResNet50 per video frame, .npy"),
    "vseg": VideoFormat("vseg", 128, 10, ".csv", "PCA of segmentation masks, .csv"),
}
for _fmt in FORMATS.values():
    assert FPS % _fmt.fps == 0, _fmt


def _format(modality: str) -> VideoFormat:
    try:
        return FORMATS[modality]
    except KeyError:
        raise ConfigError(
            f"unknown video modality {modality!r}; expected one of {sorted(FORMATS)}"
        ) from None


def candidate_names(modality: str, trial_name: str, *, camera: str = "Left") -> list[str]:
    """File names looked for, in order of preference, for one trial."""
    fmt = _format(modality)
    if modality == "vspatial":
        return [f"{trial_name}_capture1{fmt.suffix}", f"{trial_name}_capture2{fmt.suffix}"]
    if modality == "vres":
        if camera not in CAMERAS:
            raise ConfigError(f"camera must be one of {CAMERAS}, got {camera!r}")
        other = CAMERAS[1 - CAMERAS.index(camera)]
        return [f"{trial_name}_{camera}{fmt.suffix}", f"{trial_name}_{other}{fmt.suffix}"]
    return [f"{trial_name}{fmt.suffix}"]


def vseg_folds(root: str | Path) -> list[str]:
    """Users ``U`` for which ``<root>/fold_<U>/`` exists (empty for a plain V_Seg root)."""
    root = Path(root)
    if not root.is_dir():
        return []
    return sorted(p.name[5:] for p in root.iterdir() if p.is_dir() and p.name.startswith("fold_"))


def _feature_dir(modality: str, root: Path, fold: str | None) -> Path:
    """The folder holding the files (for vseg, the fold's subfolder when the root has them)."""
    if not root.is_dir():
        raise DataError(root, f"{modality} feature root does not exist or is not a folder")
    if modality != "vseg":
        return root
    folds = vseg_folds(root)
    if not folds:
        return root
    if fold is None:
        raise ConfigError(
            f"{root} holds per-fold V_Seg projections (fold_{folds[0]}, ...); the held-out user "
            "of the fold must be given (attach_video(..., fold=<user>))"
        )
    sub = root / f"fold_{fold}"
    if not sub.is_dir():
        raise DataError(sub, f"no V_Seg projection for fold {fold!r}; folds present: {folds}")
    return sub


def _index_recursive(root: Path, suffix: str) -> dict[str, list[Path]]:
    index: dict[str, list[Path]] = {}
    for path in sorted(root.rglob(f"*{suffix}")):
        if path.is_file():
            index.setdefault(path.name, []).append(path)
    return index


def _digest(path: Path) -> str:
    return hashlib.sha256(read_regular(path, "video feature")).hexdigest()


def _resolve(
    modality: str, root: Path, trial_names: Iterable[str], *, camera: str, fold: str | None
) -> dict[str, Path | None]:
    fmt = _format(modality)
    folder = _feature_dir(modality, root, fold)
    index = _index_recursive(folder, fmt.suffix) if modality == "vspatial" else None
    found: dict[str, Path | None] = {}
    for name in trial_names:
        found[name] = None
        for fname in candidate_names(modality, name, camera=camera):
            if index is not None:
                paths = index.get(fname, [])
                if len(paths) > 1 and len({_digest(p) for p in paths}) > 1:
                    where = ", ".join(p.parent.relative_to(folder).as_posix() for p in paths)
                    raise ConfigError(
                        f"{folder}: {len(paths)} differing copies of {fname} ({where}): features "
                        "of different split CNNs, each trained without one user. Give the split "
                        "of each fold's test user, data.vspatial_splits={B: Split_1, ...} (the "
                        "release's split lists name each split's test trials)"
                    )
                path = paths[0] if paths else None
            else:
                path = folder / fname if (folder / fname).is_file() else None
            if path is not None:
                found[name] = path
                break
    return found


def video_files(
    modality: str,
    root: str | Path,
    trial_names: Iterable[str],
    *,
    camera: str = "Left",
    fold: str | None = None,
) -> dict[str, Path | None]:
    """Resolve each trial's feature file (``None`` where missing), without reading any."""
    return _resolve(modality, Path(root), trial_names, camera=camera, fold=fold)


def _read_mat(path: Path) -> np.ndarray:
    check_regular(path, "video feature")  # a FIFO or device is refused, never opened
    try:
        from scipy.io import loadmat
    except ImportError as err:  # pragma: no cover - scipy is part of the video extra
        raise ConfigError("reading .mat files needs scipy (pip install surgact[video])") from err
    try:
        content = loadmat(str(path))
    except NotImplementedError as err:
        raise DataError(path, f"unreadable .mat (MATLAB v7.3/HDF5 unsupported): {err}") from err
    except Exception as err:  # any parser failure is a data problem
        raise DataError(path, f"unreadable .mat file: {err}") from err
    if "A" not in content:
        names = sorted(k for k in content if not k.startswith("__"))
        raise DataError(path, f"no variable 'A' in .mat file (variables: {names})")
    return np.asarray(content["A"])


def _read_npy(path: Path) -> np.ndarray:
    check_regular(path, "video feature")  # a FIFO or device is refused, never opened
    try:
        return np.load(path, allow_pickle=False)
    except Exception as err:
        raise DataError(path, f"unreadable .npy file: {err}") from err


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read_csv(path: Path) -> np.ndarray:
    check_regular(path, "video feature")  # a FIFO or device is refused, never opened
    try:
        with path.open(newline="") as handle:
            rows = [row for row in csv.reader(handle) if row]
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise DataError(path, f"unreadable .csv file: {err}") from err
    if rows and not all(_is_number(field) for field in rows[0]):
        rows = rows[1:]  # header row
    if not rows:
        raise DataError(path, "no data rows")
    widths = {len(row) for row in rows}
    if len(widths) != 1:
        raise DataError(path, f"rows have different numbers of columns: {sorted(widths)}")
    try:
        return np.asarray(rows, dtype=np.float64)
    except ValueError as err:
        raise DataError(path, f"non-numeric value: {err}") from err


_READERS = {".mat": _read_mat, ".npy": _read_npy, ".csv": _read_csv}


def read_video_features(
    modality: str, path: str | Path, *, upsample: bool = True, width: int | None = None
) -> np.ndarray:
    """Read one feature file, check it, and (by default) hold rows to 30 Hz; ``[T, D]`` float32.

    ``width`` overrides the released width of ``FORMATS`` (e.g. V_Seg with other than 128 PCs).
    """
    fmt = _format(modality)
    path = Path(path)
    width = fmt.width if width is None else width
    array = _READERS[fmt.suffix](path)
    if array.ndim != 2 or array.shape[1] != width:
        raise DataError(
            path,
            f"{modality} features must be [T, {width}] (rows = time at {fmt.fps} Hz), "
            f"got shape {list(array.shape)}",
        )
    if array.shape[0] == 0:
        raise DataError(path, "no rows")
    if not np.issubdtype(array.dtype, np.number):
        raise DataError(path, f"non-numeric dtype {array.dtype}")
    bad = ~np.isfinite(array)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        raise DataError(path, f"{int(bad.sum())} NaN/inf value(s), first in row {row}")
    array = array.astype(np.float32, copy=False)
    if upsample and fmt.repeat > 1:
        array = np.repeat(array, fmt.repeat, axis=0)
    return array


def _missing_message(modality: str, missing: list[str], *, camera: str, fmt: VideoFormat) -> str:
    shown = [
        f"{name} (looked for {', '.join(candidate_names(modality, name, camera=camera))})"
        for name in missing
    ]
    where = "recursively" if modality == "vspatial" else "directly"
    return (
        f"{len(missing)} trial(s) have no {modality} file ({fmt.description}; searched {where}): "
        + "; ".join(shown)
    )


def _truncate(trial: Trial, n: int) -> None:
    trial.kinematics = trial.kinematics[:n]
    trial.gestures = trial.gestures[:n]
    if trial.context is not None:
        trial.context = trial.context[:n]
    for key in list(trial.video):
        trial.video[key] = trial.video[key][:n]


def attach_video(
    trials: list[Trial],
    modality: str,
    root: str | Path,
    *,
    tolerance: int = 5,
    camera: str = "Left",
    fold: str | None = None,
    width: int | None = None,
) -> None:
    """Load ``modality`` for every trial, align it to the kinematics, store it on the trial.

    All files are resolved first; if any are missing one ``DataError`` names the root and every
    missing trial. Every file is then read and checked before any trial is changed. Where video
    and kinematics lengths (after the 30 Hz hold) differ by at most ``tolerance`` frames, or the
    video is shorter but still covers every labelled frame (``Trial.used_frames``), all of the
    trial's arrays are truncated to the shorter one with a warning; otherwise the load fails.

    Args:
        trials: trials with kinematics loaded; modified in place (``video[modality]``,
            ``sources[modality]``, and possibly shorter arrays).
        modality: ``vspatial``, ``vres`` or ``vseg``.
        root: the modality's feature folder.
        tolerance: most frames by which video and kinematics may differ (``data.video_tolerance``).
        camera: ``Left`` or ``Right``, the preferred V_Res camera (the other is the fallback).
        fold: held-out user of the current LOUO fold; required for a V_Seg root with
            ``fold_<U>`` subfolders, ignored otherwise.
        width: expected feature columns when not the released width (``FORMATS``), e.g. V_Seg
            projected to another number of components.
    """
    if isinstance(tolerance, bool) or not isinstance(tolerance, int) or tolerance < 0:
        raise ConfigError(f"{TOLERANCE_SETTING} must be an integer >= 0, got {tolerance!r}")
    fmt = _format(modality)
    root = Path(root)
    files = _resolve(modality, root, [t.name for t in trials], camera=camera, fold=fold)
    missing = [name for name, path in files.items() if path is None]
    if missing:
        raise DataError(root, _missing_message(modality, missing, camera=camera, fmt=fmt))

    loaded: list[tuple[Trial, Path, np.ndarray, int]] = []
    for trial in trials:
        path = files[trial.name]
        assert path is not None
        array = read_video_features(modality, path, width=width)
        n_kin, n_vid = trial.n_frames, int(array.shape[0])
        # shorter video that still covers every labelled frame: only an unused tail is cut
        covers_used = trial.used_frames <= n_vid < n_kin
        if abs(n_kin - n_vid) > tolerance and not covers_used:
            raise DataError(
                path,
                f"{modality} has {n_vid} frames at 30 Hz ({n_vid // fmt.repeat} rows at "
                f"{fmt.fps} Hz) but the kinematics of {trial.name} have {n_kin}: they differ by "
                f"{abs(n_kin - n_vid)} > {TOLERANCE_SETTING}={tolerance}",
            )
        loaded.append((trial, path, array, min(n_kin, n_vid)))

    for trial, path, array, n in loaded:
        if n != trial.n_frames or n != array.shape[0]:
            logger.warning(
                "%s: %s has %d frames, kinematics %d; truncating all arrays of the trial to %d "
                "(within %s=%d, or past the last labelled frame)",
                trial.name,
                path,
                array.shape[0],
                trial.n_frames,
                n,
                TOLERANCE_SETTING,
                tolerance,
            )
        trial.video.pop(modality, None)
        _truncate(trial, n)
        trial.video[modality] = np.ascontiguousarray(array[:n])
        trial.sources[modality] = str(path)
