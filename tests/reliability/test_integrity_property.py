"""Property: whatever a careless user sets or a damaged data root holds, a run ends with a result
or a clear error (never a traceback), writes nothing outside its folder, and leaves an earlier
finished result as it was. Settings and data files are mutated at random (hypothesis); tiny data,
one epoch, a handful of examples."""

from __future__ import annotations

import json
import os
import re
import shutil
import stat
from pathlib import Path
from typing import Any

import pytest
from factories import TINY_TRAINING, make_cfg
from hydra.errors import HydraException
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from omegaconf.errors import OmegaConfBaseException

from surgact.commands.check_data import main as check_data
from surgact.errors import SurgactError
from surgact.experiment.loop import run

# A few examples per test in the suite, the same ones on every run (derandomized, so a CI run
# is reproducible); SURGACT_PROPERTY_EXAMPLES=200 for a thorough search with fresh random draws.
EXAMPLES = int(os.environ.get("SURGACT_PROPERTY_EXAMPLES", "8"))
SEARCH = "SURGACT_PROPERTY_EXAMPLES" in os.environ
KEYS = [
    "seed",
    "trainer.max_epochs",
    "+trainer.max_steps",
    "+trainer.limit_train_batches",
    "task.datamodule.window",
    "task.datamodule.batch_size",
    "task.datamodule.train_stride",
    "task.datamodule.val",
    "data.classes",
    "fold",
    "fold_protocol",
    "objective",
    "resume",
    "callbacks.model_checkpoint.filename",
    "features.name",
    "model.net.d_model",
    "model.net.n_heads",
    "model.net.dropout",
    "threads",
    "data.surgical_task",
]
VALUES = st.one_of(
    st.sampled_from(
        [
            "-1",
            "0",
            "1",
            "2",
            "4294967296",
            "1e39",
            "nan",
            "-inf",
            "null",
            "''",
            "foo",
            "../../x",
            "/tmp/x",
            "G1",
            "[]",
            "[1,1]",
            "[G1,G2]",
            "[1,2]",
            "true",
            "loso",
            "C",
            "[B,B]",
            "none",
            "user",
        ]
    ),
    st.integers(-3, 70).map(str),
)
SETTING = st.tuples(st.sampled_from(KEYS), VALUES)


def outcome(cfg: Any, out: Path) -> str:
    """'result' or 'refused'; anything but a SurgactError (a traceback) fails the test."""
    try:
        results = run(cfg)
    except SurgactError as error:
        lines = str(error).splitlines()
        assert lines and all(line.strip() and "Traceback" not in line for line in lines)
        return "refused"
    assert results["summary"] and (out / "results.json").is_file()
    return "result"


def tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def written_outside(sandbox: Path, before: set[Path], allowed: list[Path]) -> list[Path]:
    return sorted(
        p
        for p in set(sandbox.rglob("*")) - before
        if not any(a == p or a in p.parents for a in allowed)
    )


@pytest.fixture(scope="module")
def sandbox(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder holding one finished run (``finished/``); runs are started from inside it."""
    root = tmp_path_factory.mktemp("sandbox")
    run(make_cfg(root / "finished"))
    return root


def _fold_record(folder: Path) -> tuple[bytes, Any]:
    """The finished fold B: its file, and its row of ``results.json`` (a run may add folds)."""
    results = json.loads((folder / "results.json").read_text())
    return (folder / "folds/fold_B.json").read_bytes(), results["per_fold"]["B"]


@pytest.mark.slow
@settings(
    max_examples=EXAMPLES,
    derandomize=not SEARCH,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(changes=st.lists(SETTING, min_size=1, max_size=3), into_finished=st.booleans())
def test_random_settings_end_in_a_result_or_one_clear_error(
    sandbox: Path,
    changes: list[tuple[str, str]],
    into_finished: bool,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(sandbox)
    finished = sandbox / "finished"
    record = _fold_record(finished)
    out = finished if into_finished else sandbox / f"run_{len(list(sandbox.iterdir()))}"
    before = set(sandbox.rglob("*"))
    try:
        cfg = make_cfg(out, *(f"{key}={value}" for key, value in changes))
    except (HydraException, OmegaConfBaseException, ValueError):
        return  # refused by Hydra's own override parser (one line on the command line)
    outcome(cfg, out)
    assert written_outside(sandbox, before, [out]) == []
    assert _fold_record(finished) == record  # the finished fold, byte for byte, and its row
    if out != finished:
        shutil.rmtree(out, ignore_errors=True)


KIN = Path("JIGSAWS/Suturing/kinematics/AllGestures")
TRS = Path("JIGSAWS/Suturing/transcriptions")
TRIALS = ["Suturing_B001", "Suturing_B002", "Suturing_C005", "Suturing_E003"]


def damage(root: Path, kind: str, trial: str, where: float, value: str) -> None:
    """One random damage of a data root (a copy of the mini JIGSAWS fixture)."""
    folder = KIN if kind.startswith("kin") else TRS
    path = root / folder / f"{trial}.txt"
    data = path.read_bytes()
    at = int(where * max(len(data) - 1, 0))
    if kind.endswith("byte"):
        path.write_bytes(data[:at] + value.encode()[:1] + data[at + 1 :])
    elif kind.endswith("value"):
        tokens = data.split(b" ")
        tokens[int(where * (len(tokens) - 1))] = value.encode()
        path.write_bytes(b" ".join(tokens))
    elif kind.endswith("truncate"):
        path.write_bytes(data[:at])
    elif kind.endswith("fifo"):
        path.unlink()
        os.mkfifo(path)
    elif kind.endswith("delete"):
        path.unlink()
    elif kind == "copy_trial":  # the same recording under another user's name
        for sub in (KIN, TRS):
            shutil.copy(root / sub / f"{trial}.txt", root / sub / f"Suturing_D00{at % 10}.txt")


DAMAGE = st.tuples(
    st.sampled_from(
        [
            "kin_byte",
            "kin_value",
            "kin_truncate",
            "kin_fifo",
            "kin_delete",
            "tr_byte",
            "tr_value",
            "tr_truncate",
            "tr_fifo",
            "copy_trial",
        ]
    ),
    st.sampled_from(TRIALS),
    st.floats(0, 1),
    st.sampled_from(["1e39", "nan", "x", "-", "\n", "G99", "G1", "0", "", "\x00"]),
)


@pytest.mark.slow
@settings(
    max_examples=EXAMPLES,
    derandomize=not SEARCH,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(damages=st.lists(DAMAGE, min_size=1, max_size=2))
def test_random_damage_of_a_data_root_ends_in_a_result_or_one_clear_error(
    jigsaws_mini: Path,
    tmp_path_factory: pytest.TempPathFactory,
    damages: list,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    sandbox = tmp_path_factory.mktemp("damaged")
    monkeypatch.chdir(sandbox)
    root = sandbox / "data"
    shutil.copytree(jigsaws_mini, root)
    for kind, trial, where, value in damages:
        if (root / (KIN if kind.startswith("kin") else TRS) / f"{trial}.txt").is_file():
            damage(root, kind, trial, where, value)
    before = set(sandbox.rglob("*"))
    assert check_data(["--root", str(root / "JIGSAWS")]) in (0, 1, 2)  # returns, never hangs
    out = sandbox / "run"
    cfg = make_cfg(
        out,
        *TINY_TRAINING,
        "data=jigsaws",
        f"data.root={root / 'JIGSAWS'}",
        "features=k14",
        "fold=C",
        "task.datamodule.val=none",
        tiny=False,
    )
    outcome(cfg, out)
    assert written_outside(sandbox, before, [out]) == []


# ----- a damaged run folder: every reader of it ------------------------------------------------
RUN_ENTRIES = [
    "results.json",
    "folds/fold_B.json",
    "folds/fold_B/attempt.json",
    "folds/fold_B/checkpoints/best.ckpt",
    "folds/fold_B",
    "folds",
]
RUN_DAMAGE = st.tuples(
    st.sampled_from(RUN_ENTRIES),
    st.sampled_from(
        [
            "link_outside",
            "link_up",
            "fifo",
            "dev_zero",
            "bad_bytes",
            "deep",
            "truncate",
            "mistype",
            "delete",
            "hardlink_outside",
            "duplicate_key",
        ]
    ),
    st.floats(0, 1),
    st.sampled_from(['"abc"', "3", "null", '[1, "x"]', '{"a": 1}', "true", '"B/../../../x"']),
)


def _copy_entry(source: str, target: str) -> None:
    """Copy one entry of a damaged folder: a FIFO is made anew, never opened (that would block)."""
    if stat.S_ISFIFO(os.lstat(source).st_mode):
        os.mkfifo(target)
    else:
        shutil.copy2(source, target)


def damage_run(run: Path, outside: Path, entry: str, kind: str, where: float, value: str) -> None:
    """One damage of a copy of a finished run folder; ``outside`` is a folder beside it."""
    path = run / entry
    if not os.path.lexists(path) or not (path.is_dir() or path.is_file()) or path.is_symlink():
        return  # damaged already (a link, a FIFO): never read through it here
    if kind == "hardlink_outside" and path.is_file():  # the file's one content, two names
        copy = outside / f"copy_{len(list(outside.iterdir()))}"
        shutil.copy(path, copy)
        path.unlink()
        os.link(copy, path)
        return
    if kind in ("link_outside", "link_up", "fifo", "dev_zero", "delete"):
        copy = outside / f"copy_{len(list(outside.iterdir()))}"
        if path.is_dir() and not path.is_symlink():
            # a link in it stays a link, a FIFO (an earlier damage) stays a FIFO
            shutil.copytree(path, copy, symlinks=True, copy_function=_copy_entry)
            shutil.rmtree(path)
        else:
            shutil.copy(path, copy, follow_symlinks=False)
            path.unlink()
        if kind == "link_outside":
            path.symlink_to(copy)
        elif kind == "link_up":
            path.symlink_to("../" * (len(Path(entry).parts) + 1) + outside.name + "/" + copy.name)
        elif kind == "fifo":
            os.mkfifo(path)
        elif kind == "dev_zero":
            path.symlink_to("/dev/zero")
        return
    if path.is_dir():
        return
    data = path.read_bytes()
    at = int(where * max(len(data) - 1, 0))
    if kind == "bad_bytes":
        path.write_bytes(data[:at] + b"\xff\xc3" + data[at + 2 :])
    elif kind == "deep":
        path.write_text("[" * 200_000 + "]" * 200_000)
    elif kind == "truncate":
        path.write_bytes(data[:at])
    elif kind in ("mistype", "duplicate_key") and path.suffix == ".json":
        try:
            record = json.loads(data)
        except (ValueError, RecursionError):
            return  # damaged already (truncated, bad bytes, deep): nothing to mistype
        if not isinstance(record, dict) or not record:
            return
    if kind == "mistype" and path.suffix == ".json":
        fields = sorted(record)
        record[fields[int(where * (len(fields) - 1))]] = json.loads(value)
        path.write_text(json.dumps(record))
    elif kind == "duplicate_key" and path.suffix == ".json":  # a field given twice
        field = sorted(record)[int(where * (len(record) - 1))]
        path.write_text("{" + f"{json.dumps(field)}: {value}, " + json.dumps(record)[1:])


def readers_of(folder: Path) -> dict[str, Any]:
    from surgact.commands.stream import check_test_trial
    from surgact.reporting.tables import build_report
    from surgact.runtime.trained_run import finished_run, fold_models

    return {
        "resume": lambda: run(make_cfg(folder)),
        "predict": lambda: fold_models(finished_run(folder)),
        "stream": lambda: check_test_trial(folder, "B", "Suturing_B001"),
        "report": lambda: build_report(folder),
    }


def tree_of(folder: Path) -> dict[str, Any]:
    """Every entry below ``folder``, links as their targets (never followed)."""
    found: dict[str, Any] = {}
    for p in sorted(folder.rglob("*")):
        if p.is_symlink():
            found[str(p.relative_to(folder))] = os.readlink(p)
        elif p.is_file():
            found[str(p.relative_to(folder))] = p.read_bytes()
        else:
            found[str(p.relative_to(folder))] = "dir" if p.is_dir() else "special"
    return found


# -- extreme numbers in every bounded setting ------------------------------------------------------
BOUNDED_SIZES = [
    "model.net.d_model",
    "model.net.ff_dim",
    "model.net.kernel_size",
    "model.net.pool_kernel",
    "model.net.n_layers",
    "model.net.n_heads",
    "task.datamodule.window",
    "task.datamodule.batch_size",
    "task.datamodule.train_stride",
    "latency_windows",
    "fold_workers",
]
BOUNDED_AMOUNTS = [  # floats and long loops: only values that are refused or cheap
    "model.scheduler.lr_factor",
    "model.scheduler.warmup_steps",
    "model.optimizer.weight_decay",
    "data.mean_duration_s",
    "data.difficulty",
    "data.seed",
    "model.net.dropout",
    "model.optimizer.eps",
    "model.optimizer.lr",
    "trainer.max_epochs",
]
EXTREME = ["-1", "0", "1e9", "100000", "2147483648", "-1e9", "inf", "-inf", "nan", "1e-320"]
EXTREME_SETTING = st.one_of(
    st.tuples(
        st.sampled_from(BOUNDED_SIZES), st.sampled_from([*EXTREME, "1", "2", "3001", "4097"])
    ),
    st.tuples(st.sampled_from(BOUNDED_AMOUNTS), st.sampled_from(EXTREME)),
)


@pytest.mark.slow
@settings(
    max_examples=EXAMPLES,
    derandomize=not SEARCH,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(damages=st.lists(RUN_DAMAGE, min_size=1, max_size=2))
# found by a random draw on 2026-12-24: a fold folder that holds a FIFO, then moved outside
@example(
    damages=[
        ("folds/fold_B/attempt.json", "fifo", 0.0, '"abc"'),
        ("folds/fold_B", "link_outside", 0.0, '"abc"'),
    ]
)
def test_random_damage_of_a_run_folder_ends_in_a_result_or_one_clear_error(
    sandbox: Path,
    tmp_path_factory: pytest.TempPathFactory,
    damages: list,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Links (outside, up, hard), FIFOs, /dev/zero, bad bytes, 200,000-deep and mistyped JSON, a
    JSON key given twice in a finished run folder: resume, predict, stream and report each end
    in a result or one line, never a traceback or a hang; nothing outside the folder changes,
    nor the earlier records."""
    check_damaged_run(sandbox, tmp_path_factory, damages, monkeypatch)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["dev_zero", "fifo"])
@pytest.mark.parametrize("entry", RUN_ENTRIES)
def test_each_entry_of_a_run_folder_as_dev_zero_or_a_fifo_is_one_clear_error(
    sandbox: Path,
    tmp_path_factory: pytest.TempPathFactory,
    entry: str,
    kind: str,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Every entry of the random damage, each as a link to /dev/zero and as a FIFO (a fold file
    linked to /dev/zero once grew predict's memory without bound, through its decoder's read)."""
    check_damaged_run(sandbox, tmp_path_factory, [(entry, kind, 0.0, "0")], monkeypatch)


def check_damaged_run(
    sandbox: Path,
    tmp_path_factory: pytest.TempPathFactory,
    damages: list,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The damages applied to a copy of the finished run; every reader checked."""
    import signal

    place = tmp_path_factory.mktemp("damaged_run")
    monkeypatch.chdir(place)
    run_dir, outside = place / "run", place / "outside"
    shutil.copytree(sandbox / "finished", run_dir, symlinks=True)
    outside.mkdir()
    for entry, kind, where, value in damages:
        damage_run(run_dir, outside, entry, kind, where, value)
    before_outside, before_run = tree_of(outside), tree_of(run_dir)
    records = {  # the finished folds' records (results.json sums up whatever is finished)
        k: v
        for k, v in before_run.items()
        if re.fullmatch(r"folds/fold_\w+\.json", k) and isinstance(v, bytes)
    }

    def hung(*_: Any) -> None:
        raise TimeoutError("a reader hung")

    previous = signal.signal(signal.SIGALRM, hung)
    try:
        for name, read in readers_of(run_dir).items():
            signal.alarm(120)
            try:
                read()
            except SurgactError as error:
                lines = str(error).splitlines()
                assert lines and all(line.strip() and "Traceback" not in line for line in lines)
            finally:
                signal.alarm(0)
            assert tree_of(outside) == before_outside, name
            after = tree_of(run_dir)
            assert {k: after.get(k) for k in records} == records, name  # records unchanged
    finally:
        signal.signal(signal.SIGALRM, previous)


@pytest.mark.slow
@settings(
    max_examples=EXAMPLES,
    derandomize=not SEARCH,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(changes=st.lists(EXTREME_SETTING, min_size=1, max_size=3))
def test_extreme_numbers_in_bounded_settings_end_in_a_result_or_one_clear_error(
    sandbox: Path, changes: list[tuple[str, str]], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(sandbox)
    out = sandbox / f"run_{len(list(sandbox.iterdir()))}"
    before = set(sandbox.rglob("*"))
    try:
        cfg = make_cfg(out, *(f"{key}={value}" for key, value in changes))
    except (HydraException, OmegaConfBaseException, ValueError):
        return  # refused by Hydra's own override parser (one line on the command line)
    if outcome(cfg, out) == "refused":
        assert not out.exists() or not any(out.iterdir())  # refused: nothing left behind
    assert written_outside(sandbox, before, [out]) == []
    shutil.rmtree(out, ignore_errors=True)
