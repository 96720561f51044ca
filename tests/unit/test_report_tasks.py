"""``surgact report`` groups rows by surgical task and fold protocol and labels each table."""

from __future__ import annotations

import json
from pathlib import Path

from surgact.reporting.tables import build_report

R, H = "[recognition, lookahead]", "[recognition_hgb, causal]"


def write_cell(
    root: Path, task: str | None, protocol: str | None, fold: str, acc: float, model: str = ""
) -> None:
    """A recognition fold file; ``None`` leaves the key out (results written before tasks)."""
    data = {"name": "synthetic", **({"surgical_task": task} if task else {})}
    config = {
        "task": {"name": "recognition"},
        "features": {"name": "k14"},
        "seed": 0,
        "data": data,
        **({"fold_protocol": protocol} if protocol else {}),
        "model": {"name": model} if model else {},
    }
    metrics = {"acc": acc, "edit": acc, "f1@10": acc, "f1@25": acc, "f1@50": acc}
    result = {
        "config": config,
        "config_key": f"{task}-{protocol}-{model}",
        "data_hash": f"{task}" * 8,
        "held_out": fold,
        "metrics": metrics,
    }
    path = root / f"{task}_{protocol}{model}" / "folds" / f"fold_{fold}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result))


def test_rows_are_grouped_by_task_and_protocol(tmp_path: Path) -> None:
    for user in "BCDEFGHI":  # an old result: no data.surgical_task, no fold_protocol
        write_cell(tmp_path, None, None, user, 80.0)
    for user in "BCDEFHI":  # Needle_Passing LOUO: its 7 users are a full row
        write_cell(tmp_path, "Needle_Passing", "louo", user, 60.0)
    for k in "123":  # Knot_Tying LOSO: 3 of 5 trial numbers, a partial row
        write_cell(tmp_path, "Knot_Tying", "loso", k, 70.0)
    report = build_report(tmp_path)
    table1 = {t.title.split("[")[-1]: t for t in report.tables if t.name.startswith("table1")}
    assert set(table1) == {
        "data: synthetic, task: Suturing, protocol: louo]",
        "data: synthetic, task: Needle_Passing, protocol: louo]",
        "data: synthetic, task: Knot_Tying, protocol: loso]",
    }
    needle = table1["data: synthetic, task: Needle_Passing, protocol: louo]"]
    # a full row (7 users), and not printed against the paper's Suturing numbers
    assert needle.rows[0][1] == "60.0 ± 0.0"
    knots = table1["data: synthetic, task: Knot_Tying, protocol: loso]"]
    assert "(n=3)" in knots.rows[0][1]
    names = [t.name for t in report.tables]
    assert len(set(names)) == len(names)
    per_fold = [t.title for t in report.per_fold]
    assert f"recognition k14 {R} [synthetic Knot_Tying loso] seed 0: per fold" in per_fold
    assert f"recognition k14 {R} [synthetic] seed 0: per fold" in per_fold


def test_the_hgb_baseline_is_a_row_of_its_own(tmp_path: Path) -> None:
    for user in "BCDEFHI":
        write_cell(tmp_path, "Needle_Passing", "louo", user, 60.0)
        write_cell(tmp_path, "Needle_Passing", "louo", user, 55.0, model="recognition_hgb")
    (table1,) = [t for t in build_report(tmp_path).tables if t.name.startswith("table1")]
    assert [r[0] for r in table1.rows] == [f"k14 {R}", f"k14 {H}"]
    assert table1.rows[1][1].startswith("55.0 ± 0.0")
