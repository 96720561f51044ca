"""``model=recognition_stream`` in the streaming path: its TCN ring form equals the contract's
graph over consecutive windows; a 1-epoch run on the mini fixture replays frame for frame like
its offline evaluation (1 s window and ``lookahead=0``, tail included) on every backend; its
export writes the state as explicit inputs / outputs and matches eager over several windows."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from factories import MINI, TINY_TRAINING, assert_latency_row, compose_cfg, member_kwargs

from surgact.commands.stream import agreement, load_trial, main, replay
from surgact.experiment import loop
from surgact.models.stream_network import StreamRecognizer
from surgact.runtime import tcn_ring
from surgact.runtime.frame_stepper import FrameStepper
from surgact.runtime.graphs import StatefulRecognitionGraph
from surgact.runtime.pipeline import StreamingPipeline
from surgact.runtime.state import StateRunner, example_windows

# TorchScript is deprecated: no torch.jit deprecation may come out of these paths.
pytestmark = pytest.mark.filterwarnings("error::DeprecationWarning:torch.jit")
FOLD, TRIAL = "E", "Suturing_E003"
SMALL = [
    "model=recognition_stream",
    "model.net.channels=16",
    "model.net.n_layers=6",
    "task.datamodule.chunk=600",
    "task.datamodule.batch_size=2",
]
TINY = [
    *TINY_TRAINING,
    f"fold={FOLD}",
    "data=jigsaws",
    "features=k14_c",
]
CATEGORICAL = [[14, [0.0, 1.0, 2.0]], [15, [0.0, 1.0]]]  # one-hot columns, as k14_c gives them


def net(
    lookahead: int, n_layers: int = 6, seed: int = 0, classes: int | list[int] = 10
) -> StreamRecognizer:
    """``classes``: a list of class counts: one output block each (``model=context_stream``)."""
    torch.manual_seed(seed)
    settings = member_kwargs(
        "recognition_stream", channels=16, n_layers=n_layers, lookahead=lookahead
    )
    return StreamRecognizer(16, classes, categorical=CATEGORICAL, **settings).eval()


def frames(n: int, seed: int = 0) -> np.ndarray:
    x = np.random.default_rng(seed).standard_normal((n, 16)).astype(np.float32)
    x[:, 14], x[:, 15] = np.arange(n) // 40 % 3, np.arange(n) // 25 % 2
    return x


@pytest.mark.parametrize("backend", ["eager", "onnx"])
@pytest.mark.parametrize("lookahead", [30, 0])
@pytest.mark.parametrize("classes", [10, [4, 4, 4, 4, 3]], ids=["one block", "five blocks"])
def test_ring_form_equals_the_contract_graph(backend: str, lookahead: int, classes) -> None:
    if backend == "onnx":
        pytest.importorskip("onnxruntime")
    model = net(lookahead, classes=classes)
    graph = StatefulRecognitionGraph(model, 30)
    assert tcn_ring.TCNRingForm.supports(model)
    form = tcn_ring.TCNRingForm(model, graph.window).eval()
    assert form.n_far == (12 if lookahead == 0 else 2)  # W=30: only dilation 32 is far
    x = np.zeros((1, graph.window, 16), dtype=np.float32)
    ring, plain = tcn_ring.RingRunner(form, backend, (x,)), StateRunner(graph, "eager", (x,))
    for step in range(70 if lookahead == 0 else 8):
        x[0] = frames(graph.window, step)
        got, want = ring(), plain()
        np.testing.assert_allclose(got[0], want[0], atol=1e-5, rtol=1e-5)
        np.testing.assert_array_equal(got[1], want[1])
    for got, want in zip(ring.contract_state(), plain.state, strict=True):
        np.testing.assert_allclose(got.numpy(), want, atol=1e-5)
    ring.reset()
    assert all(not s.any() for s in map(torch.Tensor.numpy, ring.contract_state()))


@pytest.mark.parametrize("lookahead", [30, 0])
@pytest.mark.parametrize("backbone", ["tcn", "gru"])
def test_stream_of_the_model_matches_its_offline_labels(lookahead: int, backbone: str) -> None:
    """The TCN through its ring form (eager), the GRU through the contract graph (ONNX)."""
    if backbone == "gru":
        pytest.importorskip("onnxruntime")
        torch.manual_seed(1)
        gru = dict(backbone="gru", gru_hidden=24, lookahead=lookahead)
        settings = member_kwargs("recognition_stream", **gru)
        model = StreamRecognizer(16, 10, categorical=CATEGORICAL, **settings).eval()
    else:
        model = net(lookahead, n_layers=7)
    graph = StatefulRecognitionGraph(model, 30)
    meta = {
        "features": ["k14", "c"],
        "classes": list(range(1, 11)),
        "window": 30,
        "scaler_mean": [0.0] * 16,
        "scaler_scale": [1.0] * 16,
        "held_out": "B",
    }
    for by_frame in (True, False) if backbone == "tcn" and lookahead else (True,):
        pipe = StreamingPipeline(
            graph, meta, backend="eager" if backbone == "tcn" else "onnx", frames=by_frame
        )
        if by_frame and backbone == "tcn" and lookahead:  # the causal stages frame by frame
            assert isinstance(pipe._run, FrameStepper)
        else:
            assert isinstance(pipe._run, tcn_ring.RingRunner) == (backbone == "tcn")
        for n in (437, 90):
            raw = frames(n, n)
            with torch.inference_mode():
                want = model(torch.from_numpy(raw)[None])[-1][0].argmax(-1).numpy()
            pipe.reset()
            results = [r for f in raw if (r := pipe.push(f)) is not None]
            tail = pipe.flush()
            got = np.concatenate([r.gestures for r in results] + ([tail.gestures] if tail else []))
            np.testing.assert_array_equal(got, want)


def _run(overrides: list[str]) -> None:
    loop.run(compose_cfg(*TINY, *overrides))


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """1-epoch recognition_stream runs on the mini fixture: 1 s window and lookahead=0."""
    root = MINI
    out = tmp_path_factory.mktemp("stream_tcn_runs")
    data = [f"data.root={root / 'JIGSAWS'}", f"data.compass_root={root / 'COMPASS'}"]
    _run([*data, *SMALL, f"output_dir={out / 'window'}"])
    _run([*data, *SMALL, "model.net.lookahead=0", f"output_dir={out / 'frame'}"])
    _run(
        [
            *data,
            "task=prediction",
            "features=k14_g_c",
            "task.gestures=recognized",
            "task.recognition.model=recognition_stream",
            "task.recognition.overrides=[]",
            f"task.recognition.dir={out / 'window' / 'folds'}",
            f"output_dir={out / 'pred'}",
            "model.net.d_model=16",
            "model.net.enc_layers=1",
            "model.net.dec_layers=1",
            "model.net.ff_dim=32",
        ]
    )
    return {"window": out / "window", "frame": out / "frame", "pred": out / "pred"}


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["eager", "export", "onnx"])
@pytest.mark.parametrize("kind", ["window", "frame"])
def test_replay_matches_the_offline_evaluation(
    runs: dict[str, Path], kind: str, backend: str
) -> None:
    if backend == "onnx":
        pytest.importorskip("onnxruntime")
    pipe = StreamingPipeline.from_run(runs[kind], FOLD, backend=backend)
    assert pipe.stateful and pipe.step == (30 if kind == "window" else 1)
    features, positions = load_trial(runs[kind], FOLD, TRIAL)
    assert len(features) % 30  # the trial ends with a partial window
    results, tail = replay(pipe, features, positions)
    report = agreement(pipe, TRIAL, results, tail, runs[kind])
    assert report["full_window_frames"] == len(features) // 30 * 30
    assert report["full_window_matches"] == report["full_window_frames"]
    assert report["tail_frames"] == len(features) % 30 == report["tail_matches"]


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["eager", "onnx"])
def test_end_to_end_prediction_replay_matches_offline(runs: dict[str, Path], backend: str) -> None:
    """The prediction run observes the stream recognizer's labels (offline: of whole trials);
    the stream fuses both graphs (ring form + prediction) and must give the same futures."""
    if backend == "onnx":
        pytest.importorskip("onnxruntime")
    by_frame = StreamingPipeline.from_run(runs["pred"], FOLD, backend=backend)
    assert by_frame.stateful and by_frame.has_prediction
    assert isinstance(by_frame._run, FrameStepper)  # the default: the causal stages per frame
    by_window = StreamingPipeline(
        by_frame.recognition,
        by_frame.rec_meta,
        by_frame.prediction,
        by_frame.pred_meta,
        backend,
        frames=False,
    )
    by_window.checkpoints = by_frame.checkpoints
    assert isinstance(by_window._run, tcn_ring.RingRunner)  # one fused ring call per window
    features, positions = load_trial(runs["pred"], FOLD, TRIAL)
    for pipe in (by_frame, by_window):
        results, tail = replay(pipe, features, positions)
        report = agreement(pipe, TRIAL, results, tail, runs["pred"])
        assert report["gestures_match"] and report["tail_matches"] == report["tail_frames"]
        pred = report["prediction"]
        assert pred["offline_gestures"] == "recognized" and pred["compared_windows"] >= 2
        assert pred["gesture_windows_match"] == pred["compared_windows"]
        assert pred["max_position_diff_mm"] < 2e-3  # offline positions are rounded to 1 um


@pytest.mark.slow
def test_export_and_cli_of_a_stream_run(runs: dict[str, Path], tmp_path: Path, capsys) -> None:
    pytest.importorskip("onnxruntime")
    from surgact.commands.export import main as export_main
    from surgact.runtime.backends import OnnxRunner

    out = tmp_path / "exported"
    assert export_main(["--run", str(runs["window"]), "--fold", FOLD, "--out", str(out)]) == 0
    report = json.loads((out / "meta.json").read_text())
    assert report["meta"]["recognition"]["stateful"]["step"] == 30
    parity = report["parity"]["recognition"]
    assert set(parity) == {"export", "onnx", "onnx_static"}
    for diffs in parity.values():
        assert any(k.startswith("next_") for k in diffs) and max(diffs.values()) <= 1e-5
    names = [i.name for i in OnnxRunner(out / "recognition.b1.onnx").session.get_inputs()]
    pipe = StreamingPipeline.from_run(runs["window"], FOLD)
    assert names == ["x", *pipe.recognition.state_names] and len(names) == 1 + 12
    assert len(example_windows(pipe.recognition, pipe.in_dim)) == 5
    args = ["--run", str(runs["frame"]), "--fold", FOLD, "--trial", TRIAL, "--backend", "onnx"]
    assert main(args) == 0
    assert "frames of full windows match" in capsys.readouterr().out


@pytest.mark.slow
def test_bench_rows_of_the_stream_model(runs: dict[str, Path]) -> None:
    from surgact.commands import bench

    report = bench.bench_latency(["k14_c"], ["eager"], n_runs=3, model="recognition_stream")
    models = [r["model"] for r in report["rows"]]
    assert models == [
        "stream W=30: rec (contract graph)",
        "stream W=30: rec (ring form)",
        "stream W=30: rec+pred (fused, ring)",
        "stream W=30: API window+pred",
        "stream W=30: API push within a window (frames)",
        "stream W=30: API window+pred, one call per window",
        "stream W=1: rec (contract graph)",
        "stream W=1: rec (ring form)",
        "stream W=1: API push, 1 frame",
        "stream W=1: API window+pred",
    ]
    for row in report["rows"]:
        assert_latency_row(row)
    trained = bench.bench_latency([], ["eager"], n_runs=3, run=str(runs["frame"]), fold=FOLD)
    assert [r["model"] for r in trained["rows"]][-1] == "stream W=1: API window"
    assert "stream W=1: API push" in bench.table(trained)


@pytest.mark.slow
def test_the_fused_ring_graph_exports_the_batch_1_forms(monkeypatch) -> None:
    """The ring form's gathered past is ``[far layers, W, (k-1) C]``: its first axis is not the
    batch, and the fused call must still get the prediction graph's batch-1 form."""
    pytest.importorskip("onnxruntime")
    from surgact.commands import bench
    from surgact.models.prediction import GesturePredictor
    from surgact.runtime import backends as export
    from surgact.runtime.export_forms import PredictionForm
    from surgact.runtime.graphs import PredictionGraph, StatefulPipelineGraph

    built: list[torch.nn.Module] = []
    real = export.export_form

    def spy(graph, *args, **kwargs):
        built.append(real(graph, *args, **kwargs))
        return built[-1]

    monkeypatch.setattr(export, "export_form", spy)
    form = tcn_ring.TCNRingForm(net(30), 30).eval()
    torch.manual_seed(0)
    predictor = GesturePredictor(16, 10, **bench._model_kwargs("prediction", GesturePredictor))
    prediction = PredictionGraph(predictor.eval(), torch.zeros(6), torch.ones(6), True, obs=10)
    fused = StatefulPipelineGraph(form, prediction, 3).eval()
    x = frames(30)[None]
    runner = tcn_ring.RingRunner(
        fused, "onnx", (x, np.ascontiguousarray(x[:, ::3]), np.zeros((1, 6), np.float32))
    )
    assert runner.past.shape[0] == 2 and len(built) == 1
    assert isinstance(built[0].prediction, PredictionForm)
