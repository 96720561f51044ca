"""The per-frame HistGradientBoosting baseline (model=recognition_hgb) on synthetic data and on
the mini real-data fixture: same result files as the deep model, iterations chosen on the
validation trials only, deterministic."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from factories import compose_cfg, recorded_accuracy
from omegaconf import OmegaConf

from surgact.errors import ConfigError
from surgact.experiment.fold_data import config_source
from surgact.experiment.loop import run
from surgact.experiment.preflight import preflight
from surgact.experiment.tasks.baselines import run_fold

SMALL = [
    "data.users=BCDE",
    "data.trials_per_user=[3,3]",
    "data.mean_duration_s=40",
    "latency_windows=5",
    "figures=false",
    "model=recognition_hgb",
    "model.max_iter=40",
    "model.eval_every=10",
    "model.patience=20",
]


def test_hgb_fold_writes_the_usual_results(tmp_path: Path) -> None:
    cfg = compose_cfg(*SMALL, "fold=B", "features=k14_c", "logger=many", out=tmp_path)
    results = run(cfg)
    fold = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    metrics = results["per_fold"]["B"]
    for key in ("acc", "edit", "f1@10", "f1@50", "window_acc", "window_edit", "ms_per_window"):
        assert key in results["summary"]
    targets = np.concatenate([np.array(p["target"]) for p in fold["predictions"].values()])
    preds = np.concatenate([np.array(p["pred"]) for p in fold["predictions"].values()])
    majority = np.bincount(targets).max() / len(targets) * 100
    assert metrics["acc"] > majority + 15, f"accuracy {metrics['acc']:.1f} vs {majority:.1f}"
    assert metrics["acc"] == pytest.approx((preds == targets).mean() * 100, rel=1e-5)
    # every frame of every test trial is scored, and only the test user's trials
    assert all(name.split("_")[-1].startswith("B") for name in fold["predictions"])
    assert sorted(fold["predictions"]) == sorted(fold["fold"]["test"])
    choice = fold["model_selection"]
    assert choice["monitor"] == "val_acc" and 1 <= choice["best_iteration"] <= 40
    # the refit model with the chosen iteration count scores exactly the chosen stage
    assert metrics["val_acc"] == pytest.approx(choice["best_score"], rel=1e-5)
    assert any((tmp_path / "tensorboard" / "fold_B").iterdir())  # the default logger


def test_hgb_ignores_the_test_user_and_is_deterministic(tmp_path: Path) -> None:
    cfg = compose_cfg(*SMALL, "features=k14", "latency_windows=0", "~logger", out=tmp_path)
    trials = config_source(cfg).load({"kinematics"})
    first = run_fold(cfg, trials, "C", tmp_path / "a", "hash")
    again = run_fold(cfg, trials, "C", tmp_path / "b", "hash")
    assert first["predictions"] == again["predictions"]
    # scrambling the test user's kinematics changes its predictions, never the model choice
    for trial in trials:
        if trial.user == "C":
            trial.kinematics = np.random.default_rng(0).permutation(trial.kinematics)
    scrambled = run_fold(cfg, trials, "C", tmp_path / "c", "hash")
    assert scrambled["model_selection"] == first["model_selection"]
    assert scrambled["metrics"]["val_acc"] == first["metrics"]["val_acc"]
    assert scrambled["predictions"] != first["predictions"]


def test_hgb_without_validation_keeps_max_iter(tmp_path: Path) -> None:
    cfg = compose_cfg(
        *SMALL,
        "fold=D",
        "features=k14",
        "task.datamodule.val=none",
        "latency_windows=0",
        out=tmp_path,
    )
    run(cfg)
    fold = json.loads((tmp_path / "folds" / "fold_D.json").read_text())
    assert fold["model_selection"] == {"selected": "last", "iterations_run": 40}
    assert "val_acc" not in fold["metrics"]


def test_hgb_on_the_mini_fixture(jigsaws_mini: Path, tmp_path: Path) -> None:
    cfg = compose_cfg(
        "data=jigsaws",
        f"data.root={jigsaws_mini / 'JIGSAWS'}",
        f"data.compass_root={jigsaws_mini / 'COMPASS'}",
        "features=k14_c",
        "fold=E",
        *SMALL[3:],
        out=tmp_path,
    )
    results = run(cfg)
    fold = json.loads((tmp_path / "folds" / "fold_E.json").read_text())
    assert list(fold["predictions"]) == ["Suturing_E003"]
    assert results["per_fold"]["E"]["acc"] == pytest.approx(recorded_accuracy(tmp_path, "E"))
    assert OmegaConf.create(fold["config"]).model.name == "recognition_hgb"


def test_hgb_is_refused_for_prediction_and_bad_settings(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="recognition_hgb"):
        preflight(compose_cfg("task=prediction", "model=recognition_hgb", out=tmp_path))
    bad = ["model.eval_every=0", "model.frame_stride=-1", "model.patience=-2"]
    cfg = compose_cfg(*SMALL, "fold=B", "features=k14", *bad, out=tmp_path)
    with pytest.raises(ConfigError) as refused:  # before any data is read
        run(cfg)
    assert str(refused.value).splitlines() == [
        "model.eval_every=0: must be >= 1",
        "model.patience=-2: must be >= 0",
        "model.frame_stride=-1: must be >= 1",
    ]
    assert not (tmp_path / "folds").exists()
