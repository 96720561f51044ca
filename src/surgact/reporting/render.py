"""Rendering of report tables: Markdown, LaTeX and long-format CSV, and the files
``surgact report --out`` writes (report.md, report.tex, one CSV per table + per_fold.csv).

Written with the standard library: pandas is no dependency of the package, its Markdown needs
tabulate too, its LaTeX still needs the width wrapper and the ±/Δ/– spelling by hand, and its
CSV turns an integer column with a missing value into floats."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from surgact.utils.files import check_folder, inside, make_folder, plain_name, write_atomic
from surgact.utils.provenance import refuse_existing

if TYPE_CHECKING:
    from surgact.reporting.cells import Report, Table

FORMATS = ("md", "csv", "tex")


def to_markdown(table: Table) -> str:
    """A Markdown section: ``### title`` and a pipe table."""
    lines = [f"### {table.title}", "", "| " + " | ".join(table.columns) + " |"]
    lines.append("|" + "|".join("---" for _ in table.columns) + "|")
    lines += ["| " + " | ".join(row) + " |" for row in table.rows]
    return "\n".join(lines) + "\n"


def _tex_escape(text: str) -> str:
    """Escape LaTeX specials and spell out ±, Δ and the en dash."""
    for a, b in (
        ("\\", r"\textbackslash{}"),
        ("_", r"\_"),
        ("%", r"\%"),
        ("&", r"\&"),
        ("#", r"\#"),
        ("±", r"$\pm$"),
        ("Δ", r"$\Delta$"),
        ("–", "--"),
    ):
        text = text.replace(a, b)
    return text


def to_latex(table: Table) -> str:
    """A booktabs ``table*`` (resized to the text width)."""
    spec = "l" + "c" * (len(table.columns) - 1)
    lines = [r"\begin{table*}[t]", r"\centering", f"\\caption{{{_tex_escape(table.title)}}}"]
    lines += [r"\resizebox{\textwidth}{!}{%", f"\\begin{{tabular}}{{{spec}}}", r"\toprule"]
    lines += [" & ".join(_tex_escape(c) for c in table.columns) + r" \\", r"\midrule"]
    lines += [" & ".join(_tex_escape(c) for c in row) + r" \\" for row in table.rows]
    lines += [r"\bottomrule", r"\end{tabular}}", r"\end{table*}"]
    return "\n".join(lines) + "\n"


def to_csv(records: list[dict[str, Any]]) -> str:
    """Long-format CSV of records; the columns are the union of their keys, in order seen."""
    import csv
    import io

    fields = list(dict.fromkeys(k for r in records for k in r))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(records)
    return buffer.getvalue()


def render_markdown(report: Report) -> str:
    """The whole report as one Markdown document (tables, per fold, data hashes)."""
    hashes = sorted({f"{k.task}/{k.name}: {r.data_hash[:12]}" for k, r in report.rows.items()})
    note = (
        "Cells: ours (mean ± std over LOUO folds; with several seeds the mean over seeds and the "
        "std of the per-seed means) / the paper's value (ours − paper), the latter only beside "
        "rows the paper has (its model of the task on real Suturing, LOUO folds). Rows are "
        "labelled [model, causality]: offline, lookahead (a label once its 1 s window is "
        "complete) or causal (a label on the frame's arrival). (n=K): only K folds "
        "finished. *: Table II ground-truth column taken from the end-to-end run, whose model "
        "(always trained on ground-truth gestures) is also scored with ground-truth observed "
        "gestures (its gt_* metrics)."
    )
    where = ", ".join(str(r) for r in report.roots or [report.root])
    parts = [f"# surgact results: {where}", "", note, ""]
    parts += [to_markdown(t) for t in report.tables]
    parts += ["## Per fold", ""] + [to_markdown(t) for t in report.per_fold]
    parts += ["## Data hashes", "", *(f"- {h}" for h in hashes), ""]
    return "\n".join(parts)


def write_report(
    report: Report, out: str | Path, formats: tuple[str, ...] = FORMATS, overwrite: bool = False
) -> list[Path]:
    """Write report.md, report.tex and one CSV per table (+ per_fold.csv) into ``out``; files
    already there are refused (nothing written) unless ``overwrite``."""
    out = Path(out)
    check_folder(out, "--out")
    files: dict[Path, str] = {}
    if "md" in formats:
        files[out / "report.md"] = render_markdown(report)
    if "tex" in formats:
        files[out / "report.tex"] = "\n".join(
            to_latex(t) for t in [*report.tables, *report.per_fold]
        )
    if "csv" in formats:
        for table in report.tables:
            # table names carry JSON fields (data set, task, fold_protocol): one plain file name
            files[out / f"{plain_name(table.name)}.csv"] = to_csv(table.records)
        files[out / "per_fold.csv"] = to_csv([r for t in report.per_fold for r in t.records])
    for path in files:
        inside(out, path.name, "--out file")
    if not overwrite:
        refuse_existing(list(files), "--out")
    make_folder(out, "--out")
    for path, text in files.items():
        write_atomic(path, text)
    return list(files)
