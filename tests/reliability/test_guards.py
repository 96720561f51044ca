"""Reproducibility, interruption and leakage guards (issue 7, items 2-4), on tiny synthetic runs.

One tiny experiment (3 users x 2 short trials, fold B, 3 epochs, CPU) is trained once per module
and compared with a second identical run, a run whose test user's data were changed, and a
``python train.py`` run that is killed in the middle of its second fold and started again.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from factories import REPO, TINY_RUN, compose_cfg, recorded_accuracy
from omegaconf import DictConfig

from surgact.errors import ConfigError
from surgact.experiment.checkpoints import load_recognition_checkpoint
from surgact.experiment.fold_data import load_data
from surgact.experiment.loop import run
from surgact.experiment.tasks.recognition import run_fold

TINY = [*TINY_RUN, "trainer.max_epochs=3"]  # the tiny run, three epochs
LIBRARIES = ("python", "torch", "lightning", "hydra-core", "omegaconf", "numpy", "torchmetrics")


def make_cfg(out: Path, *overrides: str) -> DictConfig:
    return compose_cfg(*TINY, *overrides, out=out)


def read(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def first(tmp_path_factory: pytest.TempPathFactory) -> tuple[DictConfig, Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("first")
    cfg = make_cfg(out)
    return cfg, out, run(cfg)


# -- reproducibility ------------------------------------------------------------------------------
@pytest.mark.slow
def test_same_seed_and_config_give_identical_results(first, tmp_path: Path) -> None:
    _, out, a = first
    b = run(make_cfg(tmp_path))
    assert a["per_fold"] == b["per_fold"]
    assert a["per_fold"]["B"]["acc"] == pytest.approx(recorded_accuracy(out, "B"))
    assert (a["config_key"], a["data_hash"]) == (b["config_key"], b["data_hash"])
    fa, fb = read(out / "folds/fold_B.json"), read(tmp_path / "folds/fold_B.json")
    assert fa["predictions"] == fb["predictions"]
    sel_a, sel_b = fa["model_selection"], fb["model_selection"]
    assert (sel_a["best_epoch"], sel_a["best_score"]) == (sel_b["best_epoch"], sel_b["best_score"])


@pytest.mark.slow
def test_results_record_config_commit_versions_and_data_hash(first) -> None:
    _, out, _ = first
    for path in (out / "results.json", out / "folds/fold_B.json"):
        result = read(path)
        config = result["config"]
        assert config["seed"] == 0 and config["trainer"]["max_epochs"] == 3
        assert config["output_dir"] == str(out) and "${" not in json.dumps(config)  # resolved
        assert len(result["data_hash"]) == 64 and len(result["config_key"]) == 64
        git = result["provenance"]["git"]
        assert set(git) == {"commit", "dirty"} and len(git["commit"]) in (40, len("unknown"))
        versions = result["provenance"]["versions"]
        assert all(versions.get(lib) not in (None, "not installed") for lib in LIBRARIES)


# -- leakage --------------------------------------------------------------------------------------
@pytest.mark.slow
def test_fold_result_never_trains_or_validates_on_the_test_user(first) -> None:
    _, out, _ = first
    fold = read(out / "folds/fold_B.json")
    users = {name: name.split("_")[1][0] for part in fold["fold"].values() for name in part}
    assert {users[n] for n in fold["fold"]["test"]} == {"B"}
    assert "B" not in {users[n] for n in fold["fold"]["train"] + fold["fold"]["val"]}
    train_users = {users[n] for n in fold["fold"]["train"]}
    assert fold["fold"]["val"] and {users[n] for n in fold["fold"]["val"]} <= train_users
    selection = fold["model_selection"]
    assert selection["selected"] == "best_val" and selection["monitor"] == "val/loss"
    assert 0 <= selection["best_epoch"] < 3
    assert set(fold["predictions"]) == set(fold["fold"]["test"])


@pytest.mark.slow
def test_checkpoint_meta_matches_the_fold(first) -> None:
    cfg, out, _ = first
    fold = read(out / "folds/fold_B.json")
    expect = {
        "held_out": "B",
        "features": list(cfg.features.parts),
        "classes": list(cfg.data.classes),
        "data_hash": fold["data_hash"],
        "train_trials": fold["fold"]["train"],
        "val_trials": fold["fold"]["val"],
    }
    module = load_recognition_checkpoint(fold["model_selection"]["checkpoint"], expect)
    assert module.hparams.meta["held_out"] == "B"


@pytest.mark.slow
def test_test_user_data_do_not_change_training_or_model_selection(first, tmp_path: Path) -> None:
    """Replace every frame of the test user: scaler, chosen epoch and val score stay the same."""
    cfg, out, _ = first
    _, _, trials, data_hash = load_data(cfg)
    rng = np.random.default_rng(1)
    for t in trials:
        if t.user == "B":
            t.kinematics = (rng.normal(size=t.kinematics.shape) * 0.05).astype(np.float32)
            t.context = rng.choice([0, 2], size=t.context.shape)
    changed = run_fold(cfg, trials, "B", tmp_path / "fold_B", data_hash)
    original = read(out / "folds/fold_B.json")
    for key in ("best_epoch", "best_score", "epochs_run"):
        assert changed["model_selection"][key] == original["model_selection"][key], key
    assert changed["fold"] == original["fold"]
    assert changed["predictions"] != original["predictions"]  # the change did reach the test


# -- interruption ---------------------------------------------------------------------------------
@pytest.mark.slow
def test_killed_run_resumes_with_every_fold_once(tmp_path: Path) -> None:
    """SIGKILL during fold C (after fold B's result), then the same command again."""
    run_dir = tmp_path / "run"
    folds = run_dir / "folds"
    command = [
        sys.executable,
        str(REPO / "train.py"),
        *TINY,
        "trainer.max_epochs=6",
        "fold=[B,C]",
        f"hydra.run.dir={run_dir}",
    ]
    proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 240
    while not (folds / "fold_C" / "checkpoints").exists():  # fold C's first epoch is done
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"run ended before fold C started: {proc.stderr.read().decode()[-2000:]}")
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    fold_b = folds / "fold_B.json"
    assert fold_b.is_file() and not (folds / "fold_C.json").exists()
    assert not (run_dir / "results.json").exists()
    b_bytes, b_mtime = fold_b.read_bytes(), fold_b.stat().st_mtime_ns
    # what a kill during the atomic write of fold C's result would leave behind
    stale = folds / ".fold_C.json.interrupted.tmp"
    stale.write_text('{"metrics": {"acc": 99.9')

    again = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=240)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "fold B: finished result found" in (run_dir / "train.log").read_text()
    assert (fold_b.read_bytes(), fold_b.stat().st_mtime_ns) == (b_bytes, b_mtime)
    assert sorted(p.name for p in folds.glob("fold_*.json")) == ["fold_B.json", "fold_C.json"]
    results = read(run_dir / "results.json")
    assert results["folds"] == ["B", "C"]
    assert results["per_fold"]["B"] == read(fold_b)["metrics"]
    assert results["per_fold"]["C"] == read(folds / "fold_C.json")["metrics"]
    assert results["per_fold"]["C"]["acc"] != 99.9


# -- folds in worker processes --------------------------------------------------------------------
@pytest.mark.slow
def test_parallel_folds_give_the_sequential_results(first, tmp_path: Path) -> None:
    _, out, _ = first
    sequential = run(make_cfg(tmp_path / "seq", "fold=[B,C]"))
    parallel = run(make_cfg(tmp_path / "par", "fold=[B,C]", "fold_workers=2"))
    assert parallel["folds"] == ["B", "C"] and list(parallel["per_fold"]) == ["B", "C"]
    assert parallel["per_fold"] == sequential["per_fold"]
    assert parallel["config_key"] == sequential["config_key"]  # fold_workers is not in the key
    for user in "BC":
        a = read(tmp_path / f"seq/folds/fold_{user}.json")
        b = read(tmp_path / f"par/folds/fold_{user}.json")
        assert a["predictions"] == b["predictions"] and a["fold"] == b["fold"]
    # and a sequential resume reuses the folds the workers finished
    again = run(make_cfg(tmp_path / "par", "fold=[B,C]"))
    assert again["per_fold"] == parallel["per_fold"]


@pytest.mark.parametrize("value", ["0", "two"])
def test_fold_workers_must_be_a_positive_count(tmp_path: Path, value: str) -> None:
    with pytest.raises(ConfigError, match="fold_workers"):
        run(make_cfg(tmp_path, f"fold_workers={value}"))
    assert not (tmp_path / "folds").exists()  # refused before anything was written


def _children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc (Linux)")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_killed_parallel_run_stops_its_workers_and_resumes(tmp_path: Path, sig: int) -> None:
    run_dir = tmp_path / "run"
    folds = run_dir / "folds"
    command = [
        sys.executable,
        str(REPO / "train.py"),
        *TINY,
        "trainer.max_epochs=10",
        "fold=[B,C,D]",
        "fold_workers=2",
        f"hydra.run.dir={run_dir}",
    ]
    proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 240
    while not list(folds.glob("fold_*/checkpoints")):  # a worker finished an epoch
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"run ended before training: {proc.stderr.read().decode()[-2000:]}")
        time.sleep(0.05)
    workers = [p for p in _children(proc.pid) if _alive(p)]
    assert workers, "no worker processes found"
    proc.send_signal(sig)
    proc.wait(timeout=60)
    proc.stderr.close()
    assert proc.returncode == (143 if sig == signal.SIGTERM else -signal.SIGKILL)
    deadline = time.monotonic() + 30
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(p) for p in workers), "workers outlived the run"
    assert not (run_dir / "results.json").exists()
    finished = {p.name for p in folds.glob("fold_*.json")}

    again = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=400)
    assert again.returncode == 0, again.stderr[-3000:]
    assert sorted(p.name for p in folds.glob("fold_*.json")) == [
        "fold_B.json",
        "fold_C.json",
        "fold_D.json",
    ]
    log_text = (run_dir / "train.log").read_text()
    for name in finished:
        assert f"fold {name[5]}: finished result found" in log_text
    assert read(run_dir / "results.json")["folds"] == ["B", "C", "D"]


def test_a_worker_loading_its_own_trials_loads_what_the_task_needs(tmp_path, monkeypatch) -> None:
    """A fold whose trials the worker loads itself (per-fold modalities) gets the same
    modalities as the main process: for task=context, the COMPASS states (its labels)."""
    from surgact.experiment import fold_data, fold_pool, tasks

    seen: dict[str, Any] = {}

    def fake_runner(task: str, model: str | None):
        def run_fold(cfg, trials, user, fold_dir, data_hash):
            seen["context"] = [t.context is not None for t in trials]
            return {}

        return run_fold

    class PerFoldSource:  # the synthetic source, as if a modality were stored per fold
        def __init__(self, source: Any) -> None:
            self.source = source

        def needs_fold(self, modalities) -> bool:
            return True

        def load(self, modalities, fold=None):
            return self.source.load(modalities)

    real = fold_data.config_source  # the registry-built source, wrapped
    monkeypatch.setattr(fold_data, "config_source", lambda c: PerFoldSource(real(c)))
    monkeypatch.setattr(tasks, "fold_runner", fake_runner)
    cfg = make_cfg(tmp_path, "task=context", "model=context", "features=k14")
    fold_pool._train_fold((cfg, ("B", tmp_path, None), "hash"))
    assert seen["context"] and all(seen["context"])
