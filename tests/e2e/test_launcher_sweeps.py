"""Sweeps that really run under each launcher: Hydra's basic one, ``parallel`` (joblib),
``submitit_local`` (the job path of ``slurm``) and ``ray_cluster`` on a Ray head that the test
starts on 127.0.0.1. Every sweep is ``sweeps/ci_table1.yaml`` (2 jobs = 2 rows, 1 short epoch);
its jobs must keep to their own folders and ``surgact report`` must put them in one table.

The Ray tests need the ``ray`` extra, which has its own environment (hydra-ray-launcher pins
cloudpickle<3, so joblib<1.6 for everything beside it): ``.ci/run`` builds ``.venv-ray`` and runs
them there; in the dev environment they skip (docs/TESTING.md).
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import pytest
from factories import REPO
from omegaconf import OmegaConf

ROWS = ("k14", "k14_c")  # the jobs of ci_table1
TRIALS_LINE = "trials of users"  # logged once per run (surgact.experiment.loop)
RAY = importlib.util.find_spec("hydra_plugins.hydra_ray_launcher") is not None
skip_without_ray = pytest.mark.skipif(
    not RAY, reason="the Ray launcher is not installed (ray extra: CI runs these in .venv-ray)"
)


def needs_ray(test):
    """Marked ``ray`` (``pytest -m ray`` in .venv-ray) and skipped without the ray extra."""
    return pytest.mark.ray(skip_without_ray(test))


def run_sweep(
    sweep_dir: Path | str, *overrides: str, cwd: Path = REPO, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, str(REPO / "train.py"), "-m", "--config-dir", str(REPO / "sweeps")]
    command += ["--config-name", "ci_table1", f"hydra.sweep.dir={sweep_dir}", *overrides]
    env = {**(env or os.environ), "HYDRA_FULL_ERROR": "0"}
    return subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def job_span(job: Path) -> tuple[datetime, datetime]:
    """First and last time stamp of a job's train.log."""
    stamps = re.findall(
        r"^\[(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3})\]",
        job.joinpath("train.log").read_text(),
        flags=re.M,
    )
    first, last = (datetime.strptime(s, "%Y-%m-%d %H:%M:%S,%f") for s in (stamps[0], stamps[-1]))
    return first, last


def check_sweep(sweep: Path, folds: list[str]) -> str:
    """Each job wrote only into its own folder and ``surgact report`` shows both rows in one
    Table I; returns the report's console output."""
    for row in ROWS:
        job = sweep / row / "seed_0"
        results = json.loads((job / "results.json").read_text())
        assert results["features"] == row and sorted(results["per_fold"]) == folds
        assert f"features={row}" in OmegaConf.load(job / ".hydra" / "overrides.yaml")
        assert (job / "train.log").read_text().count(TRIALS_LINE) == 1  # one run logged here
        cells = sorted((job / "folds").glob("fold_*.json"))
        assert [c.stem for c in cells] == [f"fold_{u}" for u in folds]
        for cell in cells:
            assert json.loads(cell.read_text())["config"]["features"]["name"] == row
    report = subprocess.run(
        [sys.executable, "-m", "surgact.commands.cli", "report", str(sweep)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert report.returncode == 0, report.stderr
    tables = report.stdout.split("\n### ")
    table1 = [t for t in tables if t.startswith("Table I: gesture recognition")]
    assert len(table1) == 1, report.stdout
    rows = [line.split(" [")[0] for line in table1[0].splitlines() if line.startswith("| k14")]
    assert rows == [f"| {row}" for row in ROWS], table1[0]
    return report.stdout


# ----- one machine: basic, parallel, and submitit's local executor ------------------------------
@pytest.mark.slow
@pytest.mark.parametrize(
    ("launcher", "plugin"),
    [
        ("basic", None),
        ("parallel", "hydra_plugins.hydra_joblib_launcher"),
        ("submitit_local", "hydra_plugins.hydra_submitit_launcher"),
    ],
)
def test_sweep_jobs_keep_to_their_folders_and_share_one_table(
    launcher: str, plugin: str | None, tmp_path: Path
) -> None:
    if plugin is not None and importlib.util.find_spec(plugin) is None:
        pytest.skip(f"{plugin} not installed (the dev extra has it)")
    sweep = tmp_path / "sweep"
    extra = ["hydra.launcher.n_jobs=2"] if launcher == "parallel" else []
    done = run_sweep(sweep, f"hydra/launcher={launcher}", "fold=[B]", *extra)
    assert done.returncode == 0, done.stderr[-3000:]
    report = check_sweep(sweep, ["B"])
    if launcher == "submitit_local":  # the jobs went through submitit: a result pickle each
        assert len(list((sweep / ".submitit").glob("*/*_result.pkl"))) == 2
    print(f"\n$ surgact report <{launcher} sweep>\n{report}")


@pytest.mark.slow
@pytest.mark.skipif(
    importlib.util.find_spec("hydra_plugins.hydra_submitit_launcher") is None,
    reason="hydra_plugins.hydra_submitit_launcher not installed (the dev extra has it)",
)
def test_submitit_job_refused_in_one_line(tmp_path: Path) -> None:
    """A job surgact refuses exits without a result; the sweep reports its error line, not
    submitit's traceback."""
    sweep = tmp_path / "sweep"
    done = run_sweep(sweep, "hydra/launcher=submitit_local", "fold=[Z]")
    assert done.returncode == 1, done.stderr[-3000:]
    output = done.stdout + done.stderr
    assert "Traceback" not in output and "UncompletedJobError" not in output, output[-3000:]
    errors = [line for line in done.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and "fold=['Z']: no such user" in errors[0], done.stderr
    assert f"(job log: {sweep}/.submitit/" in errors[0]
    assert not list(sweep.rglob("*.json"))


# ----- Ray: a head on 127.0.0.1 with 2 CPUs, started and stopped here ---------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class RayHead:
    address: str
    env: dict[str, str]  # what a driver of this cluster needs (address, token, loopback only)
    root: Path  # Ray's temp dir: its session and the session's logs
    cwd: Path  # where `ray start` ran (its workers start there)


def live_members(group: int) -> list[int]:
    """Processes of a process group that are still running (zombies left out)."""
    members = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == group and fields[0] != "Z":
            members.append(int(stat.parent.name))
    return members


def stop_group(proc: subprocess.Popen, grace_s: float = 60) -> None:
    """SIGTERM ``ray start --block`` (it stops the node's processes), then SIGKILL what is left
    of its process group."""
    group = proc.pid  # start_new_session: the group is the process's own
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    deadline = time.time() + grace_s
    while live_members(group) and time.time() < deadline:
        time.sleep(0.5)
    if live_members(group):
        os.killpg(group, signal.SIGKILL)
    proc.wait(timeout=30)
    deadline = time.time() + 30
    while live_members(group) and time.time() < deadline:
        time.sleep(0.2)


def raylet_died(root: Path) -> bool:
    """Whether the starting node's raylet stopped on a failed check (e.g. an agent too slow)."""
    log = root / "session_latest" / "logs" / "raylet.out"
    return log.is_file() and "Check failed" in log.read_text(errors="replace")


@pytest.fixture(scope="module")
def ray_head() -> Iterator[RayHead]:
    """A one-node Ray cluster on 127.0.0.1 only, 2 CPUs, token authentication, no usage stats,
    no dashboard; stopped (every process of it) when the module's tests end, pass or fail."""
    root = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))  # short: Ray's socket paths
    token = root / "auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    cwd = root / "head"
    cwd.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env.update(
        RAY_AUTH_TOKEN_PATH=str(token),
        RAY_USAGE_STATS_ENABLED="0",
        RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0",  # a one-machine cluster: every socket on 127.0.0.1
        RAY_DEDUP_LOGS="0",
    )
    for attempt in range(3):  # the raylet gives its agents 15 s to start: a loaded machine retries
        temp = root / str(attempt)  # Ray's temp dir of this try: its sessions and their logs
        log_file = temp / "head.log"
        temp.mkdir()
        port = free_port()
        command = [str(Path(sys.executable).with_name("ray")), "start", "--head", "--block"]
        command += ["--node-ip-address=127.0.0.1", f"--port={port}", "--num-cpus=2"]
        command += ["--num-gpus=0", "--include-dashboard=false", "--disable-usage-stats"]
        command += [f"--temp-dir={temp}", f"--ray-client-server-port={free_port()}"]
        command += [f"--dashboard-agent-listen-port={free_port()}"]
        with log_file.open("w") as log:
            proc = subprocess.Popen(
                command,
                cwd=cwd,
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        deadline = time.time() + 180
        while "Ray runtime started" not in log_file.read_text():
            if proc.poll() is not None or raylet_died(temp) or time.time() > deadline:
                break
            time.sleep(0.5)
        if "Ray runtime started" in log_file.read_text() and proc.poll() is None:
            break
        stop_group(proc, grace_s=10)
    else:
        output = log_file.read_text()[-3000:]
        shutil.rmtree(root, ignore_errors=True)
        pytest.fail(f"ray start failed 3 times; last output:\n{output}")
    try:
        yield RayHead(f"127.0.0.1:{port}", {**env, "RAY_ADDRESS": f"127.0.0.1:{port}"}, temp, cwd)
    finally:
        stop_group(proc)
        left = live_members(proc.pid)
        shutil.rmtree(root, ignore_errors=True)
        assert not left, f"Ray head processes still running: {left}"


@needs_ray
@pytest.mark.slow
def test_ray_cluster_sweep_on_a_local_head(ray_head: RayHead, tmp_path: Path) -> None:
    driver = tmp_path / "driver"  # not where the head started: relative paths follow the sweep
    driver.mkdir()
    done = run_sweep(
        "sweep", "hydra/launcher=ray_cluster", "fold_workers=2", cwd=driver, env=ray_head.env
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Ray Launcher is launching 2 jobs" in done.stdout + done.stderr
    assert not (ray_head.cwd / "sweep").exists()
    sweep = driver / "sweep"
    report = check_sweep(sweep, ["B", "C"])
    for row in ROWS:  # each job trained its 2 folds in 2 worker processes inside its Ray task
        assert "2 at a time in worker processes" in (sweep / row / "seed_0/train.log").read_text()
    # each job reserved fold_workers=2 CPUs (remote.num_cpus) of the head's 2: one at a time
    first, second = sorted(job_span(sweep / row / "seed_0") for row in ROWS)
    assert first[1] <= second[0], (first, second)
    print(f"\n$ surgact report <ray_cluster sweep>\n{report}")


@needs_ray
@pytest.mark.slow
def test_ray_job_refused_in_one_line_not_retried(ray_head: RayHead, tmp_path: Path) -> None:
    sweep = tmp_path / "sweep"
    done = run_sweep(
        sweep, "hydra/launcher=ray_cluster", "features=k14", "fold=[Z]", env=ray_head.env
    )
    assert done.returncode == 1, done.stderr[-3000:]
    output = done.stdout + done.stderr
    assert "Traceback" not in output, output[-3000:]
    errors = [line for line in done.stderr.splitlines() if line.startswith("error: ")]
    assert errors == [errors[0]] and "fold=['Z']: no such user" in errors[0], done.stderr
    assert "Error executing job with overrides: ['features=k14', 'fold=[Z]']" in done.stderr
    # one attempt: the job's own error line, in its Ray worker's log, exactly once
    worker_logs = sorted((ray_head.root / "session_latest" / "logs").rglob("worker-*.err"))
    attempts = sum(p.read_text().count("fold=['Z']: no such user") for p in worker_logs)
    assert attempts == 1, worker_logs
    assert not list(sweep.rglob("*.json"))
