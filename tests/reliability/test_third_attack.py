"""The third attack's examples (docs/archive/2026-12-25_attack.md): new examples of the five
classes, each refused where files are opened or settings accepted (one line), never a
traceback, a crash or a change outside the folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from factories import TINY_RUN, compose_cfg, train_py

from surgact.errors import ConfigError, DataError
from surgact.experiment.preflight import preflight_problems
from surgact.experiment.run_folder import RunFolder
from surgact.utils.files import check_folder, check_tree, make_folder, parse_json


def _problems(*overrides: str) -> list[str]:
    return preflight_problems(compose_cfg(*TINY_RUN, *overrides), outputs=False)


# class 1: writes outside the run folder, through a hard link
def test_a_hard_link_to_a_file_outside_the_run_folder_is_refused(tmp_path: Path) -> None:
    """A resumed run appends to ``train.log`` in place: hard-linked to a file elsewhere, that
    file grew by the run's log."""
    run, outside = tmp_path / "run", tmp_path / "outside.txt"
    (run / "folds" / "fold_B").mkdir(parents=True)
    outside.write_text("keep")
    os.link(outside, run / "train.log")
    with pytest.raises(DataError, match="train.log.*a hard link .2 names, 1 of them"):
        RunFolder(run).check()
    assert outside.read_text() == "keep"


def test_hard_links_within_the_run_folder_are_fine(tmp_path: Path) -> None:
    (tmp_path / "a").write_text("x")
    (tmp_path / "sub").mkdir()
    os.link(tmp_path / "a", tmp_path / "sub" / "b")
    check_tree(tmp_path)


# class 1 / 5: an output folder that is a file, a FIFO or below a device
@pytest.mark.parametrize("kind", ["file", "fifo", "below_a_device"])
def test_an_out_folder_that_is_no_folder_is_one_line(tmp_path: Path, kind: str) -> None:
    target = tmp_path / "out"
    if kind == "file":
        target.write_text("x")
    elif kind == "fifo":
        os.mkfifo(target)
    else:
        target = Path("/dev/null/out")
    with pytest.raises(ConfigError, match=r"^--out=.*name a folder$"):
        check_folder(target, "--out")
    with pytest.raises(ConfigError, match=r"^--out="):
        make_folder(target, "--out")


def test_report_out_on_a_file_is_refused_before_any_run_is_read(tmp_path: Path) -> None:
    from surgact.reporting.report import main as report

    (tmp_path / "out").write_text("x")
    with pytest.raises(ConfigError, match="--out=.*: a file; name a folder"):
        report([str(tmp_path / "missing_runs"), "--out", str(tmp_path / "out")])
    assert (tmp_path / "out").read_text() == "x"


# class 5: command-line counts bounded as settings are; unknown names one line
@pytest.mark.parametrize(
    ("argv", "problem"),
    [
        (["latency", "--n", "1000000000000"], "--n: 1000000000000 is not in [1, 100000]"),
        (["latency", "--n", "-1"], "--n: -1 is not in [1, 100000]"),
        (["latency", "--threads", "100000000"], "--threads: 100000000 is not in [1, 4096]"),
        (["data", "--root", ".", "--repeats", "0"], "--repeats: 0 is not in [1, 1000000]"),
    ],
)
def test_bench_counts_are_bounded(
    argv: list[str], problem: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--threads 100000000`` crashed the process (OpenMP), ``--n 10**12`` asked numpy for 7 TB."""
    from surgact.commands.bench.cli import main as bench

    with pytest.raises(SystemExit) as stop:
        bench(argv)
    assert stop.value.code == 2
    assert problem in capsys.readouterr().err


def test_bench_unknown_backends_and_groups_are_one_line(tmp_path: Path) -> None:
    from surgact.commands.bench.cli import main as bench
    from surgact.commands.bench.latency import group_graphs

    out = str(tmp_path / "b.json")
    with pytest.raises(ConfigError, match=r"--backends: unknown \['nope'\]"):
        bench(["latency", "--backends", "nope", "--out", out])
    with pytest.raises(ConfigError, match=r"--groups '../x': unknown feature part"):
        group_graphs("../x")
    assert not (tmp_path / "b.json").exists()


def test_check_data_counts_are_bounded(capsys: pytest.CaptureFixture[str]) -> None:
    from surgact.commands.check_data import parser as check_data_parser

    with pytest.raises(SystemExit):
        check_data_parser().parse_args(["--root", ".", "--window", "1000000000"])
    assert "--window: 1000000000 is not in [1, 3000]" in capsys.readouterr().err


# class 5: settings torch or numpy refuse only once a fold trains
@pytest.mark.parametrize(
    ("override", "problem"),
    [
        ("model.optimizer.betas=[1.5,0.9]", "model.optimizer / model.scheduler: torch refuses"),
        ("data.seed=-1", "data.seed=-1: must be >= 0"),
        ("data.seed=4294967296", "data.seed=4294967296: must be <= 4294967295"),
    ],
)
def test_settings_a_library_refuses_are_one_line_in_the_preflight(
    override: str, problem: str
) -> None:
    found = _problems(override)
    assert len(found) == 1 and found[0].startswith(problem), found


# class 3 / 5: a fit Lightning refuses for its settings
@pytest.mark.slow
@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        (["+trainer.limit_train_batches=0.01"], "training took no optimizer step"),
        (
            [
                "callbacks.early_stopping.monitor=val/nope",
                "callbacks.model_checkpoint.monitor=val/nope",
            ],
            "monitor='val/nope'",
        ),
    ],
)
def test_a_fit_lightning_refuses_is_one_line_and_leaves_no_folder(
    tmp_path: Path, overrides: list[str], needle: str
) -> None:
    from factories import assert_one_line_error

    run = tmp_path / "run"
    proc = train_py(*TINY_RUN, *overrides, f"hydra.run.dir={run}")
    assert_one_line_error(proc, needle)
    assert not run.exists() or not any(run.iterdir())


# class 5: JSON a reader cannot read one way only
def test_a_json_key_given_twice_is_refused(tmp_path: Path) -> None:
    """``{"folds": ["B/../../x"], ..., "folds": ["B"]}``: json keeps the last, another reader
    the first."""
    text = '{"folds": ["B/../../x"], "x": 1, "folds": ["B"]}'
    with pytest.raises(DataError, match="key 'folds' given twice"):
        parse_json(text, tmp_path / "results.json", "results")
    assert parse_json('{"a": {"b": 1}, "b": 2}', tmp_path / "r.json") == {"a": {"b": 1}, "b": 2}


# class 1: a relative run folder (``--run outputs/x``): its paths were checked at the wrong place
def test_paths_under_a_relative_root_are_checked_where_they_are(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``surgact predict --run outputs/x`` looked for ``outputs/x/outputs/x/folds/...`` (and a
    link on the real path was not seen)."""
    from surgact.utils.files import read_regular, within

    monkeypatch.chdir(tmp_path)
    (tmp_path / "outputs" / "x" / "folds").mkdir(parents=True)
    (tmp_path / "outside").mkdir()
    (tmp_path / "outside" / "best.ckpt").write_text("not yours")
    (tmp_path / "outputs" / "x" / "folds" / "fold_B").symlink_to(tmp_path / "outside")
    root = Path("outputs/x")
    (root / "results.json").write_text("{}")
    assert within(root, root / "results.json") == (tmp_path / "outputs/x/results.json").resolve()
    assert read_regular(root / "results.json", root=root) == b"{}"
    with pytest.raises(DataError, match="leads outside its folder"):
        within(root, root / "folds" / "fold_B" / "best.ckpt")
    with pytest.raises(DataError, match="leads outside its folder"):
        RunFolder(root).inside(RunFolder(root).best_checkpoint("B").parent.parent / "best.ckpt")
    assert within(root, "folds") == (tmp_path / "outputs/x/folds").resolve()  # a name inside


# class 5: the counts of Lightning's callbacks, bounded as the Trainer's are
@pytest.mark.parametrize(
    ("override", "problem"),
    [
        (
            "callbacks.early_stopping.patience=-1",
            "callbacks.early_stopping.patience=-1: must be >=",
        ),
        ("+callbacks.early_stopping.min_delta=nan", "callbacks.early_stopping.min_delta=nan: must"),
        ("callbacks.model_checkpoint.save_top_k=-5", "callbacks.model_checkpoint.save_top_k=-5"),
    ],
)
def test_callback_counts_are_checked_in_the_preflight(override: str, problem: str) -> None:
    found = _problems(override)
    assert len(found) == 1 and found[0].startswith(problem), found
