"""Video feature groups through the whole pipeline: real kinematics + released-layout files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from factories import MINI, compose_cfg, recorded_accuracy

from surgact.experiment.loop import run

TRIALS = ("Suturing_B001", "Suturing_B002", "Suturing_C005", "Suturing_E003")
FAST = [
    "fold=B",
    "trainer.max_epochs=1",
    "latency_windows=5",
    "figures=false",
    "task.datamodule.val=user",
    "trainer.enable_progress_bar=false",
]


def write_vspatial(root: Path, n_frames: int = 200) -> None:
    """V_Spatial as released: Split folders of <trial>_capture1.mat, variable A, 10 Hz x 128."""
    savemat = pytest.importorskip("scipy.io").savemat
    rng = np.random.default_rng(0)
    for i, name in enumerate(TRIALS):
        split = root / f"Split_{i % 2 + 1}"
        split.mkdir(parents=True, exist_ok=True)
        rows = -(-n_frames // 3)  # 67 rows -> 201 frames at 30 Hz: truncated by 1 frame
        savemat(str(split / f"{name}_capture1.mat"), {"A": rng.normal(size=(rows, 128))})


def write_vres(root: Path, n_frames: int = 200) -> None:
    root.mkdir(parents=True, exist_ok=True)
    for name in TRIALS:
        np.save(root / f"{name}_Right.npy", np.random.default_rng(1).normal(size=(n_frames, 2048)))


def cfg_for(out: Path, features: str, video: dict[str, Path]) -> object:
    overrides = [
        "data=jigsaws",
        f"data.root={MINI / 'JIGSAWS'}",
        f"data.compass_root={MINI / 'COMPASS'}",
        f"features={features}",
        f"output_dir={out}",
        *[f"data.video.{k}={v}" for k, v in video.items()],
        *FAST,
    ]
    return compose_cfg(*overrides)


def test_k14_c_vspatial_on_real_kinematics_and_released_layout(tmp_path):
    write_vspatial(tmp_path / "vspatial")
    cfg = cfg_for(tmp_path / "out", "k14_c_vspatial", {"vspatial": tmp_path / "vspatial"})
    results = run(cfg)
    fold = json.loads((tmp_path / "out" / "folds" / "fold_B.json").read_text())
    assert sorted(fold["fold"]["test"]) == ["Suturing_B001", "Suturing_B002"]
    # 200 kinematic frames vs 201 upsampled video frames: truncated to 200
    assert all(len(p["target"]) <= 200 for p in fold["predictions"].values())
    assert results["per_fold"]["B"]["acc"] == pytest.approx(
        recorded_accuracy(tmp_path / "out", "B")
    )


def test_k14_vres_with_left_right_fallback(tmp_path):
    write_vres(tmp_path / "vres")
    cfg = cfg_for(tmp_path / "out", "k14_vres", {"vres": tmp_path / "vres"})
    assert "B" in run(cfg)["per_fold"]


def test_video_group_without_files_fails_before_training(tmp_path):
    from surgact.errors import SurgactError

    cfg = cfg_for(tmp_path / "out", "k14_vspatial", {})
    with pytest.raises(SurgactError, match="data.video.vspatial"):
        run(cfg)
    assert not (tmp_path / "out" / "folds").exists()


@pytest.mark.parametrize(
    "features", ["k14_vspatial", "k14_vres", "k14_vseg", "k14_vseg_c_vspatial"]
)
def test_video_groups_on_the_embedded_dataset(tmp_path, features):
    cfg = compose_cfg(
        f"features={features}",
        f"output_dir={tmp_path}",
        "data.users=BCD",
        "data.trials_per_user=[2,2]",
        "data.mean_duration_s=20",
        *FAST,
    )
    assert "B" in run(cfg)["per_fold"]


def write_vspatial_splits(root: Path, bad: dict[str, str] | None = None) -> dict[str, Path]:
    """V_Spatial as in the release: every trial in every split folder, each split's copy from
    its own CNN (different values). ``bad``: split -> trial whose copy there is too short."""
    savemat = pytest.importorskip("scipy.io").savemat
    splits = {"B": "Split_1", "C": "Split_2", "E": "Split_3"}
    for k, split in enumerate(splits.values()):
        (root / split).mkdir(parents=True)
        for name in TRIALS:
            rows = 10 if (bad or {}).get(split) == name else 67
            values = np.random.default_rng(k).normal(size=(rows, 128))
            savemat(str(root / split / f"{name}_capture1.mat"), {"A": values})
    return {user: root / split for user, split in splits.items()}


def test_vspatial_split_copies_need_the_split_of_each_fold(tmp_path):
    """Differing split copies without data.vspatial_splits are refused (a copy from another
    split comes from a CNN trained on the test user); with it, each fold reads its own split."""
    from surgact.data.jigsaws import JigsawsSource
    from surgact.errors import ConfigError

    vspatial = tmp_path / "vspatial"
    folders = write_vspatial_splits(vspatial)
    kw = {"root": str(MINI / "JIGSAWS"), "video": {"vspatial": str(vspatial)}}
    with pytest.raises(ConfigError, match="differing copies.*data.vspatial_splits"):
        JigsawsSource(**kw).load({"kinematics", "vspatial"})
    splits = {u: f.name for u, f in folders.items()}
    source = JigsawsSource(**kw, vspatial_splits=splits)
    assert source.needs_fold({"kinematics", "vspatial"})
    for user, folder in folders.items():
        trials = source.load({"kinematics", "vspatial"}, fold=user)
        assert {Path(t.sources["vspatial"]).parent for t in trials} == {folder}
    b, c = (source.load({"kinematics", "vspatial"}, fold=u)[0] for u in "BC")
    assert not np.allclose(b.video["vspatial"], c.video["vspatial"])
    with pytest.raises(ConfigError, match="per fold"):
        source.load({"kinematics", "vspatial"})
    with pytest.raises(ConfigError, match="fold D"):
        source.load({"kinematics", "vspatial"}, fold="D")
    before = source.fingerprint({"kinematics", "vspatial"})  # every split's files count
    savemat = pytest.importorskip("scipy.io").savemat
    savemat(str(folders["E"] / f"{TRIALS[0]}_capture1.mat"), {"A": np.zeros((67, 128))})
    assert source.fingerprint({"kinematics", "vspatial"}) != before
    for bad in ({"B": "Split_1", "C": "Split_1"}, {"b": "Split_1"}):
        with pytest.raises(ConfigError, match="vspatial_splits"):
            JigsawsSource(**kw, vspatial_splits=bad)


def test_per_fold_video_through_the_pipeline(tmp_path):
    """Fold B trains and tests on its own split / projection only: the other folds' copies of
    B's trials are broken, and the run does not touch them (fold C's run does, and fails)."""
    from surgact.errors import DataError

    splits = write_vspatial_splits(tmp_path / "vspatial", bad={"Split_2": "Suturing_B001"})
    cfg = cfg_for(tmp_path / "out", "k14_vspatial", {"vspatial": tmp_path / "vspatial"})
    cfg.data.vspatial_splits = {u: f.name for u, f in splits.items()}
    assert "B" in run(cfg)["per_fold"]
    cfg.fold, cfg.output_dir = "C", str(tmp_path / "out_c")
    with pytest.raises(DataError, match="Split_2"):
        run(cfg)
    vseg = tmp_path / "vseg"  # V_Seg PCA written per fold (surgact.extract.seg_pca)
    for user in "BCE":
        (vseg / f"fold_{user}").mkdir(parents=True)
        for name in TRIALS:
            rows = 10 if (user, name) == ("C", "Suturing_B001") else 67
            values = np.random.default_rng(0).normal(size=(rows, 128))
            np.savetxt(vseg / f"fold_{user}" / f"{name}.csv", values, delimiter=",")
    cfg = cfg_for(tmp_path / "out_vseg", "k14_vseg", {"vseg": vseg})
    assert "B" in run(cfg)["per_fold"]
