"""What the online error detector adds to a streaming push.

    python -m surgact.commands.bench.errors --run REC --errors-run ERR --fold B [--n 300]

Per backend, the same recognition run's pipeline without and with the fold's error detector
(``model=errors_online``), fed the same random frames, in interleaved blocks (so a change of the
machine's load hits both alike): wall-clock and CPU-time percentiles of the pushes that return
a window, of the other pushes that run a recognition step (a bounded recognizer's block: the
detector runs on each block whose labels come out, a window recognizer's on each window), and
of all pushes; then the detector's step alone (a window's frames, or a block's). An errors_hgb
online run's stage (the classifier at each window push, ``surgact.runtime.error_stream``) is
also timed on one push alone, with a gesture of :data:`HGB_GESTURES` frames so far (its cost
grows with the gesture up to ``RUNNING_STD_FROM`` frames, where the standard deviation reads all
of them, and is level beyond), beside the same push the plain way (``frames_summary`` +
``predict_proba``), interleaved. Prints a row per measurement;
``--out`` writes them as JSON with the machine (CPU, load average, versions, commit).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from surgact.config import MAX_TIMED_WINDOWS, count_arg
from surgact.runtime.backend_names import BACKENDS

KEYS = ("every", "window", "cpu", "step", "copy")
HGB_GESTURES = (30, 90, 300, 1000, 3000)  # frames of the gesture so far at a timed push


def _push_times(pipe: Any, frames: np.ndarray) -> tuple[list[float], ...]:
    """Wall ms of every push, wall ms and CPU ms of the pushes that return a window, wall ms of
    the other pushes that run a recognition step and of the rest (a frame copied; beside a
    bounded recognizer one of them gives the error stage the frames of the block whose labels
    come next) (as :data:`KEYS`)."""
    every, window, cpu, step, copy = [], [], [], [], []
    for frame in frames:
        t0, c0 = time.perf_counter(), time.thread_time_ns()
        done = pipe.push(frame)
        ms, cpu_ms = (time.perf_counter() - t0) * 1e3, (time.thread_time_ns() - c0) / 1e6
        every.append(ms)
        if done is not None:
            window.append(ms)
            cpu.append(cpu_ms)
        elif pipe.n_frames % pipe.step == 0:
            step.append(ms)
        else:
            copy.append(ms)
    return every, window, cpu, step, copy


def rows(run: str, errors_run: str, fold: str, backend: str, n_windows: int) -> list[dict]:
    from surgact.runtime.pipeline import StreamingPipeline
    from surgact.utils.latency import percentiles, timed

    plain = StreamingPipeline.from_run(run, fold, backend, 1)
    with_errors = StreamingPipeline.from_run(run, fold, backend, 1, errors_run=errors_run)
    W = plain.window
    rng = np.random.default_rng(0)
    scale = np.asarray(plain.rec_meta["scaler_scale"], np.float32)
    mean = np.asarray(plain.rec_meta["scaler_mean"], np.float32)
    times: dict[str, dict[str, list[float]]] = {
        k: {key: [] for key in KEYS} for k in ("plain", "errors")
    }
    block = 20 * W
    for pipe in (plain, with_errors):  # warm-up
        _push_times(pipe, mean + scale * rng.standard_normal((2 * W, plain.in_dim), np.float32))
    while len(times["errors"]["window"]) < n_windows:
        frames = mean + scale * rng.standard_normal((block, plain.in_dim), np.float32)
        for name, pipe in (("plain", plain), ("errors", with_errors)):
            for key, got in zip(KEYS, _push_times(pipe, frames), strict=True):
                times[name][key] += got
    out = []
    for name in ("plain", "errors"):
        t = times[name]
        out.append(
            {
                "backend": backend,
                "pipeline": "recognition" if name == "plain" else "recognition + errors",
                "window_push": percentiles(t["window"]),
                "window_push_cpu_p50_ms": float(np.percentile(t["cpu"], 50)),
                "step_push": percentiles(t["step"]),
                "copy_push": percentiles(t["copy"]),
                "every_push": percentiles(t["every"]),
            }
        )
    stage = with_errors.errors
    raw = mean + scale * rng.standard_normal((stage.frames, plain.in_dim), np.float32)
    ids = np.full(stage.frames, int(plain.classes[0]), np.int64)
    alone = timed(lambda: stage.probabilities(raw, ids), n_runs=max(n_windows, 50))
    on = "a block" if with_errors.bounded else "a window"
    name = f"the error stage on {on} ({stage.frames} frames)"
    out.append({"backend": backend, "pipeline": name, "frames": stage.frames, **alone})
    if stage.graph is None:  # an errors_hgb online stage
        out += hgb_push_rows(stage, mean, scale, int(plain.classes[0]), backend, n_windows)
    return out


def hgb_push_rows(
    stage: Any,
    mean: np.ndarray,
    scale: np.ndarray,
    gesture: int,
    backend: str,
    n_runs: int,
) -> list[dict]:
    """One errors_hgb push alone, a gesture of each of :data:`HGB_GESTURES` frames held: the
    stage's push (its running statistics and flattened trees) and the same push the plain way
    (``frames_summary`` + ``predict_proba``, 1 OpenMP thread), interleaved in rounds."""
    from threadpoolctl import ThreadpoolController

    rng, out = np.random.default_rng(1), []
    head = int(stage.heads[gesture])
    limit = ThreadpoolController().limit(limits=stage.threads or 1, user_api="openmp")
    with limit:
        for frames in HGB_GESTURES:
            stage.reset()
            raw = mean + scale * rng.standard_normal((frames, len(mean)), np.float32)
            stage.probabilities(raw, np.full(frames, gesture, np.int64))
            assert stage.gesture_probability(head) == stage.summary_probability(head)
            pushes = {
                "one errors_hgb push": lambda: stage.gesture_probability(head),
                "the same push, frames_summary + predict_proba": lambda: stage.summary_probability(
                    head
                ),
            }
            for name, times in interleaved(pushes, max(n_runs, 50)).items():
                row = {"backend": backend, "pipeline": f"{name} ({frames}-frame gesture)"}
                out.append({**row, "frames": frames, **times})
    return out


def interleaved(fns: dict[str, Any], n_runs: int, rounds: int = 5) -> dict[str, dict]:
    """Wall and CPU ms percentiles of each of ``fns``, ``n_runs`` calls each, run in
    ``rounds`` alternating rounds (a change of the machine's load hits all alike)."""
    from surgact.utils.latency import percentiles

    wall: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    for fn in fns.values():  # warm-up
        for _ in range(5):
            fn()
    per_round = -(-n_runs // rounds)
    for _ in range(rounds):
        for name, fn in fns.items():
            for _ in range(per_round):
                t0, c0 = time.perf_counter(), time.thread_time_ns()
                fn()
                wall[name].append((time.perf_counter() - t0) * 1e3)
                cpu[name].append((time.thread_time_ns() - c0) / 1e6)
    return {
        k: {**percentiles(wall[k]), "cpu_p50_ms": float(np.percentile(cpu[k], 50))} for k in fns
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m surgact.commands.bench.errors", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--run", required=True, help="a recognition run (the stream's recognizer)")
    parser.add_argument(
        "--errors-run", required=True, help="a model=errors_online or errors_hgb online run"
    )
    parser.add_argument("--fold", required=True)
    parser.add_argument("--backends", default="eager,onnx", help=f"comma list of {BACKENDS}")
    parser.add_argument(
        "--n",
        type=count_arg(1, MAX_TIMED_WINDOWS),
        default=300,
        help="windows timed per pipeline",
    )
    parser.add_argument("--out", default=None, help="write the rows as JSON here")
    args = parser.parse_args(argv)
    from surgact.utils.provenance import machine, write_json_atomic

    report = []
    for backend in args.backends.split(","):
        for row in rows(args.run, args.errors_run, args.fold, backend, args.n):
            report.append(row)
            if "window_push" in row:
                w, e, s = row["window_push"], row["every_push"], row["step_push"]
                step = f"other step push p50 {s['p50_ms']:.3f} ms; " if s else ""
                c = row["copy_push"]
                step += (
                    f"frame-copy push p50 {c['p50_ms']:.4f} p99 {c['p99_ms']:.3f}; " if c else ""
                )
                print(
                    f"{backend:<6} {row['pipeline']:<22} window push p50 {w['p50_ms']:.3f} ms "
                    f"(cpu {row['window_push_cpu_p50_ms']:.3f}), p90 {w['p90_ms']:.3f}; {step}"
                    f"every push p50 {e['p50_ms']:.4f} mean {e['mean_ms']:.4f} ms"
                )
            else:
                print(
                    f"{backend:<6} {row['pipeline']:<22} p50 {row['p50_ms']:.3f} ms "
                    f"(cpu {row['cpu_p50_ms']:.3f}), p90 {row['p90_ms']:.3f}"
                )
    if args.out:
        write_json_atomic(args.out, {"machine": machine(), "rows": report})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
