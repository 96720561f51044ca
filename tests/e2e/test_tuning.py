"""Hyper-parameter search the Hydra way: the Optuna sweeper optimizes the validation score of the
training users (val_acc), never a test metric; plain runs return the test accuracy as before."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from factories import REPO

from surgact.errors import ConfigError
from surgact.train import check_objective, objective_value

pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")
TINY = [
    "data.users=BCDE",
    "data.trials_per_user=[3,3]",
    "data.mean_duration_s=40",
    "latency_windows=0",
    "fold=B",
    "trainer.max_epochs=1",
    "trainer.enable_progress_bar=false",
]


def _sweep(out: Path, *overrides: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [
            sys.executable,
            "train.py",
            "-m",
            "--config-dir",
            "sweeps",
            "--config-name",
            "tune_recognition",
            *TINY,
            f"hydra.sweep.dir={out}",
            *overrides,
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=900,
    )


def test_optuna_search_optimizes_the_validation_score(tmp_path: Path) -> None:
    out = _sweep(tmp_path, "hydra.sweeper.n_trials=2")
    assert out.returncode == 0, out.stderr[-2000:]
    best = yaml.safe_load((tmp_path / "optimization_results.yaml").read_text())
    trials = [json.loads(p.read_text()) for p in sorted(tmp_path.glob("trial_*/results.json"))]
    assert len(trials) == 2
    val = [t["summary"]["val_acc"]["mean"] for t in trials]
    test = [t["summary"]["acc"]["mean"] for t in trials]
    assert best["best_value"] == pytest.approx(max(val), rel=1e-6)
    assert all(v != pytest.approx(a) for v, a in zip(val, test, strict=True))
    # the validation trials of the fold are training users' trials, never the test user's
    fold = json.loads(next(tmp_path.glob("trial_0/folds/fold_B.json")).read_text())
    assert fold["fold"]["val"] and not any("_B0" in name for name in fold["fold"]["val"])
    assert set(best["best_params"]) >= {
        "model.net.d_model",
        "model.net.dropout",
        "model.scheduler.lr_factor",
    }


def test_optuna_sweep_refuses_a_test_metric(tmp_path: Path) -> None:
    out = _sweep(tmp_path, "hydra.sweeper.n_trials=1", "objective=acc")
    assert out.returncode != 0
    assert "error: objective='acc': an Optuna sweep must optimize a validation score" in out.stderr
    assert not list(tmp_path.glob("trial_*/results.json"))


def test_objective_of_plain_runs_and_missing_metrics() -> None:
    results = {"summary": {"acc": {"mean": 71.5}, "val_acc": {"mean": 80.0}}}
    assert objective_value(results, "acc", tuning=False) == 71.5  # today's default
    assert objective_value(results, "val_acc", tuning=True) == 80.0
    assert objective_value({"summary": {}}, "acc", tuning=False) is None
    with pytest.raises(ConfigError, match="val_edit.*no such metric"):
        objective_value(results, "val_edit", tuning=False)
    names = ("acc", "f1@10", "val_edit")
    check_objective("val_edit", True, names)
    check_objective("acc", False, names)
    with pytest.raises(ConfigError, match="never a test metric"):
        check_objective("f1@10", True, names)
