"""The names a metric reports, read from the metric itself (a fresh instance's ``compute``), so
no list of metric names is written by hand beside the code that computes them."""

from __future__ import annotations

import warnings

from torchmetrics import Metric, MetricCollection


def output_names(metric: Metric | MetricCollection) -> tuple[str, ...]:
    """The keys ``metric.compute()`` returns (a collection's: its metrics' names; a metric that
    returns a dict, e.g. :class:`~surgact.metrics.trajectory.TrajectoryErrors`: its keys)."""
    with warnings.catch_warnings():  # torchmetrics warns of a compute before any update
        warnings.simplefilter("ignore")
        out = metric.compute()
    if not isinstance(out, dict):
        raise TypeError(f"{type(metric).__name__}.compute() returns no named values")
    return tuple(str(k) for k in out)
