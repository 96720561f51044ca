"""``surgact report DIR [DIR ...]``: the paper's Tables I-III beside ours, from result folders."""

from __future__ import annotations

import argparse

from surgact.reporting.cells import ReportError
from surgact.reporting.render import FORMATS, render_markdown, write_report
from surgact.reporting.tables import build_report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="surgact report", description=__doc__.split("\n")[0])
    parser.add_argument(
        "results_dir",
        nargs="+",
        help="folder(s) with results.json / folds/fold_*.json below them; several folders "
        "(e.g. runs of two models) are reported side by side",
    )
    parser.add_argument("--out", help="write report.md / report.tex / *.csv into this folder")
    parser.add_argument("--format", default="md,csv,tex", help="comma list of md, csv, tex")
    parser.add_argument("--overwrite", action="store_true", help="replace files already there")
    parser.add_argument(
        "--curve",
        action="store_true",
        help="the folders are recognition_offline runs that differ in model.net.future: write "
        "the latency-accuracy curve (latency_curve.md and .png into --out)",
    )
    args = parser.parse_args(argv)
    if args.curve:
        return _curve(args.results_dir, args.out, args.overwrite)
    formats = tuple(f.strip() for f in args.format.split(",") if f.strip())
    unknown = sorted(set(formats) - set(FORMATS))
    if unknown:
        raise ReportError(f"--format: unknown {unknown}; choose from {list(FORMATS)}")
    if args.out:
        from surgact.utils.files import check_folder

        check_folder(args.out, "--out")  # before any run is read
    report = build_report(args.results_dir)
    if args.out:
        for path in write_report(report, args.out, formats, args.overwrite):
            print(path)
    else:
        print(render_markdown(report))
    return 0


def _curve(runs: list[str], out: str | None, overwrite: bool) -> int:
    from pathlib import Path

    from surgact.reporting.latency_curve import curve_markdown, curve_png, curve_points
    from surgact.utils.files import check_folder, make_folder, write_atomic
    from surgact.utils.provenance import refuse_existing

    if not out:
        raise ReportError("--curve: name the folder of the table and plot with --out")
    check_folder(out, "--out")
    table, png = Path(out) / "latency_curve.md", Path(out) / "latency_curve.png"
    if not overwrite:
        refuse_existing([table, png])
    points = curve_points(runs)
    make_folder(out, "--out")
    write_atomic(table, curve_markdown(points))
    curve_png(points, png)
    print(table)
    print(png)
    return 0
