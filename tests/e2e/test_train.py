"""End-to-end: the Hydra entry point on the embedded synthetic data, and on real data."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from factories import REPO, compose_cfg, recorded_accuracy

from surgact.experiment.loop import run
from surgact.metrics import window_labels

SMALL = [
    "data.users=BCDE",
    "data.trials_per_user=[3,3]",
    "data.mean_duration_s=40",
    "latency_windows=5",
    "figures=false",
]


def test_short_training_run_beats_the_majority_class(tmp_path):
    cfg = compose_cfg(*SMALL, "fold=B", "trainer.max_epochs=6", "features=k14_c", out=tmp_path)
    results = run(cfg)
    fold = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    targets = np.concatenate([np.array(p["target"]) for p in fold["predictions"].values()])
    majority = np.bincount(targets).max() / len(targets) * 100
    acc = results["per_fold"]["B"]["acc"]
    assert acc > majority + 15, f"accuracy {acc:.1f} vs majority class {majority:.1f}"
    for key in ("acc", "edit", "f1@10", "f1@25", "f1@50", "ms_per_window"):
        assert key in results["summary"]
    assert fold["model_selection"]["monitor"] == "val/loss"
    assert (tmp_path / "tensorboard" / "fold_B").is_dir()  # the default logger


def test_window_scoring_mode_runs(tmp_path):
    cfg = compose_cfg(
        *SMALL,
        "fold=C",
        "trainer.max_epochs=1",
        "features=k14",
        "model.net.scoring=window",
        out=tmp_path,
    )
    results = run(cfg)
    fold = json.loads((tmp_path / "folds" / "fold_C.json").read_text())
    # one label per window: predictions are constant inside each tumbling window
    pred = np.array(next(iter(fold["predictions"].values()))["pred"])
    assert all(len(set(pred[s : s + 30])) == 1 for s in range(0, len(pred) - 30, 30))
    assert results["per_fold"]["C"]["acc"] == pytest.approx(recorded_accuracy(tmp_path, "C"))
    # the window-level metrics score the model's window labels (constant windows)
    hits = total = 0
    for p in fold["predictions"].values():
        pw, tw = window_labels(p["pred"], 30), window_labels(p["target"], 30)
        hits, total = hits + int((pw == tw).sum()), total + len(tw)
    assert fold["metrics"]["window_acc"] == pytest.approx(hits / total * 100, rel=1e-5)


def test_train_py_two_folds_prints_the_table(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            "train.py",
            *SMALL,
            "fold=[B,C]",
            "trainer.max_epochs=1",
            "trainer.enable_progress_bar=false",
            f"hydra.run.dir={tmp_path}",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "mean" in out.stdout and "f1@50" in out.stdout
    results = json.loads((tmp_path / "results.json").read_text())
    assert sorted(results["per_fold"]) == ["B", "C"]
    assert len(results["data_hash"]) == 64
    assert results["provenance"]["git"]["commit"]


@pytest.mark.realdata
def test_quick_real_run_one_fold(shared_data, tmp_path):
    cfg = compose_cfg(
        "data=jigsaws",
        f"data.root={shared_data / 'JIGSAWS'}",
        f"data.compass_root={shared_data / 'COMPASS'}",
        "features=k14_c",
        "fold=B",
        "trainer.max_epochs=1",
        "latency_windows=5",
        "figures=false",
        out=tmp_path,
    )
    results = run(cfg)
    fold = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    assert len(fold["fold"]["test"]) == 5 and all("_B" in n for n in fold["fold"]["test"])
    assert not any("_B" in n for n in fold["fold"]["train"] + fold["fold"]["val"])
    assert results["per_fold"]["B"]["acc"] > 30
