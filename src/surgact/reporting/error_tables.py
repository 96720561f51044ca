"""The tables of ``task=errors``: Table IV (executional error detection per gesture segment,
beside the published numbers with their protocol named) and the per-gesture and per-mode AUROC.

Our rows are 8-fold LOUO per gesture segment: mean ± std over folds, and pooled over the folds'
segments (each fold's decisions at the threshold its training users chose). The published
numbers use other splits and units (windows, not segments), so they stand beside ours, never as a
difference.
"""

from __future__ import annotations

from typing import Any

from surgact.reporting.cells import Row, RowKey, Table

# work, protocol, result: from the works' own papers (see docs/RESULTS.md)
PUBLISHED = (
    (
        "Li, Hutchinson, Alemzadeh, ICRA 2022: gesture-specific Siamese CNN / LSTM",
        "their own splits of window samples (Suturing + Needle_Passing), micro F1",
        "F1 0.94 / 0.95; single CNN 0.86, LSTM 0.87",
    ),
    (
        "Yasar and Alemzadeh, DSN 2020: gesture classifier + per-gesture error classifiers",
        "JIGSAWS + Raven II, their own splits",
        "human errors F1 0.76 within 57 ms",
    ),
)
FOLD_COLUMNS = (("AUC", "auc"), ("F1", "f1"), ("bal. acc", "bacc"))
ONLINE_COLUMNS = (
    ("flagged", "alarm/flagged", 2),
    ("false alarms", "alarm/false_alarms", 2),
    ("alarm ms", "alarm/alarm_ms", 0),
)


def _fmt(stat: dict[str, float] | None, digits: int = 2) -> str:
    if stat is None:
        return "–"
    std = "n/a" if stat["std"] is None else f"{stat['std']:.{digits}f}"
    return f"{stat['mean']:.{digits}f} ± {std}"


def _number(value: float | None, digits: int = 2) -> str:
    return "–" if value is None or value != value else f"{value:.{digits}f}"


def segment_records(row: Row) -> list[dict[str, Any]]:
    """Every scored segment of a row's folds (first seed), from its fold files."""
    seed = min(row.folds)
    records = []
    for (s, fold), folder in sorted(row.records.items()):
        if s == seed:
            record = folder.read_fold(fold)  # capped: never a FIFO or /dev/zero
            segments = record.get("segments", []) if isinstance(record, dict) else []
            records += segments if isinstance(segments, list) else []
    return records


def error_keys(rows: dict[RowKey, Row]) -> list[RowKey]:
    order = {"errors_prior": 0, "errors_hgb": 1, "errors": 2, "errors_online": 3}
    keys = [k for k in rows if k.task == "errors"]
    return sorted(keys, key=lambda k: (k.features, order.get(k.model, 9), k.model))


def table4(rows: dict[RowKey, Row]) -> Table:
    """Table IV: our rows (per fold and pooled), then the published ones with their protocol."""
    from surgact.metrics.errors import pooled_scores  # torch: not for `report --help`

    keys = error_keys(rows)
    columns = ["row", *(f"{c} (folds)" for c, _ in FOLD_COLUMNS)]
    columns += [f"{c} (pooled)" for c, _ in FOLD_COLUMNS]
    columns += [c for c, _, _ in ONLINE_COLUMNS] + ["ms", "protocol"]
    out, records = [], []
    for key in keys:
        row = rows[key]
        pooled = pooled_scores(segment_records(row)) if row.paths else {}
        cells = [key.name]
        cells += [_fmt(row.stat(m)) for _, m in FOLD_COLUMNS]
        cells += [_number(pooled.get(m)) for _, m in FOLD_COLUMNS]
        cells += [_fmt(row.stat(m), d) for _, m, d in ONLINE_COLUMNS]
        ms = row.stat("ms_per_segment") or row.stat("ms_per_frame")
        cells += [_fmt(ms, 3), f"{key.protocol.upper()} per gesture segment ({key.data})"]
        out.append(cells)
        records.append(
            {
                "table": "errors",
                "row": key.name,
                **{f"{m}_folds": (row.stat(m) or {}).get("mean") for _, m in FOLD_COLUMNS},
                **{f"{m}_pooled": pooled.get(m) for _, m in FOLD_COLUMNS},
            }
        )
    if out:
        blank = ["–"] * (len(columns) - 2)
        for work, protocol, result in PUBLISHED:
            out.append([f"{work} (published: {result})", *blank, protocol])
    title = (
        "Table IV: executional error detection per gesture segment (published numbers under "
        "their own protocols: not comparable)"
    )
    return Table("errors", title, columns, out, records)


def per_group(rows: dict[RowKey, Row], prefix: str) -> Table:
    """Pooled AUROC per gesture (``prefix`` G) or per error mode (``mode/``) of each row."""
    keys = error_keys(rows)
    from surgact.metrics.errors import pooled_scores  # torch: not for `report --help`

    pooled = {k: pooled_scores(segment_records(rows[k])) for k in keys if rows[k].paths}
    groups = sorted(
        {n.rsplit("/", 1)[0] for p in pooled.values() for n in p if n.startswith(prefix)},
        key=lambda g: (len(g), g),
    )
    out, records = [], []
    for key, scores in pooled.items():
        out.append([key.name, *(_number(scores.get(f"{g}/auc")) for g in groups)])
        for g in groups:
            records.append(
                {
                    "table": "errors_groups",
                    "row": key.name,
                    "group": g,
                    "auc": scores.get(f"{g}/auc"),
                    "f1": scores.get(f"{g}/f1"),
                }
            )
    what = "gesture" if prefix == "G" else "error mode (P(erroneous) on the segments rated for it)"
    title = f"Table IV by {what}: pooled AUROC over the folds"
    name = "errors_gestures" if prefix == "G" else "errors_modes"
    return Table(name, title, ["row", *(g.removeprefix("mode/") for g in groups)], out, records)


def error_tables(rows: dict[RowKey, Row]) -> list[Table]:
    return [table4(rows), per_group(rows, "G"), per_group(rows, "mode/")]
