"""Extractors: per-fold segmentation PCA (no test-user leakage) and the ResNet50 V_Res extractor."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from surgact.errors import ConfigError

pytest.importorskip("sklearn")

from surgact.extract import seg_pca  # noqa: E402

USERS = ("B", "C", "D")


def synthetic_masks(seed: int, n: int = 6, h: int = 40, w: int = 60) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return ((rng.random((n, h, w)) > 0.5) * rng.integers(1, 5)).astype(np.uint8)


def mask_set(test_seed: int = 100) -> dict[str, np.ndarray]:
    masks = {}
    for i, user in enumerate(USERS):
        for k in (1, 2):
            seed = test_seed + k if user == "D" else 10 * i + k
            masks[f"Suturing_{user}00{k}"] = synthetic_masks(seed)
    return masks


def test_shrink_block_average_shape() -> None:
    masks = np.arange(2 * 25 * 33, dtype=np.float32).reshape(2, 25, 33)
    out = seg_pca.shrink_frames(masks, 10)
    assert out.shape == (2, 2 * 3)  # remainder rows/columns dropped
    np.testing.assert_allclose(out[0, 0], masks[0, :10, :10].mean())
    rgb = np.zeros((3, 20, 30, 3), np.uint8)
    assert seg_pca.shrink_frames(rgb, 10).shape == (3, 2 * 3 * 3)
    with pytest.raises(ConfigError):
        seg_pca.shrink_frames(masks, 0)


def test_fit_on_training_users_only() -> None:
    a, b = mask_set(test_seed=100), mask_set(test_seed=500)  # only user D's masks differ
    pca_a = seg_pca.fit_fold(a, "D", n_components=5, shrink=10)
    pca_b = seg_pca.fit_fold(b, "D", n_components=5, shrink=10)
    np.testing.assert_allclose(pca_a.components_, pca_b.components_)
    np.testing.assert_allclose(pca_a.mean_, pca_b.mean_)
    probe = synthetic_masks(7)
    np.testing.assert_allclose(
        seg_pca.project_masks(pca_a, probe, 10), seg_pca.project_masks(pca_b, probe, 10), atol=1e-6
    )
    # Holding out another user, D's masks are training data, so the projection changes.
    pca_c = seg_pca.fit_fold(a, "B", n_components=5, shrink=10)
    pca_d = seg_pca.fit_fold(b, "B", n_components=5, shrink=10)
    assert not np.allclose(pca_c.mean_, pca_d.mean_)


def test_too_many_components() -> None:
    with pytest.raises(ConfigError, match="n_components"):
        seg_pca.fit_seg_pca([synthetic_masks(0, n=3)], n_components=10, shrink=10)


def write_masks(folder: Path, masks: dict[str, np.ndarray]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for name, array in masks.items():
        np.save(folder / f"{name}.npy", array)
    return folder


def test_cli_writes_per_fold_vseg(tmp_path: Path) -> None:
    from surgact.data.trial import Trial
    from surgact.data.video import attach_video, vseg_folds

    out_a, out_b = tmp_path / "a", tmp_path / "b"
    for masks, out in ((mask_set(100), out_a), (mask_set(500), out_b)):
        src = write_masks(out.with_name(out.name + "_masks"), masks)
        assert seg_pca.main([str(src), "--out", str(out), "--n-components", "4"]) == 0
    assert vseg_folds(out_a) == list(USERS)
    meta = json.loads((out_a / "fold_D" / "pca.json").read_text())
    assert meta["train_users"] == ["B", "C"] and meta["held_out"] == "D"
    for name in mask_set():
        assert (out_a / "fold_D" / f"{name}.csv").read_text() != ""
    train_csv = "Suturing_B001.csv"
    assert (out_a / "fold_D" / train_csv).read_text() == (out_b / "fold_D" / train_csv).read_text()
    assert (out_a / "fold_B" / train_csv).read_text() != (out_b / "fold_B" / train_csv).read_text()

    n = 6 * 3  # 6 mask frames at 10 Hz held to 30 Hz
    trial = Trial("Suturing_D001", "D", np.zeros((n, 76)), np.zeros(n, dtype=int))
    attach_video([trial], "vseg", out_a, fold="D", width=4)
    assert trial.video["vseg"].shape == (n, 4)


def test_cli_rejects_unknown_user(tmp_path: Path) -> None:
    src = write_masks(tmp_path / "masks", mask_set())
    with pytest.raises(ConfigError, match="no masks"):
        seg_pca.main([str(src), "--out", str(tmp_path / "out"), "--users", "Z"])


def test_png_masks(tmp_path: Path) -> None:
    image = pytest.importorskip("PIL.Image")
    folder = tmp_path / "Suturing_B001"
    folder.mkdir()
    masks = synthetic_masks(3, n=4)
    for i, frame in enumerate(masks):
        image.fromarray(frame).save(folder / f"{i:05d}.png")
    np.testing.assert_array_equal(seg_pca.load_masks(folder), masks)
    assert seg_pca.load_shrunk(folder, 10).shape == (4, 4 * 6)


# ----------------------------------------------------------------------------- ResNet50


def write_video(path: Path, n_frames: int = 12, size: int = 64, seed: int = 0) -> Path:
    av = pytest.importorskip("av")
    rng = np.random.default_rng(seed)
    with av.open(str(path), mode="w") as container:
        stream = container.add_stream("mpeg4", rate=30)
        stream.width = stream.height = size
        stream.pix_fmt = "yuv420p"
        for _ in range(n_frames):
            frame = rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


@pytest.fixture
def resnet(monkeypatch: pytest.MonkeyPatch):
    pytest.importorskip("torchvision")
    pytest.importorskip("av")
    from surgact.extract import resnet as module

    calls: list[str] = []
    original = module.extract_video

    def counting(model, video, **kwargs):
        calls.append(Path(video).name)
        return original(model, video, **kwargs)

    monkeypatch.setattr(module, "extract_video", counting)
    monkeypatch.setattr(module, "calls", calls, raising=False)
    return module


def test_resnet_shape_cache_resume(tmp_path: Path, resnet) -> None:
    videos = [
        write_video(tmp_path / "Suturing_B001_capture1.avi", seed=0),
        write_video(tmp_path / "Suturing_C001_capture2.avi", seed=1),
    ]
    out = tmp_path / "feat"
    kwargs = {"batch_size": 6, "random_weights": True, "image_size": 32}
    paths = resnet.extract_resnet(videos, out, None, **kwargs)
    assert [p.name for p in paths] == ["Suturing_B001_Left.npy", "Suturing_C001_Right.npy"]
    features = np.load(paths[0])
    assert features.shape == (12, 2048) and features.dtype == np.float32
    assert np.isfinite(features).all()
    assert resnet.calls == [v.name for v in videos]
    meta = json.loads(paths[0].with_suffix(".json").read_text())
    assert meta["settings"]["weights"] == "random:seed=0" and meta["frames"] == 12

    stamps = [p.stat().st_mtime_ns for p in paths]
    resnet.calls.clear()
    assert resnet.extract_resnet(videos, out, None, **kwargs) == paths
    assert resnet.calls == [] and [p.stat().st_mtime_ns for p in paths] == stamps

    paths[1].unlink()  # resume: only the missing trial is recomputed
    resnet.extract_resnet(videos, out, None, **kwargs)
    assert resnet.calls == ["Suturing_C001_capture2.avi"]
    assert paths[0].stat().st_mtime_ns == stamps[0]

    resnet.calls.clear()  # other settings never replace recorded features: another folder
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(ConfigError, match="other settings"):
        resnet.extract_resnet(videos, out, None, **{**kwargs, "image_size": 40})
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    resnet.extract_resnet(videos, tmp_path / "feat40", None, **{**kwargs, "image_size": 40})
    assert resnet.calls == [v.name for v in videos]
    assert not list(out.glob(".*.tmp"))


def test_resnet_local_weights_file(tmp_path: Path, resnet) -> None:
    import torch
    from torchvision.models import resnet50

    weights = tmp_path / "resnet50.pth"
    torch.save(resnet50(weights=None).state_dict(), weights)
    video = write_video(tmp_path / "clip.avi", n_frames=3)
    paths = resnet.extract_resnet(
        [video], tmp_path / "out", weights, batch_size=2, image_size=32, camera="Right"
    )
    assert paths[0].name == "clip_Right.npy" and np.load(paths[0]).shape == (3, 2048)
    meta = json.loads(paths[0].with_suffix(".json").read_text())
    assert meta["settings"]["weights"].startswith("sha256:")
    with pytest.raises(ConfigError, match="weights"):
        resnet.extract_resnet([video], tmp_path / "out", None, camera="Right")


def test_resnet_cli(tmp_path: Path, resnet) -> None:
    (tmp_path / "vids").mkdir()
    write_video(tmp_path / "vids" / "Suturing_D002_capture1.avi", n_frames=4)
    argv = [str(tmp_path / "vids"), "--out", str(tmp_path / "o"), "--random-weights"]
    assert resnet.main([*argv, "--image-size", "32", "--batch-size", "4"]) == 0
    assert np.load(tmp_path / "o" / "Suturing_D002_Left.npy").shape == (4, 2048)
    with pytest.raises(SystemExit):
        resnet.main([str(tmp_path / "vids"), "--out", str(tmp_path / "o")])  # no weights given
