"""The Hydra entry point: ``python train.py`` (repo root) or the ``surgact-train`` script."""

from __future__ import annotations

import importlib.util
import os
import sys
from typing import Any

import hydra
from hydra.errors import CompactHydraException
from omegaconf import DictConfig

from surgact.config import CONFIG_DIR
from surgact.errors import ConfigError, SurgactError, error_lines, report
from surgact.experiment.preflight import (
    DEFAULT_OBJECTIVE,
    check_objective,
    renamed_override,
    tuning,
)

__all__ = ["check_objective", "main", "objective_value"]  # check_objective: the preflight's


def objective_value(results: dict[str, Any], objective: str, tuning: bool) -> float | None:
    """The fold mean of ``objective`` (None when a plain run did not record it)."""
    stat = results["summary"].get(objective)
    if stat is None and (tuning or objective != DEFAULT_OBJECTIVE):
        raise ConfigError(
            f"objective={objective!r}: the run recorded no such metric (recorded: "
            f"{sorted(results['summary'])}); validation scores need task.datamodule.val != none"
        )
    if stat is None:
        return None
    return float("nan") if stat.get("mean") is None else float(stat["mean"])  # NaN: JSON null


# Launcher options (conf/hydra/launcher/) -> (the Hydra plugin they need, the extra installing it).
LAUNCHER_PLUGINS = {
    "parallel": ("hydra_plugins.hydra_joblib_launcher", "sweep"),
    "slurm": ("hydra_plugins.hydra_submitit_launcher", "cluster"),
    "submitit_local": ("hydra_plugins.hydra_submitit_launcher", "cluster"),
    "ray_cluster": ("hydra_plugins.hydra_ray_launcher", "ray"),
}


class JobRefused(CompactHydraException):
    """A job's bad data or config, raised (not exited) where an exit would be retried. Hydra
    prints it on the sweep's console as its ``error: ...`` line(s), without a traceback, after
    naming the job's overrides."""


def enter_sweep_cwd() -> None:
    """Ray's setup hook of each worker process (``conf/hydra/launcher/ray_cluster.yaml``): go
    to the folder the sweep was started in. A node's workers start where its ``ray start`` ran,
    so relative paths (``hydra.sweep.dir``, data roots) would otherwise point elsewhere."""
    folder = os.environ.get("SURGACT_SWEEP_CWD")
    if not folder:
        return
    if not os.path.isdir(folder):
        raise ConfigError(
            f"SURGACT_SWEEP_CWD={folder}: no such folder on this Ray node; every node needs the "
            "repository at the path the sweep was started from (shared storage)"
        )
    os.chdir(folder)


def in_ray_job() -> bool:
    """Whether this job runs under Hydra's Ray launcher."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return False
    return "ray" in str(HydraConfig.get().launcher.get("_target_", "")).lower()


def missing_launcher(argv: list[str]) -> str | None:
    """The one-line problem of a ``hydra/launcher=<option>`` whose plugin is not installed."""
    for arg in argv:
        key, _, option = arg.lstrip("+~").partition("=")
        if key.removeprefix("override ") != "hydra/launcher" or option not in LAUNCHER_PLUGINS:
            continue
        module, extra = LAUNCHER_PLUGINS[option]
        if importlib.util.find_spec(module) is None:
            return (
                f"hydra/launcher={option} needs the {module.split('.')[-1]} plugin: "
                f"pip install -e '.[{extra}]'"
            )
    return None


@hydra.main(config_path=CONFIG_DIR, config_name="train", version_base="1.3")
def _main(cfg: DictConfig) -> float | None:
    from surgact.experiment.output import (
        Interrupted,
        claim_interrupts_as_before,
        forget_new_folder,
        hold_interrupts,
        interrupt_before_claim,
    )

    interrupt_before_claim()  # set by Hydra's callback already in a single run; a job's here
    try:
        return _run(cfg)
    except Interrupted as stop:  # before the claim: nothing written, the empty new folder goes
        hold_interrupts()  # a second signal does not cut the clean-up short
        forget_new_folder()
        print(
            f"error: received {stop.signal} before the run wrote anything; the same command "
            "runs it again",
            file=sys.stderr,
        )
        exit_now(int(stop.code))
        raise  # not reached: exit_now ends the process
    finally:
        claim_interrupts_as_before()


def _run(cfg: DictConfig) -> float | None:
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    from surgact.experiment.loop import run
    from surgact.experiment.output import forget_new_folder, hold_interrupts
    from surgact.utils.console import quiet_console

    quiet_console()  # after Hydra's job logging is set up
    objective = str(cfg.get("objective") or "acc")
    try:
        results = run(cfg)  # its preflight checks the objective with every other rule
        value = objective_value(results, objective, tuning())
    except SurgactError as error:  # bad data or config: one clear line each, no traceback
        forget_new_folder()  # a refused run leaves no empty folder
        report(error)
        if in_ray_job():  # Ray retries a job whose worker exits (SystemExit) as a crash
            raise JobRefused("\n".join(error_lines(error))) from None
        sys.exit(2)
    except Exception:  # a library's crash: the claim was undone, the folder Hydra made goes too
        forget_new_folder()
        raise
    except SIGTERMException:  # Lightning turns SIGTERM into a code-less SystemExit
        hold_interrupts()  # a second SIGTERM does not cut the exit handlers short
        print(
            "error: received SIGTERM; finished folds are kept, rerun the same command to resume",
            file=sys.stderr,
        )
        exit_now(143)
    forget_new_folder()  # output_dir set elsewhere: Hydra's folder stayed empty
    return value


def exit_now(code: int) -> None:
    """Exit at once once the exit handlers ran (loggers flushed and closed, temporary files
    removed): after a SIGTERM the interpreter's own teardown of torch's and Lightning's objects
    took 10 s and more, longer than a scheduler waits before it sends SIGKILL."""
    import atexit
    import logging
    import os

    atexit._run_exitfuncs()
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


# submitit's own config (the plugin's submitit_local; conf/hydra/launcher/slurm.yaml sets it in
# the file) with surgact's launcher class, which reports a refused job in one line
# (src/hydra_plugins/surgact_launchers): a file of the same name would shadow the plugin's schema.
ONE_LINE_LAUNCHERS = {"submitit_local": "hydra_plugins.surgact_launchers.LocalLauncher"}


def launcher_overrides(argv: list[str]) -> list[str]:
    """The ``hydra.launcher._target_`` override of a ``hydra/launcher=<option>`` that has a
    one-line launcher class (none when the command sets the target itself)."""
    if any(arg.lstrip("+~").startswith("hydra.launcher._target_=") for arg in argv):
        return []
    for arg in argv:
        key, _, option = arg.lstrip("+~").partition("=")
        if key.removeprefix("override ") == "hydra/launcher" and option in ONE_LINE_LAUNCHERS:
            return [f"hydra.launcher._target_={ONE_LINE_LAUNCHERS[option]}"]
    return []


def removed_option(argv: list[str]) -> str | None:
    """The one-line refusal of a removed model option named on the command line (``model=``,
    ``task.context.model=``, ``task.recognition.model=``, or an experiment built on one)."""
    from surgact.utils.registry import REPLACED_OPTIONS, removed_model

    experiments = {"stream_k14": "recognition_stream", "context_stream_k14": "context_stream"}
    for arg in argv:
        key, _, value = arg.lstrip("+~").partition("=")
        key = key.removeprefix("override ")
        if key in ("model", "task.context.model", "task.recognition.model"):
            if value in REPLACED_OPTIONS:
                return str(removed_model(value, f"the command line ({arg})"))
        elif key == "experiment" and value in experiments:
            return str(removed_model(experiments[value], f"the command line ({arg})"))
    return None


def main() -> None:
    problem = (
        missing_launcher(sys.argv[1:])
        or renamed_override(sys.argv[1:])
        or removed_option(sys.argv[1:])
    )
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        sys.exit(2)
    sys.argv += launcher_overrides(sys.argv[1:])
    _main()


if __name__ == "__main__":
    main()
