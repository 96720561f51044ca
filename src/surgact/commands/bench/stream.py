"""Latency rows of a stateful recognizer in the streaming path (``model=recognition_stream``),
for ``surgact bench latency --model recognition_stream`` (or ``--run`` of such a run).

Per backend: one recognition step through the contract's graph (state concatenated and sliced)
and through the TCN ring form (:mod:`surgact.runtime.tcn_ring`); with the 1 s window, the ring
form fused with the prediction graph (one call per window); then the streaming API itself,
frames pushed one at a time: the time of every push that completes no window (``lookahead=0``:
one frame's recognition) and of the pushes that complete one (recognition where it is due, plus
prediction). Wall-clock percentiles and the thread's CPU time (``cpu_p50_ms``). A group with
``kgeo`` pushes raw 76-column kinematics frames (the live path computes its kinematic parts on
each push) and, for comparison, the same pipeline's precomputed feature vectors.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch
from torch import nn

from surgact.data import jigsaws_format
from surgact.data.features import GEOMETRY_PART, KINEMATIC_WIDTHS
from surgact.errors import ConfigError
from surgact.runtime import tcn_ring
from surgact.runtime.frame_stepper import FrameStepper
from surgact.runtime.graphs import StatefulPipelineGraph, StatefulRecognitionGraph
from surgact.runtime.pipeline import StreamingPipeline
from surgact.runtime.state import StateRunner
from surgact.utils.latency import percentiles, timed

BLOCK = 600  # frames (20 windows) per block of an interleaved A/B


def random_stream_graph(
    widths: dict[str, int], settings: dict[str, Any], n_classes: int = 10, seed: int = 0
) -> StatefulRecognitionGraph:
    """A random-weight recognizer of ``model=recognition_stream`` (``settings``: its network's
    config, :class:`~surgact.models.stream_network.StreamEnsemble`) over frame parts of
    ``widths``; COMPASS columns one-hot as the sequence data module gives them."""
    from surgact.data.compass import CONTEXT_CLASSES
    from surgact.models.stream_network import StreamEnsemble

    parts, categorical = list(widths), []
    if "c" in parts:
        start = sum(widths[p] for p in parts[: parts.index("c")])
        categorical = [[start + j, list(codes)] for j, codes in enumerate(CONTEXT_CLASSES)]
    torch.manual_seed(seed)
    net = StreamEnsemble(sum(widths.values()), n_classes, categorical=categorical, **settings)
    return StatefulRecognitionGraph(net.eval(), 30).eval()


def random_context_graph(in_dim: int, model: str, settings_of: Any, seed: int = 0) -> nn.Module:
    """A random-weight context recognizer of ``model=<model>`` (``context``: the 1 s window
    model; ``context_stream``: the stateful one) as the live pipeline runs it; ``settings_of(name,
    cls)`` gives the network's settings of ``conf/model/<name>.yaml``."""
    from surgact.data.compass import CONTEXT_CLASSES
    from surgact.models.recognition import GestureRecognizer
    from surgact.models.stream_network import StreamRecognizer
    from surgact.runtime.context_pipeline import ContextGraph, StatefulContextGraph

    states = [len(c) for c in CONTEXT_CLASSES]
    torch.manual_seed(seed)
    if model == "context_stream":
        net = StreamRecognizer(in_dim, states, **settings_of(model, StreamRecognizer)).eval()
        return StatefulContextGraph(net.streaming_graph(), states).eval()
    net = GestureRecognizer(in_dim, sum(states), **settings_of("context", GestureRecognizer))
    return ContextGraph(net, states).eval()


def random_rows(
    sets: dict[str, tuple[dict[str, int], nn.Module]],
    settings: dict[str, Any],
    backends: list[str],
    n_runs: int,
    settings_of: Any = None,
) -> list[dict[str, Any]]:
    """Rows of random-weight recognizers per group (``sets``: group -> part widths and a
    prediction graph), with the 1 s window and ``lookahead=0``; a group with the inferred
    context ``ci`` adds the live pipeline's row (:func:`live_row`, a random
    ``model=context_stream`` of ``settings_of`` as in :func:`random_context_graph`)."""
    rows = []
    for backend in backends:
        for group, (widths, prediction) in sets.items():
            for lookahead in (30, 0):
                graph = random_stream_graph(widths, {**settings, "lookahead": lookahead})
                rows += stream_rows(
                    group,
                    graph,
                    prediction,
                    sum(widths.values()),
                    backend,
                    n_runs,
                    parts=list(widths),
                )
                if "ci" in widths and lookahead and settings_of is not None:
                    context = random_context_graph(
                        sum(widths.values()) - widths["ci"], "context_stream", settings_of
                    )
                    rows += live_rows(
                        group, widths, graph, prediction, context, backend, max(20, n_runs // 10)
                    )
    return rows


def live_rows(
    group: str,
    widths: dict[str, int],
    recognition: nn.Module,
    prediction: nn.Module | None,
    context: nn.Module,
    backend: str,
    windows: int,
) -> list[dict[str, Any]]:
    """The live pipeline's window (``ContextStreamingPipeline``: the context step, its one-hot
    into the ``ci`` columns, then the fused gesture + forecast call of ``recognition``, stateful
    or a window model) on random frames of the
    context inputs, identity normalizers, for each ``mode`` of the context step
    (``CONTEXT_MODES``, interleaved in blocks of ``BLOCK`` frames; ``states_differing``: from the
    contract graph's):
    wall percentiles of the pushes that complete a window (but each block's first two) and their
    CPU time; then, for ``frames`` (the causal stages run as each frame arrives), the wall
    percentiles of the other pushes."""
    from surgact.runtime.context_pipeline import CONTEXT_MODES, ContextStreamingPipeline

    full, parts = sum(widths.values()), list(widths)
    width = full - widths["ci"]
    meta = {
        "features": parts,
        "classes": list(range(10)),
        "window": 30,
        "scaler_mean": [0.0] * full,
        "scaler_scale": [1.0] * full,
        "held_out": "-",
    }
    pred_meta = {**meta, "downsample": 3, "obs": 10, "pred": 10} if prediction else None
    ctx_meta = {
        **meta,
        "features": [p for p in parts if p != "ci"],
        "scaler_mean": [0.0] * width,
        "scaler_scale": [1.0] * width,
    }
    pipes = {
        mode: ContextStreamingPipeline(
            context,
            ctx_meta,
            StreamingPipeline(
                recognition, meta, prediction, pred_meta, backend, threads=None, frames=False
            ),
            backend,
            mode,
        )
        for mode in CONTEXT_MODES
    }
    rng = np.random.default_rng(2)
    blocks = -(-(windows + 1) // (BLOCK // 30 - 2))  # enough to time ``windows`` windows each
    frames = rng.standard_normal((BLOCK * blocks, width), dtype=np.float32)
    positions = rng.standard_normal((len(frames), 6), dtype=np.float32)
    given = pipes["frames"].inner._pos_index is None and prediction is not None
    ms: dict[str, list[float]] = {m: [] for m in pipes}
    cpu: dict[str, list[float]] = {m: [] for m in pipes}
    frame_ms: dict[str, list[float]] = {m: [] for m in pipes}  # the pushes within a window
    states: dict[str, list[np.ndarray]] = {m: [] for m in pipes}
    for block in range(0, len(frames), BLOCK):  # blocks of windows, each mode in turn
        for mode, live in pipes.items():
            for i in range(block, min(block + BLOCK, len(frames))):
                started, wall = time.thread_time_ns(), time.perf_counter()
                result = live.push(frames[i], positions[i] if given else None)
                if result is None:
                    frame_ms[mode].append((time.perf_counter() - wall) * 1e3)
                    continue
                states[mode].append(result.context)
                if i - block >= 60:  # each block's first two windows warm the caches up
                    ms[mode].append(result.ms)
                    cpu[mode].append((time.thread_time_ns() - started) / 1e6)
    # states that differ from the contract graph's: float rounding at exact near-ties only (one
    # in 180,000 at a top-2 logit gap of 7e-9 was seen over 1,200 windows)
    ref = np.stack(states["contract"])
    differ = {mode: int((np.stack(states[mode]) != ref).sum()) for mode in pipes}
    what = "+pred" if prediction is not None else ""
    name = f"stream W=30: live context+rec{what}"
    rows = [
        {
            "group": group,
            "backend": backend,
            "cpu_p50_ms": float(np.median(cpu[mode])),
            "model": f"{name} (context: {mode})",
            **percentiles(ms[mode]),
            "states_differing": differ[mode],
            "states": ref.size,
        }
        for mode in pipes
    ]
    rows.append(
        {
            "group": group,
            "backend": backend,
            "model": f"{name} (context: frames), push within a window",
            **percentiles(frame_ms["frames"]),
        }
    )
    return rows


def trained_rows(pipe: StreamingPipeline, backends: list[str], n_runs: int) -> list[dict]:
    """Rows of a trained run's pipeline (its normalizers, its prediction graph if any)."""
    group = "+".join(pipe.parts)
    return [
        row
        for backend in backends
        for row in stream_rows(
            group,
            pipe.recognition,
            pipe.prediction,
            pipe.in_dim,
            backend,
            n_runs,
            pipe.rec_meta,
            pipe.pred_meta or None,
            pipe.parts,
        )
    ]


def stream_rows(
    group: str,
    recognition: StatefulRecognitionGraph,
    prediction: nn.Module | None,
    in_dim: int,
    backend: str,
    n_runs: int,
    rec_meta: dict[str, Any] | None = None,
    pred_meta: dict[str, Any] | None = None,
    parts: list[str] | None = None,
) -> list[dict[str, Any]]:
    """The rows above for one backend (``rec_meta``/``pred_meta``: a trained run's normalizers;
    default identity; ``parts``: the frame parts, needed only to push raw kinematics when they
    hold ``kgeo``)."""
    W = recognition.window
    rng = np.random.default_rng(0)
    x = rng.standard_normal((1, W, in_dim), dtype=np.float32)
    rows: list[dict[str, Any]] = []

    def row(model: str, stats: dict[str, Any]) -> None:
        rows.append({"group": group, "model": model, "backend": backend, **stats})

    plain = StateRunner(recognition, backend, (x,))
    row(f"stream W={W}: rec (contract graph)", timed(plain, n_runs))
    net = recognition.net
    if tcn_ring.TCNRingForm.supports(net):
        form = tcn_ring.TCNRingForm(net, W).eval()
        row(
            f"stream W={W}: rec (ring form)",
            timed(tcn_ring.RingRunner(form, backend, (x,)), n_runs),
        )
        if prediction is not None and W == prediction.obs * 3:
            fused = StatefulPipelineGraph(form, prediction, 3).eval()
            x_obs = np.ascontiguousarray(x[:, ::3])
            pos = rng.standard_normal((1, 6), dtype=np.float32) * np.float32(0.05)
            runner = tcn_ring.RingRunner(fused, backend, (x, x_obs, pos))
            row(f"stream W={W}: rec+pred (fused, ring)", timed(runner, n_runs))
    live = parts is not None and GEOMETRY_PART in parts  # raw kinematics in, kgeo per push
    meta = rec_meta or {
        "features": list(parts) if live else ["bench"],
        "classes": list(range(10)),
        "window": 30,
        "scaler_mean": [0.0] * in_dim,
        "scaler_scale": [1.0] * in_dim,
        "held_out": "-",
    }
    if prediction is not None and pred_meta is None:
        pred_meta = {**meta, "downsample": 3, "obs": 10, "pred": 10}
    pipe = StreamingPipeline(recognition, meta, prediction, pred_meta, backend, threads=None)
    what = "+pred" if prediction is not None else ""
    for raw in (True, False) if live else (False,):
        frame_ms, frame_cpu, window_ms, window_cpu = _pushes(
            pipe, in_dim, max(20, n_runs // 10), raw
        )
        given = (
            " (raw kinematics in, kgeo per push)"
            if raw
            else " (feature vectors in)"
            if live
            else ""
        )
        if W == 1:
            cpu = {"cpu_p50_ms": float(np.median(frame_cpu))}
            row(f"stream W=1: API push, 1 frame{given}", {**percentiles(frame_ms), **cpu})
        cpu = {"cpu_p50_ms": float(np.median(window_cpu))}
        row(f"stream W={W}: API window{what}{given}", {**percentiles(window_ms), **cpu})
        if isinstance(pipe._run, FrameStepper):  # the causal stages ran on every push
            row(f"stream W={W}: API push within a window (frames){given}", percentiles(frame_ms))
    if isinstance(pipe._run, FrameStepper):
        pipe = StreamingPipeline(
            recognition, meta, prediction, pred_meta, backend, threads=None, frames=False
        )
        window_ms, window_cpu = _pushes(pipe, in_dim, max(20, n_runs // 10), live)[2:]
        cpu = {"cpu_p50_ms": float(np.median(window_cpu))}
        row(
            f"stream W={W}: API window{what}, one call per window",
            {**percentiles(window_ms), **cpu},
        )
    return rows


def raw_frames(parts: list[str], in_dim: int, n: int, seed: int = 1) -> list[dict[str, Any]]:
    """``n`` frames as the live path gets them: 76 raw kinematic columns (a random walk, float32)
    plus a random entry for the one non-kinematic part, if any."""
    others = [p for p in parts if p not in KINEMATIC_WIDTHS]
    if len(others) > 1:
        raise ConfigError(f"raw frames of {parts}: at most one part besides the kinematic ones")
    rng = np.random.default_rng(seed)
    kinematics = np.cumsum(rng.normal(0, 1e-3, (n, jigsaws_format.N_COLUMNS)), axis=0)
    kinematics = kinematics.astype(np.float32)
    width = in_dim - sum(KINEMATIC_WIDTHS[p] for p in parts if p in KINEMATIC_WIDTHS)
    extra = rng.integers(0, 2, (n, width)).astype(np.float32)
    return [{"kinematics": kinematics[i], **{p: extra[i] for p in others}} for i in range(n)]


def _pushes(
    pipe: StreamingPipeline, in_dim: int, windows: int, raw: bool = False
) -> tuple[list[float], list[float], list[float], list[float]]:
    """Wall and CPU ms of every push of ``windows`` + 5 windows of random frames (the first 5
    windows are warm-up), split into pushes that complete a window and the others; ``raw``:
    frames of raw kinematics (:func:`raw_frames`)."""
    rng = np.random.default_rng(1)
    frames = rng.standard_normal((30 * (windows + 5), in_dim), dtype=np.float32)
    positions = rng.standard_normal((len(frames), 6), dtype=np.float32)
    given = raw_frames(pipe.parts, in_dim, len(frames)) if raw else None
    frame_ms, frame_cpu, window_ms, window_cpu = [], [], [], []
    pipe.reset()
    as_arrays = pipe._pos_index is not None or not pipe.has_prediction  # the fast form of push
    for i in range(len(frames)):
        item = (
            given[i]
            if given is not None
            else frames[i]
            if as_arrays
            else {"features": frames[i], "positions": positions[i]}
        )
        wall, cpu = time.perf_counter(), time.thread_time_ns()
        result = pipe.push(item)
        cpu_ms, wall_ms = (time.thread_time_ns() - cpu) / 1e6, (time.perf_counter() - wall) * 1e3
        if i < 150:
            continue
        if result is None:
            frame_ms.append(wall_ms)
            frame_cpu.append(cpu_ms)
        else:
            window_ms.append(wall_ms)
            window_cpu.append(cpu_ms)
    return frame_ms, frame_cpu, window_ms, window_cpu
