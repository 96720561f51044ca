"""Export of trained models (``torch.export``, AOTInductor, ONNX) and the ONNX Runtime path.

The inference graphs (:mod:`surgact.runtime.graphs`: recognition, prediction, and both in one call)
wrap the trained networks (:mod:`surgact.runtime.run_folder` loads them from a run's
checkpoints); inputs are normalized features.

Every graph can run as ``eager`` (``torch.inference_mode``), ``export`` (the ``torch.export``
program, as ``torch.export.load`` gives it back), ``aoti`` (that program compiled to C++ by
AOTInductor: needs a C++ compiler, about a minute per graph) or ``onnx`` (ONNX Runtime, one
intra-op thread, all graph optimizations) through :func:`make_runner`: a callable from numpy
inputs to numpy outputs.

``surgact export --run DIR --fold B --out DIR`` writes the graphs of a run's fold to files.
"""

from __future__ import annotations

import inspect
import io
import os
import shutil
import tempfile
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from surgact.errors import ConfigError
from surgact.runtime.backend_names import BACKENDS  # noqa: F401 (re-exported)
from surgact.runtime.export_forms import export_form
from surgact.runtime.graphs import PipelineGraph, PredictionGraph

OPSET = 17
Runner = Callable[..., tuple[np.ndarray, ...]]


def example_inputs(graph: nn.Module, in_dim: int, batch: int = 1, seed: int = 0) -> tuple:
    """Random numpy inputs of the right shapes and dtypes for ``graph``."""
    rng = np.random.default_rng(seed)

    def features(steps: int) -> np.ndarray:
        return rng.standard_normal((batch, steps, in_dim), dtype=np.float32)

    def positions() -> np.ndarray:
        return rng.standard_normal((batch, 6), dtype=np.float32) * np.float32(0.05)

    if isinstance(graph, PipelineGraph):
        return features(graph.recognition.window), features(graph.prediction.obs), positions()
    if isinstance(graph, PredictionGraph):
        g_obs = rng.integers(0, graph.n_classes, size=(batch, graph.obs), dtype=np.int64)
        return features(graph.obs), g_obs, positions()
    return (features(graph.window),)


# ----- exporters -------------------------------------------------------------------------------
def _tensors(inputs: Sequence[np.ndarray]) -> tuple[torch.Tensor, ...]:
    return tuple(torch.from_numpy(np.ascontiguousarray(a)) for a in inputs)


def to_exported(
    graph: nn.Module, inputs: Sequence[np.ndarray], dynamic_batch: bool = True
) -> torch.export.ExportedProgram:
    """The ``torch.export`` program of ``graph`` traced on ``inputs`` (weights included; save it
    with ``torch.export.save``). ``dynamic_batch``: the batch axis of every input is symbolic
    (a stateful graph: its own ``dynamic_axes``, as in its ONNX export); else all static."""
    shapes = None
    if dynamic_batch:
        axes = getattr(graph, "dynamic_axes", None)
        if axes is None:
            axes = {name: {0: "batch"} for name in graph.input_names}
        dims: dict[str, Any] = {}
        shapes, traced = [], []
        for name, a in zip(graph.input_names, inputs, strict=True):
            spec = {
                i: dims.setdefault(label, torch.export.Dim(label, min=1, max=65536))
                for i, label in axes.get(name, {}).items()
            }
            for i in spec:  # torch.export specializes axes of size 1: trace on two
                a = np.repeat(a, 2, axis=i) if a.shape[i] == 1 else a
            shapes.append(spec or None)
            traced.append(a)
        inputs = traced
        params = list(inspect.signature(graph.forward).parameters.values())
        varargs = [i for i, p in enumerate(params) if p.kind is p.VAR_POSITIONAL]
        if varargs:  # forward(x, *state): the specs follow the signature's structure
            shapes = [*shapes[: varargs[0]], tuple(shapes[varargs[0] :])]
    with torch.no_grad():
        return torch.export.export(graph.eval(), _tensors(inputs), dynamic_shapes=shapes)


def to_aoti(graph: nn.Module, inputs: Sequence[np.ndarray], dynamic_batch: bool = True) -> Any:
    """``graph``'s ``torch.export`` program compiled by AOTInductor to a shared library and
    loaded (a callable on tensors). Needs a C++ compiler (``$CXX``, else ``g++``); the kernels
    use the torch thread count set at compile time."""
    compiler = os.environ.get("CXX", "g++")
    if shutil.which(compiler) is None:
        raise ConfigError(f"the aoti backend needs a C++ compiler: {compiler!r} not found (CXX)")
    program = to_exported(graph, inputs, dynamic_batch)
    with tempfile.TemporaryDirectory(prefix="surgact-aoti-") as tmp, warnings.catch_warnings():
        # torch's own internals, nothing to act on (torch 2.13): tree-spec pickling, and the
        # TorchScript classes of torch.utils.mkldnn, imported by the CPU compiler passes
        warnings.filterwarnings("ignore", message=r".*LeafSpec", category=FutureWarning)
        warnings.filterwarnings("ignore", message=r"`torch\.jit\.", category=DeprecationWarning)
        package = torch._inductor.aoti_compile_and_package(
            program, package_path=str(Path(tmp) / "graph.pt2")
        )
        return torch._inductor.aoti_load_package(package)


def _torch_module(
    graph: nn.Module, backend: str, inputs: Sequence[np.ndarray], dynamic_batch: bool
) -> Callable[..., Any]:
    """The callable on tensors that runs ``graph`` on a torch backend."""
    if backend == "export":
        return to_exported(graph, inputs, dynamic_batch).module()
    if backend == "aoti":
        return to_aoti(graph, inputs, dynamic_batch)
    return graph.eval()


def to_onnx(
    graph: nn.Module,
    inputs: Sequence[np.ndarray],
    path: str | Path | None = None,
    dynamic_batch: bool = True,
    export_forms: bool = True,
    single: bool | None = None,
) -> bytes:
    """ONNX model of ``graph`` (TorchScript-based exporter, opset 17) in export form
    (:func:`surgact.runtime.export_forms.export_form`: the batch-1 graph forms for static batch-1
    inputs, else the transformer layers' export form; ``export_forms=False``: as traced).

    ``dynamic_batch=False`` fixes every shape to those of ``inputs``: ONNX Runtime then folds
    the exporter's shape arithmetic (``Shape``/``Gather``/``Concat`` chains feeding each
    ``Reshape``) into constants, which removes about 60 % of the optimized graph's nodes and
    about 40 % of the batch-1 latency (docs/PERFORMANCE.md). The streaming path uses it (its
    buffers never change shape). ``single``: whether the inputs are one batch-1 example (the
    batch-1 graph forms); by default, whether every input's first axis is 1 (a stateful step is
    batch 1 whatever its state's first axes: :class:`~surgact.runtime.state.StateRunner`
    says so).
    """
    names_in, names_out = list(graph.input_names), list(graph.output_names)
    dynamic = {name: {0: "batch"} for name in (*names_in, *names_out)} if dynamic_batch else None
    if dynamic_batch and hasattr(graph, "dynamic_axes"):  # stateful graphs: batch 1, own axes
        dynamic = graph.dynamic_axes
    if export_forms:  # the same arithmetic in fewer ONNX nodes
        if single is None:
            single = all(a.shape[0] == 1 for a in inputs)
        graph = export_form(graph, single=single and not dynamic_batch)
    buffer = io.BytesIO()
    # With grad enabled, layers left as they are skip their fused fast path (no ONNX op).
    with torch.inference_mode(False), torch.enable_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            graph.eval(),
            _tensors(inputs),
            buffer,
            input_names=names_in,
            output_names=names_out,
            dynamic_axes=dynamic,
            opset_version=OPSET,
            dynamo=False,
        )
    data = buffer.getvalue()
    if path is not None:
        Path(path).write_bytes(data)
    return data


# Measured slower at these sizes (hidden 60-64, batch 1): the fused SkipLayerNormalization kernel
# costs more than the LayerNormalization + Add it replaces (docs/PERFORMANCE.md).
DISABLED_ORT_OPTIMIZERS = ("SkipLayerNormFusion",)


class OnnxRunner:
    """ONNX Runtime session for batch-1 streaming: 1 intra-op thread, all graph optimizations
    but ``DISABLED_ORT_OPTIMIZERS``.

    Inputs the exporter pruned (e.g. ``g_obs`` of a model without observed gestures) are not
    fed. Calling it with numpy arrays (in the graph's input order) returns the outputs.
    """

    def __init__(self, model: bytes | str | Path, threads: int = 1) -> None:
        try:
            import onnxruntime as ort
        except ImportError:  # pragma: no cover - depends on the optional extra
            raise ConfigError(
                "the onnx backend needs onnxruntime: pip install 'surgact[export]'"
            ) from None
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        options.add_session_config_entry("session.set_denormal_as_zero", "1")  # pool threads
        source = str(model) if isinstance(model, (str, Path)) else model
        # ONNX Runtime applies the denormal option to the calling thread as well when it builds
        # an InferenceSession, and leaves it on: the guard clears it again (the caller's own
        # float arithmetic must keep its denormals).
        with flush_denormals():
            self.session = ort.InferenceSession(
                source,
                options,
                providers=["CPUExecutionProvider"],
                disabled_optimizers=list(DISABLED_ORT_OPTIMIZERS),
            )
        self.inputs = [i.name for i in self.session.get_inputs()]

    def bound(
        self,
        names: Sequence[str],
        buffers: Sequence[np.ndarray],
        outputs: Sequence[np.ndarray] | None = None,
    ) -> Callable[[], tuple[np.ndarray, ...]]:
        """A zero-argument runner over preallocated buffers (I/O binding by pointer: no copy,
        no allocation per call). The caller fills ``buffers`` in place; the returned output
        arrays (``outputs``, C-contiguous, one per graph output, or the runner's own) are
        reused by the next call. Runs with denormals flushed (:func:`flush_denormals`).
        """
        first = self(*buffers, names=names)
        if outputs is None:
            outputs = tuple(np.empty_like(o) for o in first)
        outputs = tuple(outputs)
        for meta, out, want in zip(self.session.get_outputs(), outputs, first, strict=True):
            if out.shape != want.shape or out.dtype != want.dtype or not out.flags.c_contiguous:
                raise ValueError(
                    f"output {meta.name}: a C-contiguous {want.dtype} {list(want.shape)} "
                    f"buffer is needed, not {out.dtype} {list(out.shape)}"
                )
        binding = self.session.io_binding()
        for name, buf in zip(names, buffers, strict=True):
            if name in self.inputs:
                if not buf.flags.c_contiguous:
                    raise ValueError(f"input {name}: buffer must be C-contiguous")
                binding.bind_input(name, "cpu", 0, buf.dtype, list(buf.shape), buf.ctypes.data)
        for meta, out in zip(self.session.get_outputs(), outputs, strict=True):
            binding.bind_output(meta.name, "cpu", 0, out.dtype, list(out.shape), out.ctypes.data)
        session = self.session

        def run() -> tuple[np.ndarray, ...]:
            with flush_denormals():
                session.run_with_iobinding(binding)
            return outputs

        # The binding holds raw pointers: the runner keeps the buffers alive (freed memory
        # would be read as garbage, silently).
        run.buffers = tuple(buffers)  # type: ignore[attr-defined]

        return run

    def __call__(self, *arrays: np.ndarray, names: Sequence[str] = ()) -> tuple[np.ndarray, ...]:
        names = names or self.inputs
        feeds = {n: a for n, a in zip(names, arrays, strict=False) if n in self.inputs}
        with flush_denormals():
            return tuple(self.session.run(None, feeds))


def make_runner(graph: nn.Module, backend: str, inputs: Sequence[np.ndarray]) -> Runner:
    """A callable ``(*numpy inputs) -> tuple of numpy outputs`` for ``graph`` on ``backend``.

    ``inputs`` are example inputs (for export); the runner accepts any batch size.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"backend={backend!r}: choose one of {BACKENDS}")
    if backend == "onnx":
        runner = OnnxRunner(to_onnx(graph, inputs))
        names = tuple(graph.input_names)
        return lambda *arrays: runner(*arrays, names=names)
    module = _torch_module(graph, backend, inputs, dynamic_batch=True)

    def run(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
        with torch.inference_mode():
            out = module(*(torch.from_numpy(a) for a in arrays))
        return tuple(o.cpu().numpy() for o in out)

    return run


def check_device(device: str | torch.device | None, backend: str) -> torch.device:
    """The torch device a streaming graph runs on (None: the CPU): any device for
    ``backend=eager``, the CPU for the compiled backends (exported on CPU example inputs).
    ConfigError otherwise, or when the device is not available here."""
    if device is None:
        return torch.device("cpu")
    try:
        target = torch.device(device)
    except (RuntimeError, TypeError) as error:
        raise ConfigError(f"device={device!r}: not a torch device ({error})") from None
    if target.type != "cpu" and backend != "eager":
        raise ConfigError(
            f"device={device}: backend={backend} runs on the CPU only; use "
            "backend=eager on this device"
        )
    if target.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device={device}: torch {torch.__version__} sees no CUDA device here")
    return target


def bind(
    graph: nn.Module,
    backend: str,
    buffers: Sequence[np.ndarray],
    device: str | None = None,
    outputs: Sequence[np.ndarray] | None = None,
) -> Callable[[], tuple[np.ndarray, ...]]:
    """A zero-argument runner of ``graph`` reading its inputs from ``buffers``, which the caller
    fills in place (the streaming path: no tensor or dict built per call). Every backend runs
    with denormals flushed (:func:`flush_denormals`). ``device=None``: on the CPU, reading the
    buffers in place; a named ``device`` (eager only, e.g. ``cuda``; ``cpu`` runs the same path):
    the graph is moved there, the buffers are copied in and the outputs back on every call.
    ``outputs``: arrays, one per graph output, that every call writes its outputs into and
    returns (ONNX: bound by pointer; the torch backends copy into them), e.g. rows of one
    buffer; by default the outputs come back as new arrays (ONNX: the runner's own, reused)."""
    if backend not in BACKENDS:
        raise ConfigError(f"backend={backend!r}: choose one of {BACKENDS}")
    target = check_device(device, backend)
    if backend == "onnx":  # fixed buffers: shapes can be static
        model = to_onnx(graph, buffers, dynamic_batch=False)
        return OnnxRunner(model).bound(graph.input_names, buffers, outputs)
    host = tuple(torch.from_numpy(b) for b in buffers)
    if device is not None:
        graph = graph.to(target)
    module = _torch_module(graph, backend, buffers, dynamic_batch=False)  # fixed buffers
    tensors = host if device is None else tuple(h.to(target, copy=True) for h in host)
    filled = None if outputs is None else tuple(outputs)
    views = None if filled is None else [torch.from_numpy(o) for o in filled]

    def run() -> tuple[np.ndarray, ...]:
        with torch.inference_mode(), flush_denormals():
            if tensors is not host:
                for on_device, given in zip(tensors, host, strict=True):
                    on_device.copy_(given)
            out = module(*tensors)
            if views is not None:  # one call for every output (the copies in a loop: 2-3x)
                torch._foreach_copy_(views, [o.cpu() for o in out] if device else list(out))
        return filled if filled is not None else tuple(o.cpu().numpy() for o in out)

    return run


class flush_denormals:  # noqa: N801 (used as a function: ``with flush_denormals():``)
    """Flush denormal floats to zero (FTZ/DAZ) on this thread for the block, then clear it.

    Why: trained attention is peaked, so softmax probabilities underflow into denormals, which
    x86 cores process through slow microcode; on the trained k14 models that cost ~20 % of a
    window (docs/PERFORMANCE.md). Values below 1.2e-38 becoming 0 changes no output measurably.
    ONNX Runtime computes on the calling thread at one intra-op thread; its pool threads get
    the same setting from the session option ``session.set_denormal_as_zero``.

    A class, not a ``contextlib.contextmanager`` generator: it wraps every streaming call, and
    the generator's entry and exit took about 1.9 us a call, these 0.3 us.
    """

    __slots__ = ()

    def __enter__(self) -> None:
        torch.set_flush_denormal(True)

    def __exit__(self, *exc: object) -> None:
        torch.set_flush_denormal(False)


PARITY_BACKENDS = ("export", "onnx", "onnx_static")
PARITY_TOLERANCE = 1e-5  # max |exported - eager| of any output


def parity(
    graph: nn.Module, inputs: Sequence[np.ndarray], backends: Sequence[str] = PARITY_BACKENDS
) -> dict[str, dict[str, float]]:
    """Largest absolute difference of every output against eager, per exported form
    (``onnx_static``: the fixed-shape export the streaming path runs)."""
    reference = make_runner(graph, "eager", inputs)(*inputs)
    report = {}
    for backend in backends:
        if backend == "onnx_static":
            runner = OnnxRunner(to_onnx(graph, inputs, dynamic_batch=False))
            outputs = runner(*inputs, names=graph.input_names)
        else:
            outputs = make_runner(graph, backend, inputs)(*inputs)
        report[backend] = max_differences(graph.output_names, outputs, reference)
    return report


def max_differences(
    names: Sequence[str], outputs: Sequence[np.ndarray], reference: Sequence[np.ndarray]
) -> dict[str, float]:
    """Largest absolute difference per named output."""
    return {
        name: float(np.abs(o.astype(np.float64) - r.astype(np.float64)).max(initial=0.0))
        for name, o, r in zip(names, outputs, reference, strict=True)
    }
