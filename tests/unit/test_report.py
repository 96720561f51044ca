"""``surgact report``: tables beside the paper, seeds, refusals, and the results notebook."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from factories import REPO

from surgact.commands.cli import main as cli_main
from surgact.reporting.cells import ReportError, load_paper
from surgact.reporting.tables import build_report, user_skills

SOURCE = {
    "_target_": "surgact.data.synthetic.SyntheticSource",
    "seed": 0,
    "users": "BCD",
    "trials_per_user": [1, 1],
    "mean_duration_s": 10.0,
}
R, P = "[recognition, lookahead]", "[prediction, causal]"
COORDS = ("x1", "y1", "z1", "x2", "y2", "z2")


def metrics_for(task: str, base: float) -> dict[str, float]:
    metrics = {m: base + i for i, m in enumerate(("acc", "edit", "f1@10", "f1@25", "f1@50"))}
    metrics["ms_per_window"] = 0.5 + base / 100
    if task == "prediction":
        for error, scale in (("rmse", 1.0), ("mae", 0.8), ("mape", 2.0)):
            metrics.update({f"{error}_{c}": scale * (base / 10 + i) for i, c in enumerate(COORDS)})
        metrics.update(rmse_mean=base / 10, baseline_last_acc=base - 5, baseline_cv_rmse_mean=9.0)
        metrics.update(change_acc=base - 30, baseline_last_change_acc=20.0, changed_acc=base - 40)
        for k in (1, 2, 3):
            metrics.update({f"acc_step_{k}": base - k, f"baseline_last_acc_step_{k}": base - 2 * k})
    return metrics


def write_cell(
    root: Path,
    task: str,
    features: str,
    user: str,
    base: float,
    *,
    gestures: str = "gt",
    seed: int = 0,
    data_hash: str = "d" * 64,
    config_key: str | None = None,
    data: str = "jigsaws",
) -> Path:
    """A fold JSON as surgact.experiment.loop writes it (with a short prediction timeline)."""
    task_cfg = {"name": task, **({"gestures": gestures} if task == "prediction" else {})}
    config = {
        "task": task_cfg,
        "features": {"name": features},
        "seed": seed,
        "data": {**SOURCE, "name": data, "surgical_task": "Suturing"},
    }
    labels = [0, 0, 1, 1, 2, 2, 2, 3]
    pred = {"pred": labels[1:] + [3], "target": labels}
    if task == "prediction":
        track = [[float(t + i) for i in range(6)] for t in range(len(labels))]
        pred.update(positions_true_mm=track, positions_pred_mm=[[v + 1 for v in p] for p in track])
    result = {
        "config": config,
        "config_key": config_key or f"{task}-{features}-{gestures}-{seed}",
        "data_hash": data_hash,
        "held_out": user,
        "metrics": metrics_for(task, base),
        "predictions": {f"Suturing_{user}001": pred},
        "classes": [1, 2, 3, 4],
        **({"scoring": {"rate_hz": 10.0}} if task == "prediction" else {}),
    }
    sub = f"{features}/{gestures}" if task == "prediction" else features
    path = root / sub / f"seed_{seed}" / "folds" / f"fold_{user}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result))
    return path


def make_results(root: Path, data: str) -> Path:
    """Table I rows k14 / k14_c (2 seeds for k14), Table II/III row k14_g_c, on folds B, C."""
    for user, base in (("B", 70.0), ("C", 74.0)):
        write_cell(root, "recognition", "k14", user, base, data=data)
        write_cell(root, "recognition", "k14", user, base + 2, seed=1, data=data)
        write_cell(root, "recognition", "k14_c", user, base + 4, data=data)
        for gestures in ("gt", "recognized"):
            write_cell(root, "prediction", "k14_g_c", user, base + 10, gestures=gestures, data=data)
    # a recognition helper inside an end-to-end run (no header): not a cell
    helper = root / "k14_g_c/recognized/seed_0/recognition/k14_c/folds/fold_B.json"
    helper.parent.mkdir(parents=True)
    helper.write_text(json.dumps({"held_out": "B", "metrics": {"acc": 1.0}}))
    return root


@pytest.fixture
def results(tmp_path: Path) -> Path:
    """Results of real Suturing (the paper's data), the paper's models."""
    return make_results(tmp_path / "results", "jigsaws")


@pytest.fixture
def synthetic_results(tmp_path: Path) -> Path:
    return make_results(tmp_path / "synthetic", "synthetic")


def test_tables_beside_the_paper(results: Path) -> None:
    report = build_report(results)
    names = ["table1", "table2", "table3", "baselines", "transitions", "horizon_steps"]
    assert [t.name for t in report.tables] == names
    paper = load_paper()
    t1 = next(t for t in report.tables if t.name == "table1")
    assert [r[0] for r in t1.rows] == [f"k14 {R}", f"k14_c {R}"]  # the paper's order
    acc = next(r for r in t1.records if r["row"] == f"k14_c {R}" and r["metric"] == "acc")
    assert acc["mean"] == pytest.approx(76.0) and acc["std"] == pytest.approx(2.8284, abs=1e-3)
    assert acc["paper"] == paper["table1"]["rows"]["k14_c"]["acc"] == 78.6
    assert acc["diff"] == pytest.approx(76.0 - 78.6) and acc["n_folds"] == 2
    assert t1.rows[1][1] == "76.0 ± 2.8 (n=2) / 78.6 (-2.6)"  # 2 of 8 folds
    # two seeds of k14: mean over seeds of the fold means, and the seed spread
    k14 = next(r for r in t1.records if r["row"] == f"k14 {R}" and r["metric"] == "acc")
    assert k14["mean"] == pytest.approx(73.0) and k14["n_seeds"] == 2
    assert k14["seed_std"] == pytest.approx(2**0.5)
    assert "(seeds ± 1.4)" in t1.rows[0][1]
    t2 = next(t for t in report.tables if t.name == "table2")
    rec = next(r for r in t2.records if r["column"] == "recognized acc")
    assert rec["mean"] == pytest.approx(82.0) and rec["paper"] == 85.5
    ms = next(r for r in t2.records if r["metric"] == "ms_per_window")
    assert ms["paper"] == 0.89
    t3 = next(t for t in report.tables if t.name == "table3")
    assert [r[0] for r in t3.rows] == [f"k14_g_c {P} {e}" for e in ("RMSE", "MAE", "MAPE")]
    mape = next(r for r in t3.records if r["metric"] == "mape_z2")
    assert mape["mean"] == pytest.approx(2 * (8.2 + 5)) and mape["paper"] == 11.26
    base = next(t for t in report.tables if t.name == "baselines")
    assert [r[0] for r in base.rows] == [f"k14_g_c (gt) {P}", f"k14_g_c (recognized) {P}"]
    assert base.rows[0][2] == "77.00 ± 2.83 (n=2)"  # baseline_last_acc
    titles = {t.title.split(":")[0] for t in report.per_fold}
    assert titles == {
        f"recognition k14 {R} [jigsaws] seed 0",
        f"recognition k14 {R} [jigsaws] seed 1",
        f"recognition k14_c {R} [jigsaws] seed 0",
        f"prediction k14_g_c (gt) {P} [jigsaws] seed 0",
        f"prediction k14_g_c (recognized) {P} [jigsaws] seed 0",
    }


def test_cli_writes_markdown_csv_and_latex(results: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    assert cli_main(["report", str(results), "--out", str(out), "--format", "md,csv,tex"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "baselines.csv",
        "horizon_steps.csv",
        "per_fold.csv",
        "report.md",
        "report.tex",
        "table1.csv",
        "table2.csv",
        "table3.csv",
        "transitions.csv",
    ]
    rows = list(csv.DictReader((out / "per_fold.csv").open()))
    cell = json.loads((results / "k14_c/seed_0/folds/fold_C.json").read_text())
    value = next(
        r for r in rows if r["row"] == f"k14_c {R}" and r["fold"] == "C" and r["metric"] == "acc"
    )
    assert float(value["value"]) == cell["metrics"]["acc"]
    table1 = list(csv.DictReader((out / "table1.csv").open()))
    assert {r["row"] for r in table1} == {f"k14 {R}", f"k14_c {R}"}
    assert r"\begin{tabular}" in (out / "report.tex").read_text()
    assert f"| k14_c {R} | 76.0 ± 2.8 (n=2) / 78.6 (-2.6)" in (out / "report.md").read_text()
    assert cli_main(["report", str(results)]) == 0
    assert "Table I" in capsys.readouterr().out


def test_refuses_mixed_data_hashes(results: Path, capsys) -> None:
    write_cell(results, "recognition", "k14_c", "D", 50.0, data_hash="e" * 64)
    with pytest.raises(ReportError, match="mixes results of different data"):
        build_report(results)
    assert cli_main(["report", str(results)]) == 2
    assert "different data" in capsys.readouterr().err


def test_refuses_empty_folders_and_clashing_configs(tmp_path: Path, results: Path) -> None:
    (tmp_path / "nothing").mkdir()
    with pytest.raises(ReportError, match="no results"):
        build_report(tmp_path / "nothing")
    with pytest.raises(ReportError, match="no such results folder"):
        build_report(tmp_path / "missing")
    write_cell(results / "copy", "recognition", "k14_c", "B", 10.0, config_key="other")
    with pytest.raises(ReportError, match="same model, features and data run with different"):
        build_report(results)


def test_results_json_without_fold_files(tmp_path: Path) -> None:
    fold = write_cell(tmp_path, "recognition", "k14", "B", 70.0)
    header = json.loads(fold.read_text())
    summary = {"per_fold": {"B": header["metrics"], "C": metrics_for("recognition", 72.0)}}
    (fold.parents[1] / "results.json").write_text(json.dumps({**header, **summary}))
    fold.unlink()
    row = next(iter(build_report(tmp_path).rows.values()))
    assert sorted(row.folds[0]) == ["B", "C"] and row.stat("acc")["mean"] == pytest.approx(71.0)


def test_user_skills_of_the_synthetic_data() -> None:
    assert user_skills({"data": {**SOURCE, "name": "synthetic"}}) == {
        "B": "N",
        "C": "I",
        "D": "E",
    }


def test_user_skills_of_jigsaws_from_the_meta_file(jigsaws_mini: Path) -> None:
    root = jigsaws_mini / "JIGSAWS"
    skills = user_skills(
        {"data": {"name": "jigsaws", "root": str(root), "surgical_task": "Suturing"}}
    )
    assert skills and set(skills.values()) <= {"N", "I", "E"}


@pytest.mark.slow
def test_results_notebook_executes(
    synthetic_results: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    nbformat = pytest.importorskip("nbformat", reason="pip install nbformat nbclient ipykernel")
    nbclient = pytest.importorskip("nbclient", reason="pip install nbclient ipykernel")
    pytest.importorskip("ipykernel", reason="pip install ipykernel")
    nb = nbformat.read(REPO / "notebooks" / "results.ipynb", as_version=4)
    monkeypatch.setenv("SURGACT_RESULTS", str(synthetic_results))
    where = {"metadata": {"path": str(REPO / "notebooks")}}
    nbclient.NotebookClient(nb, timeout=120, kernel_name="python3", resources=where).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    # a timeline per row, 2 trajectories, accuracy by future step, skill plot
    assert len(images) == 4 + 2 + 1 + 1
    text = "".join(o.get("data", {}).get("text/markdown", "") for o in outputs)
    assert "Table I" in text and f"| recognition k14_c {R} | C | I |" in text


@pytest.mark.slow
@pytest.mark.parametrize("kernel_dir", ["notebooks", "tmp"])
def test_results_notebook_takes_a_relative_results_folder_from_where_it_was_typed(
    synthetic_results: Path, monkeypatch: pytest.MonkeyPatch, kernel_dir: str
) -> None:
    """As documented (``SURGACT_RESULTS=<dir> jupyter nbconvert --execute ... notebooks/...``
    from the repository or any folder): nbconvert runs the kernel in notebooks/, the relative
    folder is the shell's."""
    nbformat = pytest.importorskip("nbformat", reason="pip install nbformat nbclient ipykernel")
    nbclient = pytest.importorskip("nbclient", reason="pip install nbclient ipykernel")
    pytest.importorskip("ipykernel", reason="pip install ipykernel")
    nb = nbformat.read(REPO / "notebooks" / "results.ipynb", as_version=4)
    monkeypatch.setenv("PWD", str(synthetic_results.parent))  # the shell's folder
    monkeypatch.setenv("SURGACT_RESULTS", synthetic_results.name)  # relative to it
    cwd = REPO / "notebooks" if kernel_dir == "notebooks" else synthetic_results.parent.parent
    where = {"metadata": {"path": str(cwd)}}
    nbclient.NotebookClient(nb, timeout=120, kernel_name="python3", resources=where).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert f"{synthetic_results}: " in text


def test_table2_gt_column_from_an_end_to_end_run(tmp_path: Path) -> None:
    """With only a recognized run, its gt_* scores fill the ground-truth column, marked '*'."""
    root = tmp_path / "results"
    for user, base in (("B", 70.0), ("C", 74.0)):
        path = write_cell(root, "prediction", "k14_g", user, base, gestures="recognized")
        result = json.loads(path.read_text())
        result["metrics"]["gt_acc"] = base + 5
        result["metrics"]["gt_baseline_last_acc"] = base + 4
        path.write_text(json.dumps(result))
    report = build_report(root)
    t2 = next(t for t in report.tables if t.name == "table2")
    base_table = next(t for t in report.tables if t.name == "baselines")
    assert base_table.columns[-2:] == ["gt_acc", "gt_baseline_last_acc"]
    assert base_table.rows[0][-1].startswith("76.00")  # (74 + 78) / 2
    gt_acc = next(r for r in t2.records if r["column"] == "gt acc")
    assert gt_acc["metric"] == "gt_acc" and gt_acc["mean"] == pytest.approx(77.0)
    assert t2.rows[0][1].endswith(" *")
    # a metric the run lacks stays empty, never invented
    gt_edit = next(r for r in t2.records if r["column"] == "gt edit")
    assert gt_edit["mean"] is None


def test_transition_and_horizon_tables(tmp_path: Path) -> None:
    """Change-aware scores get their own tables; a 2 s row sits beside the 1 s one, never in
    the paper's tables (which are 1 s)."""
    root = tmp_path / "results"
    for user, base in (("B", 70.0), ("C", 74.0)):
        for pred, sub in ((10, "gt"), (20, "gt_2s")):
            path = write_cell(root, "prediction", "k14_g", user, base + pred, gestures="gt")
            result = json.loads(path.read_text())
            result["config"]["task"]["datamodule"] = {"pred": pred, "downsample": 3}
            result["config_key"] += f"-{pred}"
            steps = {f"acc_step_{k}": 100.0 - k for k in range(1, pred + 1)}
            steps.update({f"baseline_last_acc_step_{k}": 99.0 - 2 * k for k in range(1, pred + 1)})
            result["metrics"].update(
                steps,
                change_acc=base - 20,
                baseline_last_change_acc=30.0,
                changed_acc=base - 40,
                baseline_last_changed_acc=0.0,
            )
            target = root / sub / "folds" / path.name
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text(json.dumps(result))
            path.unlink()
    report = build_report(root)
    names = [t.name for t in report.tables]
    assert names == ["table2", "baselines", "transitions", "horizon_steps"]
    t2 = next(t for t in report.tables if t.name == "table2")
    assert [r[0] for r in t2.rows] == [f"k14_g {P}"]
    assert t2.rows[0][1].startswith("82.0 ± 2.8")  # the 1 s row only: (80 + 84) / 2
    trans = next(t for t in report.tables if t.name == "transitions")
    assert [r[0] for r in trans.rows] == [f"k14_g (gt) {P}", f"k14_g (gt 2 s) {P}"]
    assert trans.rows[0][1].startswith("52.0") and trans.rows[0][4].startswith("0.0")
    assert trans.rows[0][5] == "–"  # a metric the runs lack stays empty
    steps = next(t for t in report.tables if t.name == "horizon_steps")
    assert steps.columns[-1] == "step 20"
    assert steps.rows[0][:3] == [f"k14_g (gt) {P} model", "99.0 ± 0.0 (n=2)", "98.0 ± 0.0 (n=2)"]
    assert steps.rows[0][-1] == "–"  # the 1 s row has no step 20
    assert steps.rows[3][0] == f"k14_g (gt 2 s) {P} last gesture"
    assert steps.rows[3][-1].startswith("59.0")


def test_cli_refuses_to_overwrite_a_report(results: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    assert cli_main(["report", str(results), "--out", str(out)]) == 0
    (out / "report.md").write_text("my edits")
    capsys.readouterr()
    assert cli_main(["report", str(results), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "report.md" in err[0] and "--overwrite" in err[0]
    assert (out / "report.md").read_text() == "my edits"
    assert cli_main(["report", str(results), "--out", str(out), "--overwrite"]) == 0
    assert (out / "report.md").read_text() != "my edits"


def test_paper_values_only_beside_the_papers_rows(tmp_path: Path, synthetic_results: Path) -> None:
    """Synthetic data, another surgical task, another model: ours only, no "/ paper (diff)"."""
    t1 = next(t for t in build_report(synthetic_results).tables if t.name == "table1")
    assert all(r["paper"] is None for r in t1.records)
    assert t1.rows[1][1] == "76.0 ± 2.8 (n=2)"
    root = tmp_path / "np"
    for user, base in (("B", 70.0), ("C", 74.0)):
        path = write_cell(root, "recognition", "k14_c", user, base)
        result = json.loads(path.read_text())
        result["config"]["data"]["surgical_task"] = "Needle_Passing"
        path.write_text(json.dumps(result))
    t1 = next(t for t in build_report(root).tables if t.name == "table1")
    assert [r["paper"] for r in t1.records] == [None] * len(t1.records)
    assert "/" not in " ".join(t1.rows[0][1:])


def test_two_models_side_by_side(tmp_path: Path) -> None:
    """The paper model and recognition_offline with the same features and data: two rows of one
    table (the paper's numbers beside the paper model's only), never "different configs"."""
    root = tmp_path / "two"
    stream = {
        "_target_": "surgact.models.recognition_offline.OfflineRecognitionModule",
        "net": {"future": 0},
    }
    for user, base in (("B", 70.0), ("C", 74.0)):
        write_cell(root / "paper", "recognition", "k14_c", user, base)
        path = write_cell(
            root / "stream", "recognition", "k14_c", user, base + 6, config_key="stream"
        )
        result = json.loads(path.read_text())
        result["config"]["model"] = stream
        result.update(model="recognition_offline")  # as the loop records it
        path.write_text(json.dumps(result))
    report = build_report(root)
    t1 = next(t for t in report.tables if t.name == "table1")
    assert [r[0] for r in t1.rows] == [f"k14_c {R}", "k14_c [recognition_offline, causal]"]
    assert t1.rows[0][1] == "72.0 ± 2.8 (n=2) / 78.6 (-6.6)"
    assert t1.rows[1][1] == "78.0 ± 2.8 (n=2)"
    # the same from the two run folders named one by one (one given twice counts once)
    folders = [root / "paper", root / "stream", root / "stream"]
    assert build_report(folders).tables[0].rows == t1.rows
    assert cli_main(["report", *map(str, folders)]) == 0
    # a second run of the same model, features and data with other settings is still refused,
    # naming what differs
    path = write_cell(root / "again", "recognition", "k14_c", "B", 10.0, config_key="again")
    result = json.loads(path.read_text())
    result["config"]["model"] = {**stream, "net": {"future": 0, "channels": 64}}
    result.update(model="recognition_offline")
    path.write_text(json.dumps(result))
    with pytest.raises(ReportError, match=r"different settings \(model.net.channels: 64 vs None"):
        build_report(root)
