"""Report: inferred-context rows beside the oracle rows, and the share of the oracle gain kept."""

from __future__ import annotations

import pytest
from test_report import write_cell

from surgact.reporting.rows import beside_oracle, oracle_of, without_context
from surgact.reporting.tables import build_report

R = "[recognition, lookahead]"


def test_names_of_inferred_and_oracle_rows() -> None:
    assert oracle_of("k14_ci") == "k14_c" and oracle_of("k14_g_vspatial_ci") == "k14_g_vspatial_c"
    assert oracle_of("k14_c") is None and oracle_of("ci") == "c"
    assert without_context("k14_ci") == "k14" and without_context("k14_c") == "k14"
    assert without_context("k14") is None and without_context("c") is None
    found = ["c", "ci", "k14", "k14_c", "k14_ci", "k38", "k14_vseg_ci"]
    order = beside_oracle(["k38", "k14", "c", "k14_c"], found)
    assert order == ["k38", "k14", "c", "ci", "k14_c", "k14_ci", "k14_vseg_ci"]


def test_table1_places_inferred_rows_and_reports_the_gain(tmp_path) -> None:
    for user in "BC":
        write_cell(tmp_path, "recognition", "k14", user, 60.0)
        write_cell(tmp_path, "recognition", "k14_c", user, 70.0)
        path = write_cell(tmp_path, "recognition", "k14_ci", user, 66.0)
        text = path.read_text().replace('"ms_per_window"', '"context_acc": 91.0, "ms_per_window"')
        path.write_text(text)
    report = build_report(tmp_path)
    t1 = next(t for t in report.tables if t.name == "table1")
    assert [r[0] for r in t1.rows] == [f"{n} {R}" for n in ("k14", "k14_c", "k14_ci (inferred C)")]
    gain = next(t for t in report.tables if t.name == "context_gain")
    (record,) = gain.records
    assert record["acc_none"] == 60.0 and record["acc_annotated"] == 70.0
    assert record["gain_kept_pct"] == pytest.approx(60.0)  # (66 - 60) / (70 - 60)
    assert record["context_acc"] == 91.0
    assert gain.rows[0][4] == "60.0"
