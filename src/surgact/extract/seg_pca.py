"""V_Seg extractor: segmentation masks -> shrink by 10 -> PCA, fit per LOUO fold on training users.

Input: a folder with one entry per trial named ``<Task>_<U><NNN>``: either ``<trial>.npy``, an
array ``[T, H, W]`` (label or binary masks) or ``[T, H, W, C]`` (e.g. colour-coded masks), or a
``<trial>/`` folder of PNG frames (sorted by name; needs Pillow). Frames are taken at the masks'
own frame rate; the released V_Seg features and the loader (``surgact.data.video``) are 10 Hz.

Shrinking: each frame is divided into ``shrink x shrink`` pixel blocks and every block is replaced
by its mean (block averaging, like area interpolation); rows/columns that do not fill a whole
block at the bottom/right edge are dropped. The shrunk frame is flattened to one vector.

Leakage: the paper's public code fits a single PCA on every trial, test user included. Here, for
each held-out user ``U`` a PCA is fit on the frames of the *other* users only, and every trial
(training users and ``U``) is projected with it. Output, in the V_Seg CSV format read by
``surgact.data.video``::

    <out>/fold_<U>/<trial>.csv    header pc1..pcN, one row per mask frame, no index column
    <out>/fold_<U>/pca.json       settings, training users, explained variance

so the V_Seg root of fold ``U`` is ``<out>/fold_<U>``; ``attach_video(..., "vseg", <out>,
fold=U)`` selects it.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from sklearn.decomposition import PCA

from surgact.data.trial import TRIAL_NAME
from surgact.errors import ConfigError, DataError
from surgact.utils.files import write_once

TRIAL_RE = TRIAL_NAME  # <Task>_<U><NNN>, ASCII only


def trial_user(name: str) -> str:
    """The user letter of a trial named ``<Task>_<U><NNN>``."""
    match = TRIAL_RE.match(name)
    if match is None:
        raise ConfigError(f"trial name {name!r} does not follow <Task>_<U><NNN>")
    return match.group("user")


def shrink_frames(masks: np.ndarray, shrink: int = 10) -> np.ndarray:
    """Block-average ``[T, H, W(, C)]`` masks by ``shrink`` and flatten: ``[T, D]`` float32."""
    if shrink < 1:
        raise ConfigError(f"shrink must be >= 1, got {shrink}")
    if masks.ndim not in (3, 4):
        raise ValueError(f"masks must be [T, H, W] or [T, H, W, C], got shape {list(masks.shape)}")
    t, h, w = masks.shape[:3]
    hh, ww = h // shrink, w // shrink
    if hh == 0 or ww == 0:
        raise ValueError(f"frames of {h}x{w} are smaller than the shrink factor {shrink}")
    x = np.asarray(masks[:, : hh * shrink, : ww * shrink], dtype=np.float32)
    x = x.reshape(t, hh, shrink, ww, shrink, *masks.shape[3:]).mean(axis=(2, 4))
    return x.reshape(t, -1)


def _stack(frames: Sequence[np.ndarray]) -> np.ndarray:
    widths = {f.shape[1] for f in frames}
    if len(widths) != 1:
        raise ValueError(f"masks of different sizes after shrinking: {sorted(widths)} features")
    return np.concatenate(list(frames), axis=0)


def _fit_features(frames: Sequence[np.ndarray], n_components: int, seed: int) -> PCA:
    if not frames:
        raise ConfigError("the PCA needs at least one training trial")
    x = _stack(frames)
    limit = min(x.shape)
    if not 1 <= n_components <= limit:
        raise ConfigError(
            f"n_components={n_components} must be in 1..{limit} "
            f"({x.shape[0]} training frames of {x.shape[1]} features)"
        )
    pca = PCA(n_components=n_components, random_state=seed)
    pca.fit(x)
    return pca


def fit_seg_pca(
    train_masks: list[np.ndarray], n_components: int = 128, shrink: int = 10, seed: int = 0
) -> PCA:
    """Fit PCA on the shrunk frames of the given (training users') mask arrays."""
    return _fit_features([shrink_frames(m, shrink) for m in train_masks], n_components, seed)


def project_masks(pca: PCA, masks: np.ndarray, shrink: int = 10) -> np.ndarray:
    """Project one trial's masks with a fitted PCA: ``[T, n_components]`` float32."""
    x = shrink_frames(masks, shrink)
    if x.shape[1] != pca.n_features_in_:
        raise ValueError(
            f"masks give {x.shape[1]} features after shrinking; the PCA was fit on "
            f"{pca.n_features_in_}"
        )
    return pca.transform(x).astype(np.float32)


def fit_fold(
    masks: Mapping[str, np.ndarray],
    held_out: str,
    *,
    n_components: int = 128,
    shrink: int = 10,
    seed: int = 0,
) -> PCA:
    """Fit the PCA of the fold holding out ``held_out`` (its trials are never seen)."""
    train = [m for name, m in sorted(masks.items()) if trial_user(name) != held_out]
    return fit_seg_pca(train, n_components=n_components, shrink=shrink, seed=seed)


def load_shrunk(path: Path, shrink: int = 10, chunk: int = 256) -> np.ndarray:
    """Read one trial's masks and shrink them chunk by chunk (full-size masks never all in RAM)."""
    if path.is_dir():
        return shrink_frames(load_masks(path), shrink)
    try:
        masks = np.load(path, mmap_mode="r", allow_pickle=False)
    except Exception as err:  # any reader failure is a data problem
        raise DataError(path, f"unreadable .npy masks: {err}") from err
    if masks.ndim not in (3, 4) or masks.shape[0] == 0:
        raise DataError(path, f"masks must be [T, H, W] or [T, H, W, C], got {list(masks.shape)}")
    try:
        parts = [shrink_frames(masks[i : i + chunk], shrink) for i in range(0, len(masks), chunk)]
    except ValueError as err:
        raise DataError(path, str(err)) from err
    return np.concatenate(parts, axis=0)


def load_masks(path: Path) -> np.ndarray:
    """Read one trial's masks: ``<trial>.npy`` or a folder of PNG frames."""
    if path.is_dir():
        try:
            from PIL import Image
        except ImportError as err:
            raise ConfigError(f"{path}: PNG mask folders need Pillow (pip install pillow)") from err
        pngs = sorted(path.glob("*.png"))
        if not pngs:
            raise DataError(path, "mask folder holds no .png frames")
        frames = []
        for png in pngs:
            try:
                with Image.open(png) as image:
                    frames.append(np.asarray(image))
            except OSError as err:
                raise DataError(png, f"unreadable PNG: {err}") from err
        if len({f.shape for f in frames}) != 1:
            raise DataError(path, "PNG frames have different sizes")
        return np.stack(frames)
    try:
        masks = np.load(path, allow_pickle=False)
    except Exception as err:  # any reader failure is a data problem
        raise DataError(path, f"unreadable .npy masks: {err}") from err
    if masks.ndim not in (3, 4) or masks.shape[0] == 0:
        raise DataError(path, f"masks must be [T, H, W] or [T, H, W, C], got {list(masks.shape)}")
    return masks


def find_mask_trials(masks_dir: Path) -> dict[str, Path]:
    """Trial name -> its ``.npy`` file or PNG folder, for entries named ``<Task>_<U><NNN>``."""
    if not masks_dir.is_dir():
        raise DataError(masks_dir, "masks folder does not exist")
    found: dict[str, Path] = {}
    for entry in sorted(masks_dir.iterdir()):
        name = entry.stem if entry.suffix == ".npy" else entry.name
        if not TRIAL_RE.match(name) or not (entry.is_dir() or entry.suffix == ".npy"):
            continue
        if name in found:
            raise DataError(entry, f"trial {name} given twice ({found[name].name})")
        found[name] = entry
    if not found:
        raise DataError(masks_dir, "no <Task>_<U><NNN>.npy files or PNG folders found")
    return found


def write_vseg_csv(path: Path, features: np.ndarray) -> None:
    """Write ``[T, N]`` components in the V_Seg CSV format (header ``pc1..pcN``)."""
    header = ",".join(f"pc{i + 1}" for i in range(features.shape[1]))
    body = "\n".join(",".join(f"{v:.8g}" for v in row) for row in features)
    write_once(path, header + "\n" + body + "\n")


def extract_seg_pca(
    masks_dir: Path,
    out_dir: Path,
    *,
    users: Sequence[str] | None = None,
    n_components: int = 128,
    shrink: int = 10,
    seed: int = 0,
    fps: float = 10.0,
) -> dict[str, Path]:
    """Write per-fold V_Seg CSVs for every held-out user; returns user -> fold folder."""
    paths = find_mask_trials(masks_dir)
    present = sorted({trial_user(n) for n in paths})
    folds = sorted(set(users)) if users else present
    unknown = [u for u in folds if u not in present]
    if unknown:
        raise ConfigError(f"users {unknown} have no masks in {masks_dir} (present: {present})")
    if len(present) < 2:
        raise ConfigError(f"LOUO needs masks of at least 2 users, found {present}")
    done = [out_dir / f"fold_{u}" for u in folds if os.path.lexists(out_dir / f"fold_{u}")]
    if done:  # outputs are written once
        raise ConfigError(f"{done[0]}: exists already; extract into another folder")
    frames = {name: load_shrunk(path, shrink) for name, path in paths.items()}
    written: dict[str, Path] = {}
    for user in folds:
        train = [x for name, x in sorted(frames.items()) if trial_user(name) != user]
        pca = _fit_features(train, n_components, seed)
        fold_dir = out_dir / f"fold_{user}"
        fold_dir.mkdir(parents=True, exist_ok=True)
        for name, x in frames.items():
            write_vseg_csv(fold_dir / f"{name}.csv", pca.transform(x).astype(np.float32))
        meta = {
            "extractor": "seg_pca",
            "held_out": user,
            "train_users": [u for u in present if u != user],
            "trials": sorted(frames),
            "n_components": n_components,
            "shrink": shrink,
            "shrink_mode": "block-average",
            "seed": seed,
            "fps": fps,
            "explained_variance_ratio": float(pca.explained_variance_ratio_.sum()),
        }
        write_once(fold_dir / "pca.json", json.dumps(meta, indent=2) + "\n")
        written[user] = fold_dir
        print(f"[seg-pca] fold {user}: {len(frames)} trials -> {fold_dir}", flush=True)
    return written


def build_parser(prog: str = "surgact extract seg-pca") -> argparse.ArgumentParser:
    """Command-line options of the V_Seg extractor."""
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    parser.add_argument("masks", type=Path, help="folder of <trial>.npy masks or PNG folders")
    parser.add_argument("--out", type=Path, required=True, help="output folder (fold_<U>/...)")
    parser.add_argument("--users", nargs="+", help="held-out users (default: all in the masks)")
    parser.add_argument("--n-components", type=int, default=128)
    parser.add_argument("--shrink", type=int, default=10, help="block size for averaging")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--fps", type=float, default=10.0, help="frame rate of the masks (recorded in pca.json)"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry: ``surgact extract seg-pca MASKS --out OUT [...]``."""
    args = build_parser().parse_args(argv)
    extract_seg_pca(
        args.masks,
        args.out,
        users=args.users,
        n_components=args.n_components,
        shrink=args.shrink,
        seed=args.seed,
        fps=args.fps,
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
