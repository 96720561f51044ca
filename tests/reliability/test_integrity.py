"""Nothing read from a run folder or a data root runs code, loses a result, writes outside its
folder or passes silently wrong; bad input is one line. One test (or more) per class of failure,
each with the example that used to fail."""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from factories import REPO, TINY_RUN, TINY_TRAINING, compose_cfg, make_cfg

from surgact.commands.check_data import main as check_data
from surgact.commands.stream import check_test_trial, load_trial
from surgact.config import problems
from surgact.data import jigsaws_format
from surgact.data.cache import ArrayCache
from surgact.data.jigsaws import JigsawsSource
from surgact.errors import ConfigError, DataError
from surgact.experiment.checkpoints import (
    AtomicCheckpointIO,
    load_context_checkpoint,
    recognition_class,
)
from surgact.experiment.fold_data import load_data
from surgact.experiment.loop import ResumeError, finished_fold, run
from surgact.experiment.metric_names import recorded_metric_names
from surgact.experiment.output import check_writable
from surgact.reporting.render import write_report
from surgact.reporting.tables import build_report, user_skills
from surgact.train import check_objective
from surgact.utils.files import read_regular
from surgact.utils.provenance import write_json_atomic
from surgact.utils.registry import build_source

KIN = Path("JIGSAWS/Suturing/kinematics/AllGestures")
TRS = Path("JIGSAWS/Suturing/transcriptions")


def files_of(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def read(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished one-fold (B) LOUO run."""
    out = tmp_path_factory.mktemp("finished")
    run(make_cfg(out))
    return out


@pytest.fixture
def run_copy(finished: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "run"
    shutil.copytree(finished, copy)
    # the recorded output_dir moves with the copy (the config key ignores it)
    return copy


@pytest.fixture
def mini_copy(jigsaws_mini: Path, tmp_path: Path) -> Path:
    root = tmp_path / "data"
    shutil.copytree(jigsaws_mini, root)
    return root


# -- 1. nothing read back from disk runs code ------------------------------------------------------
PLANTED = [
    {"_target_": "os.makedirs", "name": "PWNED"},
    {"_target_": "torch.load", "f": "x.pt", "weights_only": False},
    {"_target_": "surgact.data.synthetic.np.save", "file": "PWNED.npy", "arr": [1]},
    {"_target_": "surgact.data.synthetic.SyntheticSource.__init__"},
    {
        "_target_": "surgact.data.multi_surgical_task.MultiSurgicalTaskSource",
        "tasks": ["Suturing"],
        "per_surgical_task": "os.makedirs",
        "name": "PWNED",
    },
    {
        "_target_": "surgact.data.multi_surgical_task.MultiSurgicalTaskSource",
        "tasks": ["Suturing"],
        "per_surgical_task": {"_target_": "os.makedirs", "_partial_": True, "name": "PWNED"},
    },
    {
        "_target_": "surgact.data.synthetic.SyntheticSource",
        "seed": {"_target_": "os.makedirs", "name": "PWNED"},
    },
]


@pytest.mark.parametrize("node", PLANTED)
def test_a_planted_data_source_is_refused_not_built(
    node: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError, match="not a|unexpected"):
        build_source(node, "config.data")
    with pytest.raises(ConfigError):
        user_skills({"data": {**node, "name": "synthetic"}})
    assert not list(tmp_path.iterdir())  # nothing ran


@pytest.mark.slow
def test_replay_rebuilds_the_source_from_the_registry(run_copy: Path, tmp_path: Path) -> None:
    fold_file = run_copy / "folds/fold_B.json"
    record = read(fold_file)
    trial = record["fold"]["test"][0]
    features, positions = load_trial(run_copy, "B", trial)  # the registered source: loads
    assert len(features) == len(positions) > 0
    target = tmp_path / "PWNED"
    record["config"]["data"] = {"_target_": "os.makedirs", "name": str(target)}
    fold_file.write_text(json.dumps(record))
    with pytest.raises(ConfigError, match="not a surgact data source"):
        load_trial(run_copy, "B", trial)
    assert not target.exists()


@pytest.mark.parametrize(
    "name",
    [
        "surgact.models.recognition.nn.Linear",  # an attribute chain under surgact.models
        "surgact.models.recognition.RecognitionModule.load_from_checkpoint",
        "surgact.models.prediction.PredictionModule",  # a surgact model, not a recognition one
        "os.system",
    ],
)
def test_checkpoint_module_is_an_exact_registered_name(name: str, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="is not a surgact recognition model"):
        recognition_class(tmp_path / "best.ckpt", {"module": name})
    path = tmp_path / "context.ckpt"
    meta = {"module": name.replace("recognition", "context")}
    torch.save({"state_dict": {}, "hyper_parameters": {"meta": meta}}, path)
    with pytest.raises(ConfigError, match="is not a surgact context model"):
        load_context_checkpoint(path)


def test_a_fifo_in_the_data_root_is_refused_not_read(mini_copy: Path, tmp_path: Path) -> None:
    fifo = mini_copy / TRS / "Suturing_B001.txt"  # a transcript with its kinematics
    fifo.unlink()
    os.mkfifo(fifo)
    with pytest.raises(DataError, match="found a FIFO"):
        read_regular(fifo, "transcript")
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "surgact.commands.cli",
            "check-data",
            "--root",
            str(mini_copy / "JIGSAWS"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO / "src")},
    )
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert f"{fifo}: expected a regular transcript file, found a FIFO" in done.stdout
    kin = mini_copy / KIN / "Suturing_B001.txt"
    kin.unlink()
    os.mkfifo(kin)
    source = JigsawsSource(mini_copy / "JIGSAWS", "Suturing")
    with pytest.raises(DataError, match="FIFO|not found"):
        source.fingerprint(["kinematics"])


# -- 2. a finished result is never replaced or misused --------------------------------------------
@pytest.mark.slow
def test_another_protocol_into_a_finished_folder_is_refused(run_copy: Path) -> None:
    before = files_of(run_copy)
    cfg = make_cfg(run_copy, "fold_protocol=loso", "fold=1", "task.datamodule.val=none")
    with pytest.raises(ResumeError, match="results of another config"):
        run(cfg)
    assert files_of(run_copy) == before


@pytest.mark.slow
def test_a_fold_file_must_be_the_fold_it_is_filed_as(run_copy: Path) -> None:
    shutil.copy(run_copy / "folds/fold_B.json", run_copy / "folds/fold_C.json")
    before = files_of(run_copy)
    with pytest.raises(ResumeError, match="filed as fold C but holds the result of fold 'B'"):
        run(make_cfg(run_copy, "fold=C"))
    with pytest.raises(ConfigError, match="filed as fold C but holds the result of fold 'B'"):
        check_test_trial(run_copy, "C", "Suturing_C001")
    assert files_of(run_copy) == before


@pytest.mark.slow
def test_a_nan_metric_is_saved_and_resumed(run_copy: Path) -> None:
    path = run_copy / "folds/fold_B.json"
    record = read(path)
    record["metrics"]["edit"] = float("nan")
    write_json_atomic(path, record)  # written as null (JSON has no NaN)
    assert read(path)["metrics"]["edit"] is None
    resumed = finished_fold(path, record["config_key"], record["data_hash"])
    assert np.isnan(resumed["metrics"]["edit"])
    results = run(make_cfg(run_copy))  # resumes fold B: no TypeError
    assert np.isnan(results["per_fold"]["B"]["edit"]) and results["summary"]["edit"]["mean"] != 0
    assert read(run_copy / "results.json")["summary"]["edit"]["mean"] is None


def test_a_failed_checkpoint_write_leaves_the_old_file(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "checkpoints" / "best.ckpt"
    io = AtomicCheckpointIO()
    io.save_checkpoint({"state_dict": {"w": torch.ones(3)}}, path)
    old = path.read_bytes()
    real_save = torch.save

    def disk_full(obj: Any, f: Any, *args: Any, **kwargs: Any) -> None:
        real_save(obj, f, *args, **kwargs)
        if hasattr(f, "truncate"):
            f.truncate(10)  # half a file, then the disk is full
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", disk_full)
    with pytest.raises(DataError, match="could not write the checkpoint.*No space left"):
        io.save_checkpoint({"state_dict": {"w": torch.zeros(3)}}, path)
    assert path.read_bytes() == old and os.listdir(path.parent) == ["best.ckpt"]


@pytest.mark.slow
def test_a_run_refused_after_the_claim_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "run"
    done = subprocess.run(
        [
            sys.executable,
            "train.py",
            *TINY_RUN,
            f"hydra.run.dir={out}",
            "+trainer.max_steps=0",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO / "src")},
    )
    assert done.returncode == 2 and "Traceback" not in done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "training took no optimizer step" in errors[0]
    assert not out.exists() or not any(out.iterdir())  # no .hydra/, train.log, folds/


# -- 3. nothing silently wrong ---------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("override", ["+trainer.max_steps=0", "+trainer.limit_train_batches=0"])
def test_zero_optimizer_steps_is_an_error_not_a_result(override: str, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no optimizer step"):
        run(make_cfg(tmp_path, override))
    assert not (tmp_path / "results.json").exists() and not (tmp_path / "folds").exists()


@pytest.mark.parametrize(
    ("classes", "message"),
    [
        ("[1,1,2,3,4,5,6,8,9,10,11]", r"data.classes=\[1, 1, 2, .*: \[1\] listed twice"),
        ("[G1,G2]", "data.classes=.*'G1'.*must be list\\[int\\]"),
        ("[0,1]", "data.classes=.*must be >= 1"),
    ],
)
def test_bad_class_lists_are_refused(classes: str, message: str, tmp_path: Path) -> None:
    found = "\n".join(problems(make_cfg(tmp_path, f"data.classes={classes}")))
    assert re.search(message, found), found


def test_fewer_classes_than_the_labels_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"data.classes \['G1', 'G2'\] lacks gesture"):
        run(make_cfg(tmp_path, "data.classes=[1,2]"))
    assert not any(tmp_path.iterdir())


def test_a_trial_copied_under_another_name_is_refused(mini_copy: Path, tmp_path: Path) -> None:
    for folder in (KIN, TRS):
        shutil.copy(
            mini_copy / folder / "Suturing_B001.txt", mini_copy / folder / "Suturing_D001.txt"
        )
    assert check_data(["--root", str(mini_copy / "JIGSAWS")]) == 1
    cfg = make_cfg(
        tmp_path,
        "data=jigsaws",
        f"data.root={mini_copy / 'JIGSAWS'}",
        "features=k14",
        "fold=B",
        *TINY_TRAINING,
        tiny=False,
    )
    with pytest.raises(
        DataError,
        match="identical kinematics under different trial names.*"
        "Suturing_B001.txt = .*Suturing_D001.txt",
    ):
        load_data(cfg)


def test_check_data_names_the_copied_trial(mini_copy: Path, capsys) -> None:
    for folder in (KIN, TRS):
        shutil.copy(
            mini_copy / folder / "Suturing_C005.txt", mini_copy / folder / "Suturing_E009.txt"
        )
    assert check_data(["--root", str(mini_copy / "JIGSAWS")]) == 1
    out = capsys.readouterr().out
    assert "identical kinematics under different trial names" in out and "E009" in out


def test_a_value_beyond_float32_is_refused(mini_copy: Path) -> None:
    path = mini_copy / KIN / "Suturing_B001.txt"
    lines = path.read_text().splitlines(keepends=True)
    values = lines[3].split()
    values[5] = "1e39"
    lines[3] = "  ".join(values) + "\n"
    path.write_text("".join(lines))
    with pytest.raises(DataError, match="line 4: value 1e\\+39 overflows float32 .* column 6"):
        jigsaws_format.read_kinematics(path)
    _, found = jigsaws_format.kinematics_problems(path)
    assert any("line 4: value 1e+39 overflows float32" in p for p in found)


def test_cache_sees_an_edit_that_keeps_size_and_mtime(mini_copy: Path, tmp_path: Path) -> None:
    path = mini_copy / KIN / "Suturing_B001.txt"
    cache = ArrayCache(tmp_path / "cache", jigsaws_format.N_COLUMNS)
    first = cache.load(path, jigsaws_format.read_kinematics)
    st = path.stat()
    text = path.read_bytes()
    i = next(j for j, c in enumerate(text) if chr(c).isdigit() and chr(c) != "7")
    path.write_bytes(text[:i] + b"7" + text[i + 1 :])
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # size and mtime as before
    assert (path.stat().st_size, path.stat().st_mtime_ns) == (st.st_size, st.st_mtime_ns)
    edited = cache.load(path, jigsaws_format.read_kinematics)
    np.testing.assert_array_equal(edited, jigsaws_format.read_kinematics(path))
    assert not np.array_equal(edited, first)


# -- 4. nothing written outside its folder ---------------------------------------------------------
@pytest.mark.parametrize("name", ["../../../../X", "/tmp/X", "sub/../../X", "-1"])
def test_a_checkpoint_file_name_stays_in_its_folder(name: str, tmp_path: Path) -> None:
    found = problems(make_cfg(tmp_path, f"callbacks.model_checkpoint.filename={name}"))
    assert any(
        "callbacks.model_checkpoint.filename" in p
        and ("inside its folder" in p or "must be a file name" in p)
        for p in found
    ), found


def test_a_logger_folder_outside_the_run_is_refused(tmp_path: Path) -> None:
    cfg = make_cfg(
        tmp_path / "run",
        "logger=csv",
        f"logger.csv.save_dir={tmp_path / 'elsewhere'}",
        *TINY_RUN[:-1],
        tiny=False,
    )
    with pytest.raises(ConfigError, match="logger.csv.save_dir=.*outside output_dir"):
        run(cfg)
    assert not (tmp_path / "elsewhere").exists() and not (tmp_path / "run").exists()


@pytest.mark.slow
def test_report_file_names_from_json_fields_stay_in_the_folder(
    finished: Path, tmp_path: Path
) -> None:
    root = tmp_path / "results"
    shutil.copytree(finished, root / "a")
    shutil.copytree(finished, root / "b")
    path = root / "b/folds/fold_B.json"
    record = read(path)
    record["config"]["fold_protocol"] = "../../../../escaped"
    path.write_text(json.dumps(record))
    (root / "b/results.json").unlink()
    out = tmp_path / "deep" / "er" / "report"
    before = set(tmp_path.rglob("*"))
    written = write_report(build_report(root), out, ("csv",))
    assert any("escaped" in p.name for p in written)  # the protocol's table, renamed
    assert all(p.resolve().parent == out.resolve() for p in written)
    assert {p for p in set(tmp_path.rglob("*")) - before if out not in (p, *p.parents)} == {
        tmp_path / "deep",
        tmp_path / "deep" / "er",
    }


# -- 5. one line, not a traceback or a hang -------------------------------------------------------
def test_seed_out_of_range_is_one_problem(tmp_path: Path) -> None:
    assert problems(make_cfg(tmp_path, "seed=-1")) == ["seed=-1: must be >= 0"]
    too_big = problems(make_cfg(tmp_path, "seed=4294967296"))
    assert too_big == ["seed=4294967296: must be <= 4294967295"]


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (("task=prediction", "model=recognition"), "a recognition model, not for task=prediction"),
        (
            ("task=recognition", "model=context_offline"),
            "a context model, not for task=recognition",
        ),
        (("task=context", "model=recognition_hgb"), "a recognition model, not for task=context"),
    ],
)
def test_a_model_that_does_not_fit_the_task_is_refused(overrides, message, tmp_path) -> None:
    with pytest.raises(ConfigError, match=message):
        run(make_cfg(tmp_path / "run", *overrides))
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_stream_refuses_a_trial_that_is_not_the_folds_test_trial(run_copy: Path) -> None:
    record = read(run_copy / "folds/fold_B.json")
    trained_on = record["fold"]["train"][0]
    with pytest.raises(ConfigError, match=f"--trial {trained_on}: not a test trial of fold B"):
        check_test_trial(run_copy, "B", trained_on)
    check_test_trial(run_copy, "B", record["fold"]["test"][0])
    with pytest.raises(ConfigError, match="not a fold key"):
        check_test_trial(run_copy, "../B", trained_on)


def test_an_unwritable_folder_is_refused_by_trying_to_write(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot write into /proc"):
        check_writable(Path("/proc/surgact-run"), "hydra.run.dir")
    check_writable(tmp_path / "new" / "run", "hydra.run.dir")
    assert not list(tmp_path.iterdir())  # the probe leaves nothing


@pytest.mark.parametrize("objective", ["foo", "val_foo", "acc; rm -rf /", "ACC"])
def test_an_objective_that_names_no_metric_is_refused_first(objective: str) -> None:
    names = recorded_metric_names(compose_cfg())
    with pytest.raises(ConfigError, match="not a metric name of task=recognition"):
        check_objective(objective, False, names, "recognition")


@pytest.mark.parametrize(
    ("overrides", "fine", "refused"),
    [
        ((), ("acc", "val_acc", "f1@50", "decoded_edit", "window_acc"), ("auc", "rmse_mean")),
        (("task=context", "features=k14"), ("needle_state/f1", "val_f1"), ("val_needle_state/f1",)),
        (("task=prediction",), ("gt_f1@10", "change_time_err_ms", "acc_step_10"), ("acc_step_11",)),
        (
            ("task=errors",),
            ("auc", "bacc", "alarm/flagged", "val_alarm/alarm_ms"),
            ("val_acc", "f1@10"),
        ),
    ],
)
def test_the_objective_names_come_from_the_task_s_metrics(
    overrides: tuple[str, ...], fine: tuple[str, ...], refused: tuple[str, ...]
) -> None:
    """The names the metric code reports (e.g. errors' ``auc``, which an ending-based guess
    refused), for the task of the config; a name of another task's metrics is refused."""
    cfg = compose_cfg(*overrides)
    names = recorded_metric_names(cfg)
    for objective in fine:
        check_objective(objective, False, names, str(cfg.task.name))
    for objective in refused:
        with pytest.raises(ConfigError, match="not a metric name"):
            check_objective(objective, False, names, str(cfg.task.name))
    if "acc" not in names:  # the default objective: a plain run returns nothing, a sweep refuses
        check_objective("acc", False, names, str(cfg.task.name))
        with pytest.raises(ConfigError, match="not a metric name"):
            check_objective("acc", True, names, str(cfg.task.name))
