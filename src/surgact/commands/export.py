"""``surgact export``: a run's fold as files (torch.export, ONNX, batch-1 ONNX), with parity."""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

from surgact.errors import ConfigError

if TYPE_CHECKING:  # imported where used: `surgact export --help` loads no torch
    import numpy as np
    import torch

    from surgact.runtime.pipeline import StreamingPipeline

# ----- exporting a run -------------------------------------------------------------------------
# The files of each graph, by the backend that runs them.
EXPORT_FILES = {"export": ".pt2", "onnx": ".onnx", "onnx_static": ".b1.onnx"}
STATE_WINDOWS = 5  # consecutive windows of a stateful graph's parity check


def export_run(
    run_dir: str | Path,
    fold: str,
    out: str | Path,
    overwrite: bool = False,
    errors_run: str | Path | None = None,
) -> dict[str, Any]:
    """Write the fold's graphs as ``<name>.pt2`` (``torch.export`` program, dynamic batch:
    ``torch.export.load(path).module()`` runs it), ``<name>.onnx`` (dynamic batch)
    and ``<name>.b1.onnx`` (batch 1, static shapes: the streaming path's form), plus
    ``meta.json`` (normalizers, features, windows) and the parity of the written files against
    eager. Existing files are not replaced unless ``overwrite``. ``errors_run``: a
    ``model=errors_online`` run whose fold's error detector is written beside (``errors.*``, the
    step the stream runs: a window, or a bounded recognizer's block); an errors_hgb online run's
    classifier is not exportable (scikit-learn): the graphs are written without it and
    ``meta.json``'s ``errors`` says so and what the stream needs beside (its file, scaler,
    gestures and push window). A bounded-future offline recognizer: :func:`export_bounded`."""
    from surgact.data.features import INFERRED_CONTEXT_PART
    from surgact.runtime.bounded_stream import checkpoint_future
    from surgact.runtime.pipeline import StreamingPipeline
    from surgact.runtime.run_folder import fold_checkpoint

    checkpoint = fold_checkpoint(run_dir, fold)
    bounded = checkpoint.is_file() and checkpoint_future(checkpoint) is not None
    if bounded and errors_run is None:
        return export_bounded(checkpoint, Path(out), overwrite)
    pipe = StreamingPipeline.from_run(run_dir, fold, backend="eager", errors_run=errors_run)
    if bounded:  # with the detector as the stream runs it: block by block
        return export_bounded(checkpoint, Path(out), overwrite, errors=pipe)
    out = Path(out)
    graphs = pipe.graphs()
    widths = {name: pipe.in_dim for name in graphs}
    live = None
    if INFERRED_CONTEXT_PART in pipe.parts:  # the live pipeline's first stage: the context graph
        from surgact.runtime.context_pipeline import ContextStreamingPipeline

        live = ContextStreamingPipeline.from_run(run_dir, fold, backend="eager")
        graphs["context"], widths["context"] = live.context, live.in_dim
    names = [f"{g}{suffix}" for g in graphs for suffix in EXPORT_FILES.values()] + ["meta.json"]
    existing = [n for n in names if (out / n).exists()]
    if existing and not overwrite:
        raise ConfigError(
            f"{out}: already holds {existing}; export to another folder, or pass --overwrite"
        )
    with _no_leftovers(out, names):
        return _export_graphs(pipe, graphs, widths, live, out)


@contextmanager
def _no_leftovers(out: Path, names: list[str]) -> Iterator[None]:
    """Create ``out`` if needed; if the block fails, remove the files of ``names`` it wrote
    (and ``out`` when it made it and it is empty): a failed export leaves nothing that would
    block its rerun."""
    from surgact.utils.files import make_folder

    created = not out.exists()
    before = {n for n in names if os.path.lexists(out / n)}
    make_folder(out, "--out")
    try:
        yield
    except BaseException:
        for name in set(names) - before:
            (out / name).unlink(missing_ok=True)
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        raise


def _export_graphs(
    pipe: StreamingPipeline, graphs: dict[str, Any], widths: dict[str, int], live: Any, out: Path
) -> dict[str, Any]:
    import torch

    from surgact.runtime.backends import (
        OnnxRunner,
        _tensors,
        example_inputs,
        make_runner,
        max_differences,
        to_exported,
        to_onnx,
    )
    from surgact.utils.files import write_atomic

    report: dict[str, Any] = {"meta": pipe.describe(), "files": [], "parity": {}}
    if live is not None:
        keys = ("features", "held_out", "window", "scaler_mean", "scaler_scale")
        n_states = live.context.blocks if live.bounded else live.context.n_states
        ci = {"ci_columns": [live.a, live.b], "n_states": list(n_states)}
        report["meta"]["context"] = {**{k: live.ctx_meta.get(k) for k in keys}, **ci}
    for name, graph in graphs.items():
        path = _files(out, name)
        if live is not None and name == "context" and live.bounded:  # its block step
            files = {b: path[b] for b in ("export", "onnx_static")}
            report["parity"][name] = write_step(graph, widths[name], files)
            report["files"] += [p.name for p in files.values()]
            continue
        if hasattr(graph, "initial_state"):  # stateful (errors): at the stream's step length
            assert pipe.errors is not None
            report["parity"][name] = export_stateful(graph, pipe.in_dim, path, pipe.errors.frames)
            report["files"] += [p.name for p in path.values()]
            continue
        if name == "context":
            batch, single = (example_inputs(graph, widths[name], b) for b in (4, 1))
        else:
            batch, single = pipe.example_inputs(name, batch=4), pipe.example_inputs(name, batch=1)
        torch.export.save(to_exported(graph, batch), path["export"])
        to_onnx(graph, batch, path["onnx"])
        to_onnx(graph, single, path["onnx_static"], dynamic_batch=False)
        report["files"] += [p.name for p in path.values()]
        # Parity of the written files themselves (loaded back), against eager.
        program = torch.export.load(path["export"]).module()
        report["parity"][name] = {}
        for backend, inputs in (("export", batch), ("onnx", batch), ("onnx_static", single)):
            reference = make_runner(graph, "eager", inputs)(*inputs)
            if backend == "export":
                with torch.inference_mode():
                    got = tuple(o.numpy() for o in program(*_tensors(inputs)))
            else:
                got = OnnxRunner(path[backend])(*inputs, names=graph.input_names)
            report["parity"][name][backend] = max_differences(graph.output_names, got, reference)
    write_atomic(out / "meta.json", json.dumps(report, indent=2))
    return report


def export_bounded(
    checkpoint: Path, out: Path, overwrite: bool = False, errors: StreamingPipeline | None = None
) -> dict[str, Any]:
    """A bounded-future fold's streaming step (:mod:`surgact.runtime.bounded_stream`) as
    ``recognition.pt2`` (``torch.export``) and ``recognition.b1.onnx`` (static shapes), plus
    ``meta.json``: the fold's meta and the parity of the written files against eager over a
    streamed random trial (every block, the tail flushed). ``errors``: this fold's pipeline
    with its error detector, which is written beside (``errors.*``) with the block as its
    step."""
    from surgact.runtime.run_folder import load_bounded_step
    from surgact.utils.files import write_atomic

    step, meta = load_bounded_step(checkpoint)
    path = {"export": out / "recognition.pt2", "onnx_static": out / "recognition.b1.onnx"}
    err_path = {} if errors is None else _files(out, "errors")
    names = [p.name for p in (*path.values(), *err_path.values(), out / "meta.json")]
    existing = [n for n in names if (out / n).exists()]
    if existing and not overwrite:
        raise ConfigError(
            f"{out}: already holds {existing}; export to another folder, or pass --overwrite"
        )
    with _no_leftovers(out, names):
        report = _export_step(step, meta, path)
        stage = None if errors is None else errors.errors
        if errors is not None:
            report["meta"]["errors"] = errors.describe()["errors"]
        if errors is not None and stage is not None and stage.graph is not None:
            report["parity"]["errors"] = export_stateful(
                stage.graph, errors.in_dim, err_path, stage.frames
            )
            report["files"] += [p.name for p in err_path.values()]
        write_atomic(out / "meta.json", json.dumps(report, indent=2))
        return report


def _files(out: Path, name: str) -> dict[str, Path]:
    """The files of graph ``name`` in ``out``, by the backend that runs them."""
    return {backend: out / f"{name}{suffix}" for backend, suffix in EXPORT_FILES.items()}


def write_step(step: Any, in_dim: int, path: dict[str, Path]) -> dict[str, dict[str, float]]:
    """A bounded-future streaming step as ``path["export"]`` (``torch.export``) and
    ``path["onnx_static"]`` (static shapes); the parity of the written files against eager over
    a streamed random trial (every block, the tail flushed)."""
    import numpy as np
    import torch

    from surgact.runtime.backends import OnnxRunner, to_exported, to_onnx
    from surgact.runtime.bounded_stream import stream_trial

    example = step.example_inputs(in_dim)
    torch.export.save(to_exported(step, example, dynamic_batch=False), path["export"])
    to_onnx(step, example, path["onnx_static"], dynamic_batch=False, export_forms=False)
    program = torch.export.load(path["export"]).module()
    onnx = OnnxRunner(path["onnx_static"])

    def onnx_step(*inputs: torch.Tensor) -> list[torch.Tensor]:
        outputs = onnx(*(np.ascontiguousarray(t.numpy()) for t in inputs))
        return [torch.from_numpy(np.asarray(o)) for o in outputs]

    trial = np.random.default_rng(0).standard_normal((20 * step.frame_step + 1, in_dim))
    reference = stream_trial(step, trial)
    return {
        backend: {"log_probs": float((stream_trial(step, trial, run) - reference).abs().max())}
        for backend, run in (("export", program), ("onnx_static", onnx_step))
    }


def _export_step(step: Any, meta: dict[str, Any], path: dict[str, Path]) -> dict:
    parity = write_step(step, len(meta["scaler_mean"]), path)
    keys = ("features", "classes", "held_out", "scaler_mean", "scaler_scale")
    report: dict[str, Any] = {
        "meta": {
            **{k: meta.get(k) for k in keys},
            "frame_step": step.frame_step,
            "delay_blocks": step.delay,
            "future_frames": step.future_frames,
            "inputs": list(step.input_names),
            "outputs": list(step.output_names),
        },
        "files": [p.name for p in path.values()],
        "parity": {"recognition": parity},
    }
    return report


def export_stateful(
    graph: torch.nn.Module,
    in_dim: int,
    path: dict[str, Path],
    frames: int | None = None,
    windows: int = STATE_WINDOWS,
) -> dict[str, dict[str, float]]:
    """Write a stateful graph (batch 1; the state its last inputs and outputs) and return the
    parity of the written files against eager over ``windows`` consecutive steps, each fed the
    state the previous returned. ``frames``: the step length of a graph whose inputs hold
    more than the frames (the error detector's: the stream's window or block)."""
    import torch

    from surgact.runtime.backends import OnnxRunner, _tensors, to_exported, to_onnx
    from surgact.runtime.state import example_windows, initial_state, window_parity

    steps = example_windows(graph, in_dim, windows, frames=frames)
    first = (*steps[0], *initial_state(graph))
    torch.export.save(to_exported(graph, first), path["export"])
    to_onnx(graph, first, path["onnx"])
    to_onnx(graph, first, path["onnx_static"], dynamic_batch=False)
    program = torch.export.load(path["export"]).module()

    def exported(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
        with torch.inference_mode():
            return tuple(o.numpy() for o in program(*_tensors(arrays)))

    runners = {b: OnnxRunner(path[b]) for b in ("onnx", "onnx_static")}
    files = {
        "export": exported,
        **{b: partial(r, names=graph.input_names) for b, r in runners.items()},
    }
    return {backend: window_parity(graph, step, steps) for backend, step in files.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="surgact export", description=__doc__.split("\n")[0])
    parser.add_argument("--run", required=True, help="output_dir of a training run")
    parser.add_argument("--fold", required=True, help="test user of the fold, e.g. B")
    parser.add_argument("--out", required=True, help="folder for the exported files")
    parser.add_argument("--overwrite", action="store_true", help="replace files already there")
    parser.add_argument(
        "--errors-run",
        default=None,
        help="a model=errors_online run: export its detector too (an errors_hgb online "
        "run's classifier stays in its run folder: not exportable)",
    )
    args = parser.parse_args(argv)
    from surgact.config import require_extra

    require_extra("export", "surgact export (ONNX files)")  # before anything is read or written
    from surgact.utils.files import check_folder

    check_folder(args.out, "--out")  # not a file, a FIFO or a device, before the run loads
    from surgact.runtime.backends import PARITY_TOLERANCE

    report = export_run(args.run, args.fold, args.out, args.overwrite, args.errors_run)
    failed = []
    for name, backends in report["parity"].items():
        for backend, diffs in backends.items():
            worst = max(diffs.values())
            print(f"{name:<12} {backend:<12} max |diff| vs eager {worst:.2e}")
            if worst > PARITY_TOLERANCE:
                failed.append(f"{name} ({backend})")
    print(f"wrote {', '.join(report['files'])} and meta.json to {args.out}")
    stage = (report["meta"].get("errors") or {}).get("stage")
    if stage:  # errors_hgb: not exported, run beside
        print(f"{stage}; meta.json's errors has its scaler, gestures and window")
    if failed:
        print(f"parity above {PARITY_TOLERANCE:g}: {', '.join(failed)}")
    return 1 if failed else 0
