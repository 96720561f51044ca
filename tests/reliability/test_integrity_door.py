"""One door for files: what surgact reads stays a regular, bounded, typed file inside its root;
what it writes stays inside the run folder, is written atomically and, for a finished fold's
record, once. Each class is tested with the example that used to fail and others of its kind."""

from __future__ import annotations

import json
import os
import shutil
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from factories import REPO
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from surgact.commands import predict as predict_command
from surgact.errors import ConfigError, DataError, SurgactError
from surgact.experiment import loop
from surgact.experiment.fold_resume import prepare_attempt
from surgact.experiment.output import check_inside_output, check_output_dir, run_entries
from surgact.experiment.run_folder import RunFolder, fold_name
from surgact.models.network import build_net
from surgact.reporting.tables import build_report
from surgact.runtime.run_folder import run_header
from surgact.runtime.trained_run import finished_run, fold_models
from surgact.utils.files import (
    MAX_JSON_DEPTH,
    clean_temporaries,
    read_json,
    read_regular,
    within,
    write_atomic,
    write_once,
)
from surgact.utils.registry import module_class

TINY = [
    "++data.users=BCD",
    "++data.trials_per_user=[2,2]",
    "++data.mean_duration_s=10",
    "trainer.max_epochs=1",
    "trainer.enable_progress_bar=false",
    "latency_windows=0",
    "figures=false",
    "~logger",
    "fold=B",
]


def make_cfg(out: Path, *overrides: str) -> DictConfig:
    logged = any(o.startswith("logger=") for o in overrides)
    base = [o for o in TINY if not (logged and o == "~logger")]
    with initialize_config_dir(str(REPO / "conf"), version_base="1.3"):
        return compose("train", [*base, f"output_dir={out}", *overrides])


def files_of(folder: Path) -> dict[str, bytes | str]:
    """Every entry below ``folder`` (links as their target, not followed)."""
    found: dict[str, bytes | str] = {}
    for p in sorted(folder.rglob("*")):
        key = str(p.relative_to(folder))
        if p.is_symlink():
            found[key] = f"-> {os.readlink(p)}"
        elif p.is_file():
            found[key] = p.read_bytes()
        elif p.is_dir():
            found[key] = "dir"
        else:
            found[key] = "special"
    return found


def one_line(error: BaseException) -> str:
    text = str(error)
    assert isinstance(error, SurgactError), repr(error)
    assert text and "\n" not in text and "Traceback" not in text, text
    return text


@contextmanager
def no_hang(seconds: int = 20) -> Iterator[None]:
    """Fail (rather than hang) when the block takes longer than ``seconds``."""

    def expired(*_: Any) -> None:
        raise TimeoutError(f"hung for {seconds} s")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


# ----- reading: regular files, caps, UTF-8, depth, types ----------------------------------------
HEADER: dict[str, Any] = {
    "config": {
        "task": {"name": "recognition"},
        "features": {"name": "k14", "parts": ["k14", "g"]},
        "data": {"name": "synthetic", "surgical_task": "Suturing", "classes": [1, 2]},
        "model": {"_target_": "surgact.models.recognition.RecognitionModule"},
        "seed": 0,
    },
    "config_key": "k",
    "data_hash": "h",
    "folds": ["B"],
    "per_fold": {"B": {"acc": 50.0}},
}


def attack(path: Path, kind: str, outside: Path) -> None:
    """Replace the record at ``path`` by one bad kind of file."""
    if os.path.lexists(path):
        path.unlink()
    record = json.loads(json.dumps(HEADER if path.name == "results.json" else FOLD))
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "dev_zero":
        path.symlink_to("/dev/zero")
    elif kind == "folder":
        path.mkdir()
    elif kind == "link_outside":
        (outside / "record.json").write_text(json.dumps(record))
        path.symlink_to(outside / "record.json")
    elif kind == "bad_utf8":
        path.write_bytes(json.dumps(record).encode()[:-2] + b"\xff\xfe}")
    elif kind == "deep":
        path.write_text("[" * 200_000 + "]" * 200_000)
    elif kind == "deep_object":
        path.write_text('{"config": ' + '{"a": ' * 5000 + "1" + "}" * 5001)
    elif kind == "not_an_object":
        path.write_text("[1, 2, 3]")
    elif kind == "truncated":
        path.write_text(json.dumps(record)[:40])
    elif kind.startswith("field:"):  # e.g. field:config.data.classes="abc"
        dotted, value = kind.removeprefix("field:").split("=", 1)
        *parents, leaf = dotted.split(".")
        node = record
        for part in parents:
            node = node[part]
        node[leaf] = json.loads(value)
        path.write_text(json.dumps(record))
    else:
        raise AssertionError(kind)


FOLD: dict[str, Any] = {**HEADER, "held_out": "B", "metrics": {"acc": 50.0}}
ATTACKS = [
    "fifo",
    "dev_zero",
    "folder",
    "link_outside",
    "bad_utf8",
    "deep",
    "deep_object",
    "not_an_object",
    "truncated",
    'field:folds=["B/../../../x"]',
    'field:folds=[".."]',
    'field:config.data.classes="abc"',
    'field:config.data.classes=[1, "G2"]',
    "field:config.features.parts=3",
    'field:per_fold={"B": {"acc": "high"}}',
    'field:config_key=["k"]',
    "field:config=null",
]


def planted_run(root: Path) -> Path:
    run = root / "run"
    (run / "folds").mkdir(parents=True)
    (run / "results.json").write_text(json.dumps(HEADER))
    (run / "folds" / "fold_B.json").write_text(json.dumps(FOLD))
    (root / "outside").mkdir()
    return run


@pytest.mark.parametrize("kind", ATTACKS)
def test_a_bad_results_json_is_one_line_for_every_reader(tmp_path: Path, kind: str) -> None:
    run = planted_run(tmp_path)
    attack(run / "results.json", kind, tmp_path / "outside")
    (run / "folds" / "fold_B.json").unlink()  # the readers fall back on results.json
    readers = {
        "predict": lambda: finished_run(run),
        "stream": lambda: run_header(run, "B"),
        "report": lambda: build_report(run),
        "resume": lambda: RunFolder(run).read_results(),
    }
    for name, read in readers.items():
        with no_hang(), pytest.raises(SurgactError) as caught:
            read()
        assert "results.json" in one_line(caught.value), name


@pytest.mark.parametrize(
    "kind",
    [
        *ATTACKS[:9],
        'field:held_out="B/../../../x"',
        "field:held_out=2",
        'field:metrics={"acc": "70"}',
        "field:metrics=[1]",
        'field:classes="abc"',
        'field:predictions={"Suturing_B001": [1, 2]}',
    ],
)
def test_a_bad_fold_record_is_one_line_for_every_reader(tmp_path: Path, kind: str) -> None:
    run = planted_run(tmp_path)
    attack(run / "folds" / "fold_B.json", kind, tmp_path / "outside")
    record = run / "folds" / "fold_B.json"
    readers = {
        "stream": lambda: run_header(run, "B"),
        "report": lambda: build_report(run),
        "resume": lambda: loop.finished_fold(record, "k", "h", "B"),
    }
    for name, read in readers.items():
        with no_hang(), pytest.raises(SurgactError) as caught:
            read()
        assert "fold_B.json" in one_line(caught.value), name


def test_the_door_reads_regular_bounded_utf8_files_only(tmp_path: Path) -> None:
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "big").write_bytes(b"x" * 1000)
    (tmp_path / "bad").write_bytes(b'{"a": "\xc3\x28"}')
    (tmp_path / "folder").mkdir()
    cases = {
        "fifo": (tmp_path / "fifo", "a FIFO"),
        "/dev/zero": (Path("/dev/zero"), "a character device"),
        "/dev/null": (Path("/dev/null"), "a character device"),
        "folder": (tmp_path / "folder", "folder"),
        "missing": (tmp_path / "missing", "not found"),
    }
    for name, (path, problem) in cases.items():
        with no_hang(), pytest.raises(DataError, match=problem):
            read_json(path)
        assert name
    with pytest.raises(DataError, match="more than 100"):
        read_regular(tmp_path / "big", max_bytes=100)
    with pytest.raises(DataError, match="not UTF-8 text .byte 7"):
        read_json(tmp_path / "bad")
    (tmp_path / "deep.json").write_text("[" * (MAX_JSON_DEPTH + 1) + "]" * (MAX_JSON_DEPTH + 1))
    with pytest.raises(DataError, match=f"nested {MAX_JSON_DEPTH + 1} levels"):
        read_json(tmp_path / "deep.json")
    (tmp_path / "ok.json").write_text('{"s": "[[[[{{{{\\"", "a": [[1]]}')  # brackets in strings
    assert read_json(tmp_path / "ok.json")["a"] == [[1]]


def test_a_very_deep_tree_under_a_report_root_is_one_line(tmp_path: Path) -> None:
    deep = tmp_path / "root"
    (deep / "/".join(["d"] * 100)).mkdir(parents=True)  # deeper than any walk goes (64)
    with no_hang(), pytest.raises(SurgactError) as caught:
        build_report(deep)
    assert "nested more than" in one_line(caught.value)
    shutil.rmtree(deep, ignore_errors=True)


def test_a_path_that_leaves_its_root_is_refused(tmp_path: Path) -> None:
    root, outside = tmp_path / "root", tmp_path / "outside"
    (root / "sub").mkdir(parents=True)
    outside.mkdir()
    (outside / "secret").write_text("x")
    (root / "link").symlink_to(outside)
    (root / "sub" / "up").symlink_to("../..")
    (root / "file_link").symlink_to(outside / "secret")
    for path in ("link/secret", "sub/up/outside/secret", "file_link", "../outside/secret"):
        with pytest.raises(DataError, match="leads outside its folder"):
            within(root, path)
        with pytest.raises(DataError, match="leads outside its folder"):
            read_regular(root / path, root=root)
        with pytest.raises(DataError, match="leads outside its folder"):
            write_atomic(root / path, "y", root=root)
    assert (outside / "secret").read_text() == "x"
    assert within(root, "sub/new.json") == (root / "sub" / "new.json").resolve()


# ----- writing: atomic, once, no temporaries left --------------------------------------------
def test_a_record_is_written_once_and_a_failed_write_leaves_no_temporary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "fold_B.json"
    write_once(path, "first")
    with pytest.raises(DataError, match="written once"):
        write_once(path, "second")
    assert path.read_text() == "first"

    def killed(*_: Any) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        write_atomic(tmp_path / "results.json", "x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fold_B.json"]


def test_temporaries_of_a_killed_write_are_removed_and_nothing_else(tmp_path: Path) -> None:
    (tmp_path / "folds" / "fold_B" / "checkpoints").mkdir(parents=True)
    left = [
        tmp_path / ".results.json.abc123.tmp",
        tmp_path / "folds" / ".fold_B.json.x.tmp",
        tmp_path / "folds" / "fold_B" / "checkpoints" / ".best.ckpt.q.tmp",
    ]
    kept = [tmp_path / "notes.tmp", tmp_path / "folds" / "fold_B.json"]
    for path in left + kept:
        path.write_text("x")
    (tmp_path / "outside.tmp").mkdir()
    (tmp_path / "outside.tmp" / ".keep.tmp").write_text("x")
    (tmp_path / "folds" / "fold_B" / ".link.tmp").symlink_to(tmp_path / "outside.tmp" / ".keep.tmp")
    clean_temporaries(tmp_path / "folds")
    assert not any(p.exists() for p in left[1:]) and left[0].exists()
    assert all(p.exists() for p in kept)
    assert (tmp_path / "outside.tmp" / ".keep.tmp").exists()  # links are not followed


def test_a_mistyped_or_special_attempt_starts_the_fold_afresh(tmp_path: Path) -> None:
    for content in ('{"config_key": 1, "data_hash": "h"}', "[", '{"config_key": "k"}', None):
        fold_dir = tmp_path / "folds" / "fold_B"
        shutil.rmtree(tmp_path / "folds", ignore_errors=True)
        (fold_dir / "checkpoints").mkdir(parents=True)
        (fold_dir / "checkpoints" / "last.ckpt").write_text("stale")
        if content is None:
            os.mkfifo(fold_dir / "attempt.json")
        else:
            (fold_dir / "attempt.json").write_text(content)
        with no_hang():
            assert prepare_attempt(fold_dir, "k", "h", resume=True) is False
        assert not (fold_dir / "checkpoints").exists()
        assert json.loads((fold_dir / "attempt.json").read_text())["config_key"] == "k"


# ----- names read back ------------------------------------------------------------------------
@pytest.mark.parametrize(
    "fold", ["B/../../../x", "..", ".hidden", "", "B/C", "B\x00", None, True, 1.5, ["B"]]
)
def test_a_fold_name_must_be_one_plain_part(fold: Any) -> None:
    with pytest.raises(ConfigError, match="not a fold key"):
        fold_name(fold)
    with pytest.raises(ConfigError, match="not a fold key"):
        RunFolder("/tmp/x").best_checkpoint(fold)


def test_plain_fold_names_pass() -> None:
    for fold in ("B", "1", "Knot_Tying", 3):
        assert RunFolder("/r").fold_record(fold) == Path(f"/r/folds/fold_{fold}.json")


def test_records_with_the_old_fold_key_are_refused_in_one_line(tmp_path: Path) -> None:
    """A fold record or a checkpoint written before the fold key was held_out is refused,
    naming the new key; a record with held_out is read."""
    import torch

    from surgact.experiment.checkpoints import read_checkpoint
    from surgact.experiment.run_folder import OLD_FOLD_KEY

    folder = RunFolder(tmp_path / "run")
    folder.write_fold("B", {OLD_FOLD_KEY: "B", "metrics": {"acc": 1.0}})
    with pytest.raises(DataError, match="now 'held_out'") as refused:
        folder.read_fold("B")
    assert len(str(refused.value).splitlines()) == 1
    folder.write_fold("C", {"held_out": "C", "metrics": {"acc": 1.0}})
    assert folder.read_fold("C")["held_out"] == "C"
    checkpoint = tmp_path / "old.ckpt"
    meta = {"task": "recognition", OLD_FOLD_KEY: "B"}
    torch.save({"state_dict": {}, "hyper_parameters": {"meta": meta}}, checkpoint)
    with pytest.raises(DataError, match="checkpoint meta .*now 'held_out'"):
        read_checkpoint(checkpoint)
    torch.save({"state_dict": {}, "hyper_parameters": {"meta": {"held_out": "B"}}}, checkpoint)
    assert read_checkpoint(checkpoint)["hyper_parameters"]["meta"] == {"held_out": "B"}


@pytest.mark.parametrize(
    "target",
    [
        "surgact.models.recognition.torch.nn.Identity",
        "surgact.models.recognition.nn.Identity",
        "torch.nn.Identity",
        "surgact.models.recognition.GestureRecognizer.__init__",
        "surgact.models.recognition_offline.OfflineRecognizer.forward",
        "surgact.models.recognition.RecognitionModule",  # a module, not a network
        "os.system",
        None,
        3,
    ],
)
def test_a_network_is_built_from_its_exact_registered_name(target: Any) -> None:
    with pytest.raises(ConfigError, match="not a surgact network"):
        build_net({"_target_": target}, in_dim=3, n_classes=2)


def test_a_module_and_an_applied_run_are_looked_up_by_exact_name(tmp_path: Path) -> None:
    for name in (
        "surgact.models.recognition.torch.nn.Identity",
        "surgact.models.recognition.RecognitionModule.load_from_checkpoint",
        "surgact.models.recognition.RecognitionModulex",
    ):
        with pytest.raises(ConfigError, match="not a surgact recognition model"):
            module_class(name, "recognition", "checkpoint x")
        run = planted_run(tmp_path / name.replace(".", "_"))
        header = json.loads(json.dumps(HEADER))
        header["config"]["model"]["_target_"] = name
        (run / "results.json").write_text(json.dumps(header))
        with pytest.raises(ConfigError, match="keeps no Lightning checkpoint"):
            finished_run(run)


# ----- locations a run writes to ----------------------------------------------------------------
@pytest.mark.parametrize(
    "overrides",
    [
        ["logger=csv", "logger.csv.save_dir=file:///tmp/elsewhere"],
        ["logger=csv", "logger.csv.save_dir=file:/tmp/elsewhere"],
        ["logger=csv", "logger.csv.name=../../x"],
        ["logger=csv", "+logger.csv.version=../../../x"],
        ["logger=tensorboard", "+logger.tensorboard.sub_dir=../../.."],
        ["logger=tensorboard", "logger.tensorboard.save_dir=/tmp"],
        ["logger=mlflow", "logger.mlflow.tracking_uri=sqlite:////tmp/elsewhere.db"],
        ["logger=mlflow", "logger.mlflow.tracking_uri=sqlite:///../elsewhere.db"],
        ["logger=mlflow", "logger.mlflow.tracking_uri=postgresql://db/x"],
        ["logger=mlflow", "logger.mlflow.artifact_location=/tmp/artifacts"],
        ["logger=wandb", "logger.wandb.save_dir=/tmp"],
        [
            "+trainer.profiler._target_=lightning.pytorch.profilers.SimpleProfiler",
            "+trainer.profiler.dirpath=/tmp/elsewhere",
        ],
        [
            "+trainer.profiler._target_=lightning.pytorch.profilers.SimpleProfiler",
            "+trainer.profiler.filename=../../p",
        ],
        ["+trainer.default_root_dir=/tmp"],
    ],
)
def test_a_logger_or_profiler_location_outside_the_run_is_refused(
    tmp_path: Path, overrides: list[str]
) -> None:
    out = tmp_path / "run"
    cfg = make_cfg(out, *[o for o in overrides if not o.startswith("~")])
    with pytest.raises(ConfigError) as caught:
        check_inside_output(cfg, out)
    assert one_line(caught.value).startswith(("logger.", "trainer."))
    with pytest.raises(ConfigError):
        loop.run(cfg)  # refused before anything is claimed
    assert not out.exists()


def test_the_default_locations_are_inside_the_run(tmp_path: Path) -> None:
    for logger in ("csv", "tensorboard", "mlflow", "wandb", "many"):
        check_inside_output(make_cfg(tmp_path / "run", f"logger={logger}"), tmp_path / "run")
    remote = make_cfg(
        tmp_path / "run", "logger=mlflow", "logger.mlflow.tracking_uri=https://mlflow.example"
    )
    check_inside_output(remote, tmp_path / "run")  # a tracking server writes nothing here


def test_output_dir_must_be_a_folder_of_its_own(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "thesis.tex").write_text("mine")
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "file_link").symlink_to(tmp_path / "a_file")
    refused = {
        Path("/"): "filesystem root",
        REPO: "holds the repository",
        REPO.parent: "holds the repository",
        tmp_path: "holds the working directory",
        tmp_path / "notes": "not a run folder",
        tmp_path / "a_file": "not a folder",
        tmp_path / "file_link": "not a folder",
    }
    for out, problem in refused.items():
        with pytest.raises(ConfigError, match=problem):
            check_output_dir(out, run_entries(make_cfg(out)))
    with pytest.raises(ConfigError, match="filesystem root"):
        loop.run(make_cfg(Path("/")))
    assert (tmp_path / "notes" / "thesis.tex").read_text() == "mine"
    for out in (tmp_path / "new", tmp_path / "new" / "deeper"):
        check_output_dir(out)
    (tmp_path / "empty").mkdir()
    check_output_dir(tmp_path / "empty")


@pytest.mark.parametrize(
    "entry", ["folds", "folds/fold_B", "folds/fold_B/checkpoints", ".hydra", "train.log", "csv"]
)
def test_a_link_inside_the_run_folder_that_leads_outside_is_refused(
    tmp_path: Path, entry: str
) -> None:
    out, outside = tmp_path / "run", tmp_path / "outside"
    (out / "folds").mkdir(parents=True)
    (outside / "kept").mkdir(parents=True)
    (outside / "kept" / "best.ckpt").write_text("someone else's")
    (outside / "log").write_text("someone else's log")
    target = outside / ("log" if entry == "train.log" else "kept")
    link = out / entry
    if link.exists():
        shutil.rmtree(link)
    link.parent.mkdir(parents=True, exist_ok=True)
    link.symlink_to(target)
    before_out, before_outside = files_of(out), files_of(outside)
    with pytest.raises(SurgactError) as caught:
        loop.run(make_cfg(out, "logger=csv" if entry == "csv" else "figures=false"))
    assert "outside" in one_line(caught.value)  # a logger's folder: named by its setting
    assert files_of(out) == before_out and files_of(outside) == before_outside


def test_a_crash_inside_a_library_leaves_the_folder_as_it_was(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def crash(*_: Any) -> dict[str, Any]:
        raise RuntimeError("a library failed")

    monkeypatch.setattr(loop, "fold_runner", lambda *_: crash)
    new = tmp_path / "new"
    with pytest.raises(RuntimeError):
        loop.run(make_cfg(new))
    assert not new.exists()  # created by the lock, removed again
    old = tmp_path / "old"
    (old / "folds" / "fold_B" / "checkpoints").mkdir(parents=True)
    (old / "folds" / "fold_B" / "attempt.json").write_text('{"config_key": "x", "data_hash": "y"}')
    (old / "folds" / "fold_B" / "checkpoints" / "last.ckpt").write_text("interrupted")
    before = files_of(old)
    with pytest.raises(RuntimeError):
        loop.run(make_cfg(old))
    after = files_of(old)
    assert after.keys() <= before.keys()  # nothing added (the discarded attempt stays gone)
    assert after["folds/fold_B/attempt.json"] == before["folds/fold_B/attempt.json"]


# ----- with a finished run (trains) -------------------------------------------------------------
@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished one-fold (B) LOUO run of kinematic features (predict applies it)."""
    out = tmp_path_factory.mktemp("door") / "finished"
    loop.run(make_cfg(out, "features=k14"))
    return out


@pytest.fixture
def run_copy(finished: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "run"
    shutil.copytree(finished, copy, symlinks=True)
    return copy


@pytest.mark.slow
def test_an_identical_rerun_after_a_new_commit_rewrites_nothing(
    run_copy: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (run_copy / ".results.json.killed.tmp").write_text("half")  # a killed write's temporary
    (run_copy / "folds" / ".fold_B.json.x.tmp").write_text("half")
    before = files_of(run_copy)
    monkeypatch.setattr(
        loop, "provenance", lambda: {"git": "a-new-commit", "versions": {}, "platform": "x"}
    )
    results = loop.run(make_cfg(run_copy, "features=k14"))
    after = files_of(run_copy)
    assert {k: v for k, v in before.items() if not k.endswith(".tmp")} == after
    recorded = json.loads((run_copy / "results.json").read_text())
    assert results["provenance"] == recorded["provenance"] != {"git": "a-new-commit"}
    assert results["wall_time_s"] == recorded["wall_time_s"]


@pytest.mark.slow
def test_a_finished_fold_record_is_never_rewritten(run_copy: Path) -> None:
    record = run_copy / "folds" / "fold_B.json"
    with pytest.raises(DataError, match="written once"):
        RunFolder(run_copy).write_fold("B", {"held_out": "B", "metrics": {"acc": 100.0}})
    assert json.loads(record.read_text())["metrics"]["acc"] != 100.0


@pytest.mark.slow
def test_a_fold_name_read_back_cannot_lead_outside(run_copy: Path, tmp_path: Path) -> None:
    outside = tmp_path / "x" / "checkpoints"
    outside.mkdir(parents=True)
    shutil.copy(run_copy / "folds/fold_B/checkpoints/best.ckpt", outside / "best.ckpt")
    results = json.loads((run_copy / "results.json").read_text())
    results["folds"] = ["B/../../../x"]
    (run_copy / "results.json").write_text(json.dumps(results))
    with pytest.raises(DataError, match="folds.0"):
        finished_run(run_copy)
    results["folds"] = ["B"]
    (run_copy / "results.json").write_text(json.dumps(results))
    shutil.rmtree(run_copy / "folds" / "fold_B" / "checkpoints")
    (run_copy / "folds" / "fold_B" / "checkpoints").symlink_to(outside)
    with pytest.raises(DataError, match="leads outside its folder"):
        fold_models(finished_run(run_copy))


@pytest.mark.slow
def test_predict_overwrite_replaces_each_output_whole(
    finished: Path, tmp_path: Path, jigsaws_mini: Path
) -> None:
    kinematics = jigsaws_mini / "JIGSAWS/Suturing/kinematics/AllGestures/Suturing_B001.txt"
    out = tmp_path / "labels"
    argv = ["--run", str(finished), "--kinematics", str(kinematics), "--out", str(out)]
    assert predict_command.main(argv) == 0
    inodes = {p.name: p.stat().st_ino for p in out.iterdir()}
    with pytest.raises(ConfigError, match="already exist"):
        predict_command.main(argv)
    (out / ".Suturing_B001.txt.killed.tmp").write_text("half")
    assert predict_command.main([*argv, "--overwrite"]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(inodes)  # no temporary left
    # each file was replaced by a rename (a new inode), never rewritten in place
    assert all(p.stat().st_ino != inodes[p.name] for p in out.iterdir())


@pytest.mark.parametrize("make", [os.mkfifo, lambda p: Path(p).write_text("x")])
def test_a_write_into_a_folder_that_is_something_else_is_one_line(tmp_path: Path, make) -> None:
    """A fold folder that is a FIFO or a file (e.g. a damaged run folder being resumed)."""
    blocker = tmp_path / "folds" / "fold_B"
    blocker.parent.mkdir()
    make(blocker)
    with pytest.raises(DataError, match="should be a folder but is") as error:
        write_atomic(blocker / "attempt.json", "{}")
    assert len(str(error.value).splitlines()) == 1
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["fold_B", "folds"]


def test_a_run_folder_names_its_finished_folds_and_a_fold_folders_checkpoints(
    tmp_path: Path,
) -> None:
    from surgact.experiment.run_folder import best_checkpoint_in, interrupted_fits

    folder = RunFolder(tmp_path)
    assert folder.finished_folds() == []
    for fold in ("C", "B"):
        folder.write_fold(fold, {"held_out": fold, "metrics": {"acc": 0.5}})
    folder.fold_dir("D").mkdir()  # a started fold without a record is not finished
    assert folder.finished_folds() == ["B", "C"]
    assert folder.best_checkpoint("B") == best_checkpoint_in(folder.fold_dir("B"))
    assert best_checkpoint_in(folder.fold_dir("B")).parent == folder.checkpoints("B")
    inner = folder.fold_dir("B") / "inner_CD"
    last = inner / "checkpoints" / "last.ckpt"
    last.parent.mkdir(parents=True)
    last.write_bytes(b"")
    assert interrupted_fits(folder.fold_dir("B")) == [last]
    assert interrupted_fits(folder.fold_dir("E")) == []
