"""The results folder read as a report: cells (row, seed, fold) and rows, and the paper's numbers.

A *cell* is one (row, seed, fold) result: a ``folds/fold_<U>.json`` written by
:mod:`surgact.experiment.loop` (or, when only a ``results.json`` is left, its ``per_fold`` entry). A
*row* is (task, feature group, observed-gesture source, data set); its cells over folds give our
mean ± std, and over seeds the spread of the per-seed means. The paper's numbers come from
``paper_results.json`` beside this module.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from surgact.errors import ConfigError, DataError, SurgactError
from surgact.experiment.config_key import TIMINGS, differing_settings
from surgact.experiment.identity import (
    causality,
    model_label,
    model_name,
    paper_has,
)
from surgact.experiment.run_folder import RunFolder
from surgact.utils.files import read_json

PAPER_FILE = Path(__file__).with_name("paper_results.json")
GESTURE_METRICS = ("acc", "edit", "f1@10", "f1@25", "f1@50")
BASELINE_COLUMNS = (
    "acc",
    "baseline_last_acc",
    "edit",
    "baseline_last_edit",
    "rmse_mean",
    "baseline_still_rmse_mean",
    "baseline_cv_rmse_mean",
    "recognition_acc",
)


class ReportError(SurgactError):
    """A results folder that cannot be reported (empty, mixed data, clashing cells)."""


# model.name of the built-in baselines (rows every other model of a table is compared with)
BASELINE_MODELS = {"recognition_hgb": "HGB baseline"}


@dataclass(frozen=True)
class RowKey:
    task: str
    features: str
    gestures: str | None
    data: str
    horizon_s: float | None = None  # prediction: the predicted horizon (None: the paper's 1 s)
    surgical_task: str = (
        "Suturing"  # data.surgical_task (tasks joined by + for a multi-task source)
    )
    protocol: str = "louo"  # fold_protocol
    model: str = ""  # the model option (surgact.experiment.identity.model_name)
    causality: str | None = None  # offline | lookahead | causal (None: unknown)
    # the data set's settings (data_identity): CI's tiny synthetic set is not the full one
    data_identity: str = ""

    @property
    def group(self) -> tuple[str, str, str, str]:
        """Rows of one group share a table: data set (its name and settings), surgical task,
        fold protocol."""
        return (self.data, self.surgical_task, self.protocol, self.data_identity)

    @property
    def model_tag(self) -> str:
        """``[recognition_offline, lookahead]``: the model and its causality."""
        return f"[{model_label(self.model, self.causality)}]" if self.model else ""

    @property
    def name(self) -> str:
        horizon = f" {self.horizon_s:g} s" if self.horizon_s is not None else ""
        name = self.features + (f" ({self.gestures}{horizon})" if self.gestures else "")
        return f"{name} {self.model_tag}".rstrip()

    @property
    def model_suffix(self) -> str:
        """What the row name adds to the feature group (the gestures and the model)."""
        return self.name[len(self.features) :]

    @property
    def in_paper(self) -> bool:
        """Whether the paper has this row: its task's model, real Suturing data, LOUO folds."""
        return paper_has(self.task, self.model, self.data, self.surgical_task, self.protocol)


@dataclass
class Cell:
    """One (row, seed, fold) result."""

    row: RowKey
    seed: int
    fold: str
    metrics: dict[str, float | None]
    data_hash: str
    config_key: str
    path: Path
    config: dict[str, Any] = field(default_factory=dict, repr=False)
    folder: RunFolder | None = None  # the run folder of a cell read from its fold record


@dataclass
class Row:
    """All cells of one row: ``folds[seed][user] -> metrics``."""

    key: RowKey
    data_hash: str
    folds: dict[int, dict[str, dict[str, float | None]]] = field(default_factory=dict)
    paths: dict[tuple[int, str], Path] = field(default_factory=dict)
    # (seed, fold) -> the run folder holding the cell's fold record (cells of a results.json
    # only: none)
    records: dict[tuple[int, str], RunFolder] = field(default_factory=dict)

    def stat(self, metric: str) -> dict[str, float] | None:
        """mean, std over folds (averaged over seeds; ``None`` when every seed has one fold: a
        single value has no spread), seed_std, n_folds, n_seeds of a metric."""
        means, stds, counts = [], [], []
        for per_fold in self.folds.values():
            values = [float(m[metric]) for m in per_fold.values() if m.get(metric) is not None]
            if not values:
                continue
            mean = sum(values) / len(values)
            var = sum((v - mean) ** 2 for v in values) / (len(values) - 1) if len(values) > 1 else 0
            means.append(mean)
            stds.append(math.sqrt(var))
            counts.append(len(values))
        if not means:
            return None
        grand = sum(means) / len(means)
        seed_var = (
            sum((m - grand) ** 2 for m in means) / (len(means) - 1) if len(means) > 1 else 0.0
        )
        return {
            "mean": grand,
            "std": sum(stds) / len(stds) if max(counts) > 1 else None,
            "seed_std": math.sqrt(seed_var),
            "n_folds": min(counts),
            "n_seeds": len(means),
        }


@dataclass
class Table:
    """A rendered table: string cells for Markdown / LaTeX, long-format records for CSV."""

    name: str
    title: str
    columns: list[str]
    rows: list[list[str]]
    records: list[dict[str, Any]]


def load_paper() -> dict[str, Any]:
    return read_json(PAPER_FILE, "paper numbers")


# ----- reading a results folder -------------------------------------------------------------------
# Data settings that say where the data lies, not what it is (a moved root is the same data; its
# content is checked by the data hash).
DATA_PLACES = ("root", "compass_root", "errors_root", "cache_dir", "video")


def data_settings(data: dict[str, Any]) -> dict[str, Any]:
    """The settings that make a data set what it is, as dotted names (``users``, ...):
    ``config.data`` without the places (:data:`DATA_PLACES`) and the output name."""
    flat: dict[str, Any] = {}

    def walk(node: Any, prefix: str) -> None:
        for key, value in (node or {}).items():
            if key in DATA_PLACES or str(key).startswith("_"):
                continue
            if key == "exclude" and not value:  # nothing excluded: as before data.exclude
                continue
            if isinstance(value, dict):
                walk(value, f"{prefix}{key}.")
            else:
                flat[f"{prefix}{key}"] = value

    walk(data if isinstance(data, dict) else {}, "")
    return flat


def data_identity(data: dict[str, Any]) -> str:
    """The data set's settings as one canonical text (rows of other data never share a row)."""
    return json.dumps(data_settings(data), sort_keys=True, default=str)


def _row_key(header: dict[str, Any]) -> tuple[RowKey, int]:
    config = header["config"]
    task = str(config.get("task", {}).get("name", header.get("task", "?")))
    gestures = config["task"].get("gestures", "gt") if task == "prediction" else None
    features = str(config.get("features", {}).get("name", header.get("features", "?")))
    model = model_name(config, header.get("model"))
    how = causality(config, header.get("causality"), model)
    data = config.get("data", {})
    surgical = data.get("surgical_task") or "+".join(data.get("surgical_tasks") or []) or "Suturing"
    protocol = str(config.get("fold_protocol", "louo"))  # results before protocols: louo
    key = RowKey(
        task,
        features,
        gestures,
        str(data.get("name", "?")),
        _horizon_s(config) if task == "prediction" else None,
        surgical_task=str(surgical),
        protocol=protocol,
        model=model,
        causality=how,
        data_identity=data_identity(data),
    )
    return key, int(config.get("seed", 0))


def _horizon_s(config: dict[str, Any]) -> float | None:
    """Seconds predicted ahead, or None for the paper's 1 s (10 steps at 30/3 Hz)."""
    dm = config["task"].get("datamodule", {})
    seconds = int(dm.get("pred", 10)) * int(dm.get("downsample", 3)) / 30.0
    return None if abs(seconds - 1.0) < 1e-9 else seconds


def _header(read: Any, *args: Any) -> dict[str, Any] | None:
    """A fold record or ``results.json`` read by ``read(*args)`` (a :class:`RunFolder` reader:
    regular file, caps, UTF-8, typed); None for a record without header (the recognition models
    trained inside an end-to-end prediction run)."""
    try:
        result = read(*args)
    except (DataError, ConfigError) as error:
        raise ReportError(f"unreadable result: {error}") from None
    return result if result.get("config_key") is not None and result.get("config") else None


def find_cells(root: str | Path) -> list[Cell]:
    """Every cell under ``root``: fold records first, then folds only a results.json still
    lists (the run folders of the tree: :class:`RunFolder`)."""
    root = Path(root)
    if not root.is_dir():
        raise ReportError(f"{root}: no such results folder")
    cells: list[Cell] = []
    seen: set[tuple[Path, str]] = set()
    try:  # links not followed, bounded depth: the tree's own files only
        fold_records, with_results = (
            RunFolder.fold_records_under(root),
            RunFolder.results_under(root),
        )
    except DataError as error:
        raise ReportError(str(error)) from None
    for folder, path in fold_records:
        result = _header(folder.read_fold_file, path)
        if result is None:
            continue
        key, seed = _row_key(result)
        fold = str(result["held_out"])
        metrics, data_hash, config_key = (
            result["metrics"],
            result["data_hash"],
            result["config_key"],
        )
        cells.append(
            Cell(key, seed, fold, metrics, data_hash, config_key, path, result["config"], folder)
        )
        seen.add((folder.root, fold))
    for folder in with_results:
        result = _header(folder.read_results)
        if result is None:
            continue
        key, seed = _row_key(result)
        for fold, metrics in result.get("per_fold", {}).items():
            if (folder.root, fold) not in seen:
                cells.append(
                    Cell(
                        key,
                        seed,
                        fold,
                        metrics,
                        result["data_hash"],
                        result["config_key"],
                        folder.results,
                        result["config"],
                    )
                )
    return cells


def same_result(a: dict[str, float | None], b: dict[str, float | None]) -> bool:
    """Two records of one fold hold the same result: equal metrics apart from the measured
    timings (:data:`TIMINGS`, which differ between any two runs on a loaded machine)."""
    return {k: v for k, v in a.items() if k not in TIMINGS} == {
        k: v for k, v in b.items() if k not in TIMINGS
    }


def collect_rows(cells: list[Cell]) -> dict[RowKey, Row]:
    """Group cells into rows; refuse mixed data hashes, clashing configs and duplicate cells."""
    rows: dict[RowKey, Row] = {}
    keys: dict[tuple[RowKey, int], Cell] = {}
    for cell in cells:
        row = rows.setdefault(cell.row, Row(cell.row, cell.data_hash))
        if cell.data_hash != row.data_hash:
            first = next(iter(row.paths.values()), cell.path)
            raise ReportError(
                f"row {cell.row.name} ({cell.row.data}) mixes results of different data: "
                f"{first} has data hash {row.data_hash[:12]}, {cell.path} has "
                f"{cell.data_hash[:12]}; report each data set from its own folder"
            )
        known = keys.setdefault((cell.row, cell.seed), cell)
        if known.config_key != cell.config_key:
            differ = differing_settings(known.config, cell.config)
            raise ReportError(
                f"row {cell.row.name}, seed {cell.seed}: {known.path} and {cell.path} are the "
                f"same model, features and data run with different settings "
                f"({', '.join(differ) or 'config_key'}); report them from separate folders"
            )
        per_fold = row.folds.setdefault(cell.seed, {})
        if cell.fold in per_fold and not same_result(per_fold[cell.fold], cell.metrics):
            raise ReportError(
                f"row {cell.row.name}, seed {cell.seed}, fold {cell.fold}: two different results "
                f"({row.paths[(cell.seed, cell.fold)]} and {cell.path})"
            )
        per_fold[cell.fold] = cell.metrics
        row.paths.setdefault((cell.seed, cell.fold), cell.path)
        if cell.folder is not None:
            row.records.setdefault((cell.seed, cell.fold), cell.folder)
    return rows


def _fold_means(row: Row, metric: str) -> dict[str, float]:
    """Per fold: ``metric`` averaged over the row's seeds."""
    values: dict[str, list[float]] = {}
    for per_fold in row.folds.values():
        for user, m in per_fold.items():
            if m.get(metric) is not None:
                values.setdefault(user, []).append(float(m[metric]))
    return {user: sum(v) / len(v) for user, v in values.items()}


def beats_baseline(row: Row, baseline: Row, metric: str = "acc") -> bool | None:
    """Whether ``row``'s mean ``metric`` is above ``baseline``'s on the folds both have (None
    when they share no fold or were run on different data)."""
    if row.data_hash != baseline.data_hash:
        return None
    ours, theirs = _fold_means(row, metric), _fold_means(baseline, metric)
    common = sorted(set(ours) & set(theirs))
    if not common:
        return None
    return sum(ours[u] for u in common) > sum(theirs[u] for u in common)


# ----- tables ------------------------------------------------------------------------------------


@dataclass
class Report:
    root: Path
    rows: dict[RowKey, Row]
    tables: list[Table]
    per_fold: list[Table]
    roots: list[Path] = field(default_factory=list)  # every folder read (root is the first)
