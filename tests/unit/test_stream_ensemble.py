"""The causal recognizer's seed ensemble (``model.net.n_models`` of ``model=recognition_stream``):
one member is the plain recognizer; the prediction is the log of the members' mean probability;
its one streaming graph (every member on its own slice of the state) equals the offline forward
window by window and frame by frame, eager and exported to ONNX; a trained ensemble's run folder
exports, streams and reloads."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from factories import compose_cfg, member_kwargs, module_kwargs, net_kwargs

from surgact.errors import DataError
from surgact.experiment.checkpoints import load_module
from surgact.models.recognition_stream import StreamRecognitionModule
from surgact.models.stream_graph import stream_trial
from surgact.models.stream_network import StreamEnsemble, StreamRecognizer, plain_recognizer
from surgact.runtime import tcn_ring
from surgact.runtime.frame_stepper import FrameStepper
from surgact.runtime.graphs import StatefulRecognitionGraph
from surgact.runtime.pipeline import StreamingPipeline
from surgact.runtime.state import StateRunner

# TorchScript is deprecated: no torch.jit deprecation may come out of these paths.
pytestmark = pytest.mark.filterwarnings("error::DeprecationWarning:torch.jit")
D, C = 6, 4
CATEGORICAL = [[3, [0.0, 1.0, 2.0]], [4, [0.0, 2.0]]]
SMALL = dict(channels=8, n_layers=4, n_stages=2, gru_hidden=8, refine_hidden=8)


def ensemble(n_models: int, lookahead: int = 30, seed: int = 0, **kw) -> StreamEnsemble:
    torch.manual_seed(seed)
    settings = net_kwargs(
        "recognition_stream", n_models=n_models, lookahead=lookahead, **{**SMALL, **kw}
    )
    return StreamEnsemble(D, C, categorical=CATEGORICAL, **settings).eval()


def recognizer(lookahead: int = 30, seed: int = 0, **kw) -> StreamRecognizer:
    torch.manual_seed(seed)
    settings = member_kwargs("recognition_stream", lookahead=lookahead, **{**SMALL, **kw})
    return StreamRecognizer(D, C, categorical=CATEGORICAL, **settings).eval()


def features(n_frames: int, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n_frames, D, generator=g)
    x[:, 3] = torch.randint(0, 3, (n_frames,), generator=g).float()
    x[:, 4] = 2.0 * torch.randint(0, 2, (n_frames,), generator=g).float()
    return x


@pytest.mark.parametrize("lookahead", [30, 0])
def test_one_member_is_the_plain_recognizer(lookahead: int) -> None:
    """Built from the same seed, a one-member ensemble holds the plain recognizer's weights and
    gives its logits, state and state names exactly; the runtime sees the member (ring form)."""
    plain, one = recognizer(lookahead), ensemble(1, lookahead)
    assert {f"members.0.{k}": v for k, v in plain.state_dict().items()}.keys() == set(
        one.state_dict()
    )
    for name, value in plain.state_dict().items():
        assert torch.equal(one.state_dict()[f"members.0.{name}"], value), name
    x = features(97 if lookahead else 41)
    with torch.no_grad():
        assert torch.equal(one.predict(x[None]), plain(x[None])[-1])
        assert all(map(torch.equal, one(x[None])[0], plain(x[None])))
        assert torch.equal(
            stream_trial(one.streaming_graph(), x), stream_trial(plain.streaming_graph(), x)
        )
    assert one.state_names() == plain.state_names()
    assert plain_recognizer(one) is one.members[0]
    graph = StatefulRecognitionGraph(one, 30)
    assert graph.net is one.members[0] and tcn_ring.TCNRingForm.supports(graph.net)
    assert graph.window == (lookahead or 1)


def test_the_prediction_is_the_log_of_the_members_mean_probability() -> None:
    net = ensemble(3)
    x = features(64)[None]
    with torch.no_grad():
        stages = net(x)
        members = [m(x) for m in net.members]
        mean = torch.stack([F.softmax(m[-1], dim=-1) for m in members]).mean(0)
        predicted = net.predict(x)
    assert len(stages) == 3 and all(
        all(map(torch.equal, got, want)) for got, want in zip(stages, members, strict=True)
    )
    assert not torch.allclose(members[0][-1], members[1][-1])  # independent members
    torch.testing.assert_close(predicted, torch.log(mean), atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(predicted.exp().sum(-1), torch.ones(1, 64))


def test_every_member_gets_its_own_loss_and_the_module_predicts_the_ensemble() -> None:
    torch.manual_seed(0)
    module = StreamRecognitionModule(
        D, C, **module_kwargs("recognition_stream", net=dict(SMALL, n_models=2))
    ).eval()
    x, y = features(50)[None], torch.randint(0, C, (1, 50))
    y[0, -5:] = -100  # padding
    with torch.no_grad():
        outputs = module.net(x)
        each = [super(StreamRecognitionModule, module)._loss(o, y) for o in outputs]
        torch.testing.assert_close(module._loss(outputs, y), (each[0] + each[1]) / 2)
        assert torch.equal(module(x), module.net.predict(x))
        assert torch.equal(module.frame_predictions(x), module.net.predict(x).argmax(-1))
    assert module.hparams.net["n_models"] == 2
    assert module.hparams.net["_target_"].endswith("StreamEnsemble")


def test_a_checkpoint_naming_the_networks_old_module_is_refused_in_one_line(
    tmp_path: Path,
) -> None:
    """The recognizer moved to ``surgact.models.stream_network``: a checkpoint whose
    ``hyper_parameters.net`` names the old place is refused, naming the file and today's names."""
    module = StreamRecognitionModule(D, C, **module_kwargs("recognition_stream", net=SMALL))
    hparams = dict(module.hparams)
    hparams["net"] = {
        **hparams["net"],
        "_target_": "surgact.models.recognition_stream.StreamEnsemble",
    }
    path = tmp_path / "old.ckpt"
    torch.save({"hyper_parameters": hparams, "state_dict": module.state_dict()}, path)
    with pytest.raises(DataError) as refused:
        load_module(StreamRecognitionModule, path)
    message = str(refused.value)
    assert "\n" not in message and message.startswith(str(path))
    assert "'surgact.models.recognition_stream.StreamEnsemble' is no surgact network" in message
    assert "surgact.models.stream_network.StreamEnsemble" in message


@pytest.mark.parametrize("backbone", ["tcn", "gru"])
@pytest.mark.parametrize("lookahead", [30, 0])
@pytest.mark.parametrize("relative", [(), (0, 2)])
def test_the_streamed_ensemble_equals_its_offline_forward(backbone, lookahead, relative) -> None:
    """Window by window (then the 7-frame remainder), or frame by frame with ``lookahead=0``."""
    net = ensemble(3, lookahead, backbone=backbone, relative_columns=relative)
    graph = net.streaming_graph()
    assert graph.window == (lookahead or 1)
    member_names = net.members[0].state_names()
    assert net.state_names() == [f"m{i}_{n}" for i in range(3) for n in member_names]
    assert len(net.initial_state()) == 3 * len(member_names)
    n = 97 if lookahead else 41  # 3 full windows + a 7-frame remainder | 41 single frames
    x = features(n)
    with torch.no_grad():
        offline = net.predict(x[None])[0]
        streamed = stream_trial(graph, x)
    assert streamed.shape == offline.shape == (n, C)
    assert (streamed - offline).abs().max() <= 1e-5


def onnx_stream(graph: StatefulRecognitionGraph, x: np.ndarray) -> np.ndarray:
    """Logits ``[T, C]`` of a trial through the graph exported to ONNX (dynamic window length:
    full windows, then the remainder), the state carried from call to call."""
    from surgact.runtime.backends import OnnxRunner, to_onnx
    from surgact.runtime.state import initial_state

    state = initial_state(graph)
    runner = OnnxRunner(to_onnx(graph, (x[None, : graph.window], *state)))
    out = []
    for start in range(0, len(x), graph.window):
        logits, _, *state = runner(
            x[None, start : start + graph.window], *state, names=graph.input_names
        )
        out.append(logits[0])
    return np.concatenate(out)


@pytest.mark.slow
@pytest.mark.parametrize("lookahead", [30, 0])
def test_the_exported_ensemble_graph_equals_the_offline_forward(lookahead: int) -> None:
    pytest.importorskip("onnxruntime")
    net = ensemble(2, lookahead)
    graph = StatefulRecognitionGraph(net, 30).eval()
    assert graph.input_names == ("x", *net.state_names())
    x = features(97 if lookahead else 45)
    with torch.no_grad():
        offline = net.predict(x[None])[0].numpy()
    got = onnx_stream(graph, x.numpy())
    assert np.abs(got - offline).max() <= 1e-5


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["eager", "onnx"])
@pytest.mark.parametrize("lookahead", [30, 0])
def test_the_runtime_streams_an_ensemble_through_the_contract_graph(
    backend: str, lookahead: int
) -> None:
    """No ring form for several members: the pipeline runs the contract graph (one call per
    window or per frame), with the offline labels, the tail included."""
    if backend == "onnx":
        pytest.importorskip("onnxruntime")
    net = ensemble(2, lookahead)
    assert not tcn_ring.TCNRingForm.supports(net) and not FrameStepper.supports(net)
    meta = {
        "features": ["toy"],
        "classes": list(range(1, C + 1)),
        "window": 30,
        "scaler_mean": [0.0] * D,
        "scaler_scale": [1.0] * D,
        "held_out": "B",
    }
    pipe = StreamingPipeline(StatefulRecognitionGraph(net, 30), meta, backend=backend)
    assert type(pipe._run) is StateRunner
    assert pipe.describe()["recognition"]["stateful"]["state"] == net.state_names()
    for n in (97, 60):
        x = features(n, seed=n).numpy()
        with torch.inference_mode():
            want = net.predict(torch.from_numpy(x)[None])[0].argmax(-1).numpy()
        pipe.reset()
        results = [r for f in x if (r := pipe.push(f)) is not None]
        tail = pipe.flush()
        got = np.concatenate([r.gestures for r in results] + ([tail.gestures] if tail else []))
        np.testing.assert_array_equal(got, want)


@pytest.mark.slow
def test_bench_times_an_ensemble_of_the_config_with_overrides() -> None:
    from surgact.commands import bench
    from surgact.errors import ConfigError

    report = bench.bench_latency(
        ["k14"],
        ["eager"],
        n_runs=3,
        model="recognition_stream",
        overrides=["model.net.n_models=2", "model.net.channels=8", "model.net.n_layers=3"],
    )
    models = [r["model"] for r in report["rows"]]
    assert (
        "stream W=30: rec (contract graph)" in models and "stream W=1: API push, 1 frame" in models
    )
    assert not any("ring" in m or "(frames)" in m for m in models)  # no faster form of 2 members
    with pytest.raises(ConfigError, match="recognition_stream only"):
        bench.bench_latency(["k14"], ["eager"], n_runs=3, overrides=["model.net.n_models=2"])


# ----- a trained ensemble's run folder ---------------------------------------------------------
FOLD = "B"
RUN = [
    "model=recognition_stream",
    "model.net.n_models=2",
    "model.net.channels=8",
    "model.net.n_layers=3",
    "fold=B",
    "trainer.max_epochs=2",
    "trainer.enable_progress_bar=false",
    "~logger",
    "features=k14_c",
    "data.users=BCD",
    "data.trials_per_user=[2,2]",
    "data.mean_duration_s=30",
    "latency_windows=0",
    "figures=false",
    "task.datamodule.val=trial",
    "task.datamodule.chunk=300",
    "task.datamodule.batch_size=2",
]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from surgact.experiment.loop import run

    out = tmp_path_factory.mktemp("ensemble_run")
    run(compose_cfg(*RUN, f"output_dir={out}"))
    return out


@pytest.mark.slow
def test_a_trained_ensemble_reloads_exports_and_streams(
    run_dir: Path, tmp_path: Path, capsys
) -> None:
    pytest.importorskip("onnxruntime")
    from surgact.commands.export import main as export_main
    from surgact.commands.stream import main as stream_main
    from surgact.runtime.backends import OnnxRunner
    from surgact.runtime.run_folder import fold_checkpoint, load_recognition

    graph, meta = load_recognition(fold_checkpoint(run_dir, FOLD))  # from hyper_parameters.net
    net = graph.step.net
    assert isinstance(net, StreamEnsemble) and len(net.members) == 2 and graph.net is net
    fold = json.loads((run_dir / "folds" / f"fold_{FOLD}.json").read_text())
    trial, offline = next(iter(fold["predictions"].items()))
    assert len(offline["pred"]) > 30

    out = tmp_path / "exported"
    assert export_main(["--run", str(run_dir), "--fold", FOLD, "--out", str(out)]) == 0
    report = json.loads((out / "meta.json").read_text())
    assert report["meta"]["recognition"]["stateful"]["state"] == net.state_names()
    for diffs in report["parity"]["recognition"].values():
        assert any(k.startswith("next_m1_") for k in diffs) and max(diffs.values()) <= 1e-5
    names = [i.name for i in OnnxRunner(out / "recognition.b1.onnx").session.get_inputs()]
    assert names == ["x", *net.state_names()]  # one graph for both members

    for backend in ("eager", "onnx"):
        args = ["--run", str(run_dir), "--fold", FOLD, "--trial", trial, "--backend", backend]
        assert stream_main([*args, "--out", str(tmp_path / f"stream_{backend}.json")]) == 0
        assert "frames of full windows match" in capsys.readouterr().out
        agreement = json.loads((tmp_path / f"stream_{backend}.json").read_text())["agreement"]
        assert agreement["full_window_matches"] == agreement["full_window_frames"] > 0
        assert agreement["tail_matches"] == agreement["tail_frames"]
