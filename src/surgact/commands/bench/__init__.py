"""Benchmarks (scripts, not tests): ``surgact bench latency|train|data ...``, one module each.

- ``latency`` (:mod:`.latency`; a bounded-future run's block steps: :mod:`.bounded`): time of one
  1 s window at batch 1, p50/p90/p99, for recognition, prediction and both (one fused graph), on
  eager / torch.export / ONNX Runtime (and AOTInductor with ``--backends ...,aoti``: it compiles
  each graph first, about a minute each), per feature group; ``stream`` adds the streaming API's
  whole window (normalization, buffers, fused graph); a group with ``ci`` (e.g. ``k14_ci``) adds
  ``stream+context`` (the window context recognizer) and ``stream+context_offline`` (the
  bounded-future one, future 0): the live pipeline kinematics -> context -> gestures -> forecast
  (``surgact.runtime.context_pipeline``) per window. Models are built from ``conf/model/*.yaml``
  with random weights (latency depends on shapes only), or taken from a trained run with
  ``--run DIR --fold U``.
- ``train`` (:mod:`.train`): seconds per epoch and training windows per second for one fold,
  trained by the fold runner (``--row``: the wall time of every fold of the row instead).
- ``data`` (:mod:`.data`): time to load the whole task parsing its text files vs. from the
  kinematics parse cache (``surgact.data.cache``).

Each prints a table and writes JSON (``--out``), with the CPU model, thread count and load
(:mod:`.cli`: the arguments, the table, where the JSON goes; it imports nothing heavy).
"""

from __future__ import annotations

import importlib
from typing import Any

from surgact.commands.bench.cli import GROUPS, QUICK_BACKENDS, default_out, main, table

# What each benchmark module provides, loaded on first use (``bench.bench_latency``): importing
# the package (``surgact bench --help``) loads neither torch nor Lightning.
_LAZY = {
    "latency": ("bench_latency", "group_graphs", "_model_kwargs", "LADDER"),
    "train": ("bench_train", "EpochTimes"),
    "data": ("bench_data",),
}

__all__ = ["GROUPS", "QUICK_BACKENDS", "default_out", "main", "table"]
__all__ += [name for names in _LAZY.values() for name in names if not name.startswith("_")]


def __getattr__(name: str) -> Any:
    for module, names in _LAZY.items():
        if name in names:
            return getattr(importlib.import_module(f"{__name__}.{module}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
