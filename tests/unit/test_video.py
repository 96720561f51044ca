"""Loaders of the released video-feature formats and their alignment with the kinematics."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from surgact.data.trial import Trial
from surgact.data.video import FORMATS, attach_video, read_video_features, video_files, vseg_folds
from surgact.errors import ConfigError, DataError


def make_trial(name: str, n: int, *, context: bool = True) -> Trial:
    rng = np.random.default_rng(len(name) + n)
    return Trial(
        name=name,
        user=name.split("_")[1][0],
        kinematics=rng.normal(size=(n, 76)),
        gestures=rng.integers(0, 12, size=n),
        context=rng.integers(0, 3, size=(n, 5)) if context else None,
    )


def rows(n: int, width: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, width))


def save_mat(path: Path, array: np.ndarray, variable: str = "A") -> Path:
    """Write a .mat file as the Lea et al. release does (scipy is needed for V_Spatial only)."""
    scipy_io = pytest.importorskip("scipy.io")
    path.parent.mkdir(parents=True, exist_ok=True)
    scipy_io.savemat(str(path), {variable: array})
    return path


def save_csv(path: Path, array: np.ndarray, *, header: bool) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [",".join(f"pc{i}" for i in range(array.shape[1]))] if header else []
    lines += [",".join(repr(float(v)) for v in row) for row in array]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_frame_rates_are_explicit() -> None:
    assert {m: (f.width, f.fps, f.repeat) for m, f in FORMATS.items()} == {
        "vspatial": (128, 10, 3),
        "vres": (2048, 30, 1),
        "vseg": (128, 10, 3),
    }


def test_vspatial_split_layout_and_hold(tmp_path: Path) -> None:
    a = rows(10, 128)
    save_mat(tmp_path / "Split_1" / "Suturing_B001_capture1.mat", a)
    save_mat(tmp_path / "Split_2" / "Suturing_B001_capture1.mat", a)  # same trial, same content
    save_mat(tmp_path / "Split_1" / "Suturing_B001_capture2.mat", rows(10, 128, seed=9))
    save_mat(tmp_path / "Split_3" / "deeper" / "Suturing_C002_capture2.mat", rows(10, 128, 1))
    trials = [make_trial("Suturing_B001", 30), make_trial("Suturing_C002", 30)]
    attach_video(trials, "vspatial", tmp_path)
    video = trials[0].video["vspatial"]
    assert video.shape == (30, 128) and video.dtype == np.float32
    np.testing.assert_allclose(video[0::3], a.astype(np.float32))
    np.testing.assert_array_equal(video[0], video[1])
    np.testing.assert_array_equal(video[1], video[2])
    assert not np.array_equal(video[2], video[3])
    assert trials[0].sources["vspatial"].endswith("Split_1/Suturing_B001_capture1.mat")
    assert trials[1].sources["vspatial"].endswith("Suturing_C002_capture2.mat")


def test_vspatial_differing_copies_are_refused_identical_ones_read(tmp_path: Path) -> None:
    """Copies of a trial that differ between split folders come from different split CNNs:
    refused (the fix is named); identical copies are read from the first path."""
    save_mat(tmp_path / "Split_1" / "Suturing_B001_capture1.mat", rows(10, 128, 0))
    save_mat(tmp_path / "Split_2" / "Suturing_B001_capture1.mat", rows(10, 128, 1))
    trials = [make_trial("Suturing_B001", 30)]
    with pytest.raises(ConfigError, match=r"differing copies.*Split_1, Split_2.*vspatial_splits"):
        attach_video(trials, "vspatial", tmp_path)
    assert "vspatial" not in trials[0].video  # nothing changed
    save_mat(tmp_path / "Split_2" / "Suturing_B001_capture1.mat", rows(10, 128, 0))
    attach_video(trials, "vspatial", tmp_path)
    assert "Split_1" in trials[0].sources["vspatial"]


def test_vres_left_right_fallback(tmp_path: Path) -> None:
    left, right = rows(20, 2048, 0), rows(20, 2048, 1)
    np.save(tmp_path / "Suturing_B001_Left.npy", left)
    np.save(tmp_path / "Suturing_B001_Right.npy", right)
    np.save(tmp_path / "Suturing_C001_Right.npy", right)
    trials = [make_trial("Suturing_B001", 20), make_trial("Suturing_C001", 20)]
    attach_video(trials, "vres", tmp_path)
    np.testing.assert_allclose(trials[0].video["vres"], left.astype(np.float32))
    np.testing.assert_allclose(trials[1].video["vres"], right.astype(np.float32))
    trials = [make_trial("Suturing_B001", 20)]
    attach_video(trials, "vres", tmp_path, camera="Right")
    np.testing.assert_allclose(trials[0].video["vres"], right.astype(np.float32))
    with pytest.raises(ConfigError):
        attach_video(trials, "vres", tmp_path, camera="Centre")


@pytest.mark.parametrize("header", [True, False])
def test_vseg_csv_header_optional(tmp_path: Path, header: bool) -> None:
    a = rows(4, 128)
    save_csv(tmp_path / "Suturing_B001.csv", a, header=header)
    trials = [make_trial("Suturing_B001", 12)]
    attach_video(trials, "vseg", tmp_path)
    assert trials[0].video["vseg"].shape == (12, 128)
    np.testing.assert_allclose(trials[0].video["vseg"][::3], a, rtol=1e-6)


def test_vseg_fold_root(tmp_path: Path) -> None:
    save_csv(tmp_path / "fold_B" / "Suturing_B001.csv", np.zeros((4, 128)), header=True)
    save_csv(tmp_path / "fold_C" / "Suturing_B001.csv", np.ones((4, 128)), header=True)
    assert vseg_folds(tmp_path) == ["B", "C"]
    trials = [make_trial("Suturing_B001", 12)]
    with pytest.raises(ConfigError, match="fold"):
        attach_video(trials, "vseg", tmp_path)
    attach_video(trials, "vseg", tmp_path, fold="C")
    assert float(trials[0].video["vseg"].mean()) == 1.0
    assert "fold_C" in trials[0].sources["vseg"]
    with pytest.raises(DataError, match="fold 'D'"):
        attach_video(trials, "vseg", tmp_path, fold="D")
    assert video_files("vseg", tmp_path, ["Suturing_B001"], fold="B")["Suturing_B001"] == (
        tmp_path / "fold_B" / "Suturing_B001.csv"
    )


def test_truncate_within_tolerance(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    np.save(tmp_path / "Suturing_B001_Left.npy", rows(27, 2048))  # video 3 frames shorter
    np.save(tmp_path / "Suturing_C001_Left.npy", rows(32, 2048))  # video 2 frames longer
    trials = [make_trial("Suturing_B001", 30), make_trial("Suturing_C001", 30)]
    trials[0].video["vspatial"] = np.zeros((30, 128), np.float32)
    with caplog.at_level(logging.WARNING, logger="surgact.data.video"):
        attach_video(trials, "vres", tmp_path, tolerance=5)
    b, c = trials
    assert b.kinematics.shape[0] == b.gestures.shape[0] == 27
    assert b.context is not None and b.context.shape[0] == 27
    assert b.video["vres"].shape[0] == b.video["vspatial"].shape[0] == 27
    assert c.n_frames == 30 and c.video["vres"].shape == (30, 2048)
    assert "Suturing_B001" in caplog.text and "Suturing_C001" in caplog.text
    assert "truncating" in caplog.text


def test_refuse_beyond_tolerance(tmp_path: Path) -> None:
    path = tmp_path / "Suturing_B001_Left.npy"
    np.save(path, rows(20, 2048))
    trials = [make_trial("Suturing_B001", 30)]
    with pytest.raises(DataError) as err:
        attach_video(trials, "vres", tmp_path, tolerance=5)
    message = str(err.value)
    assert str(path) in message and "20" in message and "30" in message
    assert "data.video_tolerance=5" in message
    assert trials[0].n_frames == 30 and "vres" not in trials[0].video  # nothing changed
    with pytest.raises(ConfigError, match="data.video_tolerance"):
        attach_video(trials, "vres", tmp_path, tolerance=-1)


def test_missing_files_reported_at_once(tmp_path: Path) -> None:
    save_mat(tmp_path / "Split_1" / "Suturing_B001_capture1.mat", rows(10, 128))
    names = ["Suturing_B001", "Suturing_C001", "Suturing_D004"]
    trials = [make_trial(n, 30) for n in names]
    with pytest.raises(DataError) as err:
        attach_video(trials, "vspatial", tmp_path)
    message = str(err.value)
    assert message.startswith(str(tmp_path))
    assert "2 trial(s)" in message
    assert "Suturing_C001_capture1.mat" in message and "Suturing_D004_capture2.mat" in message
    assert "Suturing_B001" not in message
    assert all("vspatial" not in t.video for t in trials)
    files = video_files("vspatial", tmp_path, names)
    assert files["Suturing_B001"] is not None and files["Suturing_C001"] is None


def test_missing_root(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="does not exist"):
        attach_video([make_trial("Suturing_B001", 3)], "vres", tmp_path / "nope")


def test_wrong_width(tmp_path: Path) -> None:
    path = save_mat(tmp_path / "Suturing_B001_capture1.mat", rows(10, 64))
    with pytest.raises(DataError, match=r"\[T, 128\]") as err:
        attach_video([make_trial("Suturing_B001", 30)], "vspatial", tmp_path)
    assert str(path) in str(err.value)
    np.save(tmp_path / "Suturing_B001_Left.npy", rows(10, 2048)[None])
    with pytest.raises(DataError, match="2048"):
        read_video_features("vres", tmp_path / "Suturing_B001_Left.npy")


def test_nan_rejected(tmp_path: Path) -> None:
    a = rows(4, 128)
    a[2, 5] = np.nan
    path = save_csv(tmp_path / "Suturing_B001.csv", a, header=False)
    with pytest.raises(DataError, match="NaN") as err:
        attach_video([make_trial("Suturing_B001", 12)], "vseg", tmp_path)
    assert str(path) in str(err.value) and "row 2" in str(err.value)


def test_unreadable_files(tmp_path: Path) -> None:
    (tmp_path / "Suturing_B001_capture1.mat").write_bytes(b"not a mat file at all")
    with pytest.raises(DataError, match="Suturing_B001_capture1.mat"):
        attach_video([make_trial("Suturing_B001", 30)], "vspatial", tmp_path)
    save_mat(tmp_path / "x" / "Suturing_C001_capture1.mat", rows(3, 128), variable="B")
    with pytest.raises(DataError, match="no variable 'A'"):
        read_video_features("vspatial", tmp_path / "x" / "Suturing_C001_capture1.mat")
    (tmp_path / "Suturing_B001_Left.npy").write_bytes(b"garbage")
    with pytest.raises(DataError, match="unreadable .npy"):
        read_video_features("vres", tmp_path / "Suturing_B001_Left.npy")
    (tmp_path / "Suturing_B001.csv").write_text("1,2\n3\n")
    with pytest.raises(DataError, match="different numbers of columns"):
        read_video_features("vseg", tmp_path / "Suturing_B001.csv")


def test_unknown_modality(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unknown video modality"):
        attach_video([], "vdepth", tmp_path)
