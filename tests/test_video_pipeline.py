"""Video feature groups through the whole pipeline: real kinematics + released-layout files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from surgact.experiment import run

REPO = Path(__file__).resolve().parents[1]
MINI = REPO / "tests" / "fixtures" / "jigsaws_mini"
TRIALS = ("Suturing_B001", "Suturing_B002", "Suturing_C005", "Suturing_E003")
FAST = ["fold=B", "trainer.max_epochs=1", "latency_windows=5", "figures=false",
        "task.datamodule.val=user", "trainer.enable_progress_bar=false"]  # fmt: skip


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
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        return compose("train", overrides=overrides)


def test_k14_c_vspatial_on_real_kinematics_and_released_layout(tmp_path):
    write_vspatial(tmp_path / "vspatial")
    cfg = cfg_for(tmp_path / "out", "k14_c_vspatial", {"vspatial": tmp_path / "vspatial"})
    results = run(cfg)
    fold = json.loads((tmp_path / "out" / "folds" / "fold_B.json").read_text())
    assert sorted(fold["fold"]["test"]) == ["Suturing_B001", "Suturing_B002"]
    # 200 kinematic frames vs 201 upsampled video frames: truncated to 200
    assert all(len(p["target"]) <= 200 for p in fold["predictions"].values())
    assert 0 <= results["per_fold"]["B"]["acc"] <= 100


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
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[
            f"features={features}", f"output_dir={tmp_path}", "data.source.users=BCD",
            "data.source.trials_per_user=[2,2]", "data.source.mean_duration_s=20", *FAST,
        ])  # fmt: skip
    assert "B" in run(cfg)["per_fold"]
