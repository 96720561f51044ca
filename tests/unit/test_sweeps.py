"""Sweep configs (sweeps/*.yaml) and launchers: composition, job lists, end-to-end resume."""

from __future__ import annotations

import functools
import importlib.util
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from factories import REPO, compose_cfg
from hydra import compose, initialize_config_dir
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.utils import get_class
from omegaconf import DictConfig, OmegaConf

SWEEPS = REPO / "sweeps"
SEARCH = f"hydra.searchpath=[file://{REPO / 'conf'}]"
TABLE1 = "k38,k14,c,vspatial,vres,vseg,k14_c,k14_vspatial,k14_vres,k14_vseg,c_vspatial,"
TABLE1 += "k14_c_vspatial,k14_vseg_c,k14_vseg_c_vspatial"
PREDICTION = ["k14_g", "k14_g_c", "k14_g_vspatial", "k14_g_vspatial_c", "k14_g_vseg"]


def _compose(name: str, *overrides: str) -> DictConfig:
    with initialize_config_dir(config_dir=str(SWEEPS), version_base="1.3"):
        return compose(config_name=name, overrides=[SEARCH, *overrides], return_hydra_config=True)


def job_overrides(name: str, *sweep: str) -> list[list[str]]:
    """The job list of a sweep, as Hydra's basic sweeper expands it."""
    cfg = _compose(name)
    params = [f"{k}={v}" for k, v in cfg.hydra.sweeper.params.items()] + list(sweep)
    return BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(params), None)[0]


@functools.cache
def jobs(name: str, *sweep: str) -> tuple[DictConfig, ...]:
    """Every job's composed config."""
    return tuple(_compose(name, *job) for job in job_overrides(name, *sweep))


def job_dir(cfg: DictConfig) -> str:
    """The job's folder, its ``${hydra:...}`` settings resolved as they are in the job (Hydra's
    global config set for that, then cleared again: later tests run outside a Hydra app)."""
    hydra_config = HydraConfig.instance()
    hydra_config.set_config(cfg)
    try:
        return f"{cfg.hydra.sweep.dir}/{cfg.hydra.sweep.subdir}"
    finally:
        hydra_config.cfg = None


def test_table1_has_the_14_rows_over_all_folds() -> None:
    cfgs = jobs("table1_recognition")
    assert [c.features.name for c in cfgs] == TABLE1.split(",")
    assert {c.task.name for c in cfgs} == {"recognition"} and {c.fold for c in cfgs} == {"all"}
    assert {c.trainer.max_epochs for c in cfgs} == {20}
    assert job_dir(cfgs[1]) == "multirun/recognition/synthetic/Suturing/louo/recognition/k14/seed_0"
    # the sweep adds nothing to the job config: a cell equals the plain `train.py features=...` run
    plain = compose_cfg("features=k38")
    job = OmegaConf.to_container(cfgs[0])
    job.pop("hydra")
    assert job == OmegaConf.to_container(plain)


def test_table2_rows_times_gesture_sources() -> None:
    cfgs = jobs("table2_prediction")
    assert [(c.features.name, c.task.gestures) for c in cfgs] == [
        (f, g) for f in PREDICTION for g in ("gt", "recognized")
    ]
    assert {c.task.name for c in cfgs} == {"prediction"}
    assert {c.model._target_.rsplit(".", 1)[-1] for c in cfgs} == {"PredictionModule"}
    assert (
        job_dir(cfgs[1])
        == "multirun/prediction/synthetic/Suturing/louo/prediction/k14_g/recognized/seed_0"
    )


def test_table3_reuses_the_recognized_cells_of_table2() -> None:
    cfgs = jobs("table3_trajectory")
    assert [(c.features.name, c.task.gestures) for c in cfgs] == [
        (f, "recognized") for f in PREDICTION
    ]
    table2 = {job_dir(c) for c in jobs("table2_prediction")}
    assert {job_dir(c) for c in cfgs} <= table2


def test_seeds_get_their_own_folders_and_real_data_its_own_tree() -> None:
    assert len(job_overrides("table1_recognition", "seed=0,1,2")) == 42
    cfgs = jobs("table1_recognition", "features=k14", "seed=0,1,2")
    assert [job_dir(c) for c in cfgs] == [
        f"multirun/recognition/synthetic/Suturing/louo/recognition/k14/seed_{s}" for s in range(3)
    ]
    real = _compose("table1_recognition", "data=jigsaws", "data.root=/x")
    assert job_dir(real) == "multirun/recognition/jigsaws/Suturing/louo/recognition/k14_c/seed_0"


SCHEMED = sorted(p.stem for p in SWEEPS.glob("*.yaml") if p.stem not in ("folders",))


@pytest.mark.parametrize("name", SCHEMED)
def test_every_sweep_files_its_jobs_under_the_one_scheme(name: str) -> None:
    """multirun/<tree>/<data.name>/<data.surgical_task>/<fold_protocol>/<model option>/
    <features>/...: the model option named by the job's own choice (a sweep over models never
    mixes them)."""
    import surgact  # noqa: F401  (registers the per-task resolver, as train.py does)

    tune = name.startswith("tune_")  # Optuna's search space: the defaults stand for a trial
    overrides = [[]] if tune else job_overrides(name)
    for job in (overrides[0], overrides[-1]):
        cfg = _compose(name, *job, "hydra.job.num=0")
        tree = cfg.hydra.job.name
        # the launcher resolves the sweep dir before Hydra's config is set: no ${hydra:...} there
        HydraConfig.instance().cfg = None
        assert cfg.hydra.sweep.dir.startswith(f"multirun/{tree}/{cfg.data.name}/")
        parts = job_dir(cfg).removeprefix(f"multirun/{tree}/").split("/")
        model = cfg.hydra.runtime.choices.model
        assert parts[:5] == [
            cfg.data.name,
            cfg.data.surgical_task,
            cfg.fold_protocol,
            model,
            cfg.features.name,
        ]
        assert parts[-1] == ("trial_0" if tune else f"seed_{cfg.seed}")


def test_table1_tasks_shares_the_suturing_cells_of_table1() -> None:
    import surgact  # noqa: F401

    table1 = {job_dir(c): c for c in jobs("table1_recognition")}
    suturing = [
        job
        for job in job_overrides("table1_tasks")
        if "data.surgical_task=Suturing" in job and "model=recognition" in job
    ]
    assert len(suturing) == 4
    for job in suturing:
        cfg = _compose("table1_tasks", *job)
        mine, theirs = OmegaConf.to_container(cfg), OmegaConf.to_container(table1[job_dir(cfg)])
        mine.pop("hydra"), theirs.pop("hydra")
        assert mine == theirs  # the same cell: trained once, resumed by the other sweep


def test_ci_variants_are_small() -> None:
    for name, rows in (("ci_table1", 2), ("ci_table2", 2), ("ci_table3", 1)):
        cfgs = jobs(name)
        assert len(cfgs) == rows
        assert all(list(c.fold) == ["B", "C"] and c.trainer.max_epochs == 1 for c in cfgs)
        assert all(job_dir(c).startswith("multirun/ci/") for c in cfgs)
    assert {job_dir(c) for c in jobs("ci_table3")} < {job_dir(c) for c in jobs("ci_table2")}


SLURM = {"timeout_min": 240, "cpus_per_task": 4, "gpus_per_node": None, "partition": None}
RAY_CLUSTER = {"ray.init.address": "auto", "ray.remote.num_cpus": 1, "ray.remote.num_gpus": 0}


@pytest.mark.parametrize(
    ("launcher", "plugin", "check"),
    [
        ("parallel", "hydra_plugins.hydra_joblib_launcher", {"n_jobs": 2}),
        ("slurm", "hydra_plugins.hydra_submitit_launcher", {"max_num_timeout": 3, **SLURM}),
        ("submitit_local", "hydra_plugins.hydra_submitit_launcher", {"timeout_min": 60}),
        pytest.param(
            "ray_cluster", "hydra_plugins.hydra_ray_launcher", RAY_CLUSTER, marks=pytest.mark.ray
        ),
    ],
)
def test_launcher_configs_resolve(
    launcher: str, plugin: str, check: dict, monkeypatch: pytest.MonkeyPatch
) -> None:
    if importlib.util.find_spec(plugin) is None:
        pytest.skip(
            f"{plugin} not installed (pip install {plugin.split('.')[1].replace('_', '-')})"
        )
    for var in ("SURGACT_JOBS", "RAY_ADDRESS", "SLURM_PARTITION", "SLURM_ACCOUNT"):
        monkeypatch.delenv(var, raising=False)
    cfg = _compose("table1_recognition", f"hydra/launcher={launcher}")
    HydraConfig.instance().set_config(cfg)  # the folder names the job's model choice
    try:
        resolved = OmegaConf.create(OmegaConf.to_container(cfg.hydra.launcher, resolve=True))
    finally:
        HydraConfig.instance().cfg = None
    assert {key: OmegaConf.select(resolved, key) for key in check} == check
    if launcher != "ray_cluster":  # importing the Ray launcher imports ray: slow, skipped here
        get_class(resolved["_target_"])
    if launcher in ("slurm", "submitit_local"):
        assert resolved["submitit_folder"].startswith(
            "multirun/recognition/synthetic/Suturing/louo/recognition/.submitit"
        )


# ----- end to end ---------------------------------------------------------------------------------
def sweep_command(name: str, sweep_dir: Path) -> list[str]:
    return [
        sys.executable,
        "train.py",
        "-m",
        "--config-dir",
        "sweeps",
        "--config-name",
        name,
        f"hydra.sweep.dir={sweep_dir}",
    ]


def run_sweep(name: str, sweep_dir: Path) -> str:
    done = subprocess.run(
        sweep_command(name, sweep_dir), cwd=REPO, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout + done.stderr


def fold_files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("fold_*.json") if "recognition" not in p.parts[-4:-2])


@pytest.mark.slow
def test_interrupted_sweep_resumes_without_losing_or_repeating_cells(tmp_path: Path) -> None:
    from surgact.reporting.tables import build_report

    sweep = tmp_path / "sweep"
    first = sweep / "k14" / "seed_0" / "folds" / "fold_B.json"
    log = (tmp_path / "first.log").open("w")
    proc = subprocess.Popen(sweep_command("ci_table1", sweep), cwd=REPO, stdout=log, stderr=log)
    try:
        deadline = time.time() + 240
        while not first.exists() and proc.poll() is None and time.time() < deadline:
            time.sleep(0.05)
        assert first.exists(), (tmp_path / "first.log").read_text()[-3000:]
        proc.kill()  # SIGKILL during the next fold: no handler, no clean-up
    finally:
        proc.wait(timeout=60)
        log.close()
    kept = first.read_bytes()
    before = fold_files(sweep)
    assert len(before) < 4, "the sweep finished before it could be interrupted"

    output = run_sweep("ci_table1", sweep)
    assert "finished result found" in output
    assert first.read_bytes() == kept  # reused, not recomputed
    files = fold_files(sweep)
    assert [p.relative_to(sweep).as_posix() for p in files] == [
        f"{row}/seed_0/folds/fold_{u}.json" for row in ("k14", "k14_c") for u in "BC"
    ]
    report = build_report(sweep)
    assert sorted(k.features for k in report.rows) == ["k14", "k14_c"]
    for key, row in report.rows.items():
        results = json.loads((sweep / key.features / "seed_0" / "results.json").read_text())
        assert sorted(results["per_fold"]) == ["B", "C"] == sorted(row.folds[0])
        for user in "BC":
            cell = json.loads(
                (sweep / key.features / "seed_0/folds" / f"fold_{user}.json").read_text()
            )
            assert row.folds[0][user] == cell["metrics"] == results["per_fold"][user]
        for metric in ("acc", "edit", "f1@10", "ms_per_window"):
            stat = row.stat(metric)
            assert stat["n_folds"] == 2
            assert stat["mean"] == pytest.approx(results["summary"][metric]["mean"])
            assert stat["std"] == pytest.approx(results["summary"][metric]["std"])


@pytest.mark.slow
def test_prediction_sweeps_end_to_end(tmp_path: Path) -> None:
    from surgact.reporting.tables import build_report

    sweep = tmp_path / "sweep"
    run_sweep("ci_table2", sweep)  # ci_table3 = its recognized cells (test_ci_variants_are_small)
    files = fold_files(sweep)
    assert [p.relative_to(sweep).as_posix() for p in files] == [
        f"k14_g_c/{g}/seed_0/folds/fold_{u}.json" for g in ("gt", "recognized") for u in "BC"
    ]
    report = build_report(sweep)
    names = {t.name for t in report.tables}
    assert {"table2", "table3", "baselines"} <= names
    table3 = next(t for t in report.tables if t.name == "table3")
    rmse = next(r for r in table3.records if r["metric"] == "rmse_x1")
    cells = [
        json.loads(p.read_text())["metrics"]["rmse_x1"] for p in files if "recognized" in str(p)
    ]
    # synthetic data: ours alone, never beside the paper's (real Suturing) value
    assert rmse["mean"] == pytest.approx(sum(cells) / 2) and rmse["paper"] is None
    table2 = next(t for t in report.tables if t.name == "table2")
    for source in ("gt", "recognized"):
        acc = next(r for r in table2.records if r["column"] == f"{source} acc")
        values = [json.loads(p.read_text())["metrics"]["acc"] for p in files if source in str(p)]
        assert acc["n_folds"] == 2 and acc["mean"] == pytest.approx(sum(values) / 2)


def test_inferred_context_sweeps_share_the_oracle_trees() -> None:
    ctx = jobs("context_recognition")
    assert [c.features.name for c in ctx] == ["k14", "k14_vspatial"]
    assert {c.task.name for c in ctx} == {"context"}
    # the 1 s window model (model=context): the recognizer with one block per state variable
    assert {c.model._target_.rsplit(".", 1)[-1] for c in ctx} == {"RecognitionModule"}
    assert job_dir(ctx[0]) == "multirun/context/synthetic/Suturing/louo/context/k14/seed_0"
    t1 = jobs("table1_inferred_context")
    assert [c.features.name for c in t1] == ["ci", "k14_ci", "k14_ci_vspatial", "k14_vseg_ci"]
    assert (
        job_dir(t1[1]) == "multirun/recognition/synthetic/Suturing/louo/recognition/k14_ci/seed_0"
    )  # beside k14_c
    t2 = jobs("table2_inferred_context")
    assert [(c.features.name, c.task.gestures) for c in t2] == [
        (f, g) for f in ("k14_g_ci", "k14_g_vspatial_ci") for g in ("gt", "recognized")
    ]
    assert (
        job_dir(t2[1])
        == "multirun/prediction/synthetic/Suturing/louo/prediction/k14_g_ci/recognized/seed_0"
    )


def test_prediction_horizons_sweep_half_one_and_two_seconds() -> None:
    cfgs = jobs("prediction_horizons")
    triples = [(c.features.name, c.task.gestures, c.task.datamodule.pred) for c in cfgs]
    assert triples == [
        (f, g, p) for f in ("k14_g", "k14_g_c") for g in ("gt", "recognized") for p in (5, 10, 20)
    ]
    assert {c.fold for c in cfgs} == {"all"} and {c.task.datamodule.downsample for c in cfgs} == {3}
    dirs = [job_dir(c) for c in cfgs]
    assert len(set(dirs)) == len(dirs)
    assert (
        dirs[2]
        == "multirun/prediction_horizons/synthetic/Suturing/louo/prediction/k14_g/gt/pred_20/seed_0"
    )


@pytest.mark.slow
def test_table1_tasks_sweeps_every_task_and_the_baseline() -> None:
    import surgact  # noqa: F401  (registers the per-task resolver, as train.py does)

    configs = jobs("table1_tasks")
    assert len(configs) == 3 * 2 * 4
    assert {c.data.surgical_task for c in configs} == {"Suturing", "Needle_Passing", "Knot_Tying"}
    knots = [c for c in configs if c.data.surgical_task == "Knot_Tying"]
    assert all(list(c.data.classes) == [1, 11, 12, 13, 14, 15] for c in knots)
    dirs = {job_dir(c) for c in configs}
    assert len(dirs) == len(configs)  # one folder per (task, model, row): resume never clashes
    hgb = "multirun/recognition/synthetic/Needle_Passing/louo/recognition_hgb/k14_c/seed_0"
    assert hgb in dirs
    loso = jobs("table1_tasks", "fold_protocol=loso")
    assert all("/loso/" in job_dir(c) for c in loso)
