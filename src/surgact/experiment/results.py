"""Aggregates over folds: mean and sample std per metric, and the printed table."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np


def metrics_from_json(metrics: Mapping[str, float | None]) -> dict[str, float]:
    """A fold's metrics as read back from its JSON file: ``null`` (how a NaN metric is written;
    JSON has no NaN) is NaN again, so a fold with a NaN metric resumes like any other."""
    return {str(k): float("nan") if v is None else float(v) for k, v in metrics.items()}


def summarize(
    per_fold: Mapping[str, Mapping[str, float]],
) -> dict[str, dict[str, float | None]]:
    """Mean and sample standard deviation (ddof=1) over folds of every metric; the std of a
    single fold is undefined (``None``, JSON ``null``), not 0."""
    names = [k for k in next(iter(per_fold.values()))] if per_fold else []
    summary = {}
    for name in names:
        values = np.array(
            [np.nan if m[name] is None else float(m[name]) for m in per_fold.values()], dtype=float
        )
        std = float(values.std(ddof=1)) if len(values) > 1 else None
        summary[name] = {"mean": float(values.mean()), "std": std, "n": int(len(values))}
    return summary


def format_table(
    per_fold: Mapping[str, Mapping[str, float]],
    summary: Mapping[str, Mapping[str, float | None]],
    columns: Sequence[str] | None = None,
) -> str:
    """A plain-text table: one row per fold, then mean ± std (``±n/a`` for a single fold)."""
    columns = list(columns or summary)
    width = max(11, *(len(c) + 2 for c in columns))
    lines = ["fold".ljust(6) + "".join(c.rjust(width) for c in columns)]
    for user, metrics in per_fold.items():
        lines.append(user.ljust(6) + "".join(f"{metrics[c]:{width}.2f}" for c in columns))
    cells = [f"{summary[c]['mean']:.2f}±{_std(summary[c]['std'])}" for c in columns]
    lines.append("mean".ljust(6) + "".join(cell.rjust(width) for cell in cells))
    return "\n".join(lines)


def _std(std: float | None) -> str:
    return "n/a" if std is None else f"{std:.2f}"
