"""Launchers (issue 15): a launcher whose plugin is missing names the extra to install; under Ray
a config error is raised, not exited (Ray retries a job whose worker exits, as a crash).

Here the Ray path is tested by giving the job Hydra's Ray launcher config; sweeps that really run
under Ray (in its own environment, .venv-ray) are in ``test_launcher_sweeps.py``.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
from factories import REPO, assert_one_line_error, train_py
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from hydra.errors import CompactHydraException
from hydra.utils import get_method
from omegaconf import OmegaConf, open_dict, read_write

from surgact import train
from surgact.errors import ConfigError


def test_missing_launcher_plugin_names_the_extra(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None)
    extras = {"ray_cluster": "ray", "parallel": "sweep", "slurm": "cluster"}
    extras["submitit_local"] = "cluster"
    for option, extra in extras.items():
        problem = train.missing_launcher(["-m", f"hydra/launcher={option}", "fold=B"])
        assert problem is not None and f"pip install -e '.[{extra}]'" in problem
    assert train.missing_launcher(["fold=B"]) is None


@pytest.mark.skipif(
    importlib.util.find_spec("hydra_plugins.hydra_ray_launcher") is not None,
    reason="the Ray launcher is installed here",
)
def test_train_py_without_the_ray_extra_is_one_line(tmp_path: Path) -> None:
    proc = train_py("-m", "hydra/launcher=ray_cluster", f"hydra.sweep.dir={tmp_path / 'sweep'}")
    assert proc.returncode == 2
    assert_one_line_error(proc, "hydra/launcher=ray_cluster", "pip install -e '.[ray]'")
    assert not (tmp_path / "sweep").exists()


@pytest.fixture
def hydra_launcher():
    """Install Hydra's config of ``train`` with the given launcher target for the test."""
    before = HydraConfig.instance().cfg

    def use(target: str) -> None:
        with initialize_config_dir(str(REPO / "conf"), version_base="1.3"):
            cfg = compose("train", return_hydra_config=True)
        with read_write(cfg), open_dict(cfg):
            cfg.hydra.launcher._target_ = target
        HydraConfig.instance().set_config(cfg)

    yield use
    HydraConfig.instance().cfg = before


def test_config_error_under_ray_is_raised_not_exited(hydra_launcher, monkeypatch, capsys) -> None:
    import surgact.experiment.loop as loop

    def refuse(cfg):
        raise ConfigError("model.net.d_model=0: must be >= 1")

    monkeypatch.setattr(loop, "run", refuse)
    hydra_launcher("hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher")
    with pytest.raises(train.JobRefused) as refused:
        train._main.__wrapped__(OmegaConf.create({}))
    assert capsys.readouterr().err == "error: model.net.d_model=0: must be >= 1\n"
    # Hydra prints a CompactHydraException as its message alone: the same line, no traceback
    assert isinstance(refused.value, CompactHydraException)
    assert str(refused.value) == "error: model.net.d_model=0: must be >= 1"
    hydra_launcher("hydra._internal.core_plugins.basic_launcher.BasicLauncher")
    with pytest.raises(SystemExit) as exit_:
        train._main.__wrapped__(OmegaConf.create({}))
    assert exit_.value.code == 2


def test_ray_workers_enter_the_sweep_folder(tmp_path: Path, monkeypatch) -> None:
    """The setup hook of ray_cluster's workers: into SURGACT_SWEEP_CWD, or one clear error."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sweep").mkdir()
    monkeypatch.setenv("SURGACT_SWEEP_CWD", str(tmp_path / "sweep"))
    train.enter_sweep_cwd()
    assert Path.cwd() == tmp_path / "sweep"
    monkeypatch.setenv("SURGACT_SWEEP_CWD", str(tmp_path / "gone"))
    with pytest.raises(ConfigError, match="gone: no such folder on this Ray node"):
        train.enter_sweep_cwd()
    monkeypatch.delenv("SURGACT_SWEEP_CWD")
    train.enter_sweep_cwd()  # not under ray_cluster: stays
    assert Path.cwd() == tmp_path / "sweep"
    ray_cluster = OmegaConf.load(REPO / "conf" / "hydra" / "launcher" / "ray_cluster.yaml")
    assert get_method(ray_cluster.ray.init.runtime_env.worker_process_setup_hook) is (
        train.enter_sweep_cwd
    )


SUBMITIT_REFUSED = """Job 30137 (task: 0) with path /s/.submitit/30137/30137_0_result.pkl
has not produced any output (state: FINISHED)
Error stream produced:
----------------------------------------
error: fold=['ZZ']: no such user in the data (louo); have ['B', 'C', 'D']
"""


def test_submitit_refused_job_is_its_own_error_line() -> None:
    from hydra_plugins.surgact_launchers import refused

    assert refused(SUBMITIT_REFUSED) == (
        "error: fold=['ZZ']: no such user in the data (louo); have ['B', 'C', 'D'] "
        "(job log: /s/.submitit/30137)"
    )
    crash = SUBMITIT_REFUSED.replace("error: fold", "Traceback (most recent call last):\n  fold")
    assert refused(crash) is None  # a crash keeps submitit's report


def test_submitit_local_gets_the_one_line_launcher() -> None:
    target = "hydra.launcher._target_=hydra_plugins.surgact_launchers.LocalLauncher"
    assert train.launcher_overrides(["-m", "hydra/launcher=submitit_local"]) == [target]
    assert train.launcher_overrides(["-m", "hydra/launcher=parallel"]) == []
    assert train.launcher_overrides(["-m", "hydra/launcher=submitit_local", "x=1", target]) == []
    slurm = OmegaConf.load(REPO / "conf" / "hydra" / "launcher" / "slurm.yaml")
    assert slurm._target_ == "hydra_plugins.surgact_launchers.SlurmLauncher"
