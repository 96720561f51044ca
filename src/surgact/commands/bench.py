"""Benchmarks (scripts, not tests): ``python -m surgact.commands.bench latency|train|data ...``.

- ``latency``: time of one 1 s window at batch 1, p50/p90/p99, for recognition, prediction and
  both (one fused graph), on eager / torch.export / ONNX Runtime (and AOTInductor with
  ``--backends ...,aoti``: it compiles each graph first, about a minute each), per feature
  group; ``stream`` adds the
  streaming API's whole window (normalization, buffers, fused graph); a group with
  ``ci`` (e.g. ``k14_ci``) adds ``stream+context`` (the window context recognizer) and
  ``stream+context_stream`` (the streaming one): the live pipeline kinematics -> context ->
  gestures -> forecast (``surgact.runtime.context_pipeline``) per window. Models are
  built from ``conf/model/*.yaml`` with random weights (latency depends on shapes only), or
  taken from a trained run with ``--run DIR --fold U``.
- ``train``: seconds per epoch and training windows per second for one fold (``--row``: the
  wall time of every fold of the row instead).
- ``data``: time to load the whole task parsing its text files vs. from the kinematics parse
  cache (``surgact.data.cache``).

Each prints a table and writes JSON (``--out``), with the CPU model, thread count and load.
"""

from __future__ import annotations

import argparse
import inspect
import tempfile
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from surgact.config import require_extra
from surgact.data.features import KINEMATIC_WIDTHS
from surgact.errors import ConfigError
from surgact.runtime.backends import (
    BACKENDS,
    bind,
    example_inputs,
)
from surgact.runtime.graphs import PipelineGraph, PredictionGraph, RecognitionGraph
from surgact.utils.latency import percentiles, timed
from surgact.utils.provenance import machine, refuse_existing, write_json_atomic

GROUPS = ("k14", "k14_c", "k14_vspatial", "k76", "k14_vres")
# What `bench latency` times without --backends: every backend but AOTInductor (minutes to compile).
QUICK_BACKENDS = tuple(b for b in BACKENDS if b != "aoti")
# Widths of the non-kinematic parts (video widths as in the embedded synthetic dataset).
PART_WIDTHS = {"c": 5, "ci": 19, "vres": 2048, "vspatial": 128, "vseg": 128}


# ----- latency -----------------------------------------------------------------------------------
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
        "test_user": "-",
    }
    pred_meta = {**rec_meta, "downsample": 3, "obs": 10, "pred": 10}
    pipe = StreamingPipeline(
        graphs["recognition"], rec_meta, graphs["prediction"], pred_meta, backend, threads=None
    )
    push: Any = lambda frame, pos: pipe.push({"features": frame, "positions": pos})  # noqa: E731
    if parts and "ci" in parts:
        from surgact.commands.bench_stream import random_context_graph
        from surgact.runtime.context_pipeline import ContextStreamingPipeline

        in_dim -= PART_WIDTHS["ci"]
        ctx_meta = {
            **rec_meta,
            "features": [p for p in parts if p != "ci"],
            "scaler_mean": [0.0] * in_dim,
            "scaler_scale": [1.0] * in_dim,
        }
        graph = random_context_graph(in_dim, context, _model_kwargs)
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


def bench_stream(
    groups: list[str],
    backends: list[str],
    n_runs: int,
    pipe: Any = None,
    overrides: Sequence[str] = (),
) -> list[dict[str, Any]]:
    """The stateful recognizer's rows (:mod:`surgact.commands.bench_stream`): random weights of
    its ``conf/model`` settings with Hydra ``overrides`` (1 s window and ``lookahead=0``, with a
    random prediction graph), or a trained ``pipe``."""
    from surgact.commands.bench_stream import random_rows, trained_rows
    from surgact.models.recognition_stream import StreamEnsemble

    if pipe is not None:
        return trained_rows(pipe, backends, n_runs)
    kwargs = _model_kwargs("recognition_stream", StreamEnsemble, overrides)
    sets = {g: (_widths(g), group_graphs(g)[0]["prediction"]) for g in groups}
    return random_rows(sets, kwargs, backends, n_runs, _model_kwargs)


def bench_latency(
    groups: list[str],
    backends: list[str],
    n_runs: int = 300,
    threads: int = 1,
    run: str | None = None,
    fold: str | None = None,
    ladder: bool = False,
    model: str = "recognition",
    overrides: Sequence[str] = (),
) -> dict[str, Any]:
    """Latency rows ``{group, model, backend, p50_ms, p90_ms, p99_ms, mean_ms}``; ``ladder``
    adds the fused graph through each ONNX export step of ``LADDER``; ``model=
    recognition_stream`` (or a run of it) times the stateful recognizer instead, its settings
    changed by Hydra ``overrides`` (e.g. ``model.net.n_models=3``)."""
    if overrides and (run or model != "recognition_stream"):
        raise ConfigError(
            f"bench latency {' '.join(overrides)}: overrides change the settings of "
            "--model recognition_stream only (a --run times its own)"
        )
    torch.set_num_threads(threads)
    if run:
        from surgact.runtime.pipeline import StreamingPipeline

        pipe = StreamingPipeline.from_run(run, str(fold), threads=threads)
        if pipe.bounded:  # a bounded-future offline recognizer: block steps
            from surgact.commands.bench_bounded import bounded_rows

            rows = bounded_rows(pipe, backends, n_runs, _model_kwargs)
            return {"kind": "latency", "machine": machine(), "threads": threads, "rows": rows}
    if model == "recognition_stream" or (run and pipe.stateful):
        rows = bench_stream(groups, backends, n_runs, pipe if run else None, overrides)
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
                for ctx in ("context", "context_stream") if "ci" in group.split("_") else ():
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


# ----- training ----------------------------------------------------------------------------------
class _EpochTimer:
    """Lightning callback: wall time of every epoch and of its training batches."""

    def __new__(cls):  # defined lazily so importing bench does not import Lightning
        import lightning as L

        class Timer(L.Callback):
            def __init__(self) -> None:
                self.epochs: list[float] = []
                self.train: list[float] = []

            def on_train_epoch_start(self, trainer, module) -> None:
                self._start = time.perf_counter()
                self._train_end = None

            def on_validation_epoch_start(self, trainer, module) -> None:
                if trainer.training or trainer.state.fn == "fit":
                    self._train_end = time.perf_counter()

            def on_train_epoch_end(self, trainer, module) -> None:
                end = time.perf_counter()
                self.epochs.append(end - self._start)
                self.train.append((self._train_end or end) - self._start)

        return Timer()


def bench_train(overrides: list[str], row: bool = False) -> dict[str, Any]:
    """Train one fold (or, with ``row``, every fold) with Hydra ``overrides``; time it."""
    from hydra.utils import instantiate

    from surgact.config import compose_checked
    from surgact.experiment import fold_data, loop
    from surgact.experiment.tasks.common import (
        LearningCheck,
        build_datamodule,
        build_module,
        check_accelerator,
        check_trained,
        check_training_settings,
        one_epoch_steps,
    )

    base = ["~logger", "figures=false", "latency_windows=0", "trainer.enable_progress_bar=false"]
    cfg = compose_checked(overrides, "bench train", fixed=[*base, "output_dir=BENCH_OUT"])
    check_accelerator(cfg.trainer)
    check_training_settings(cfg)
    out = tempfile.mkdtemp(prefix="surgact-bench-")  # once the settings are accepted
    cfg.output_dir = out
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    started = time.perf_counter()
    source, modalities, trials, data_hash = fold_data.load_data(cfg)
    load_s = time.perf_counter() - started
    if row:
        result = loop.run(cfg)
        return {
            "kind": "train_row",
            "machine": machine(),
            "overrides": overrides,
            "wall_time_s": time.perf_counter() - started,
            "load_s": load_s,
            "folds": result["folds"],
            "data_hash": data_hash,
            "summary": result["summary"],
        }
    if cfg.task.name != "recognition":
        raise SystemExit("bench train times the recognition task (task=recognition)")
    from surgact.data.folds import resolve_fold_users

    user = resolve_fold_users(trials, cfg.fold)[0]
    trials = fold_data.fold_trials(source, modalities, trials, user)
    dm = build_datamodule(cfg, trials, user, "recognition")
    module = build_module(cfg, dm, {}, in_dim=dm.n_features, n_classes=len(dm.classes))
    timer = _EpochTimer()
    callbacks = [timer, LearningCheck()]
    trainer = instantiate(
        cfg.trainer, logger=False, callbacks=callbacks, enable_checkpointing=False
    )
    trainer.fit(module, datamodule=dm)
    check_trained(trainer, one_epoch_steps(trainer, dm))
    n_windows = len(dm.train_set)
    epochs, train = np.asarray(timer.epochs), np.asarray(timer.train)
    return {
        "kind": "train",
        "machine": machine(),
        "overrides": overrides,
        "fold": user,
        "data_hash": data_hash,
        "train_windows": n_windows,
        "epochs": len(epochs),
        "data_load_s": load_s,
        "s_per_epoch": float(np.median(epochs)),
        "s_per_epoch_train_only": float(np.median(train)),
        "windows_per_s": float(n_windows / np.median(train)),
        "per_epoch_s": epochs.tolist(),
    }


# ----- data --------------------------------------------------------------------------------------
def bench_data(
    root: str,
    compass_root: str | None,
    parts: list[str],
    repeats: int = 3,
    cache_dir: str | None = None,
) -> dict:
    """Seconds to load the whole task parsing the text files vs. with the kinematics parse
    cache (median of ``repeats``); ``cache_dir`` defaults to a fresh temporary folder, filled
    by a first timed load (``cache_fill_s``) before the cached loads are timed."""
    from surgact.data.features import modalities_for
    from surgact.data.jigsaws import JigsawsSource

    modalities = modalities_for(parts)

    def load(cache: str | None) -> float:
        nonlocal n
        started = time.perf_counter()
        n = len(JigsawsSource(root, compass_root=compass_root, cache_dir=cache).load(modalities))
        return time.perf_counter() - started

    n = 0
    with warnings.catch_warnings(record=True) as seen:  # every load warns alike: say it once
        warnings.simplefilter("always")
        parse = [load(None) for _ in range(repeats)]
        with tempfile.TemporaryDirectory(prefix="surgact-cache-") as tmp:
            cache = cache_dir or tmp
            fill = load(cache)
            cached = [load(cache) for _ in range(repeats)]
        data_hash = JigsawsSource(root, compass_root=compass_root).fingerprint(modalities)
    for message in dict.fromkeys(str(w.message) for w in seen):
        warnings.warn(message, stacklevel=2)
    parse_s, cache_s = float(np.median(parse)), float(np.median(cached))
    return {
        "kind": "data",
        "machine": machine(),
        "data_hash": data_hash,
        "modalities": sorted(modalities),
        "trials": n,
        "parse_s": parse_s,
        "parse_runs_s": parse,
        "cache_fill_s": fill,
        "cache_s": cache_s,
        "cache_runs_s": cached,
        "speedup": parse_s / cache_s,
        "note": "cache_s: kinematics from the .npy cache; transcripts, meta and context parsed",
    }


# ----- command line ------------------------------------------------------------------------------
def table(report: dict[str, Any]) -> str:
    m = report["machine"]
    head = f"{m['cpu']} | {m['cores']} cores | load {m['load_average'][0]:.2f}"
    if report["kind"] != "latency":
        keys = [k for k, v in report.items() if isinstance(v, (int, float)) and k != "machine"]
        return head + "\n" + "\n".join(f"{k:<24} {report[k]:.4g}" for k in keys)
    m = max([13, *(len(r["model"]) + 1 for r in report["rows"])])  # model column width
    lines = [
        head,
        f"threads {report['threads']}; ms per 1 s window at batch 1",
        f"{'group':<14}{'model':<{m}}{'backend':<37}{'p50':>8}{'p90':>8}{'p99':>8}{'cpu p50':>9}",
    ]
    for r in report["rows"]:
        lines.append(
            f"{r['group']:<14}{r['model']:<{m}}{r['backend']:<37}"
            f"{r['p50_ms']:8.3f}{r['p90_ms']:8.3f}{r['p99_ms']:8.3f}"
            f"{r.get('cpu_p50_ms', float('nan')):9.3f}"
        )
    return "\n".join(lines)


def default_out(kind: str, run: str | None) -> Path:
    """Where a benchmark's JSON goes without ``--out``: into the run folder it timed, else under
    ``outputs/bench/`` (ignored by git, as training runs' ``outputs/``), never the working
    folder itself."""
    if run:
        return Path(run) / f"bench_{kind}.json"
    return Path("outputs") / "bench" / f"bench_{kind}_{time.strftime('%Y-%m-%d_%H-%M-%S')}.json"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="surgact bench", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="kind", required=True)
    shows = argparse.ArgumentDefaultsHelpFormatter
    lat = sub.add_parser(
        "latency",
        formatter_class=shows,
        help="ms per 1 s window at batch 1, per group, model and backend",
    )
    lat.add_argument("--groups", default=",".join(GROUPS), help="feature groups (comma list)")
    lat.add_argument(
        "--backends",
        default=",".join(QUICK_BACKENDS),
        help=f"comma list of {', '.join(BACKENDS)}; aoti (AOTInductor) compiles each "
        "graph first, about a minute each, so it runs only when named",
    )
    lat.add_argument("--n", type=int, default=300, help="timed windows per row")
    lat.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    lat.add_argument("--run", default=None, help="time a trained run's models instead")
    lat.add_argument("--fold", default=None, help="the fold of --run, e.g. B")
    lat.add_argument("--ladder", action="store_true", help="also time each ONNX export step")
    lat.add_argument(
        "--model",
        default="recognition",
        choices=("recognition", "recognition_stream"),
        help="recognition_stream: the stateful recognizer",
    )
    lat.add_argument(
        "overrides",
        nargs="*",
        help="Hydra overrides of --model recognition_stream's settings, e.g. model.net.n_models=3",
    )
    tr = sub.add_parser("train", formatter_class=shows, help="seconds per epoch of one fold")
    tr.add_argument("--row", action="store_true", help="time every fold of the row")
    tr.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. fold=B features=k14")
    da = sub.add_parser(
        "data", formatter_class=shows, help="load time: text parse vs kinematics cache"
    )
    da.add_argument("--root", required=True, help="folder holding <Task>/ (JIGSAWS)")
    da.add_argument("--compass-root", default=None, help="COMPASS root (for context parts)")
    da.add_argument("--parts", default="k14", help="feature parts, e.g. k14_c")
    da.add_argument("--repeats", type=int, default=3, help="timed loads of each kind")
    da.add_argument("--cache-dir", default=None, help="parse cache (default: a temporary one)")
    for p in (lat, tr, da):
        p.add_argument(
            "--out",
            default=None,
            help="JSON file (default: <run>/bench_<kind>.json with --run, else "
            "outputs/bench/bench_<kind>_<time>.json)",
        )
        p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    args = parser.parse_args(argv)
    out = args.out or default_out(args.kind, getattr(args, "run", None))
    if not args.overwrite:
        refuse_existing([out])  # before anything is timed
    if args.kind == "latency" and "onnx" in args.backends.split(","):
        require_extra("export", "--backends onnx")  # before anything is built or timed
    if args.kind == "latency":
        report = bench_latency(
            args.groups.split(","),
            args.backends.split(","),
            args.n,
            args.threads,
            args.run,
            args.fold,
            args.ladder,
            args.model,
            args.overrides,
        )
    elif args.kind == "train":
        report = bench_train(args.overrides, args.row)
    else:
        report = bench_data(
            args.root, args.compass_root, args.parts.split("_"), args.repeats, args.cache_dir
        )
    print(table(report))
    write_json_atomic(out, report)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
