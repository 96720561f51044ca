"""``surgact bench latency``: time of one 1 s window at batch 1, p50/p90/p99, per feature group,
model (recognition, prediction, both fused; ``stream``: the streaming API's whole window) and
backend. Models are built from ``conf/model/*.yaml`` with random weights (latency depends on
shapes only), or taken from a trained run (``--run DIR --fold U``)."""

from __future__ import annotations

import inspect
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from surgact.data.features import KINEMATIC_WIDTHS
from surgact.errors import ConfigError
from surgact.runtime.backends import bind, example_inputs
from surgact.runtime.graphs import PipelineGraph, PredictionGraph, RecognitionGraph
from surgact.utils.latency import percentiles, timed
from surgact.utils.provenance import machine

# Widths of the non-kinematic parts (video widths as in the embedded synthetic dataset).
PART_WIDTHS = {"c": 5, "ci": 19, "vres": 2048, "vspatial": 128, "vseg": 128}


def _model_kwargs(name: str, cls: type, overrides: Sequence[str] = ()) -> dict[str, Any]:
    """Architecture settings of model option ``name`` (as Hydra composes it, with ``overrides``,
    e.g. ``model.net.n_models=3``) that ``cls`` accepts."""
    from surgact.config import model_settings

    settings = model_settings(name, overrides)
    settings = settings.get("net", settings)  # the network's own settings (model.net)
    accepted = set(inspect.signature(cls).parameters) - {"in_dim", "n_classes"}
    return {k: v for k, v in settings.items() if k in accepted}


def _widths(group: str) -> dict[str, int]:
    """Width of each frame part of a feature group (``k14_c`` -> k14: 14, c: 5)."""
    parts = [p for p in group.split("_") if p != "g"]
    known = {**PART_WIDTHS, **KINEMATIC_WIDTHS}
    unknown = [p for p in parts if p not in known]
    if unknown or not parts:
        raise ConfigError(
            f"--groups {group!r}: unknown feature part(s) {unknown}; a group joins parts of "
            f"{sorted(known)} with '_' (e.g. k14_c)"
        )
    return {p: KINEMATIC_WIDTHS.get(p) or PART_WIDTHS[p] for p in parts}


def group_graphs(group: str, n_classes: int = 10, seed: int = 0) -> tuple[dict, int]:
    """Random-weight graphs of a feature group (``k14_c`` = parts k14, c) and its width."""
    from surgact.models.prediction import GesturePredictor
    from surgact.models.recognition import GestureRecognizer

    in_dim = sum(_widths(group).values())
    torch.manual_seed(seed)
    rec_kw = _model_kwargs("recognition", GestureRecognizer)
    rec_net = GestureRecognizer(in_dim, n_classes, **rec_kw)
    pred_net = GesturePredictor(in_dim, n_classes, **_model_kwargs("prediction", GesturePredictor))
    rec = RecognitionGraph(rec_net, 30).eval()
    pred = PredictionGraph(pred_net, torch.zeros(6), torch.ones(6), True, obs=10).eval()
    return {"recognition": rec, "prediction": pred, "both": PipelineGraph(rec, pred, 3)}, in_dim


def _stream_ms(
    graphs: dict,
    in_dim: int,
    backend: str,
    windows: int,
    parts: list[str] | None = None,
    context: str = "context",
) -> dict[str, float]:
    """Per-window wall and CPU time of the streaming API (push of the window's last frame);
    with ``parts`` holding ``ci``, of the live pipeline with a random-weight context recognizer
    of ``model=<context>`` in front (frames are the context inputs only)."""
    from surgact.runtime.pipeline import StreamingPipeline

    rec_meta = {
        "features": parts or ["bench"],
        "classes": list(range(10)),
        "window": 30,
        "scaler_mean": [0.0] * in_dim,
        "scaler_scale": [1.0] * in_dim,
        "held_out": "-",
    }
    pred_meta = {**rec_meta, "downsample": 3, "obs": 10, "pred": 10}
    pipe = StreamingPipeline(
        graphs["recognition"], rec_meta, graphs["prediction"], pred_meta, backend, threads=None
    )
    push: Any = lambda frame, pos: pipe.push({"features": frame, "positions": pos})  # noqa: E731
    if parts and "ci" in parts:
        from surgact.runtime.context_pipeline import ContextStreamingPipeline

        in_dim -= PART_WIDTHS["ci"]
        ctx_meta = {
            **rec_meta,
            "features": [p for p in parts if p != "ci"],
            "scaler_mean": [0.0] * in_dim,
            "scaler_scale": [1.0] * in_dim,
        }
        graph = random_context_graph(in_dim, context)
        live = ContextStreamingPipeline(graph, ctx_meta, pipe, backend)
        push = live.push
    rng = np.random.default_rng(0)
    frames = rng.standard_normal((30 * (windows + 5), in_dim), dtype=np.float32)
    positions = rng.standard_normal((len(frames), 6), dtype=np.float32)
    ms, cpu = [], []
    for i in range(len(frames)):
        started = time.thread_time_ns()
        if (result := push(frames[i], positions[i])) is not None:
            ms.append(result.ms)
            cpu.append((time.thread_time_ns() - started) / 1e6)
    return {**percentiles(ms[5:]), "cpu_p50_ms": float(np.median(cpu[5:]))}


def random_context_graph(in_dim: int, model: str, seed: int = 0) -> torch.nn.Module:
    """A random-weight context recognizer of ``model=<model>`` (``context``: the 1 s window
    model; ``context_offline``: the bounded-future one, its streaming step) as the live
    pipeline runs it, with the settings of ``conf/model/<model>.yaml``."""
    from surgact.data.compass import CONTEXT_CLASSES
    from surgact.models.recognition import GestureRecognizer
    from surgact.models.recognition_offline import OfflineEnsemble
    from surgact.runtime.bounded_stream import BoundedFutureStep
    from surgact.runtime.context_pipeline import ContextGraph

    states = [len(c) for c in CONTEXT_CLASSES]
    torch.manual_seed(seed)
    if model == "context_offline":
        net = OfflineEnsemble(in_dim, states, **_model_kwargs(model, OfflineEnsemble)).eval()
        return BoundedFutureStep(net).eval()
    net = GestureRecognizer(in_dim, sum(states), **_model_kwargs("context", GestureRecognizer))
    return ContextGraph(net, states).eval()


def bench_latency(
    groups: list[str],
    backends: list[str],
    n_runs: int = 300,
    threads: int = 1,
    run: str | None = None,
    fold: str | None = None,
    ladder: bool = False,
) -> dict[str, Any]:
    """Latency rows ``{group, model, backend, p50_ms, p90_ms, p99_ms, mean_ms}``; ``ladder``
    adds the fused graph through each ONNX export step of ``LADDER``; a ``run`` of a
    bounded-future recognizer times its block steps (:mod:`surgact.commands.bench.bounded`)."""
    torch.set_num_threads(threads)
    if run:
        from surgact.runtime.pipeline import StreamingPipeline

        pipe = StreamingPipeline.from_run(run, str(fold), threads=threads)
        if pipe.bounded:  # a bounded-future offline recognizer: block steps
            from surgact.commands.bench.bounded import bounded_rows

            rows = bounded_rows(pipe, backends, n_runs, _model_kwargs)
            return {"kind": "latency", "machine": machine(), "threads": threads, "rows": rows}
    if run:
        named = {"recognition": "recognition", "prediction": "prediction", "pipeline": "both"}
        sets = {
            "+".join(pipe.parts): ({named[k]: g for k, g in pipe.graphs().items()}, pipe.in_dim)
        }
    else:
        sets = {g: group_graphs(g) for g in groups}
    rows = []
    for group, (graphs, in_dim) in sets.items():
        for backend in backends:
            for model, graph in graphs.items():
                buffers = example_inputs(graph, in_dim)
                fn = bind(graph, backend, buffers)
                stats = timed(fn, n_runs)
                rows.append({"group": group, "model": model, "backend": backend, **stats})
            if {"recognition", "prediction"} <= set(graphs):
                stats = _stream_ms(graphs, in_dim, backend, max(10, n_runs // 10))
                rows.append({"group": group, "model": "stream", "backend": backend, **stats})
                for ctx in ("context", "context_offline") if "ci" in group.split("_") else ():
                    parts = [p for p in group.split("_") if p != "g"]
                    stats = _stream_ms(graphs, in_dim, backend, max(10, n_runs // 10), parts, ctx)
                    rows.append(
                        {"group": group, "model": f"stream+{ctx}", "backend": backend, **stats}
                    )
    if ladder:
        for group, (graphs, in_dim) in sets.items():
            if "both" in graphs:
                rows += onnx_ladder(group, graphs["both"], in_dim, n_runs)
    return {"kind": "latency", "machine": machine(), "threads": threads, "rows": rows}


# What each ONNX export change bought: (label, dynamic batch axis, form: as traced | layer
# forms with batched attention | layer forms with the batch-1 attention | batch-1 graph forms,
# with the TCN's 1-D convolutions | and as 2-D convolutions, the default).
LADDER = (
    ("onnx: dynamic batch, traced layers", True, "traced"),
    ("onnx: static shapes, traced layers", False, "traced"),
    ("onnx: static, export layers (batched)", False, "batched"),
    ("onnx: static, export layers (batch 1)", False, "single"),
    ("onnx: static, batch-1 graph forms, Conv1d", False, "graph1d"),
    ("onnx: static, batch-1 graph forms, Conv2d", False, "graph"),
)


def onnx_ladder(group: str, graph: Any, in_dim: int, n_runs: int) -> list[dict[str, Any]]:
    """The fused graph timed through each step of ``LADDER`` (the last is the default path)."""
    from surgact.runtime.backends import OnnxRunner, to_onnx
    from surgact.runtime.export_forms import export_form
    from surgact.runtime.export_layers import compact

    forms = {
        "batched": compact(graph),
        "single": compact(graph, single=True),
        "graph1d": export_form(graph, single=True, conv2d=False),
    }
    rows = []
    for label, dynamic, form in LADDER:
        buffers = example_inputs(graph, in_dim)
        model = to_onnx(
            forms.get(form, graph), buffers, dynamic_batch=dynamic, export_forms=form == "graph"
        )
        fn = OnnxRunner(model).bound(graph.input_names, buffers)
        rows.append({"group": group, "model": "both", "backend": label, **timed(fn, n_runs)})
    return rows
