"""Stateful graphs over fixed buffers (:class:`~surgact.runtime.state.StateRunner`, the online
error detector's runner) and their export: a toy model honouring the stateful contract
(``tests/stream_toy.py``) stepped window by window gives its offline per-frame outputs, with the
state carried in fixed buffers and reset per trial, on every backend and in the exported files."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stream_toy import ToyGraph, ToyStreamNet

from surgact.runtime.state import StateRunner, example_windows, window_parity

# TorchScript is deprecated: no torch.jit deprecation may come out of these paths.
pytestmark = pytest.mark.filterwarnings("error::DeprecationWarning:torch.jit")
D, C, W = 7, 10, 30


def toy_graph(lookahead: int | None = None, seed: int = 0) -> ToyGraph:
    torch.manual_seed(seed)
    return ToyGraph(ToyStreamNet(D, C, lookahead=lookahead).eval(), W)


def offline_labels(graph: ToyGraph, raw: np.ndarray) -> np.ndarray:
    """The toy's offline labels of a whole trial (normalized like the stream)."""
    x = ((raw - 0.5) / 2.0).astype(np.float32)
    with torch.inference_mode():
        return graph.step.net(torch.from_numpy(x)[None])[0].argmax(-1).numpy()


def trial(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((n, D)).astype(np.float32) * 3


def test_streaming_step_reproduces_offline_logits() -> None:
    graph = toy_graph()
    x = torch.from_numpy(trial(107, 0))[None]
    with torch.inference_mode():
        want = graph.step.net(x)
        state, got = graph.initial_state(), []
        for start in range(0, 107, W):
            logits, _, *state = graph(x[:, start : start + W], *state)
            got.append(logits)
    torch.testing.assert_close(torch.cat(got, 1), want, atol=1e-5, rtol=1e-5)


def test_the_toy_needs_its_carried_state() -> None:
    """Windows labeled without the past (state reset every window) differ from the offline
    labels: matching them frame for frame shows the stream carries the state."""
    graph = toy_graph()
    raw = trial(107, 1)
    alone = np.concatenate([offline_labels(graph, raw[s : s + W]) for s in range(0, 107, W)])
    assert (alone != offline_labels(graph, raw)).mean() > 0.05


@pytest.mark.parametrize("backend", ["eager", "onnx"])
def test_state_runner_uses_fixed_buffers(backend: str) -> None:
    if backend == "onnx":
        pytest.importorskip("onnxruntime")
    graph = toy_graph()
    x = np.zeros((1, W, D), dtype=np.float32)
    runner = StateRunner(graph, backend, (x,))
    buffers = {id(s) for s in runner._sets[0] + runner._sets[1]}
    windows = example_windows(graph, D, n=4)
    for (window,) in windows:
        np.copyto(x, window)
        out = runner()
        assert len(out) == 2 and {id(s) for s in runner.state} <= buffers
    count = runner.state[2].copy()
    assert count.item() == 4 * W
    runner.reset()
    assert runner.state[2].item() == 0 and count.item() == 4 * W


def test_window_parity_onnx_over_windows() -> None:
    pytest.importorskip("onnxruntime")
    from surgact.runtime.backends import OnnxRunner, to_onnx

    graph = toy_graph()
    windows = example_windows(graph, D, n=6, seed=3)
    first = (*windows[0], *(s.numpy() for s in graph.initial_state()))
    for dynamic in (True, False):
        runner = OnnxRunner(to_onnx(graph, first, dynamic_batch=dynamic))
        step = lambda *a, r=runner: r(*a, names=graph.input_names)  # noqa: E731
        worst = window_parity(graph, step, windows)
        assert set(worst) == set(graph.output_names) and max(worst.values()) <= 1e-5
    # the dynamic file also runs a shorter (tail) window
    runner = OnnxRunner(to_onnx(graph, first))
    short = (windows[0][0][:, :11], *(s.numpy() for s in graph.initial_state()))
    assert runner(*short, names=graph.input_names)[0].shape == (1, 11, C)


@pytest.mark.slow
def test_export_stateful_files_match_eager_over_windows(tmp_path) -> None:
    pytest.importorskip("onnxruntime")
    from surgact.commands.export import EXPORT_FILES, export_stateful
    from surgact.runtime.backends import OnnxRunner

    graphs = {"recognition": toy_graph(), "lookahead0": toy_graph(lookahead=0)}
    for name, graph in graphs.items():
        path = {b: tmp_path / f"{name}{suffix}" for b, suffix in EXPORT_FILES.items()}
        report = export_stateful(graph, D, path)
        assert set(report) == set(EXPORT_FILES) and all(p.is_file() for p in path.values())
        for backend, diffs in report.items():
            assert set(diffs) == set(graph.output_names)  # the next state is compared too
            assert max(diffs.values()) <= 1e-5, (name, backend, diffs)
        runner = OnnxRunner(path["onnx"])  # the state is explicit in the file
        assert [i.name for i in runner.session.get_inputs()][-3:] == graph.state_names
    # the check can fail: a file run without carrying the state is caught
    graph = graphs["recognition"]
    runner = OnnxRunner(tmp_path / "recognition.onnx")
    fresh = [s.numpy() for s in graph.initial_state()]

    def forgetful(x, *_state):
        return runner(x, *fresh, names=graph.input_names)

    assert max(window_parity(graph, forgetful, example_windows(graph, D, 5)).values()) > 1e-3
