"""Stateful recognizers in the streaming path: a toy model honouring the streaming contract
(``tests/stream_toy.py``) streamed frame by frame must give its offline per-frame labels (full
windows, the partial tail window, ``lookahead=0``, every backend), with the state carried in
fixed buffers and reset per trial; the recognize-then-predict pipeline keeps working."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from factories import net_kwargs
from stream_toy import ToyStreamNet

from surgact.models.prediction import GesturePredictor
from surgact.runtime.graphs import PredictionGraph, StatefulRecognitionGraph
from surgact.runtime.pipeline import StreamingPipeline
from surgact.runtime.state import StateRunner, example_windows, window_parity

# TorchScript is deprecated: no torch.jit deprecation may come out of these paths.
pytestmark = pytest.mark.filterwarnings("error::DeprecationWarning:torch.jit")
D, C, W = 7, 10, 30


def toy_graph(lookahead: int | None = None, seed: int = 0) -> StatefulRecognitionGraph:
    torch.manual_seed(seed)
    return StatefulRecognitionGraph(ToyStreamNet(D, C, lookahead=lookahead).eval(), W)


def meta(mean: float = 0.5, scale: float = 2.0) -> dict:
    return {
        "features": ["toy"],
        "classes": list(range(1, C + 1)),
        "window": W,
        "scaler_mean": [mean] * D,
        "scaler_scale": [scale] * D,
        "held_out": "B",
    }


def offline_labels(graph: StatefulRecognitionGraph, raw: np.ndarray) -> np.ndarray:
    """The toy's offline labels of a whole trial (normalized like the stream)."""
    x = ((raw - 0.5) / 2.0).astype(np.float32)
    with torch.inference_mode():
        return graph.step.net(torch.from_numpy(x)[None])[0].argmax(-1).numpy()


def stream(pipe: StreamingPipeline, raw: np.ndarray) -> np.ndarray:
    pipe.reset()
    results = [r for f in raw if (r := pipe.push(f)) is not None]
    assert [r.index for r in results] == list(range(len(raw) // W))
    tail = pipe.flush()
    assert (tail is None) == (len(raw) % W == 0)
    return np.concatenate([r.gestures for r in results] + ([tail.gestures] if tail else []))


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


@pytest.mark.parametrize("backend", ["eager", "export", "onnx"])
@pytest.mark.parametrize("lookahead", [None, 0])
def test_stateful_stream_matches_offline(backend: str, lookahead: int | None) -> None:
    if backend == "onnx":
        pytest.importorskip("onnxruntime")
    graph = toy_graph(lookahead)
    pipe = StreamingPipeline(graph, meta(), backend=backend)
    assert pipe.stateful and pipe.step == (1 if lookahead == 0 else W)
    for n, seed in ((107, 1), (90, 2), (13, 3)):  # tail of 17 frames, none, a short trial
        raw = trial(n, seed)
        np.testing.assert_array_equal(stream(pipe, raw), offline_labels(graph, raw))
    # reset() restores the initial state: the first trial again gives the same labels
    np.testing.assert_array_equal(stream(pipe, trial(107, 1)), offline_labels(graph, trial(107, 1)))


def test_lookahead0_labels_every_frame_on_arrival() -> None:
    graph = toy_graph(lookahead=0)
    pipe = StreamingPipeline(graph, meta())
    raw = trial(45, 4)
    on_arrival = []
    for frame in raw:
        pipe.push(frame)
        on_arrival.append(pipe.last_gesture)
    np.testing.assert_array_equal(on_arrival, offline_labels(graph, raw))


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


def predictor(seed: int = 0) -> PredictionGraph:
    torch.manual_seed(seed)
    net = GesturePredictor(
        D, C, **net_kwargs("prediction", d_model=16, enc_layers=1, dec_layers=1, ff_dim=32)
    )
    return PredictionGraph(net, torch.zeros(6), torch.ones(6), True, obs=10).eval()


@pytest.mark.parametrize("lookahead", [None, 0])
@pytest.mark.parametrize("backend", ["eager", "onnx"])
def test_recognize_then_predict_with_stateful_recognizer(
    lookahead: int | None, backend: str
) -> None:
    if backend == "onnx":
        pytest.importorskip("onnxruntime")
    graph, pred = toy_graph(lookahead), predictor()
    pred_meta = {**meta(0.0, 1.0), "downsample": 3, "obs": 10, "pred": 10}
    pipe = StreamingPipeline(graph, meta(), pred, pred_meta, backend=backend)
    assert pipe.has_prediction and ("pipeline" in pipe.graphs()) == (lookahead is None)
    raw = trial(95, 7)
    positions = np.random.default_rng(8).standard_normal((95, 6)).astype(np.float32)
    results = [
        r
        for f, p in zip(raw, positions, strict=True)
        if (r := pipe.push({"features": f, "positions": p})) is not None
    ]
    labels = offline_labels(graph, raw)
    for r in results:  # the prediction graph observes the window's recognized labels
        s = r.start
        np.testing.assert_array_equal(r.gestures, labels[s : s + W])
        x_obs = torch.from_numpy(raw[s : s + W : 3][None])
        with torch.inference_mode():
            want = pred(
                x_obs,
                torch.from_numpy(labels[s : s + W : 3][None]),
                torch.from_numpy(positions[s + 27][None]),
            )
        np.testing.assert_array_equal(r.future_gestures, want[1][0].numpy())
        np.testing.assert_allclose(r.future_positions, want[2][0].numpy(), atol=1e-5)
    tail = pipe.flush()
    np.testing.assert_array_equal(tail.gestures, labels[90:])


@pytest.mark.slow
def test_export_stateful_files_match_eager_over_windows(tmp_path) -> None:
    pytest.importorskip("onnxruntime")
    from surgact.commands.export import EXPORT_FILES, export_stateful
    from surgact.runtime.backends import OnnxRunner
    from surgact.runtime.graphs import StatefulPipelineGraph

    graphs = {
        "recognition": toy_graph(),
        "pipeline": StatefulPipelineGraph(toy_graph(), predictor(), 3).eval(),
    }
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
