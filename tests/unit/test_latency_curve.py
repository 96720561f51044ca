"""``surgact report --curve``: the latency-accuracy table and plot from runs that differ in
``model.net.future``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from factories import TINY_RUN, compose_cfg

from surgact.commands.cli import main as cli_main
from surgact.experiment.loop import run
from surgact.reporting.cells import ReportError
from surgact.reporting.latency_curve import curve_points

SMALL = [
    "model=recognition_offline",
    "model.net.channels=8",
    "model.net.n_layers=4",
    "model.net.n_stages=2",
    "model.net.frame_step=3",
]


@pytest.mark.slow
def test_the_curve_has_a_point_per_future_and_a_plot(tmp_path: Path) -> None:
    runs = {}
    for future in ("0", "6", "null"):
        out = tmp_path / f"future_{future}"
        run(compose_cfg(*TINY_RUN, *SMALL, f"model.net.future={future}", out=out))
        runs[future] = out
    curve = tmp_path / "curve"
    argv = ["report", "--curve", *map(str, runs.values()), "--out", str(curve)]
    assert cli_main(argv) == 0
    points = curve_points(list(runs.values()))
    assert [p["future"] for p in points] == [0, 6, None]
    assert [p["latest_s"] for p in points] == [0.1, 0.3, None]  # its block + 0 or 2 blocks
    for p, future in zip(points, runs, strict=True):
        summary = json.loads((runs[future] / "results.json").read_text())["summary"]
        assert p["acc"] == pytest.approx(summary["acc"]["mean"]) and p["folds"] == 1
    table = (curve / "latency_curve.md").read_text().splitlines()
    assert len(table) == 2 + 3 and "| k14_c | null | whole trial | 1 |" in table[-1]
    assert f"| {points[0]['acc']:.1f} |" in table[2]
    assert (curve / "latency_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert cli_main(argv) == 2  # the files exist: refused without --overwrite
    with pytest.raises(ReportError, match="same features and future"):
        curve_points([runs["0"], runs["0"]])
