"""Aggregates over folds: a single fold has no spread (std undefined, not 0) in the printed
table, in results.json and in the report."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_report import write_cell

from surgact.experiment.results import format_table, summarize
from surgact.reporting.tables import build_report

TWO = {"B": {"acc": 70.0, "edit": 50.0}, "C": {"acc": 74.0, "edit": 54.0}}


def test_two_folds_mean_and_sample_std() -> None:
    summary = summarize(TWO)
    assert summary["acc"] == {"mean": 72.0, "std": pytest.approx(2.8284, abs=1e-4), "n": 2}
    assert format_table(TWO, summary).splitlines()[-1].split() == [
        "mean",
        "72.00±2.83",
        "52.00±2.83",
    ]


def test_one_fold_std_is_undefined_in_table_and_json() -> None:
    one = {"B": TWO["B"]}
    summary = summarize(one)
    assert summary["acc"] == {"mean": 70.0, "std": None, "n": 1}
    assert json.loads(json.dumps(summary))["acc"]["std"] is None  # results.json: null
    last = format_table(one, summary).splitlines()[-1]
    assert last.split() == ["mean", "70.00±n/a", "50.00±n/a"] and "±0.00" not in last


def test_report_of_a_one_fold_row_says_std_is_undefined(tmp_path: Path) -> None:
    write_cell(tmp_path, "recognition", "k14", "B", 70.0)
    t1 = next(t for t in build_report(tmp_path).tables if t.name == "table1")
    acc = next(r for r in t1.records if r["metric"] == "acc")
    assert acc["std"] is None and acc["n_folds"] == 1
    assert t1.rows[0][1].startswith("70.0 ± n/a (n=1) / ")


def test_the_run_folders_of_a_results_tree(tmp_path: Path) -> None:
    """The report finds its cells through RunFolder: every run's folds/fold_<U>.json (a nested
    run's too, with its own folder), every results.json; a fold_<U>.json outside folds/ (a
    logger's) is none."""
    from surgact.experiment.run_folder import RunFolder

    outer, nested = tmp_path / "run", tmp_path / "run" / "recognition" / "k14"
    for run in (outer, nested):
        RunFolder(run).write_fold("B", {"held_out": "B", "metrics": {"acc": 1.0}})
        RunFolder(run).write_results({"per_fold": {}})
    (outer / "csv").mkdir()
    (outer / "csv" / "fold_C.json").write_text("{}")
    found = [(folder.root, path) for folder, path in RunFolder.fold_records_under(tmp_path)]
    assert found == [
        (outer, outer / "folds" / "fold_B.json"),
        (nested, nested / "folds" / "fold_B.json"),
    ]
    assert [folder.root for folder in RunFolder.results_under(tmp_path)] == [nested, outer]
