"""Running stateful graphs over preallocated buffers, and their parity over windows.

A stateful graph (the online error detector's, :class:`~surgact.runtime.graphs.ErrorGraph`)
takes the carried state as its last inputs and returns the next state as its last outputs.
:class:`StateRunner` keeps that state in fixed numpy buffers between calls: ONNX Runtime reads
one set and writes the other through I/O binding (two bindings, swapped every call: no copy,
no allocation); the torch backends run :func:`surgact.runtime.backends.bind` over the inputs
and the state and copy the next state back into the same buffers. ``reset()`` restores the
initial state (a new trial).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np
import torch
from torch import nn

from surgact.errors import ConfigError
from surgact.runtime.backends import (
    BACKENDS,
    OnnxRunner,
    bind,
    flush_denormals,
    max_differences,
    to_onnx,
)


def initial_state(graph: nn.Module) -> tuple[np.ndarray, ...]:
    """Fresh numpy copies of a stateful graph's initial state (contiguous float32)."""
    return tuple(np.ascontiguousarray(s.numpy(), dtype=np.float32) for s in graph.initial_state())


class StepRunner(Protocol):
    """One step of a stateful graph over buffers its owner fills in place: ``runner()`` returns
    the step's outputs without the state (arrays reused by the next call); ``reset()`` restores
    the initial state (a new trial)."""

    def __call__(self) -> tuple[np.ndarray, ...]: ...

    def reset(self) -> None: ...


class StateRunner:
    """Calls a stateful graph on ``inputs`` (buffers the caller fills in place) and the carried
    state; returns the outputs without the state (arrays reused by the next call)."""

    def __init__(self, graph: nn.Module, backend: str, inputs: Sequence[np.ndarray]) -> None:
        if backend not in BACKENDS:
            raise ConfigError(f"backend={backend!r}: choose one of {BACKENDS}")
        self.graph, self.backend = graph, backend
        self.inputs = tuple(inputs)
        self._initial = initial_state(graph)
        self.n_state = len(self._initial)
        self._sets = [tuple(s.copy() for s in self._initial) for _ in range(2)]
        self._current = 0
        self._runs: list[Callable[[], tuple[np.ndarray, ...]]]
        if backend == "onnx":
            self._runs = self._onnx_bindings()
        else:
            self._runs = [bind(graph, backend, (*self.inputs, *self._sets[0]))]

    @property
    def state(self) -> tuple[np.ndarray, ...]:
        """The buffers holding the current state (valid until the next call)."""
        return self._sets[self._current]

    def reset(self) -> None:
        for buf, init in zip(self.state, self._initial, strict=True):
            np.copyto(buf, init)

    def __call__(self) -> tuple[np.ndarray, ...]:
        outputs = self._runs[self._current]()
        kept = len(outputs) - self.n_state
        if self.backend == "onnx":  # the binding wrote the next state into the other set
            self._current = 1 - self._current
        else:
            for buf, new in zip(self.state, outputs[kept:], strict=True):
                np.copyto(buf, new)
        return outputs[:kept]

    def _onnx_bindings(self) -> list[Callable[[], tuple[np.ndarray, ...]]]:
        """Two I/O bindings of one static-shape session: set 0 -> set 1 and set 1 -> set 0,
        sharing the input and output buffers."""
        names = tuple(self.graph.input_names)
        # batch 1: the batch-1 graph forms, also where a state's first axis is not the batch
        # (the ring form's gathered past: [far layers, W, (k-1) C])
        runner = OnnxRunner(
            to_onnx(self.graph, (*self.inputs, *self._sets[0]), dynamic_batch=False, single=True)
        )
        first = runner(*self.inputs, *self._sets[0], names=names)
        outputs = tuple(np.empty_like(o) for o in first[: len(first) - self.n_state])
        session, out_meta = runner.session, runner.session.get_outputs()
        runs = []
        for read, write in ((0, 1), (1, 0)):
            binding = session.io_binding()
            feeds = (*self.inputs, *self._sets[read])
            for name, buf in zip(names, feeds, strict=True):
                if name in runner.inputs:
                    binding.bind_input(name, "cpu", 0, buf.dtype, list(buf.shape), buf.ctypes.data)
            for meta, out in zip(out_meta, (*outputs, *self._sets[write]), strict=True):
                binding.bind_output(
                    meta.name, "cpu", 0, out.dtype, list(out.shape), out.ctypes.data
                )

            def run(binding=binding, write=write) -> tuple[np.ndarray, ...]:
                with flush_denormals():
                    session.run_with_iobinding(binding)
                return (*outputs, *self._sets[write])

            runs.append(run)
        return runs


def run_windows(
    step: Callable[..., Sequence[np.ndarray]],
    windows: Sequence[Sequence[np.ndarray]],
    state: Sequence[np.ndarray],
) -> list[tuple[np.ndarray, ...]]:
    """Outputs (state outputs included) of ``step(*inputs, *state)`` over consecutive windows,
    each call fed the previous call's next state."""
    state, outputs = tuple(state), []
    for inputs in windows:
        out = tuple(np.asarray(o) for o in step(*inputs, *state))
        state = out[len(out) - len(state) :]
        outputs.append(out)
    return outputs


def eager_step(graph: nn.Module) -> Callable[..., tuple[np.ndarray, ...]]:
    """``graph`` in eager mode as a numpy -> numpy call (the parity reference)."""

    def step(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
        with torch.inference_mode():
            out = graph.eval()(*(torch.from_numpy(np.ascontiguousarray(a)) for a in arrays))
        return tuple(o.numpy() for o in out)

    return step


def window_parity(
    graph: nn.Module,
    step: Callable[..., Sequence[np.ndarray]],
    windows: Sequence[Sequence[np.ndarray]],
) -> dict[str, float]:
    """Largest difference of every output of ``step`` against eager over consecutive windows
    fed in order from the initial state (the state outputs included)."""
    reference = run_windows(eager_step(graph), windows, initial_state(graph))
    got = run_windows(step, windows, initial_state(graph))
    worst: dict[str, float] = {}
    for out, ref in zip(got, reference, strict=True):
        for name, diff in max_differences(graph.output_names, out, ref).items():
            worst[name] = max(worst.get(name, 0.0), diff)
    return worst


def example_windows(
    graph: nn.Module, in_dim: int, n: int = 5, seed: int = 0, frames: int | None = None
) -> list[tuple[np.ndarray, ...]]:
    """``n`` consecutive random windows of inputs (without the state) for a stateful graph;
    ``frames``: the step length of a graph with inputs besides the frames (the error
    detector's; its example's own by default)."""
    from surgact.runtime.backends import example_inputs

    inner = getattr(graph, "recognition", None)
    if inner is not None and hasattr(graph, "prediction"):  # the fused pipeline
        rng = np.random.default_rng(seed)
        out = []
        for _ in range(n):
            x = rng.standard_normal((1, graph.window, in_dim), dtype=np.float32)
            pos = rng.standard_normal((1, 6), dtype=np.float32) * np.float32(0.05)
            out.append((x, np.ascontiguousarray(x[:, :: graph.downsample]), pos))
        return out
    if hasattr(graph, "example_window"):  # graphs with inputs besides the frames (errors)
        length = {} if frames is None else {"frames": frames}
        return [graph.example_window(in_dim, seed=seed + i, **length) for i in range(n)]
    return [example_inputs(graph, in_dim, 1, seed + i)[:1] for i in range(n)]
