"""Latency rows of a bounded-future offline recognizer in the streaming path
(``model=recognition_offline`` with a finite ``model.net.future``), for ``surgact bench latency
--run DIR --fold U`` of such a run.

Per backend: one block step (:class:`~surgact.runtime.bounded_stream.BlockRunner`: a block of
``frame_step`` frames in, the labels of the block ``delay`` blocks earlier out; its
:meth:`~surgact.runtime.bounded_stream.BlockRunner.prepare` included); then the streaming API,
frames pushed one at a time: the pushes that return nothing, split into those that only copy
the frame (the first of a block also does the next step's work that needs none of its frames,
``prepare``: the ring's and the tap sums) and those that complete a block (one in
``frame_step``: the rest of the step runs), every push together (its ``mean_ms``:
the cost per frame, amortised), and the pushes that return a window (its last block's step,
plus the forecast graph where there is one). A recognition run has no forecast: the
``+pred`` row adds a random-weight prediction graph of ``conf/model/prediction.yaml`` (its
latency depends on its shapes only).
Wall-clock percentiles and the thread's CPU time (``cpu_p50_ms``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from surgact.runtime.bounded_stream import BlockRunner
from surgact.runtime.graphs import PredictionGraph
from surgact.runtime.pipeline import StreamingPipeline
from surgact.utils.latency import percentiles, timed

WARMUP = 150  # pushes (5 windows) not timed


def random_prediction(in_dim: int, n_classes: int, settings_of: Callable, seed: int = 0):
    """A random-weight forecast graph of ``conf/model/prediction.yaml`` (1 s observed at 10 Hz);
    ``settings_of(name, cls)``: the network's settings of that config."""
    from surgact.models.prediction import GesturePredictor

    torch.manual_seed(seed)
    net = GesturePredictor(in_dim, n_classes, **settings_of("prediction", GesturePredictor))
    return PredictionGraph(net, torch.zeros(6), torch.ones(6), True, obs=10).eval()


def _pushes(pipe: StreamingPipeline, windows: int) -> dict[str, tuple[list[float], list[float]]]:
    """Wall and CPU ms of every push after the warm-up, by kind: ``frame`` (copied only),
    ``block`` (a block step ran, no window returned), ``window`` (a window returned)."""
    rng = np.random.default_rng(1)
    frames = rng.standard_normal((WARMUP + 30 * windows, pipe.in_dim), dtype=np.float32)
    timings: dict[str, tuple[list[float], list[float]]] = {
        k: ([], []) for k in ("frame", "block", "window")
    }
    pipe.reset()
    for i, frame in enumerate(frames):
        wall, cpu = time.perf_counter(), time.thread_time_ns()
        result = pipe.push(frame)
        cpu_ms, wall_ms = (time.thread_time_ns() - cpu) / 1e6, (time.perf_counter() - wall) * 1e3
        if i < WARMUP:
            continue
        kind = "window" if result is not None else "block" if (i + 1) % pipe.step == 0 else "frame"
        timings[kind][0].append(wall_ms)
        timings[kind][1].append(cpu_ms)
    return timings


def bounded_rows(
    pipe: StreamingPipeline, backends: list[str], n_runs: int, settings_of: Callable
) -> list[dict[str, Any]]:
    """The rows above for a trained run's pipeline (its normalizers and step)."""
    step, in_dim, group = pipe.recognition, pipe.in_dim, "+".join(pipe.parts)
    name = f"bounded f={pipe.lag} step={pipe.step}"
    prediction = pipe.prediction or random_prediction(in_dim, len(pipe.classes), settings_of)
    pred_meta = pipe.pred_meta or {**pipe.rec_meta, "downsample": 3, "obs": 10, "pred": 10}
    rows: list[dict[str, Any]] = []

    def row(model: str, backend: str, wall: Any, cpu: list[float] | None = None) -> None:
        """``wall``: the ms of every push, or :func:`timed`'s stats."""
        stats = wall if isinstance(wall, dict) else percentiles(wall)
        extra = {"cpu_p50_ms": float(np.median(cpu))} if cpu else {}
        rows.append({"group": group, "model": model, "backend": backend, **stats, **extra})

    for backend in backends:
        runner = BlockRunner(step, backend, in_dim)
        runner.x[...] = np.random.default_rng(0).standard_normal(runner.x.shape)
        row(f"{name}: block step ({pipe.step} frames)", backend, timed(runner, n_runs))
        for pred in (None, prediction):
            meta = pred_meta if pred is not None else None
            live = StreamingPipeline(step, pipe.rec_meta, pred, meta, backend, threads=None)
            timings = _pushes(live, max(20, n_runs // 10))
            what = "+pred" if pred is not None else ""
            if pred is None:
                row(f"{name}: API push, frame copied", backend, *timings["frame"])
                row(f"{name}: API push, block step", backend, *timings["block"])
                every = [sum((timings[k][i] for k in timings), []) for i in (0, 1)]
                row(f"{name}: API push, every push", backend, *every)  # mean_ms: amortised
            row(f"{name}: API window{what}", backend, *timings["window"])
    return rows
