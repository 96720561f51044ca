"""``surgact report`` with the HGB baseline: its own Table I row, a dagger on every model row that
does not beat its accuracy (same features and data), and the window-level table."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from surgact.reporting.tables import build_report

R, H = "[recognition, lookahead]", "[recognition_hgb, causal]"
SOURCE = {"_target_": "surgact.data.synthetic.SyntheticSource", "users": "BC"}


def write_cell(
    root: Path,
    features: str,
    user: str,
    acc: float,
    model: str | None,
    window: bool = True,
    data_hash: str = "d" * 64,
) -> None:
    metrics = {
        "acc": acc,
        "edit": 40.0,
        "f1@10": 50.0,
        "f1@25": 45.0,
        "f1@50": 30.0,
        "ms_per_window": 0.3,
    }
    if window:
        metrics.update(window_acc=acc + 1, window_edit=acc - 10)
    config = {
        "task": {"name": "recognition"},
        "features": {"name": features},
        "seed": 0,
        "data": {**SOURCE, "name": "jigsaws", "surgical_task": "Suturing"},
        "model": {"name": model} if model else {"d_model": 60},
    }
    result = {
        "config": config,
        "config_key": f"{features}-{model}",
        "data_hash": data_hash,
        "held_out": user,
        "metrics": metrics,
        "predictions": {},
    }
    path = root / f"{features}_{model}" / "folds" / f"fold_{user}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result))


@pytest.fixture
def results(tmp_path: Path) -> Path:
    # k14: model 71/73 (mean 72) vs HGB 72/74 (73) -> does not beat it
    # k14_c: model 80/82 (81) vs HGB 76/78 (77) -> beats it; c: no HGB row -> no mark
    for user, shift in (("B", 0.0), ("C", 2.0)):
        write_cell(tmp_path, "k14", user, 71 + shift, None)
        write_cell(tmp_path, "k14", user, 72 + shift, "recognition_hgb")
        write_cell(tmp_path, "k14_c", user, 80 + shift, None)
        write_cell(tmp_path, "k14_c", user, 76 + shift, "recognition_hgb")
        write_cell(tmp_path, "c", user, 60 + shift, None, window=False)
    return tmp_path


def test_hgb_rows_and_the_not_beating_mark(results: Path) -> None:
    report = build_report(results)
    t1 = next(t for t in report.tables if t.name == "table1")
    labels = [row[0] for row in t1.rows]
    assert labels == [f"k14 {R} †", f"k14 {H}", f"c {R}", f"k14_c {R}", f"k14_c {H}"]
    assert "†: accuracy not above the HGB baseline's" in t1.title
    # the paper's numbers sit beside the paper model's rows only
    hgb = next(r for r in t1.records if r["row"] == f"k14 {H}" and r["metric"] == "acc")
    model = next(r for r in t1.records if r["row"] == f"k14 {R}" and r["metric"] == "acc")
    assert hgb["paper"] is None and model["paper"] == 74.8
    assert hgb["mean"] == pytest.approx(73.0) and model["beats_hgb_acc"] is False
    k14c = next(r for r in t1.records if r["row"] == f"k14_c {R}" and r["metric"] == "acc")
    assert k14c["beats_hgb_acc"] is True
    assert next(r for r in t1.records if r["row"] == f"c {R}")["beats_hgb_acc"] is None


def test_the_mark_compares_common_folds_of_the_same_data(results: Path) -> None:
    # a third k14 fold only the model has (a high one) must not lift it over the baseline
    write_cell(results, "k14", "D", 99.0, None)
    t1 = next(t for t in build_report(results).tables if t.name == "table1")
    assert [row[0] for row in t1.rows][0] == f"k14 {R} †"


def test_window_level_table(results: Path) -> None:
    report = build_report(results)
    tw = next(t for t in report.tables if t.name == "table1_window")
    assert tw.columns == ["features", "window acc", "window edit"]
    assert [row[0] for row in tw.rows] == [f"k14 {R}", f"k14 {H}", f"k14_c {R}", f"k14_c {H}"]
    rec = next(r for r in tw.records if r["row"] == f"k14 {R}" and r["metric"] == "window_acc")
    assert rec["mean"] == pytest.approx(73.0) and rec["paper"] == 74.8  # beside the paper's acc
    edit = next(r for r in tw.records if r["row"] == f"k14 {R}" and r["metric"] == "window_edit")
    assert edit["mean"] == pytest.approx(62.0) and edit["paper"] == 72.3
    per_fold = next(t for t in report.per_fold if t.title.startswith(f"recognition k14 {R} [jig"))
    assert "window_acc" in per_fold.columns
