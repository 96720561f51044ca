"""The tables of a report: Tables I-III beside the paper, the naive baselines, per-fold tables."""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from surgact.data.compass import CONTEXT_NAMES
from surgact.data.jigsaws_surgical_tasks import surgical_task_spec
from surgact.errors import ConfigError
from surgact.experiment.identity import CAUSALITY, CAUSALITY_LABELS
from surgact.reporting.cells import (
    BASELINE_COLUMNS,
    GESTURE_METRICS,
    Report,
    ReportError,
    Row,
    RowKey,
    Table,
    beats_baseline,
    collect_rows,
    find_cells,
    load_paper,
)
from surgact.reporting.error_tables import error_tables
from surgact.reporting.rows import (
    BASELINE_MODEL,
    baseline_of,
    by_features,
    oracle_of,
    paper_row,
    recognition_order,
    row_label,
    rows_for,
    without_context,
)
from surgact.utils.files import read_json

LOUO_FOLDS = 8  # users B..I (Suturing; other tasks and protocols: expected_folds)
CAUSALITY_METRICS = ("acc", "edit", "f1@10")  # the price-of-causality table's


def _fmt(value: float | None, digits: int = 1) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def expected_folds(key: RowKey | None) -> int:
    """Folds of a full row: the surgical task's users (LOUO), trial numbers (LOSO) or surgical
    tasks (LOTO)."""
    if key is None:
        return LOUO_FOLDS
    surgical_tasks = key.surgical_task.split("+")
    if key.protocol == "loto":
        return len(surgical_tasks)
    try:
        specs = [surgical_task_spec(t) for t in surgical_tasks]
    except ConfigError:
        return LOUO_FOLDS
    if key.protocol == "loso":
        return len({n for s in specs for n in s.supertrials()})
    return len({u for s in specs for u in s.users})


def _ours(stat: dict[str, float] | None, digits: int, full: int = LOUO_FOLDS) -> str:
    if stat is None:
        return "–"
    std = "n/a" if stat["std"] is None else f"{stat['std']:.{digits}f}"
    text = f"{stat['mean']:.{digits}f} ± {std}"
    if stat["n_folds"] < full:  # a partial row must not pass for a full one
        text += f" (n={stat['n_folds']})"
    return text + (f" (seeds ± {stat['seed_std']:.{digits}f})" if stat["n_seeds"] > 1 else "")


def _compare(
    table: str, row: Row | None, label: str, metrics: list[tuple[str, str, float | None, int]]
) -> tuple[list[str], list[dict[str, Any]]]:
    """A cell "ours / paper (Δ)" per (column, metric, paper value, digits), and CSV records."""
    cells, records = [label], []
    for column, metric, paper, digits in metrics:
        stat = row.stat(metric) if row else None
        diff = None if stat is None or paper is None else stat["mean"] - paper
        ours = _ours(stat, digits, expected_folds(row.key if row else None))
        if paper is not None:
            delta = "" if diff is None else f" ({diff:+.{digits}f})"
            ours += f" / {_fmt(paper, digits)}{delta}"
        cells.append(ours)
        stats = stat or dict.fromkeys(("mean", "std", "seed_std", "n_folds", "n_seeds"))
        record = {"table": table, "row": label, "column": column, "metric": metric}
        records.append({**record, **stats, "paper": paper, "diff": diff})
    return cells, records


def _header(columns: list[str]) -> list[str]:
    return ["features", *columns]


def table1(rows: dict[RowKey, Row], paper: dict[str, Any]) -> Table:
    """Table I; † marks a model row whose accuracy does not beat the HGB baseline's."""
    spec = paper["table1"]
    cols = ["acc", "edit", "f1@10", "f1@25", "f1@50", "ms"]
    out, records, marked = [], [], False
    for key in recognition_order(rows, spec):
        p = paper_row(spec, rows[key])
        pairs = zip(cols, spec["metrics"], strict=True)
        metrics = [(c, m, p.get(m), 2 if m == "ms_per_window" else 1) for c, m in pairs]
        baseline = baseline_of(rows, key)
        own = baseline is None or key.model == BASELINE_MODEL
        beats = None if own else beats_baseline(rows[key], baseline)
        marked |= beats is False
        name = row_label(key.features) + key.model_suffix
        label = name + (" †" if beats is False else "")
        cells, recs = _compare("table1", rows[key], label, metrics)
        out.append(cells)
        records += [{**r, "row": name, "beats_hgb_acc": beats} for r in recs]
    title = spec["title"]
    if marked:
        title += " (†: accuracy not above the HGB baseline's, same features)"
    return Table("table1", title, _header(cols), out, records)


def causality_table(rows: dict[RowKey, Row]) -> Table:
    """The price of causality: per feature group (and gestures), the offline, lookahead and causal
    recognition rows side by side (raw per-frame labels; groups with rows of at least two
    kinds). A kind with rows of several models gives one line per model, its label naming the
    model of each kind."""
    groups: dict[str, dict[str, dict[str, Row]]] = {}  # features -> causality -> model -> row
    for key, row in rows.items():
        if key.task == "recognition" and key.horizon_s is None and key.causality in CAUSALITY:
            features = key.features + (f" ({key.gestures})" if key.gestures else "")
            groups.setdefault(features, {}).setdefault(key.causality, {})[key.model] = row
    columns = [f"{kind} {m}" for kind in CAUSALITY for m in CAUSALITY_METRICS]
    out, records = [], []
    for features in sorted(groups):
        kinds = groups[features]
        if len(kinds) < 2:
            continue
        choices = [
            sorted(kinds.get(kind, {None: None}).items(), key=lambda m: m[0] or "")
            for kind in CAUSALITY
        ]
        for picked in itertools.product(*choices):
            models = "; ".join(
                f"{kind}: {model}"
                for kind, (model, row) in zip(CAUSALITY, picked, strict=True)
                if row
            )
            name = f"{features} [{models}]"
            cells = [row_label(name)]
            for kind, (model, row) in zip(CAUSALITY, picked, strict=True):
                for metric in CAUSALITY_METRICS:
                    stat = row.stat(metric) if row else None
                    cells.append(_ours(stat, 1, expected_folds(row.key if row else None)))
                    records.append(
                        {
                            "table": "causality",
                            "row": name,
                            "causality": kind,
                            "model": model,
                            "metric": metric,
                            **(stat or {}),
                        }
                    )
            out.append(cells)
    title = (
        f"The price of causality: {CAUSALITY_LABELS['offline']} vs lookahead vs causal recognition"
    )
    return Table("causality", title, _header(columns), out, records)


def table1_window(rows: dict[RowKey, Row], paper: dict[str, Any]) -> Table:
    """``window_acc`` / ``window_edit`` of the recognition rows beside the paper's acc / edit."""
    spec = paper["table1"]
    out, records = [], []
    for key in recognition_order(rows, spec):
        if rows[key].stat("window_acc") is None:
            continue
        p = paper_row(spec, rows[key])
        metrics = [
            ("window acc", "window_acc", p.get("acc"), 1),
            ("window edit", "window_edit", p.get("edit"), 1),
        ]
        name = row_label(key.features) + key.model_suffix
        cells, recs = _compare("table1_window", rows[key], name, metrics)
        out.append(cells)
        records += recs
    title = "Table I, window-level scoring as the paper's public code (one majority label per 1 s "
    title += "window; edit over the window sequences, not segments)"
    if any(r["paper"] is not None for r in records):
        title += " beside the paper's acc / edit"
    return Table("table1_window", title, _header(["window acc", "window edit"]), out, records)


DECODED_METRICS = ("acc", "edit", "f1@10", "f1@25", "f1@50")


def table1_decoded(rows: dict[RowKey, Row]) -> Table:
    """The recognition rows' labels after their online decoder (``decoded_*``, what the run
    prints beside the raw per-frame labels) and the decoder's added latency."""
    out, records = [], []
    columns = [*(f"decoded {m}" for m in DECODED_METRICS), "decoder lag ms"]
    for key in sorted(rows, key=lambda k: k.name):
        row = rows[key]
        if key.task != "recognition" or row.stat("decoded_acc") is None:
            continue
        name = row_label(key.features) + key.model_suffix
        metrics = [(f"decoded {m}", f"decoded_{m}", None, 1) for m in DECODED_METRICS]
        cells, recs = _compare("table1_decoded", row, name, metrics)
        lag = row.stat("decoder_lag_ms")
        cells.append(_ours(lag, 0, expected_folds(key)) if lag else "-")
        out.append(cells)
        records += recs
    title = "Table I after the online decoder (decoded_*: the labels a live run shows)"
    return Table("table1_decoded", title, _header(columns), out, records)


def table2(rows: dict[RowKey, Row], paper: dict[str, Any]) -> Table:
    spec = paper["table2"]
    by_source = {g: rows_for(rows, "prediction", g) for g in spec["gesture_sources"]}
    names = set().union(*by_source.values())
    cols = [f"{g} {m}" for g in spec["gesture_sources"] for m in spec["metrics"]] + ["ms"]
    out, records = [], []
    for name in by_features(
        {n: next(r[n] for r in by_source.values() if n in r) for n in names}, spec["rows"]
    ):
        first = next(r[name] for r in by_source.values() if name in r)
        p = paper_row(spec, first)
        cells = [row_label(name)]
        for g in spec["gesture_sources"]:
            row, prefix, mark = by_source[g].get(name), "", ""
            e2e = by_source["recognized"].get(name)
            if row is None and g == "gt" and e2e is not None and e2e.stat("gt_acc") is not None:
                # the end-to-end run also scored its model with ground-truth gestures
                row, prefix, mark = e2e, "gt_", " *"
            metrics = [(f"{g} {m}", prefix + m, p.get(g, {}).get(m), 1) for m in spec["metrics"]]
            c, recs = _compare("table2", row, row_label(name), metrics)
            cells += [cell + mark for cell in c[1:]]
            records += recs
        timed = by_source["gt"].get(name) or by_source["recognized"].get(name)
        ms = [("ms", "ms_per_window", p.get("ms_per_window"), 2)]
        c, recs = _compare("table2", timed, row_label(name), ms)
        out.append(cells + c[1:])
        records += recs
    return Table("table2", spec["title"], _header(cols), out, records)


def table3(rows: dict[RowKey, Row], paper: dict[str, Any]) -> Table:
    spec = paper["table3"]
    found = rows_for(rows, "prediction", spec["gestures"])
    out, records = [], []
    for name in by_features(found, spec["rows"]):
        p = paper_row(spec, found[name])
        for error in spec["errors"]:
            metrics = [(c, f"{error}_{c}", p.get(f"{error}_{c}"), 2) for c in spec["coordinates"]]
            label = f"{row_label(name)} {error.upper()}"
            cells, recs = _compare("table3", found.get(name), label, metrics)
            out.append(cells)
            records += recs
    return Table("table3", spec["title"], _header(spec["coordinates"]), out, records)


def prediction_keys(rows: dict[RowKey, Row]) -> list[RowKey]:
    """Prediction rows by features, gesture source, then horizon (1 s first)."""
    keys = [k for k in rows if k.task == "prediction"]
    return sorted(keys, key=lambda k: (k.features, k.gestures or "", k.horizon_s or 1.0))


def context_table(rows: dict[RowKey, Row]) -> Table:
    """Context recognition (task=context): accuracy, macro-F1, edit per COMPASS state variable
    and their mean, per feature group (no paper numbers: the paper uses annotated context)."""
    out, records = [], []
    for key in sorted((k for k in rows if k.task == "context"), key=lambda k: k.name):
        for variable in (*CONTEXT_NAMES, "mean"):
            prefix = "" if variable == "mean" else f"{variable}/"
            label = f"{key.name} {variable}"
            metrics = [(m, prefix + m, None, 1) for m in ("acc", "f1", "edit")]
            if variable == "mean":
                metrics.append(("ms", "ms_per_window", None, 2))
            cells, recs = _compare("context", rows[key], label, metrics)
            out.append(cells + ([] if variable == "mean" else ["–"]))
            records += recs
    title = "Context recognition from frame features (per state variable; mean of the five)"
    columns = ["features state", "acc", "macro-F1", "edit", "ms"]
    return Table("context", title, columns, out, records)


def context_gain(rows: dict[RowKey, Row]) -> Table:
    """How much of the annotated context's gain survives when the context is inferred:
    ``kept = (inferred - none) / (annotated - none)`` of the gesture accuracy, per row with ci."""
    out, records = [], []
    for key in sorted(rows, key=lambda k: (k.task, k.name)):
        oracle = oracle_of(key.features)
        if oracle is None:
            continue
        group = (key.task, key.gestures, key.horizon_s, key.model)
        same = {
            k.features: r
            for k, r in rows.items()
            if (k.task, k.gestures, k.horizon_s, k.model) == group
        }
        base = without_context(key.features)
        stats = [same[n].stat("acc") if n in same else None for n in (base, oracle)]
        stats.append(rows[key].stat("acc"))
        means = [None if s is None else s["mean"] for s in stats]
        none, annotated, inferred = means
        kept = None
        if None not in means and annotated != none:
            kept = 100.0 * (inferred - none) / (annotated - none)
        ctx = rows[key].stat("context_acc")
        cells = [f"{key.task} {key.name}", *(_ours(s, 1) for s in stats)]
        cells += [_fmt(kept), _ours(ctx, 1)]
        out.append(cells)
        records.append(
            {
                "table": "context_gain",
                "row": key.name,
                "task": key.task,
                "base": base,
                "oracle": oracle,
                "acc_none": none,
                "acc_annotated": annotated,
                "acc_inferred": inferred,
                "gain_kept_pct": kept,
                "context_acc": None if ctx is None else ctx["mean"],
            }
        )
    title = "Inferred vs annotated context: gesture accuracy, and the share of the oracle gain kept"
    columns = ["row", "no context", "annotated C", "inferred C", "gain kept %", "context acc"]
    return Table("context_gain", title, columns, out, records)


def baselines(rows: dict[RowKey, Row]) -> Table:
    """The model next to the naive prediction baselines (last gesture, still, constant velocity)."""
    out, records = [], []
    keys = prediction_keys(rows)
    # end-to-end runs also score model and baseline with ground-truth observed gestures
    extra = [f"gt_{m}" for m in ("acc", "baseline_last_acc", "edit", "baseline_last_edit")]
    extra = [m for m in extra if any(rows[k].stat(m) for k in keys)]
    columns = [*BASELINE_COLUMNS, *extra]
    for key in keys:
        cells = [key.name]
        for metric in columns:
            stat = rows[key].stat(metric)
            cells.append(_ours(stat, 2, expected_folds(key)))
            records.append(
                {"table": "baselines", "row": key.name, "metric": metric, **(stat or {})}
            )
        out.append(cells)
    title = "Prediction: model vs naive baselines (last observed gesture; still; constant velocity)"
    return Table("baselines", title, ["features (gestures)", *columns], out, records)


TRANSITION_COLUMNS = (
    "change_acc",
    "baseline_last_change_acc",
    "changed_acc",
    "baseline_last_changed_acc",
    "change_time_err_ms",
    "baseline_last_change_time_err_ms",
    "change_recall",
    "false_change_rate",
    "change_window_share",
)


def transitions(rows: dict[RowKey, Row]) -> Table:
    """Model vs "the last gesture continues" where it matters: windows whose future changes."""
    keys = [k for k in prediction_keys(rows) if rows[k].stat("change_acc") is not None]
    out, records = [], []
    for key in keys:
        cells = [key.name]
        for metric in TRANSITION_COLUMNS:
            stat = rows[key].stat(metric)
            cells.append(_ours(stat, 1))
            records.append(
                {"table": "transitions", "row": key.name, "metric": metric, **(stat or {})}
            )
        out.append(cells)
    title = "Prediction around gesture changes: model vs the last observed gesture"
    return Table("transitions", title, ["features (gestures)", *TRANSITION_COLUMNS], out, records)


def horizon_steps(rows: dict[RowKey, Row]) -> Table:
    """Accuracy at each future step (1 = 0.1 s ahead), model and last-gesture baseline."""
    keys = [k for k in prediction_keys(rows) if rows[k].stat("acc_step_1") is not None]
    steps = 0
    for key in keys:
        while rows[key].stat(f"acc_step_{steps + 1}") is not None:
            steps += 1
    out, records = [], []
    for key in keys:
        for label, prefix in (("model", ""), ("last gesture", "baseline_last_")):
            cells = [f"{key.name} {label}"]
            for k in range(1, steps + 1):
                stat = rows[key].stat(f"{prefix}acc_step_{k}")
                cells.append(_ours(stat, 1))
                records.append(
                    {
                        "table": "horizon_steps",
                        "row": cells[0],
                        "metric": f"{prefix}acc_step_{k}",
                        **(stat or {}),
                    }
                )
            out.append(cells)
    columns = ["row", *(f"step {k}" for k in range(1, steps + 1))]
    title = "Prediction accuracy by future step (10 Hz: step k is k/10 s ahead)"
    return Table("horizon_steps", title, columns, out, records)


def per_fold_tables(rows: dict[RowKey, Row]) -> list[Table]:
    """One table per row and seed: folds x headline metrics."""
    tables = []
    for key in sorted(rows, key=lambda k: (k.task, k.name)):
        for seed, per_fold in sorted(rows[key].folds.items()):
            first = next(iter(per_fold.values()))
            wanted = (*GESTURE_METRICS, "f1", "window_acc", "window_edit", "ms_per_window")
            wanted += tuple(f"decoded_{m}" for m in DECODED_METRICS)
            if key.task == "errors":  # executional errors: segment scores and online alarms
                wanted = ("auc", "f1", "bacc", "alarm/flagged", "alarm/false_alarms")
                wanted += ("alarm/alarm_ms", "ms_per_segment", "ms_per_frame")
            metrics = [m for m in (*wanted, "rmse_mean") if m in first]
            body, records = [], []
            for user in sorted(per_fold):
                body.append([user] + [_fmt(per_fold[user].get(m), 2) for m in metrics])
                where = dict(table="per_fold", task=key.task, row=key.name, seed=seed, fold=user)
                records += [{**where, "metric": m, "value": per_fold[user].get(m)} for m in metrics]
            where = " ".join(
                [key.data]
                + [key.surgical_task] * (key.surgical_task != "Suturing")
                + [key.protocol] * (key.protocol != "louo")
            )
            title = f"{key.task} {key.name} [{where}] seed {seed}: per fold"
            tables.append(Table("per_fold", title, ["fold", *metrics], body, records))
    return tables


def _group_label(key: RowKey, keys: Sequence[RowKey]) -> str:
    """The table group's data set, surgical task and protocol; a data set of several settings in
    the report (e.g. CI's tiny synthetic set beside the full one) is named by what differs."""
    data = key.data
    others = {
        k.data_identity
        for k in keys
        if (k.data, k.surgical_task, k.protocol) == (key.data, key.surgical_task, key.protocol)
    }
    if len(others) > 1:
        mine = json.loads(key.data_identity)
        every = [json.loads(o) for o in sorted(others)]
        differ = sorted(n for n in set().union(*every) if len({str(e.get(n)) for e in every}) > 1)
        data += " (" + ", ".join(f"{n}={mine.get(n)}" for n in differ) + ")"
    return f"data: {data}, task: {key.surgical_task}, protocol: {key.protocol}"


def _group_name(group: tuple[str, ...], groups: Sequence[tuple[str, ...]]) -> str:
    """A file-name part of a group: its data, task and protocol, and a short digest of its data
    settings when one data set comes with several."""
    *named, identity = group
    several = len({g[-1] for g in groups if g[0] == group[0]}) > 1
    digest = "_" + hashlib.sha256(identity.encode()).hexdigest()[:8] if several else ""
    return "_".join(named) + digest


def build_report(root: str | Path | Sequence[str | Path]) -> Report:
    """Read every result under ``root`` (a folder, or several: their runs side by side) and
    build the tables (refuses empty or mixed folders)."""
    roots = [Path(root)] if isinstance(root, (str, Path)) else [Path(r) for r in root]
    cells, seen = [], set()
    for folder in roots:
        for cell in find_cells(folder):
            if (cell.path, cell.fold) not in seen:  # a folder given twice, or one inside another
                seen.add((cell.path, cell.fold))
                cells.append(cell)
    if not cells:
        where = ", ".join(str(r) for r in roots)
        raise ReportError(f"{where}: no results (folds/fold_*.json or results.json) found")
    rows = collect_rows(cells)
    paper = load_paper()
    groups = sorted({k.group for k in rows})
    tables = []
    # one set of tables per data set, surgical task and fold protocol (never mixed)
    for group in groups:
        subset = {k: r for k, r in rows.items() if k.group == group}
        label = _group_label(next(iter(subset)), list(rows))
        group_tables = [table1(subset, paper), causality_table(subset)]
        group_tables += [table1_window(subset, paper), table1_decoded(subset)]
        group_tables += [table2(subset, paper), table3(subset, paper), baselines(subset)]
        group_tables += [transitions(subset), horizon_steps(subset)]
        group_tables += [context_table(subset), context_gain(subset)]
        group_tables += error_tables(subset)
        tables += group_tables
        for table in group_tables:
            table.title += f" [{label}]"
            table.name += "_" + _group_name(group, groups) if len(groups) > 1 else ""
    tables = [t for t in tables if t.rows]
    return Report(roots[0], rows, tables, per_fold_tables(rows), roots)


# ----- for notebooks -----------------------------------------------------------------------------
def fold_result(report: Report, key: RowKey, seed: int, fold: str) -> dict[str, Any]:
    """The full fold JSON of a cell (predictions included; a cell of a results.json only: that
    file)."""
    row = report.rows[key]
    folder = row.records.get((seed, fold))
    if folder is not None:
        return folder.read_fold(fold)
    return read_json(row.paths[(seed, fold)], "fold result")


def user_skills(config: dict[str, Any]) -> dict[str, str]:
    """User letter -> skill level (N/I/E) of the run's data set.

    Real JIGSAWS: from the meta file (``read_meta``); other sources (the embedded synthetic
    data): from the trials its source (rebuilt from surgact's registry) generates.
    """
    data = config["data"]
    if data.get("name") == "jigsaws":
        from surgact.data.jigsaws_format import read_meta

        meta = read_meta(
            Path(data["root"]) / data["surgical_task"] / f"meta_file_{data['surgical_task']}.txt"
        )
        return {name.rsplit("_", 1)[-1][0]: skill for name, (skill, _) in sorted(meta.items())}
    from surgact.utils.registry import build_source

    trials = build_source(data, "config.data").load(("kinematics",))
    return {t.user: t.skill for t in trials if t.skill}
