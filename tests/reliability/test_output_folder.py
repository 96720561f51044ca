"""The output folder (issue 15): locked, unchanged when refused, writable or refused in one line,
resumable where it lives now, summarized whole, never written when only given for reading."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from factories import TINY_RUN, assert_one_line_error, make_cfg, train_py
from omegaconf import OmegaConf
from test_robustness import plant_fold, snapshot

from surgact.errors import ConfigError
from surgact.experiment import output
from surgact.experiment.loop import ResumeError, config_key, run
from surgact.experiment.output import locked
from surgact.experiment.preflight import OutputFolderCheck
from surgact.experiment.tasks.prediction import own_recognition_dir

WITH_LOGGERS = [o for o in TINY_RUN if o != "~logger"] + ["logger=many"]  # TensorBoard + CSV


@pytest.mark.slow
def test_second_run_into_a_locked_folder_is_refused(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    (run_dir / "folds").mkdir(parents=True)
    (run_dir / "results.json").write_text("{}")
    before = snapshot(run_dir)
    with locked(run_dir):  # a first run is writing here
        proc = train_py(*TINY_RUN, f"hydra.run.dir={run_dir}")
    assert_one_line_error(proc, str(run_dir), "another run is writing into this folder")
    assert snapshot(run_dir) == before and not (run_dir / ".hydra").exists()


def test_the_lock_is_released_when_its_holder_is_killed(tmp_path: Path) -> None:
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from pathlib import Path; "
            "from surgact.experiment.output import locked\n"
            f"with locked(Path({str(tmp_path)!r})):\n print('held', flush=True); time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout.readline().strip() == "held"
    with pytest.raises(ConfigError, match="locked"), locked(tmp_path):
        pass
    holder.send_signal(signal.SIGKILL)
    holder.wait(timeout=30)
    holder.stdout.close()
    with locked(tmp_path):  # free again
        pass


@pytest.mark.slow
def test_a_refused_resume_changes_nothing_in_the_folder(tmp_path: Path) -> None:
    """Hydra's record (.hydra/*.yaml) and train.log still describe the run that is there."""
    run_dir = tmp_path / "run"
    first = train_py(*TINY_RUN, f"hydra.run.dir={run_dir}")
    assert first.returncode == 0, first.stderr[-2000:]
    assert (run_dir / ".hydra" / "config.yaml").is_file() and (run_dir / "train.log").is_file()
    before = snapshot(run_dir)
    proc = train_py(*TINY_RUN, "seed=1", f"hydra.run.dir={run_dir}")
    assert_one_line_error(proc, "holds results of another config")
    assert snapshot(run_dir) == before


def test_unwritable_output_folder_is_one_line(tmp_path: Path, monkeypatch) -> None:
    """Read-only folders: as root (which may write anyway) a failing write is simulated; the
    check tries to create a file (``os.access`` says yes to root even where writing fails)."""
    ro = tmp_path / "ro"
    ro.mkdir()
    if os.geteuid() != 0:
        ro.chmod(0o555)
        try:
            proc = train_py(*TINY_RUN, f"hydra.run.dir={ro / 'run'}")
        finally:
            ro.chmod(0o755)
        assert_one_line_error(proc, str(ro), "cannot write into")
    real_mkstemp = tempfile.mkstemp

    def refused(*args, **kwargs):
        if Path(kwargs.get("dir", "")) == ro:
            raise PermissionError(errno.EACCES, "Permission denied")
        return real_mkstemp(*args, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", refused)
    with pytest.raises(ConfigError, match=f"output_dir={ro}: cannot write into {ro}"):
        run(make_cfg(ro))
    assert list(ro.iterdir()) == []
    for hook, key in (("on_run_start", "run"), ("on_multirun_start", "sweep")):
        config = OmegaConf.create({"hydra": {key: {"dir": str(ro / "x")}}})
        with pytest.raises(SystemExit) as exit_:
            getattr(OutputFolderCheck(), hook)(config)
        assert exit_.value.code == 2
    file = tmp_path / "file"
    file.write_text("x")
    with pytest.raises(ConfigError, match="is a file, not a folder"):
        output.check_writable(file / "run")


@pytest.mark.slow
def test_a_moved_run_folder_resumes(tmp_path: Path) -> None:
    """The config key does not hold the folder's location (loggers' save dirs derive from it)."""
    first = tmp_path / "first"
    results = run(make_cfg(first, *WITH_LOGGERS, tiny=False))
    moved = tmp_path / "moved"
    shutil.move(first, moved)
    checkpoint = moved / "folds" / "fold_B" / "checkpoints" / "best.ckpt"
    stamp = checkpoint.stat().st_mtime_ns
    again = run(make_cfg(moved, *WITH_LOGGERS, tiny=False))
    assert again["per_fold"] == results["per_fold"]
    assert checkpoint.stat().st_mtime_ns == stamp  # reused, not retrained
    assert config_key(make_cfg(first)) == config_key(make_cfg(moved))


@pytest.mark.slow
def test_a_restarted_fold_clears_its_earlier_logs(tmp_path: Path) -> None:
    stale = [
        tmp_path / "tensorboard" / "fold_B" / "events.out.tfevents.0.killed",
        tmp_path / "csv" / "fold_B" / "metrics.csv",
    ]
    for path in stale:
        path.parent.mkdir(parents=True)
        path.write_text("from a killed attempt")
    run(make_cfg(tmp_path, *WITH_LOGGERS, tiny=False))
    assert not stale[0].exists()
    assert "killed attempt" not in stale[1].read_text()
    assert list((tmp_path / "tensorboard" / "fold_B").glob("events.out.tfevents.*"))


@pytest.mark.slow
def test_rerunning_one_fold_keeps_every_finished_fold_in_the_summary(tmp_path: Path) -> None:
    cfg = make_cfg(tmp_path, "fold=all")
    plant_fold(cfg, tmp_path)  # B
    c = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    c.update(held_out="C", metrics={"acc": 70.0, "edit": 50.0})
    (tmp_path / "folds" / "fold_C.json").write_text(json.dumps(c))
    results = run(make_cfg(tmp_path, "fold=B"))
    b, c = {"acc": 55.5, "edit": 40.0}, {"acc": 70.0, "edit": 50.0}
    assert results["per_fold"] == {"B": b, "C": c}
    assert results["summary"]["acc"]["mean"] == pytest.approx(62.75)
    assert results["folds"] == ["B", "C"] and results["folds_this_run"] == ["B"]
    written = json.loads((tmp_path / "results.json").read_text())
    assert written["per_fold"] == results["per_fold"]


def test_a_foreign_fold_not_asked_for_is_refused(tmp_path: Path) -> None:
    plant_fold(make_cfg(tmp_path), tmp_path)
    other = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    other.update(held_out="C", config_key="0" * 64)
    (tmp_path / "folds" / "fold_C.json").write_text(json.dumps(other))
    before = snapshot(tmp_path)
    with pytest.raises(ResumeError, match="fold_C.json: this output folder holds results"):
        run(make_cfg(tmp_path))
    assert snapshot(tmp_path) == before


@pytest.mark.slow
def test_a_recognition_dir_given_for_reading_is_never_written(tmp_path: Path) -> None:
    """Its fold's checkpoint is missing: the model is trained into this run instead."""
    given = tmp_path / "other_run" / "folds"
    given.mkdir(parents=True)
    (given / "fold_B.json").write_text('{"mine": true}')
    before = snapshot(given.parent)
    out = tmp_path / "run"
    cfg = make_cfg(
        out,
        "task=prediction",
        "features=k14_g",
        "task.gestures=recognized",
        f"task.recognition.dir={given}",
        "+task.recognition.trainer.max_epochs=1",  # the default recognizer, not its 30 epochs
    )
    run(cfg)
    assert snapshot(given.parent) == before
    own = own_recognition_dir(cfg)
    assert (own / "fold_B" / "checkpoints" / "best.ckpt").is_file()
    record = json.loads((own / "fold_B.json").read_text())
    assert len(record["data_hash"]) == 64 and record["config"]["features"]["parts"] == ["k14"]
    fold = json.loads((out / "folds" / "fold_B.json").read_text())
    assert fold["recognition"]["checkpoint"].startswith(str(own))
