"""Bounded settings and training that proves it learned (issue 32): every size, duration and
count a setting (or a checkpoint read back) can take is bounded before anything is allocated;
a fit that diverged, a debugging fit and a fit shorter than one epoch are errors, not results;
SIGTERM ends a run within seconds and leaves a folder the same command resumes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from factories import REPO, assert_one_line_error, make_cfg, train_py
from factories import TINY_RUN as TINY

from surgact.commands import bench
from surgact.commands.evaluate import data_config
from surgact.config import MAX_WINDOW, problems
from surgact.errors import ConfigError, DataError
from surgact.experiment.checkpoints import load_recognition_checkpoint, read_checkpoint
from surgact.experiment.loop import run


# -- bounded settings ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("model.net.d_model=100000", "model.net.d_model=100000: must be <= 4096"),
        ("model.net.kernel_size=100000", "model.net.kernel_size=100000: must be <= 255"),
        ("data.mean_duration_s=1e9", "data.mean_duration_s=1000000000.0: must be <="),
        ("model.scheduler.lr_factor=inf", "model.scheduler.lr_factor=inf: must be a finite number"),
        ("model.scheduler.lr_factor=nan", "model.scheduler.lr_factor=nan: must be a finite number"),
        ("task.datamodule.window=1000000000", "task.datamodule.window=1000000000: must be <="),
        ("task.datamodule.batch_size=1000000000", "task.datamodule.batch_size=1000000000"),
        ("trainer.max_epochs=1000000000", "trainer.max_epochs=1000000000: must be <="),
        ("latency_windows=1000000000", "latency_windows=1000000000: must be <="),
        ("data.pre_post_frames=[0,1000000000]", "data.pre_post_frames="),
        ("model=recognition_offline model.net.kernel_size=100001", "model.net.kernel_size"),
        ("model=recognition_offline model.net.n_models=100000", "model.net.n_models=100000"),
        ("model=recognition_offline model.net.channels=1000000", "model.net.channels=1000000"),
        ("task=prediction model.net.d_model=1000000", "model.net.d_model=1000000"),
        (
            "model=recognition_offline task.datamodule.augmentation.speed=1e9",
            "task.datamodule.augmentation.speed=1000000000.0: must be <= 9.0",
        ),
        (
            "data=synthetic_tasks data.mean_duration_s=1e9",
            "data.mean_duration_s=1000000000.0",
        ),
    ],
)
def test_a_setting_out_of_its_bounds_is_one_line_before_anything_runs(
    override: str, message: str, tmp_path: Path
) -> None:
    cfg = make_cfg(tmp_path / "out", *override.split())
    found = problems(cfg)
    assert any(message in line for line in found), found
    with pytest.raises(ConfigError):
        run(cfg)
    assert not (tmp_path / "out").exists()  # nothing claimed, nothing allocated


def test_a_generated_source_refuses_an_unbounded_duration_itself() -> None:
    """stream and report rebuild the source from a run's config (no config check on the way):
    the constructor holds the same bound."""
    from surgact.utils.registry import build_source

    node = {"_target_": "surgact.data.synthetic.SyntheticSource", "mean_duration_s": 1e9}
    with pytest.raises(ConfigError, match="mean_duration_s=1000000000.0"):
        build_source(node, "config.data")
    with pytest.raises(ConfigError, match="pre_post_frames"):
        build_source({**node, "mean_duration_s": 20, "pre_post_frames": [0, 10**9]}, "x")


def test_settings_within_their_bounds_that_multiply_past_the_size_cap_are_refused(
    tmp_path: Path,
) -> None:
    big = ["model.net.d_model=4096", "model.net.n_layers=64", "model.net.ff_dim=4096"]
    with pytest.raises(ConfigError, match=r"parameters, more than 200,000,000"):
        run(make_cfg(tmp_path / "out", *big, "model.net.n_heads=64"))
    assert not (tmp_path / "out").exists()


NOAM = {
    "_target_": "surgact.models.optim.NoamSchedule",
    "d_model": 8,
    "warmup_steps": 10,
    "lr_factor": 1.0,
}


def _saved(path: Path, net: dict, meta: dict | None = None, **hparams) -> Path:
    net = {
        "_target_": "surgact.models.recognition.GestureRecognizer",
        "d_model": 8,
        "n_layers": 1,
        "n_heads": 2,
        "ff_dim": 8,
        "dropout": 0.0,
        "tcn_channels": [8],
        "kernel_size": 3,
        "pool_kernel": 3,
        "pool_stride": 1,
        "scoring": "frame",
        **net,
    }
    saved = {
        "in_dim": 14,
        "n_classes": 10,
        "optimizer": {"_target_": "torch.optim.Adam", "lr": 1.0, "weight_decay": 0.0},
        "scheduler": NOAM,
        "net": net,
        "meta": {"task": "recognition", "window": 30, **(meta or {})},
        **hparams,
    }
    torch.save({"state_dict": {}, "hyper_parameters": saved}, path)
    return path


@pytest.mark.parametrize(
    ("net", "meta", "hparams", "message"),
    [
        ({"d_model": 100000}, {}, {}, "hyper_parameters.net.d_model=100000: must be <= 4096"),
        ({"kernel_size": 100000}, {}, {}, "hyper_parameters.net.kernel_size=100000"),
        ({}, {}, {"in_dim": 10**9}, "hyper_parameters.in_dim=1000000000"),
        (
            {},
            {},
            {"scheduler": {**NOAM, "lr_factor": float("inf")}},
            "hyper_parameters.scheduler.lr_f",
        ),
    ],
)
def test_a_checkpoint_with_unbounded_sizes_is_refused_before_it_is_built(
    tmp_path: Path, net: dict, meta: dict, hparams: dict, message: str
) -> None:
    path = _saved(tmp_path / "best.ckpt", net, meta, **hparams)
    with pytest.raises(DataError) as error:
        load_recognition_checkpoint(path)
    assert str(error.value).startswith(str(path)) and message in str(error.value), error.value


@pytest.mark.parametrize("window", [10**9, 0, -5, "30", 2.5])
def test_a_checkpoint_window_out_of_bounds_is_refused_on_read(tmp_path: Path, window) -> None:
    path = _saved(tmp_path / "best.ckpt", {}, {"window": window})
    with pytest.raises(DataError, match=rf"meta.window=.*\[1, {MAX_WINDOW}\]"):
        read_checkpoint(path)


def test_a_checkpoint_within_the_bounds_is_built(tmp_path: Path) -> None:
    """Past the bounds: the module is built (and here refused only for its empty weights)."""
    with pytest.raises(DataError, match="weights do not match the saved hyper-parameters"):
        load_recognition_checkpoint(_saved(tmp_path / "best.ckpt", {}), {})


# -- training proves it learned --------------------------------------------------------------------
@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("+trainer.fast_dev_run=true", "trainer.fast_dev_run=True: a debugging run"),
        ("+trainer.fast_dev_run=3", "trainer.fast_dev_run=3: a debugging run"),
        ("+trainer.limit_val_batches=0", "trainer.limit_val_batches=0: callbacks.model_checkpoint"),
        ("+trainer.limit_val_batches=0.0", "trainer.limit_val_batches=0.0: callbacks."),
    ],
)
def test_a_fit_that_is_no_result_is_refused_before_data_loads(
    override: str, message: str, tmp_path: Path
) -> None:
    with pytest.raises(ConfigError, match=message):
        run(make_cfg(tmp_path / "out", override))
    assert not (tmp_path / "out").exists()


def test_no_validation_batch_is_fine_without_a_validation_split(tmp_path: Path) -> None:
    from surgact.experiment.tasks.common import check_training_settings

    check_training_settings(
        make_cfg(tmp_path, "+trainer.limit_val_batches=0", "task.datamodule.val=none")
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["model.scheduler.lr_factor=1e30"], "training diverged: the training loss is nan"),
        (["model.scheduler.lr_factor=1e35", "model.scheduler.warmup_steps=1"], "training diverged"),
        (
            ["+trainer.limit_train_batches=2"],
            "training took 2 optimizer steps, fewer than one epoch",
        ),
        (["+trainer.max_steps=1"], "training took 1 optimizer steps, fewer than one epoch"),
    ],
)
def test_a_fit_that_did_not_learn_is_an_error_and_leaves_no_result(
    overrides: list[str], message: str, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    with pytest.raises(ConfigError, match=message):
        run(make_cfg(out, *overrides))
    assert not (out / "results.json").exists() and not (out / "folds" / "fold_B.json").exists()


def test_bench_train_with_a_misspelt_setting_is_one_line(capsys) -> None:
    from surgact.commands.cli import main as cli

    assert cli(["bench", "train", "trainer.max_epoch=1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "trainer.max_epoch" in err[0] and "+trainer.max_epoch=1" in err[0]
    with pytest.raises(ConfigError, match="fast_dev_run"):
        bench.bench_train(["+trainer.fast_dev_run=true"])
    with pytest.raises(ConfigError, match="model.net.d_model=100000"):
        bench.bench_train(["model.net.d_model=100000"])


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [(["data=nope"], "Could not find 'data/nope'"), (["data.nope=1"], "data.nope")],
)
def test_evaluate_with_an_unknown_data_option_is_one_line(overrides, needle) -> None:
    run_folder = SimpleNamespace(classes=[1, 2, 3, 4, 5, 6, 8, 9, 10, 11])
    with pytest.raises(ConfigError) as error:
        data_config(run_folder, overrides)  # type: ignore[arg-type]
    assert needle in str(error.value) and "\n" not in str(error.value)


# -- the Hydra callback runs -----------------------------------------------------------------------
@pytest.mark.slow
def test_the_output_folder_check_runs_without_a_hydra_warning(tmp_path: Path) -> None:
    """The run dir interpolates ``${hydra:runtime.choices.model}``; the check resolves it (it
    used to warn "HydraConfig was not set" and skip the check)."""
    blocker = tmp_path / "file"
    blocker.write_text("")
    proc = train_py(*TINY, f"hydra.run.dir={blocker}/${{hydra:runtime.choices.model}}")
    line = assert_one_line_error(proc, "hydra.run.dir=", "is a file, not a folder")
    assert "OutputFolderCheck" not in proc.stderr and "recognition" in line
    ok = train_py(*TINY, "+trainer.fast_dev_run=true", f"hydra.run.dir={tmp_path}/run")
    assert "HydraConfig was not set" not in ok.stderr and "OutputFolderCheck" not in ok.stderr


# -- SIGTERM ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_sigterm_during_training_ends_the_run_within_seconds_and_it_resumes(
    tmp_path: Path,
) -> None:
    out = tmp_path / "run"
    args = [
        *[o for o in TINY if not o.startswith("trainer.max_epochs")],
        "trainer.max_epochs=15",
        "~callbacks.early_stopping",
        f"hydra.run.dir={out}",
    ]
    env = {**os.environ, "HYDRA_FULL_ERROR": "0"}
    proc = subprocess.Popen(
        [sys.executable, str(REPO / "train.py"), *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    deadline = time.monotonic() + 120
    while not list(out.glob("folds/fold_B/checkpoints/*.ckpt")):  # training is under way
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    sent = time.monotonic()
    _, err = proc.communicate(timeout=30)
    assert time.monotonic() - sent < 10, "SIGTERM took too long"
    assert proc.returncode == 143 and "Traceback" not in err, err
    assert "received SIGTERM" in err
    assert not (out / "results.json").exists() and not (out / "folds" / "fold_B.json").exists()
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]  # no half-written file
    again = train_py(*[a for a in args if a != "trainer.max_epochs=15"], "trainer.max_epochs=15")
    assert again.returncode == 0, again.stderr
    assert (out / "folds" / "fold_B.json").is_file()


# train.py with an exit handler that says so on stdout, waits for a line on stdin (the test sends
# a second SIGTERM first), then writes the file $EXIT_MARK: what a clean-up at exit does.
_HELD_EXIT = """
import atexit, os, sys
from surgact.train import main

def held_exit():
    print("exit handlers", flush=True)
    sys.stdin.readline()
    with open(os.environ["EXIT_MARK"], "w") as mark:
        mark.write("done")

atexit.register(held_exit)
main()
"""


def _start(script: Path, args: list[str], **env: str) -> subprocess.Popen:
    """``script args`` started in the repository, its standard streams piped (text)."""
    return subprocess.Popen(
        [sys.executable, str(script), *args],
        cwd=REPO,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "HYDRA_FULL_ERROR": "0", **env},
    )


@pytest.mark.slow
def test_a_second_sigterm_during_training_does_not_cut_the_exit_handlers_short(
    tmp_path: Path,
) -> None:
    out, mark = tmp_path / "run", tmp_path / "exit_handlers_ran"
    script = tmp_path / "held_exit.py"
    script.write_text(_HELD_EXIT)
    args = [
        *[o for o in TINY if not o.startswith("trainer.max_epochs")],
        "trainer.max_epochs=15",
        "~callbacks.early_stopping",
        f"hydra.run.dir={out}",
    ]
    proc = _start(script, args, EXIT_MARK=str(mark))
    try:
        deadline = time.monotonic() + 120
        while not list(out.glob("folds/fold_B/checkpoints/*.ckpt")):  # training is under way
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        for line in proc.stdout:  # ends at the marker, or at EOF if the run ended before
            if "exit handlers" in line:
                proc.send_signal(signal.SIGTERM)
                break
        _, err = proc.communicate("go\n", timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 143, err[-3000:]
    assert mark.read_text() == "done"  # the exit handlers ran to their end
    assert err.count("received SIGTERM") == 1, err[-3000:]


# train.py with the synthetic source's load held until a signal comes: it says so on stdout
# first, so the test signals a run that is loading its data (no sleep race). The removal of the
# empty folder then says so too, and waits for a line on stdin: the test sends a second signal
# in the middle of the clean-up, then the line.
_HELD_LOAD = """
import sys, time
import surgact.experiment.output as output
from surgact.data.synthetic import SyntheticSource
from surgact.train import main

def held(self, *args, **kwargs):
    print("loading the data", flush=True)
    time.sleep(600)  # ended by the test's signal

forget = output.forget_new_folder

def held_forget():
    print("cleaning up", flush=True)
    sys.stdin.readline()  # the test's second signal came before this line
    forget()

SyntheticSource.load = held
output.forget_new_folder = held_forget
main()
"""


def _signal_while_loading(
    tmp_path: Path, sig: int, *args: str, second: int | None = None
) -> subprocess.CompletedProcess:
    """Run ``train.py args`` with its data load held, send ``sig`` while it loads, and
    ``second`` (if any) while it cleans up after the first."""
    script = tmp_path / "held_load.py"
    script.write_text(_HELD_LOAD)
    proc = _start(script, list(args))
    try:
        for line in proc.stdout:  # ends at the marker, or at EOF if the run ended before
            if "loading the data" in line:
                proc.send_signal(sig)
            if "cleaning up" in line:
                if second is not None:
                    proc.send_signal(second)
                break
        out, err = proc.communicate("go\n", timeout=60)
    finally:
        proc.kill()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def _interrupt_line(sig: int) -> list[str]:
    name = signal.Signals(sig).name
    return [f"error: received {name} before the run wrote anything; the same command runs it again"]


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_an_interrupt_while_the_data_loads_leaves_no_empty_run_folder(
    tmp_path: Path, sig: int
) -> None:
    out = tmp_path / "outputs" / "recognition" / "run"  # Hydra makes it and its parents
    proc = _signal_while_loading(tmp_path, sig, *TINY, f"hydra.run.dir={out}")
    assert not (tmp_path / "outputs").exists(), proc.stderr[-3000:]  # nor its parents
    assert proc.returncode == 128 + sig, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == _interrupt_line(sig)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_an_interrupt_while_a_multirun_job_loads_leaves_no_empty_job_folder(
    tmp_path: Path, sig: int
) -> None:
    sweep = tmp_path / "sweep"  # Hydra makes it, then the job's folder jobs/0 in it
    args = ("-m", *TINY, f"hydra.sweep.dir={sweep}", "hydra.sweep.subdir=jobs/${hydra.job.num}")
    proc = _signal_while_loading(tmp_path, sig, *args)
    assert proc.returncode == 128 + sig, proc.stderr[-3000:]
    assert proc.stderr.strip().splitlines() == _interrupt_line(sig)
    assert [p.name for p in sweep.iterdir()] == ["multirun.yaml"]  # the sweep's record stays


@pytest.mark.slow
def test_an_interrupted_multirun_job_keeps_what_was_there_before_the_sweep(
    tmp_path: Path,
) -> None:
    sweep = tmp_path / "sweep"
    (sweep / "jobs" / "0").mkdir(parents=True)  # the job's folder, empty, made by hand
    (sweep / "jobs" / "notes.txt").write_text("kept")
    args = ("-m", *TINY, f"hydra.sweep.dir={sweep}", "hydra.sweep.subdir=jobs/${hydra.job.num}")
    proc = _signal_while_loading(tmp_path, signal.SIGTERM, *args)
    assert proc.returncode == 143 and "received SIGTERM" in proc.stderr, proc.stderr[-3000:]
    assert sorted(str(p.relative_to(sweep)) for p in sweep.rglob("*")) == [
        "jobs",
        "jobs/0",
        "jobs/notes.txt",
        "multirun.yaml",
    ]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("first", "multirun"),
    [(signal.SIGTERM, False), (signal.SIGINT, False), (signal.SIGTERM, True)],
)
def test_a_second_signal_during_the_clean_up_does_not_cut_it_short(
    tmp_path: Path, first: int, multirun: bool
) -> None:
    out = tmp_path / "outputs" / "run"
    folder = ("-m", f"hydra.sweep.dir={out}") if multirun else (f"hydra.run.dir={out}",)
    proc = _signal_while_loading(tmp_path, first, *folder, *TINY, second=signal.SIGTERM)
    assert proc.returncode == 128 + first, proc.stderr[-3000:]  # the first signal's code
    assert proc.stderr.strip().splitlines() == _interrupt_line(first)
    left = sorted(p.name for p in tmp_path.joinpath("outputs").rglob("*"))
    assert left == (["multirun.yaml", "run"] if multirun else []), left


@pytest.mark.slow
def test_an_interrupt_while_the_data_loads_keeps_a_folder_with_a_finished_fold(
    tmp_path: Path,
) -> None:
    out = tmp_path / "run"
    first = train_py(*TINY, f"hydra.run.dir={out}")
    assert first.returncode == 0, first.stderr[-3000:]
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert out / "folds" / "fold_B.json" in before
    proc = _signal_while_loading(
        tmp_path, signal.SIGTERM, *TINY, "fold=[B,C]", f"hydra.run.dir={out}"
    )
    assert proc.returncode == 143 and "received SIGTERM" in proc.stderr, proc.stderr[-3000:]
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


# -- extras ----------------------------------------------------------------------------------------
@pytest.fixture
def without(monkeypatch: pytest.MonkeyPatch):
    """``without(*modules)``: those modules look uninstalled to surgact's extra checks."""
    import importlib.util

    real = importlib.util.find_spec

    def hide(*modules: str) -> None:
        monkeypatch.setattr(
            importlib.util,
            "find_spec",
            lambda name, *a: None if name in modules else real(name, *a),
        )

    return hide


@pytest.mark.parametrize(
    ("logger", "module", "extra"),
    [("mlflow", "mlflow", "mlflow"), ("mlflow", "alembic", "mlflow"), ("wandb", "wandb", "wandb")],
)
def test_a_logger_without_its_extra_is_refused_before_data_loads(
    tmp_path: Path, without, logger: str, module: str, extra: str
) -> None:
    without(module)
    tiny = [o for o in TINY if o != "~logger"]
    cfg = make_cfg(tmp_path / "out", *tiny, f"logger={logger}", tiny=False)
    with pytest.raises(ConfigError) as error:
        run(cfg)
    lines = str(error.value).splitlines()
    assert len(lines) == 1 and f'pip install -e ".[{extra}]"' in lines[0], lines
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["stream", "--run", "r", "--fold", "B", "--trial", "Suturing_B001", "--backend", "onnx"],
        ["export", "--run", "r", "--fold", "B", "--out", "x"],
        ["bench", "latency", "--backends", "eager,onnx", "--out", "x.json"],
    ],
)
def test_a_command_without_the_export_extra_is_one_line(
    argv: list[str], without, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    from surgact.commands.cli import main as cli

    monkeypatch.chdir(tmp_path)
    without("onnxruntime")
    assert cli(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'pip install -e ".[export]"' in err[0], err
    assert not any(tmp_path.iterdir())  # nothing written


def test_bench_writes_into_the_run_folder_or_outputs_never_the_working_folder() -> None:
    assert bench.default_out("latency", "runs/a") == Path("runs/a/bench_latency.json")
    away = bench.default_out("train", None)
    assert away.parts[:2] == ("outputs", "bench") and away.name.startswith("bench_train_")


# -- help is instant: no heavy import before the arguments are parsed ------------------------------
@pytest.mark.parametrize(
    "command", ["predict", "evaluate", "stream", "check-data", "report", "bench"]
)
def test_help_imports_neither_torch_nor_lightning(command: str) -> None:
    code = (
        "import sys\n"
        "from surgact.commands.cli import main\n"
        "try:\n"
        f"    main([{command!r}, '--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "print('HEAVY', sorted(m for m in ('torch', 'lightning') if m in sys.modules))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    assert "usage: surgact" in done.stdout and "HEAVY []" in done.stdout, done.stdout[-300:]
