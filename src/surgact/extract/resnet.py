"""V_Res extractor: ResNet50 (torchvision) features of every video frame, 2048-d, at the video rate.

Weights come only from a local file (``--weights``, a torchvision ``resnet50`` state dict, e.g. the
ImageNet checkpoint the user downloaded themselves); nothing is ever downloaded.
``--random-weights`` uses a seeded random initialisation, for tests only.

Frames are decoded with PyAV, converted to RGB, resized as whole frames to ``image_size`` x
``image_size`` (bilinear with antialiasing, no crop, so instruments at the border are kept),
scaled to [0, 1] and normalised with the ImageNet mean and std. The output of the global average
pool (the input of ``fc``) is the feature.

Output: ``<out>/<trial>_<Left|Right>.npy``, ``[T, 2048]`` float32, one row per decoded frame;
``capture1`` videos map to ``Left`` and ``capture2`` to ``Right`` (JIGSAWS naming), and a video
already named ``..._Left``/``..._Right`` keeps its camera. Beside each output a sidecar
``<trial>_<camera>.json`` records the extractor settings (weights file sha256, image size,
normalisation, version) and the source video (name, size, sha256). A trial is skipped when its
output exists with a sidecar equal to the current settings and video, so an interrupted run
resumes where it stopped and a change of settings recomputes. Files are written atomically
(temporary file + ``os.replace``); the sidecar is removed before and written after the array.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import io
import json
import logging
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from surgact.errors import ConfigError, DataError
from surgact.utils.files import read_json, write_atomic, write_once

logger = logging.getLogger(__name__)

EXTRACTOR_VERSION = 1
FEATURE_DIM = 2048
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
VIDEO_SUFFIXES = (".avi", ".mp4", ".mov", ".mkv")
_CAMERA_OF_CAPTURE = {"_capture1": "Left", "_capture2": "Right"}


def _need(module: str) -> Any:
    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise ConfigError(
            f"the ResNet extractor needs {module!r} (pip install 'surgact[video]')"
        ) from err


def sha256_file(path: Path, block: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        while chunk := handle.read(block):
            digest.update(chunk)
    return digest.hexdigest()


def output_stem(video: Path, camera: str | None = None) -> str:
    """``<trial>_<Left|Right>`` for a video file (from its name, else from ``camera``)."""
    stem = video.stem
    for suffix, cam in _CAMERA_OF_CAPTURE.items():
        if stem.endswith(suffix):
            return stem[: -len(suffix)] + "_" + cam
    if stem.endswith(("_Left", "_Right")):
        return stem
    if camera not in ("Left", "Right"):
        raise ConfigError(
            f"{video}: name ends in neither _capture1/_capture2 nor _Left/_Right; "
            "give the camera (Left or Right)"
        )
    return f"{stem}_{camera}"


def settings_for(weights: Path | None, image_size: int, random_weights: bool, seed: int) -> dict:
    """The extractor settings an output depends on (the cache key, with the video)."""
    if random_weights:
        source = f"random:seed={seed}"
    elif weights is None:
        raise ConfigError("give a local weights file (--weights) or --random-weights")
    else:
        if not weights.is_file():
            raise DataError(weights, "ResNet50 weights file does not exist")
        source = f"sha256:{sha256_file(weights)}"
    if image_size < 32:
        raise ConfigError(f"image_size must be >= 32, got {image_size}")
    return {
        "extractor": "resnet50",
        "version": EXTRACTOR_VERSION,
        "weights": source,
        "image_size": image_size,
        "resize": "whole frame, bilinear, antialias, no crop",
        "mean": list(IMAGENET_MEAN),
        "std": list(IMAGENET_STD),
        "layer": "avgpool",
    }


def build_model(weights: Path | None, *, random_weights: bool = False, seed: int = 0) -> nn.Module:
    """torchvision ResNet50 with ``fc`` replaced by identity, in eval mode (never downloads)."""
    models = _need("torchvision.models")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = models.resnet50(weights=None)
    if not random_weights:
        assert weights is not None
        try:
            state = torch.load(weights, map_location="cpu", weights_only=True)
        except Exception as err:  # any reader failure is a data problem
            raise DataError(weights, f"cannot read the weights file: {err}") from err
        if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
            state = state["state_dict"]
        if not isinstance(state, dict):
            raise DataError(weights, "weights file does not hold a state dict")
        state = {k.removeprefix("module."): v for k, v in state.items()}
        missing, unexpected = model.load_state_dict(state, strict=False)
        missing = [k for k in missing if not k.startswith("fc.")]
        if missing or unexpected:
            raise DataError(
                weights,
                f"not a torchvision resnet50 state dict: missing {missing[:5]}, "
                f"unexpected {unexpected[:5]}",
            )
    model.fc = nn.Identity()
    return model.eval()


def iter_frames(video: Path) -> Iterator[np.ndarray]:
    """Decode every frame of a video as ``[H, W, 3]`` uint8 RGB."""
    av = _need("av")
    try:
        container = av.open(str(video))
    except (av.FFmpegError, OSError) as err:
        raise DataError(video, f"cannot open video: {err}") from err
    with container:
        if not container.streams.video:
            raise DataError(video, "no video stream")
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        try:
            for frame in container.decode(stream):
                yield frame.to_ndarray(format="rgb24")
        except av.FFmpegError as err:
            raise DataError(video, f"decoding failed: {err}") from err


def _frame_count(video: Path) -> int:
    av = _need("av")
    try:
        with av.open(str(video)) as container:
            return int(container.streams.video[0].frames or 0)
    except (av.FFmpegError, OSError, IndexError):
        return 0


def preprocess(frames: np.ndarray, image_size: int, device: torch.device) -> torch.Tensor:
    """``[B, H, W, 3]`` uint8 -> normalised ``[B, 3, S, S]`` float tensor on ``device``."""
    x = torch.from_numpy(np.ascontiguousarray(frames)).to(device)
    x = x.permute(0, 3, 1, 2).float().div_(255.0)
    x = nn.functional.interpolate(
        x, size=(image_size, image_size), mode="bilinear", align_corners=False, antialias=True
    )
    mean = torch.tensor(IMAGENET_MEAN, device=device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=device).view(1, 3, 1, 1)
    return (x - mean) / std


class _Progress:
    """A plain progress line on stderr every ``every`` batches (no extra dependency)."""

    def __init__(self, label: str, total: int, every: int) -> None:
        self.label, self.total, self.every = label, total, max(1, every)
        self.start = time.monotonic()

    def update(self, batch: int, done: int, final: bool = False) -> None:
        if final or batch % self.every == 0:
            rate = done / max(time.monotonic() - self.start, 1e-9)
            total = self.total or "?"
            print(f"{self.label}: {done}/{total} frames ({rate:.1f} frames/s)", file=sys.stderr)


def extract_video(
    model: nn.Module,
    video: Path,
    *,
    image_size: int = 224,
    batch_size: int = 32,
    device: str | torch.device = "cpu",
    label: str = "",
    log_every: int = 20,
) -> np.ndarray:
    """Features of every frame of one video: ``[T, 2048]`` float32."""
    device = torch.device(device)
    progress = _Progress(label or video.name, _frame_count(video), log_every)
    chunks: list[np.ndarray] = []
    batch: list[np.ndarray] = []
    done = n_batches = 0

    def flush() -> None:
        nonlocal done, n_batches
        with torch.inference_mode():
            out = model(preprocess(np.stack(batch), image_size, device))
        chunks.append(out.float().cpu().numpy())
        done += len(batch)
        n_batches += 1
        batch.clear()
        progress.update(n_batches, done)

    for frame in iter_frames(video):
        if batch and frame.shape != batch[0].shape:
            raise DataError(video, "frame size changes within the video")
        batch.append(frame)
        if len(batch) == batch_size:
            flush()
    if batch:
        flush()
    if not chunks:
        raise DataError(video, "no frames decoded")
    progress.update(n_batches, done, final=True)
    features = np.concatenate(chunks, axis=0).astype(np.float32, copy=False)
    assert features.shape[1] == FEATURE_DIM, features.shape
    return features


def _npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def _read_sidecar(path: Path) -> dict | None:
    """The sidecar's record (None: missing, or no regular JSON file: a FIFO never hangs)."""
    try:
        record = read_json(path, "feature sidecar")
    except DataError:
        return None
    return record if isinstance(record, dict) else None


def extract_resnet(
    videos: list[Path],
    out_dir: Path,
    weights: Path | None,
    batch_size: int = 32,
    device: str = "cpu",
    random_weights: bool = False,
    *,
    image_size: int = 224,
    camera: str | None = None,
    seed: int = 0,
    log_every: int = 20,
) -> list[Path]:
    """Extract V_Res features of each video; returns the ``.npy`` paths (cached ones included).

    Trials whose output and matching sidecar exist are skipped (resume / cache); see the module
    docstring for the naming and cache key.
    """
    if batch_size < 1:
        raise ConfigError(f"batch_size must be >= 1, got {batch_size}")
    videos = [Path(v) for v in videos]
    for video in videos:
        if not video.is_file():
            raise DataError(video, "video file does not exist")
    stems = [output_stem(v, camera) for v in videos]
    dupes = sorted({s for s in stems if stems.count(s) > 1})
    if dupes:
        raise ConfigError(f"several videos map to the same output: {dupes}")
    settings = settings_for(weights, image_size, random_weights, seed)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    model: nn.Module | None = None
    outputs: list[Path] = []
    for i, (video, stem) in enumerate(zip(videos, stems, strict=True), start=1):
        target, sidecar = out_dir / f"{stem}.npy", out_dir / f"{stem}.json"
        key = {
            "settings": settings,
            "video": {
                "name": video.name,
                "size": video.stat().st_size,
                "sha256": sha256_file(video),
            },
        }
        meta = _read_sidecar(sidecar) if target.is_file() else None
        if meta is not None and {k: meta.get(k) for k in key} == key:
            logger.info("cached: %s", target)
            outputs.append(target)
            continue
        if meta is not None:  # features of other settings or another video: never replaced
            raise ConfigError(
                f"{target}: holds features extracted with other settings or from another video "
                f"(see {sidecar.name}); extract into another folder"
            )
        if model is None:
            model = build_model(weights, random_weights=random_weights, seed=seed)
            model = model.to(torch.device(device))
        sidecar.unlink(missing_ok=True)
        features = extract_video(
            model,
            video,
            image_size=image_size,
            batch_size=batch_size,
            device=device,
            label=f"[resnet {i}/{len(videos)}] {stem}",
            log_every=log_every,
        )
        write_atomic(target, _npy(features))  # a target without its sidecar: unfinished
        key["frames"] = int(features.shape[0])
        write_once(sidecar, json.dumps(key, indent=2) + "\n")  # the sidecar finishes it
        logger.info("wrote %s %s", target, list(features.shape))
        outputs.append(target)
    return outputs


def _expand(paths: Sequence[Path]) -> list[Path]:
    videos: list[Path] = []
    for path in paths:
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.suffix.lower() in VIDEO_SUFFIXES)
            if not found:
                raise DataError(path, f"no video files ({', '.join(VIDEO_SUFFIXES)})")
            videos.extend(found)
        else:
            videos.append(path)
    return videos


def build_parser(prog: str = "surgact extract resnet") -> argparse.ArgumentParser:
    """Command-line options of the ResNet50 extractor."""
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    parser.add_argument("videos", nargs="+", type=Path, help="video files or folders of videos")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--weights", type=Path, help="local torchvision resnet50 state dict")
    source.add_argument("--random-weights", action="store_true", help="random init (tests only)")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    parser.add_argument("--image-size", type=int, default=224)
    parser.add_argument("--camera", choices=("Left", "Right"), help="for videos named otherwise")
    parser.add_argument("--seed", type=int, default=0, help="seed of --random-weights")
    parser.add_argument("--log-every", type=int, default=20, help="batches per progress line")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry: ``surgact extract resnet VIDEOS --out OUT (--weights W | --random-weights)``."""
    args = build_parser().parse_args(argv)
    outputs = extract_resnet(
        _expand(args.videos),
        args.out,
        args.weights,
        batch_size=args.batch_size,
        device=args.device,
        random_weights=args.random_weights,
        image_size=args.image_size,
        camera=args.camera,
        seed=args.seed,
        log_every=args.log_every,
    )
    print(f"[resnet] {len(outputs)} feature file(s) in {args.out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
