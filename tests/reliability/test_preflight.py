"""One preflight: every rule that needs only the config runs at once, before any data is read
or any folder claimed, and every problem is in one message."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
from factories import TINY_RUN, compose_cfg, make_cfg, train_py
from omegaconf import OmegaConf

from surgact.config import ConfigProblems
from surgact.experiment import preflight as preflight_module
from surgact.experiment.loop import run
from surgact.experiment.preflight import preflight, preflight_problems


@pytest.mark.slow
def test_three_problems_are_one_message_and_leave_no_folder(tmp_path: Path) -> None:
    root = tmp_path / "outputs"
    proc = train_py(
        *TINY_RUN,
        "seed=-1",
        "fold_protocol=lopo",
        "task.datamodule.window=0",
        f"hydra.run.dir={root}/" + "${now:%H-%M-%S}",
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    assert lines == [
        "error: seed=-1: must be >= 0",
        "error: task.datamodule.window=0: must be >= 1",
        "error: fold_protocol='lopo': choose one of ['louo', 'loso', 'loto']",
    ], proc.stderr
    assert not root.exists()  # nothing claimed, no empty folder


@pytest.mark.slow
def test_a_name_keyed_model_schema_is_checked_by_train_py(tmp_path: Path) -> None:
    """errors_hgb's settings have a schema registered by its module (no class is built): a
    fresh ``python train.py`` refuses a bad one before any folder, not only a process that
    happened to import that module first."""
    root = tmp_path / "outputs"
    proc = train_py(
        "task=errors",
        "model=errors_hgb",
        "features=k14",
        "model.max_false_alarms=2",
        f"hydra.run.dir={root}",
    )
    lines = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    assert proc.returncode == 2 and lines == ["error: model.max_false_alarms=2: must be <= 1.0"], (
        proc.stderr[-2000:]
    )
    assert not root.exists()


E2E = ["task=prediction", "features=k14_g", "task.gestures=recognized"]
ERR_HGB = ["task=errors", "model=errors_hgb", "features=k14"]


@pytest.mark.parametrize(
    ("overrides", "problem"),
    [
        # rules that used to run after the data was loaded or the folder claimed
        (["task=context", "features=k14_c"], "task=context recognizes the context"),
        (
            ["task=prediction", "task.datamodule.trajectory_target=nope"],
            "trajectory_target='nope'",
        ),
        (["features=k14_ci", "fold_protocol=loso"], "feature ci (inferred context) is built per"),
        (["features=k14_ci", "task.context.inner_folds=0"], "inner_folds=0: null or an integer"),
        (
            ["task=context", "features=k14", "model=recognition_hgb"],
            "a recognition model, not for task=context",
        ),
        (["objective=foo"], "objective='foo': not a metric name"),
        (
            E2E + ["task.recognition.overrides=[]"],  # the default model, its default future
            "model.net.future is null (the whole trial, not real time)",
        ),
        (
            E2E + ["task.recognition.model=recognition"],  # the default overrides
            "['model.net.future=0'] not settings of task.recognition.model=recognition",
        ),
        (E2E + ["task.recognition.overrides=['seed=3']"], "the recognizer's model only"),
        (["+trainer.fast_dev_run=true"], "trainer.fast_dev_run=True"),
        (ERR_HGB + ["model.online_window=-3"], "model.online_window=-3: must be >= 1"),
        (ERR_HGB + ["model.boundary_jitter=-1"], "model.boundary_jitter=-1: must be >= 0"),
        (ERR_HGB + ["model.jitter_copies=0"], "model.jitter_copies=0: must be >= 1"),
        (ERR_HGB + ["model.online_window=1e9"], "model.online_window=1000000000.0: must be int"),
        (ERR_HGB + ["model.max_false_alarms=nan"], "model.max_false_alarms=nan: must be a finite"),
    ],
)
def test_each_rule_is_in_the_preflight(overrides: list[str], problem: str) -> None:
    found = preflight_problems(compose_cfg(*TINY_RUN, *overrides), outputs=False)
    assert len(found) == 1 and problem in found[0], found


def test_a_real_time_recognizer_of_end_to_end_prediction_passes_the_preflight() -> None:
    for ok in ([], ["task.recognition.overrides=[]", "task.recognition.dir=x"]):  # default: 0
        assert preflight_problems(compose_cfg(*TINY_RUN, *E2E, *ok), outputs=False) == []


def test_a_missing_extra_is_one_line_with_the_install_command(monkeypatch) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "mlflow" else real(name, *a)
    )
    found = preflight_problems(
        compose_cfg(*TINY_RUN[:-1], "logger=mlflow", "seed=-1"), outputs=False
    )
    assert found[0] == "seed=-1: must be >= 0"
    assert found[1].endswith('needs the mlflow extra (mlflow missing): pip install -e ".[mlflow]"')


def test_the_run_reads_no_data_before_the_preflight_passed(tmp_path: Path, monkeypatch) -> None:
    def no_data(*args):
        raise AssertionError("data read before the preflight refused the config")

    monkeypatch.setattr("surgact.experiment.loop.load_data", no_data)
    cfg = make_cfg(
        tmp_path / "run", "seed=-1", "objective=foo", "features=k14_ci", "fold_protocol=loso"
    )
    with pytest.raises(ConfigProblems) as error:
        run(cfg)
    assert len(error.value.problems) == 3, error.value.problems
    assert not (tmp_path / "run").exists()


def test_where_loggers_write_is_checked_with_the_rest(tmp_path: Path) -> None:
    cfg = make_cfg(tmp_path / "run", "seed=-1", "+trainer.default_root_dir=/tmp")
    with pytest.raises(ConfigProblems) as error:
        preflight(cfg)
    assert [p.split(":")[0] for p in error.value.problems] == [
        "seed=-1",
        "trainer.default_root_dir=/tmp",
    ]
    assert preflight_module.RULES  # the rules are one tuple, in one module


class _Stop(Exception):
    """Raised where the run goes on after its preflight: the test needs nothing further."""


def _count_preflights(monkeypatch) -> list[int]:
    """Count the preflight's runs (its first rule, the schema) and stop each run right after."""
    calls: list[int] = []
    real = preflight_module.problems
    monkeypatch.setattr(preflight_module, "problems", lambda cfg: calls.append(1) or real(cfg))

    def stop(*args, **kwargs):
        raise _Stop

    monkeypatch.setattr("surgact.experiment.loop.resume_folder", stop)
    return calls


def test_a_train_py_job_runs_the_preflight_once(tmp_path: Path, monkeypatch) -> None:
    """The Hydra callback runs the rules before the run dir exists; the job's run then checks
    only where its outputs go, not every rule again."""
    from hydra.core.hydra_config import HydraConfig

    from surgact import train

    calls = _count_preflights(monkeypatch)
    hydra_config = HydraConfig.instance()  # the stopped job leaves its config set: restore it
    monkeypatch.setattr(hydra_config, "cfg", hydra_config.cfg)
    monkeypatch.setattr("surgact.experiment.output._CREATED_BELOW", [])  # what the job made
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    argv = [*TINY_RUN, f"output_dir={tmp_path / 'run'}", f"hydra.run.dir={tmp_path / 'hydra'}"]
    monkeypatch.setattr("sys.argv", ["train.py", *argv])
    with pytest.raises(_Stop):
        train.main()
    assert len(calls) == 1
    assert preflight_module._passed_by_callback is None  # used up by the job it was made for


def test_a_direct_run_of_the_loop_runs_the_preflight(tmp_path: Path, monkeypatch) -> None:
    """Without ``train.py`` (tests, the benchmarks) the loop runs every rule itself, each time."""
    calls = _count_preflights(monkeypatch)
    cfg = make_cfg(tmp_path / "run")
    for expected in (1, 2):
        with pytest.raises(_Stop):
            run(cfg)
        assert len(calls) == expected


def test_the_mark_of_another_config_checks_every_rule(tmp_path: Path, monkeypatch) -> None:
    """The mark the callback leaves names one config: any other config gets every rule, and
    the mark is gone after the first run that looked at it."""
    passed = OmegaConf.to_yaml(make_cfg(tmp_path / "run"))
    monkeypatch.setattr(preflight_module, "_passed_by_callback", passed)
    with pytest.raises(ConfigProblems) as error:
        preflight(make_cfg(tmp_path / "run", "seed=-1"))
    assert error.value.problems == ["seed=-1: must be >= 0"]
    assert preflight_module._passed_by_callback is None
