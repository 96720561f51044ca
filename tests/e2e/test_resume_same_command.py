"""Resume by the same command: a run interrupted by SIGTERM is found again by the same command
(its timestamped run dir is new) and continued in its own folder, from the interrupted fold's
last epoch; finished folds are not retrained and their records stay as written."""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from factories import REPO, TINY_TRAINING

from surgact.experiment.output import interrupted_run
from surgact.experiment.run_folder import RunFolder

RUN = [
    "data.users=BCD",
    "data.trials_per_user=[2,2]",
    "data.mean_duration_s=20",
    "fold=[B,C]",
    *TINY_TRAINING,
    "trainer.max_epochs=3",
    "callbacks.early_stopping.patience=10",
]


def _command(root: Path) -> list[str]:
    # the default run dir's form: a timestamped folder under an output root
    return [sys.executable, "train.py", *RUN, f"hydra.run.dir={root}/" + "${now:%H-%M-%S}"]


def _terminate_in_fold_c(root: Path) -> Path:
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    proc = subprocess.Popen(
        _command(root), cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    deadline = time.monotonic() + 300
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            for last in root.glob("*/folds/fold_C/checkpoints/last.ckpt"):
                try:
                    saved = torch.load(last, map_location="cpu", weights_only=True)["epoch"]
                except (OSError, RuntimeError, EOFError, pickle.UnpicklingError):
                    saved = -1
                if saved >= 0:
                    proc.send_signal(signal.SIGTERM)
                    deadline = 0
            time.sleep(0.02)
    finally:
        if proc.poll() is None and deadline:
            proc.kill()
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err.decode()[-2000:]
    (folder,) = [p for p in root.iterdir() if p.is_dir()]
    return folder


@pytest.mark.slow
def test_the_same_command_continues_the_interrupted_run(tmp_path: Path) -> None:
    root = tmp_path / "outputs"
    folder = _terminate_in_fold_c(root)
    record_b = (folder / "folds" / "fold_B.json").read_bytes()
    assert not (folder / "folds" / "fold_C.json").exists()
    assert (folder / "folds" / "fold_C" / "checkpoints" / "last.ckpt").is_file()
    time.sleep(1.1)  # the next second: the same command gets a new timestamped run dir

    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    again = subprocess.run(
        _command(root), cwd=REPO, env=env, capture_output=True, text=True, timeout=300
    )
    assert again.returncode == 0, again.stderr[-2000:]
    assert f"continuing the interrupted run in {folder}" in again.stdout
    assert "fold_C: continuing the interrupted fit after epoch" in again.stdout
    assert [p for p in root.iterdir()] == [folder]  # no second folder is left
    assert (folder / "folds" / "fold_B.json").read_bytes() == record_b  # written once
    results = json.loads((folder / "results.json").read_text())
    assert results["folds"] == ["B", "C"]
    selection = json.loads((folder / "folds" / "fold_C.json").read_text())["model_selection"]
    assert selection["epochs_run"] == 3
    assert "fold_C: continuing" in (folder / "train.log").read_text()


def _attempt(folder: Path, key: str, fold: str = "B") -> None:
    (folder / "folds" / f"fold_{fold}").mkdir(parents=True)
    (folder / "folds" / f"fold_{fold}" / "attempt.json").write_text(
        json.dumps({"config_key": key, "data_hash": "h"})
    )


def test_only_an_interrupted_run_of_the_same_key_is_continued(tmp_path: Path) -> None:
    new = tmp_path / "12-00-09"
    new.mkdir()
    _attempt(tmp_path / "12-00-01", "other")  # another config
    _attempt(tmp_path / "12-00-02", "k")  # interrupted, this config
    finished = tmp_path / "12-00-03"
    _attempt(finished, "k")
    (finished / "folds" / "fold_B.json").write_text(
        json.dumps({"config_key": "k", "data_hash": "h", "held_out": "B", "metrics": {}})
    )
    (finished / "results.json").write_text("{}")
    (tmp_path / "12-00-04").symlink_to(tmp_path / "12-00-02")  # a link is never followed
    assert interrupted_run(tmp_path, "k", new) == tmp_path / "12-00-02"
    assert interrupted_run(tmp_path, "none", new) is None
    # fold records of the key without results.json: killed between two folds
    between = tmp_path / "12-00-05"
    (between / "folds").mkdir(parents=True)
    (between / "folds" / "fold_B.json").write_text(
        json.dumps({"config_key": "k", "data_hash": "h", "held_out": "B", "metrics": {}})
    )
    assert interrupted_run(tmp_path, "k", new) == between
    assert RunFolder(between).recorded_folds()
