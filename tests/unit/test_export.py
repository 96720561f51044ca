"""Exported models (torch.export, AOTInductor, ONNX Runtime) equal eager within 1e-5; the bench
functions run."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from factories import net_kwargs
from sklearn.preprocessing import StandardScaler

from surgact.commands import bench
from surgact.data import windows
from surgact.data.datamodule import prepare_trials
from surgact.data.jigsaws import JigsawsSource
from surgact.models.prediction import GesturePredictor
from surgact.models.recognition import GestureRecognizer
from surgact.runtime.backends import (
    bind,
    example_inputs,
    make_runner,
    parity,
)
from surgact.runtime.graphs import PipelineGraph, PredictionGraph, RecognitionGraph

pytest.importorskip("onnxruntime")
# TorchScript is deprecated: no torch.jit deprecation may come out of these paths.
pytestmark = pytest.mark.filterwarnings("error::DeprecationWarning:torch.jit")
TOL = 1e-5
CLASSES = [1, 2, 3, 4, 5, 6, 8, 9, 10, 11]


def graphs(in_dim: int, use_gestures: bool = True, scoring: str = "frame") -> dict:
    torch.manual_seed(0)
    net = GestureRecognizer(
        in_dim,
        10,
        **net_kwargs(
            "recognition", d_model=16, n_layers=2, ff_dim=32, tcn_channels=[16], scoring=scoring
        ),
    )
    rec = RecognitionGraph(net).eval()
    net = GesturePredictor(
        in_dim,
        10,
        use_gestures=use_gestures,
        **net_kwargs("prediction", d_model=16, enc_layers=1, dec_layers=1, ff_dim=32),
    )
    pred = PredictionGraph(net, torch.rand(6), torch.rand(6) + 0.5, True).eval()
    return {"recognition": rec, "prediction": pred, "pipeline": PipelineGraph(rec, pred, 3)}


def assert_parity(graph: torch.nn.Module, inputs: tuple) -> None:
    for backend, diffs in parity(graph, inputs).items():
        assert max(diffs.values()) <= TOL, (backend, diffs)


@pytest.mark.slow
def test_parity_random_inputs() -> None:
    for graph in graphs(14).values():  # batch 3: the exported batch axis is dynamic
        assert_parity(graph, example_inputs(graph, 14, batch=3, seed=1))


@pytest.mark.slow
def test_parity_variants() -> None:
    """Window scoring, and a prediction model without observed gestures (pruned input)."""
    assert_parity(
        graphs(19, scoring="window")["recognition"], example_inputs(graphs(19)["recognition"], 19)
    )
    pred = graphs(19, use_gestures=False)["prediction"]
    assert_parity(pred, example_inputs(pred, 19, batch=3))


@pytest.mark.slow
def test_parity_real_windows(jigsaws_mini: Path) -> None:
    source = JigsawsSource(
        root=str(jigsaws_mini / "JIGSAWS"), compass_root=str(jigsaws_mini / "COMPASS")
    )
    trials = prepare_trials(source.load({"kinematics", "context"}), ["k14", "c"], CLASSES)
    scaler = StandardScaler().fit(np.concatenate([t.features for t in trials]))
    cut = []
    for t in trials:
        x = scaler.transform(t.features).astype(np.float32)
        cut.append(windows.cut(x, windows.eval_starts(len(x), 30), 30))
    x = np.ascontiguousarray(np.concatenate(cut))
    g = graphs(x.shape[-1])  # the pipeline's outputs include the recognition ones
    positions = np.concatenate([t.positions[:1] for t in trials])
    pos_last = np.resize(positions, (len(x), 6)).astype(np.float32)
    x_obs = np.ascontiguousarray(x[:, ::3])
    assert_parity(g["pipeline"], (x, x_obs, pos_last))
    for i in (0, len(x) // 2):  # batch 1: the static export is the batch-1 graph forms
        assert_parity(g["pipeline"], (x[i : i + 1], x_obs[i : i + 1], pos_last[i : i + 1]))


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["export", "onnx", "aoti"])
def test_bound_runner_reads_buffers_in_place(backend: str) -> None:
    if backend == "aoti" and shutil.which(os.environ.get("CXX", "g++")) is None:
        pytest.skip("aoti needs a C++ compiler (g++ or $CXX)")
    graph = graphs(14)["pipeline"]
    buffers = tuple(np.zeros_like(a) for a in example_inputs(graph, 14))
    run = bind(graph, backend, buffers)
    reference = make_runner(graph, "eager", buffers)
    for seed in range(3):
        for buf, new in zip(buffers, example_inputs(graph, 14, seed=seed), strict=True):
            buf[...] = new
        got, want = run(), reference(*buffers)
        for a, b in zip(got, want, strict=True):
            np.testing.assert_allclose(a, b, atol=TOL)


@pytest.mark.parametrize("backend", ["eager", "onnx"])
def test_bound_runner_writes_into_given_outputs(backend: str) -> None:
    """``bind(..., outputs=...)``: every call writes the graph's outputs into the given arrays
    (here rows of one buffer) and returns them; ONNX refuses a buffer of the wrong shape."""

    class Rows(torch.nn.Module):
        input_names, output_names = ("x",), ("a", "b")

        def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            return x * 2.0, x + 1.0

    x = np.zeros((1, 4), np.float32)
    stacked = np.full((2, 4), -1.0, np.float32)
    rows = (stacked[0:1], stacked[1:2])
    run = bind(Rows(), backend, (x,), outputs=rows)
    for value in (1.0, 3.0):
        x[...] = value
        got = run()
        assert got[0] is rows[0] and got[1] is rows[1]
        np.testing.assert_array_equal(stacked, [[2 * value] * 4, [value + 1] * 4])
    if backend == "onnx":
        with pytest.raises(ValueError, match="output b"):
            bind(Rows(), backend, (x,), outputs=(rows[0], np.zeros((1, 5), np.float32)))


@pytest.mark.slow
def test_bound_runner_keeps_its_buffers_alive() -> None:
    """The ONNX binding reads raw pointers: the runner must hold the buffers it was given."""
    import gc
    import weakref

    from surgact.runtime.backends import OnnxRunner, to_onnx

    graph = graphs(14)["recognition"]
    buffers = example_inputs(graph, 14)
    want = make_runner(graph, "eager", buffers)(*buffers)
    run = OnnxRunner(to_onnx(graph, buffers, dynamic_batch=False)).bound(graph.input_names, buffers)
    alive = weakref.ref(buffers[0])
    del buffers
    gc.collect()
    assert alive() is not None
    np.testing.assert_allclose(run()[0], want[0], atol=TOL)


def test_flush_denormals_sets_and_clears_the_thread_flags() -> None:
    """The streaming runners compute with denormals flushed (they slow trained attention down)
    and leave the thread as it was by default."""
    from surgact.runtime.backends import flush_denormals

    if not torch.set_flush_denormal(False):
        pytest.skip("this CPU cannot flush denormals")
    tiny = torch.tensor([1e-39])  # a float32 denormal
    with flush_denormals():
        assert (tiny * 1.0).item() == 0.0
    assert (tiny * 1.0).item() > 0.0


@pytest.mark.slow
def test_an_onnx_runner_leaves_the_callers_denormals_alone() -> None:
    """ONNX Runtime sets flush-to-zero on the thread that builds an InferenceSession with
    ``session.set_denormal_as_zero`` and leaves it set: the runner must not leave the caller's
    process computing without denormals (a property test of float settings failed on it)."""
    from surgact.runtime.backends import OnnxRunner, to_onnx

    if not torch.set_flush_denormal(False):
        pytest.skip("this CPU cannot flush denormals")
    graph = graphs(14)["recognition"]
    buffers = example_inputs(graph, 14)
    runner = OnnxRunner(to_onnx(graph, buffers, dynamic_batch=False))
    tiny = np.float64(2.2250738585072014e-308)  # the smallest normal double: half is denormal
    assert tiny / 2 > 0
    runner(*buffers, names=graph.input_names)
    runner.bound(graph.input_names, buffers)()
    assert tiny / 2 > 0


@pytest.mark.slow
def test_bench_functions_run(jigsaws_mini: Path, tmp_path: Path) -> None:
    report = bench.bench_latency(["k14"], ["eager", "onnx"], n_runs=3, ladder=True)
    models = {(r["model"], r["backend"]) for r in report["rows"]}
    assert ("both", "onnx") in models and ("stream", "eager") in models
    assert {("both", step[0]) for step in bench.LADDER} <= models
    assert "ms per 1 s window" in bench.table(report) and report["machine"]["cores"]
    data = bench.bench_data(str(jigsaws_mini / "JIGSAWS"), None, ["k14"], repeats=1)
    assert data["trials"] == 4 and len(data["parse_runs_s"]) == len(data["cache_runs_s"]) == 1
    assert (data["parse_s"], data["cache_s"]) == (data["parse_runs_s"][0], data["cache_runs_s"][0])
    train = bench.bench_train(
        [
            "data=jigsaws",
            f"data.root={jigsaws_mini / 'JIGSAWS'}",
            "features=k14",
            "fold=E",
            "trainer.max_epochs=1",
            "model.net.d_model=16",
            "model.net.n_layers=1",
            "model.net.ff_dim=32",
            "model.net.tcn_channels=[16]",
        ]
    )
    assert train["epochs"] == 1 and train["train_windows"] > 0
    rate = train["train_windows"] / train["s_per_epoch_train_only"]
    assert train["windows_per_s"] == pytest.approx(rate)
    assert (
        bench.main(
            [
                "data",
                "--root",
                str(jigsaws_mini / "JIGSAWS"),
                "--repeats",
                "1",
                "--out",
                str(tmp_path / "d.json"),
            ]
        )
        == 0
    )
    assert (tmp_path / "d.json").is_file()


def test_compact_layers_compute_what_the_torch_layers_compute() -> None:
    """Export-form transformer stacks: same outputs (2 decoder layers: the last keeps only the
    ``pred`` tokens the heads read); layers configured otherwise are left untouched."""
    from surgact.runtime.export_layers import CompactDecoder, CompactEncoder, compact

    torch.manual_seed(3)
    net = GesturePredictor(
        14, 10, **net_kwargs("prediction", d_model=16, enc_layers=2, dec_layers=2, ff_dim=32)
    )
    graph = PredictionGraph(net, torch.rand(6), torch.rand(6) + 0.5, True).eval()
    small = compact(graph)
    assert isinstance(small.net.encoder, CompactEncoder)
    assert isinstance(small.net.decoder, CompactDecoder) and small.net.decoder.keep == net.pred
    inputs = [torch.from_numpy(a) for a in example_inputs(graph, 14, batch=2)]
    with torch.no_grad():
        for want, got in zip(graph(*inputs), small(*inputs), strict=True):
            torch.testing.assert_close(got, want, atol=1e-6, rtol=1e-5)
    single = compact(graph, single=True)  # the batch-1 form
    one = [torch.from_numpy(a) for a in example_inputs(graph, 14, batch=1)]
    with torch.no_grad():
        for want, got in zip(graph(*one), single(*one), strict=True):
            torch.testing.assert_close(got, want, atol=1e-6, rtol=1e-5)
        with pytest.raises(ValueError, match="batch"):
            single(*inputs)
    pre_norm = torch.nn.TransformerEncoder(
        torch.nn.TransformerEncoderLayer(16, 2, 32, batch_first=True, norm_first=True),
        1,
        enable_nested_tensor=False,
    )
    holder = torch.nn.Sequential(pre_norm)
    assert isinstance(compact(holder)[0], torch.nn.TransformerEncoder)


def _form_variants() -> dict[str, torch.nn.Module]:
    torch.manual_seed(5)
    deep = GesturePredictor(
        14, 10, **net_kwargs("prediction", d_model=16, enc_layers=2, dec_layers=3, ff_dim=32)
    )
    small = dict(d_model=16, enc_layers=1, dec_layers=2, ff_dim=32, persistence_init=0.0)
    plain = GesturePredictor(14, 10, **net_kwargs("prediction", **small))
    return {
        **graphs(14),
        "window scoring": graphs(14, scoring="window")["recognition"],
        "no gestures": graphs(14, use_gestures=False)["prediction"],
        "deep": PredictionGraph(deep, torch.rand(6), torch.rand(6) + 0.5, True).eval(),
        "no skip, absolute": PredictionGraph(
            plain, torch.rand(6), torch.rand(6) + 0.5, False
        ).eval(),
    }


@pytest.mark.slow
@pytest.mark.parametrize("name", list(_form_variants()))
def test_batch1_forms_compute_what_the_graphs_compute(name: str) -> None:
    """The batch-1 graph forms (weights folded, rows throughout) equal the graphs, eager and
    as the static ONNX export; a batch of several is refused."""
    from surgact.runtime.export_forms import PredictionForm, RecognitionForm, export_form

    graph = _form_variants()[name]
    form = export_form(graph, single=True)
    parts = [form.recognition, form.prediction] if isinstance(graph, PipelineGraph) else [form]
    assert all(isinstance(p, (RecognitionForm, PredictionForm)) for p in parts)
    conv1d = export_form(graph, single=True, conv2d=False)  # the benchmark ladder's step
    for seed in range(3):
        inputs = example_inputs(graph, 14, seed=seed)
        with torch.no_grad():
            want = graph(*(torch.from_numpy(a) for a in inputs))
            for candidate in (form, conv1d):
                got = candidate(*(torch.from_numpy(a) for a in inputs))
                for a, b in zip(got, want, strict=True):
                    torch.testing.assert_close(a, b, atol=TOL, rtol=0)
        diffs = parity(graph, inputs, backends=["onnx_static"])["onnx_static"]
        assert max(diffs.values()) <= TOL, diffs
    with pytest.raises(ValueError, match="batch of 2"), torch.no_grad():
        form(*(torch.from_numpy(a) for a in example_inputs(graph, 14, batch=2)))


@pytest.mark.slow
def test_unsupported_graphs_keep_the_layer_forms() -> None:
    """A strided TCN (its output is interpolated back to frame rate) has no batch-1 form: the
    export keeps the graph with its layers in export form, and stays exact."""
    from surgact.runtime.export_forms import export_form
    from surgact.runtime.export_layers import CompactEncoder

    torch.manual_seed(0)
    net = GestureRecognizer(
        14,
        10,
        **net_kwargs(
            "recognition", d_model=16, n_layers=1, ff_dim=32, tcn_channels=[16], pool_stride=2
        ),
    )
    graph = RecognitionGraph(net).eval()
    form = export_form(graph, single=True)
    assert isinstance(form, RecognitionGraph) and isinstance(form.net.encoder, CompactEncoder)
    assert_parity(graph, example_inputs(graph, 14))


@pytest.mark.slow
def test_aoti_runner_takes_any_batch() -> None:
    """The AOTInductor runner of :func:`make_runner` is compiled with a symbolic batch axis."""
    if shutil.which(os.environ.get("CXX", "g++")) is None:
        pytest.skip("aoti needs a C++ compiler (g++ or $CXX)")
    graph = graphs(14)["recognition"]
    assert_parity(graph, example_inputs(graph, 14, batch=3, seed=2))  # default backends
    for batch in (1, 5):
        diffs = parity(graph, example_inputs(graph, 14, batch=batch, seed=batch), ["aoti"])
        assert max(diffs["aoti"].values()) <= TOL, diffs


@pytest.mark.slow
@pytest.mark.parametrize("layers", [1, 2])
def test_error_form_computes_what_the_error_graph_computes(layers: int) -> None:
    """The online error detector's batch-1 form (gesture table, sequence-first GRU) equals its
    graph, eager and as the static ONNX export, frames without a gesture head included; a
    batch of several is refused."""
    from surgact.models.error_detection import OnlineErrorNet
    from surgact.runtime.backends import OnnxRunner, to_onnx
    from surgact.runtime.export_forms import ErrorForm, export_form
    from surgact.runtime.graphs import ErrorGraph

    torch.manual_seed(layers)
    graph = ErrorGraph(OnlineErrorNet(14, 9, 16, layers, 0.2)).eval()
    form = export_form(graph, single=True)
    assert isinstance(form, ErrorForm)
    for seed in range(3):
        x, gesture, elapsed = graph.example_window(14, seed=seed)
        gesture[0, :5] = -1  # no head
        h = np.random.default_rng(seed).standard_normal((layers, 1, 16), dtype=np.float32)
        inputs = (x, gesture, elapsed, h)
        with torch.no_grad():
            want = graph(*(torch.from_numpy(a) for a in inputs))
            got = form(*(torch.from_numpy(a) for a in inputs))
        for a, b in zip(got, want, strict=True):
            torch.testing.assert_close(a, b, atol=TOL, rtol=0)
        # as the stream's state runner exports it (batch 1 whatever the state's first axis)
        onnx = OnnxRunner(to_onnx(graph, inputs, dynamic_batch=False, single=True))
        for a, b in zip(onnx(*inputs, names=graph.input_names), want, strict=True):
            np.testing.assert_allclose(a, b.numpy(), atol=TOL, rtol=0)
    x, gesture, elapsed = graph.example_window(14)
    twice = [np.concatenate([a, a]) for a in (x, gesture, elapsed)]
    with pytest.raises(ValueError, match="batch of 2"), torch.no_grad():
        form(*(torch.from_numpy(a) for a in twice), torch.zeros(layers, 2, 16))
