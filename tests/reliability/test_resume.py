"""Mid-fold resume: a fold killed after some epochs continues from ``last.ckpt`` and ends exactly
where an uninterrupted run ends (weights, chosen epoch, metrics, predictions); a finished fold of
another config is still refused."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from factories import REPO, compose_cfg

from surgact.experiment.loop import ResumeError, run

# dropout, shuffling and early stopping state all have to survive the kill
RUN = [
    "data.users=BCD",
    "data.trials_per_user=[3,3]",
    "data.mean_duration_s=30",
    "latency_windows=0",
    "figures=false",
    "logger=csv",
    "fold=B",
    "trainer.max_epochs=6",
    "callbacks.early_stopping.patience=3",
    "trainer.enable_progress_bar=false",
]


def _kill_after_epoch(out: Path, epoch: int) -> None:
    """Start the run in a subprocess and SIGKILL it once ``last.ckpt`` holds ``epoch``."""
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    proc = subprocess.Popen(
        [sys.executable, "train.py", *RUN, f"hydra.run.dir={out}"],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    last = out / "folds" / "fold_B" / "checkpoints" / "last.ckpt"
    deadline = time.monotonic() + 600
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            if last.is_file():
                try:
                    saved = torch.load(last, map_location="cpu", weights_only=True)["epoch"]
                except (OSError, RuntimeError, EOFError, pickle.UnpicklingError):  # look again
                    saved = -1
                if saved >= epoch:
                    proc.send_signal(signal.SIGKILL)
                    break
            time.sleep(0.02)
    finally:
        if proc.poll() is None and time.monotonic() >= deadline:
            proc.kill()
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL, err.decode()[-2000:]


def _weights(out: Path) -> dict[str, torch.Tensor]:
    path = out / "folds" / "fold_B" / "checkpoints" / "best.ckpt"
    return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]


@pytest.mark.slow
def test_a_fold_killed_mid_fit_resumes_to_the_uninterrupted_result(tmp_path, caplog):
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    run(compose_cfg(*RUN, out=whole))
    expected = json.loads((whole / "folds" / "fold_B.json").read_text())
    assert expected["model_selection"]["epochs_run"] >= 3  # the kill below is mid-fit

    _kill_after_epoch(killed, epoch=1)
    fold_dir = killed / "folds" / "fold_B"
    assert not (killed / "folds" / "fold_B.json").exists()  # not finished
    assert (fold_dir / "checkpoints" / "last.ckpt").is_file()
    shutil.copytree(killed, tmp_path / "other")  # the same interruption, for another config

    with caplog.at_level("INFO", logger="surgact"):
        run(compose_cfg(*RUN, out=killed))
    assert "continuing the interrupted fit" in caplog.text
    got = json.loads((killed / "folds" / "fold_B.json").read_text())
    for key in ("metrics", "model_selection", "predictions"):
        if key == "model_selection":
            for entry in (got, expected):
                entry[key].pop("checkpoint")  # the path differs
        assert got[key] == expected[key], key
    a, b = _weights(whole), _weights(killed)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert not (fold_dir / "checkpoints" / "last.ckpt").exists()  # finished: nothing to resume

    # a finished fold refuses another config; an interrupted one restarts for it from scratch
    with pytest.raises(ResumeError, match=r"another config \(seed: 0 vs 1\)"):
        run(compose_cfg(*RUN, "seed=1", out=killed))
    caplog.clear()
    with caplog.at_level("INFO", logger="surgact"):
        run(compose_cfg(*RUN, "seed=1", "trainer.max_epochs=1", out=tmp_path / "other"))
    assert "interrupted attempt of another config or data discarded" in caplog.text
    restarted = json.loads((tmp_path / "other" / "folds" / "fold_B.json").read_text())
    assert restarted["model_selection"]["epochs_run"] == 1
