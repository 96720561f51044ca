"""The streaming recognizer: window-by-window parity with offline, causality, data, training."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from factories import compose_cfg, make_dataset, member_kwargs

from surgact.data.sequences import IGNORE, SequenceDataModule
from surgact.errors import ConfigError
from surgact.experiment.loop import run
from surgact.models.stream_graph import stream_trial
from surgact.models.stream_network import StreamRecognizer

CATEGORICAL = [[3, [0.0, 1.0, 2.0]], [4, [0.0, 2.0]]]


def make_net(backbone: str, lookahead: int, **kw) -> StreamRecognizer:
    torch.manual_seed(0)
    net = StreamRecognizer(
        6,
        4,
        categorical=CATEGORICAL,
        **member_kwargs(
            "recognition_stream",
            backbone=backbone,
            channels=8,
            n_layers=4,
            n_stages=2,
            gru_hidden=8,
            lookahead=lookahead,
            refine_hidden=8,
            **kw,
        ),
    )
    return net.eval()


def features(n_frames: int, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n_frames, 6, generator=g)
    x[:, 3] = torch.randint(0, 3, (n_frames,), generator=g).float()
    x[:, 4] = 2.0 * torch.randint(0, 2, (n_frames,), generator=g).float()
    return x


@pytest.mark.parametrize("backbone", ["tcn", "gru"])
@pytest.mark.parametrize("lookahead", [30, 0])
@pytest.mark.parametrize("relative", [(), (0, 2)])
def test_streaming_windows_reproduce_the_offline_logits(backbone, lookahead, relative):
    net = make_net(backbone, lookahead, relative_columns=relative)
    x = features(97)  # 3 full windows + a 7-frame remainder
    with torch.no_grad():
        offline = net(x[None])[-1][0]
        streamed = stream_trial(net.streaming_graph(), x)
    assert streamed.shape == offline.shape == (97, 4)
    torch.testing.assert_close(streamed, offline, atol=1e-5, rtol=1e-5)


def test_lookahead_zero_pushes_one_frame_at_a_time():
    net = make_net("tcn", 0)
    graph = net.streaming_graph()
    assert graph.window == 1
    x = features(40)
    state = graph.initial_state()
    assert len(state) == len(graph.state_names())
    assert all(s.shape[0] == 1 and not s.any() for s in state)
    with torch.no_grad():
        offline = net(x[None])[-1][0]
        pushed = []
        for t in range(40):
            logits, *state = graph(x[None, t : t + 1], *state)
            pushed.append(logits[0])
    torch.testing.assert_close(torch.cat(pushed), offline, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("lookahead", [30, 0])
def test_a_label_sees_no_frame_after_its_window_ends(lookahead):
    net = make_net("tcn", lookahead)
    x = features(90)
    changed = x.clone()
    changed[45:, :3] += 5.0  # frames 45.. change
    with torch.no_grad():
        a, b = net(x[None])[-1][0], net(changed[None])[-1][0]
    unaffected = 30 if lookahead else 45  # window 30..59 contains frame 45
    torch.testing.assert_close(a[:unaffected], b[:unaffected])
    assert not torch.allclose(a[unaffected:], b[unaffected:])


def test_relative_columns_subtract_the_first_frame():
    net = make_net("tcn", 30, relative_columns=(0, 2))
    x = features(50)
    moved = x.clone()
    moved[:, [0, 2]] += 3.0  # the same motion from another starting point
    with torch.no_grad():
        torch.testing.assert_close(net(x[None])[-1], net(moved[None])[-1], atol=1e-5, rtol=0)
    assert net.state_names()[:2] == ["origin", "started"]


def test_categorical_columns_are_one_hot():
    net = make_net("tcn", 30)
    x = features(5)
    encoded = net.inputs(x[None])[0]
    assert encoded.shape == (5, 4 + 3 + 2)  # numeric columns 0, 1, 2, 5, then the one-hots
    torch.testing.assert_close(encoded[:, :4], x[:, [0, 1, 2, 5]])
    np.testing.assert_array_equal(encoded[:, 4:7].argmax(1).numpy(), x[:, 3].long().numpy())
    np.testing.assert_array_equal(encoded[:, 7:9].argmax(1).numpy(), (x[:, 4] / 2).long().numpy())
    assert torch.all(encoded[:, 4:].sum(1) == 2)


def test_bad_settings_are_refused():
    with pytest.raises(ConfigError, match="backbone"):
        StreamRecognizer(6, 4, **member_kwargs("recognition_stream", backbone="lstm"))
    with pytest.raises(ConfigError, match="categorical"):
        StreamRecognizer(6, 4, categorical=[[9, [0, 1]]], **member_kwargs("recognition_stream"))


@pytest.mark.slow
def test_streaming_graph_exports_to_onnx_with_its_state():
    pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    net = make_net("tcn", 30)
    graph = net.streaming_graph().eval()
    state = graph.initial_state()
    x = features(60)
    names = ["features", *graph.state_names()]
    buffer = io.BytesIO()
    torch.onnx.export(
        graph,
        (x[None, :30], *state),
        buffer,
        input_names=names,
        output_names=["logits", *[f"new_{n}" for n in graph.state_names()]],
        opset_version=17,
        dynamo=False,
    )
    session = ort.InferenceSession(buffer.getvalue(), providers=["CPUExecutionProvider"])
    feeds = [s.numpy() for s in state]
    outs = []
    for start in (0, 30):  # two consecutive windows: the state is carried
        inputs = [x[None, start : start + 30].numpy(), *feeds]
        result = session.run(None, dict(zip(names, inputs, strict=True)))
        outs.append(result[0][0])
        feeds = result[1:]
    with torch.no_grad():
        offline = net(x[None])[-1][0].numpy()
    np.testing.assert_allclose(np.concatenate(outs), offline, atol=1e-5, rtol=1e-5)


def test_sequence_datamodule_keeps_codes_unscaled_and_trials_whole():
    trials = make_dataset("BCD", trials_per_user=3, n_frames=150)
    dm = SequenceDataModule(trials, ["k14", "c"], [1, 2], "B", chunk=60, chunks_per_trial=2)
    dm.setup("fit")
    hold = [0, 2, 3, 4]
    assert dm.categorical == [[14, hold], [15, hold], [16, hold], [17, hold], [18, [0, 1, 2]]]
    raw = trials[0].context[trials[0].labeled_mask()]
    np.testing.assert_array_equal(dm.test_sequences[0].features[:, 14:], raw)
    assert len(dm.train_set) == 2 * len(dm.fold.train)
    x, y = next(iter(dm.train_dataloader()))
    assert x.shape[1] == 60 and y.shape[1] == 60
    assert {t.name for t in dm.test_sequences} == set(dm.fold.test)
    assert all(len(t.features) == 150 for t in dm.val_trials)
    assert dm.position_columns == [0, 1, 2, 7, 8, 9]
    codes_scaled = SequenceDataModule(trials, ["c", "k14"], [1, 2], "B", onehot_context=False)
    codes_scaled.setup("fit")
    assert codes_scaled.categorical == []
    assert codes_scaled.position_columns == [5, 6, 7, 12, 13, 14]
    with pytest.raises(ConfigError, match="chunk"):
        SequenceDataModule(trials, ["k14"], [1, 2], "B", chunk=10)


def test_padding_is_ignored():
    from surgact.data.sequences import pad_batch

    x, y = pad_batch(
        [
            (torch.ones(3, 2), torch.zeros(3, dtype=torch.long)),
            (torch.ones(5, 2), torch.ones(5, dtype=torch.long)),
        ]
    )
    assert x.shape == (2, 5, 2) and (y[0, 3:] == IGNORE).all() and not x[0, 3:].any()


@pytest.mark.slow
def test_short_training_run_learns(tmp_path):
    overrides = [
        "model=recognition_stream",
        "fold=B",
        "trainer.max_epochs=8",
        "features=k14_c",
        "data.users=BCDE",
        "data.trials_per_user=[3,3]",
        "data.mean_duration_s=40",
        "latency_windows=3",
        "figures=false",
        "model.net.channels=16",
        "model.net.n_layers=6",
        "model.decoder=hmm",
        "model.optimizer.lr=0.005",
        "model.decoder_params=null",
        "task.datamodule.val=trial",
        "task.datamodule.chunk=600",
        "task.datamodule.batch_size=2",
        "task.datamodule.chunks_per_trial=2",
        f"output_dir={tmp_path}",
    ]
    cfg = compose_cfg(*overrides)
    results = run(cfg)
    fold = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    targets = np.concatenate([np.array(p["target"]) for p in fold["predictions"].values()])
    preds = np.concatenate([np.array(p["pred"]) for p in fold["predictions"].values()])
    assert len(preds) == len(targets)
    majority = np.bincount(targets).max() / len(targets) * 100
    acc = results["per_fold"]["B"]["acc"]
    assert acc > majority + 15, f"accuracy {acc:.1f} vs majority class {majority:.1f}"
    # timed (latency_windows) and summarized
    assert results["summary"]["ms_per_window"]["mean"] == results["per_fold"]["B"]["ms_per_window"]
    # the decoder was chosen on validation trials: every candidate scored, raw and decoded kept
    assert fold["decoder"]["chosen"]["kind"] == "hmm" and len(fold["decoder"]["validation"]) == 8
    for key in ("decoded_acc", "decoded_edit", "decoded_f1@10", "decoder_lag_ms"):
        assert key in results["per_fold"]["B"]


@pytest.mark.slow
def test_without_validation_the_last_epoch_and_a_fixed_decoder_are_kept(tmp_path):
    base = [
        "model=recognition_stream",
        "fold=B",
        "trainer.max_epochs=3",
        "features=k14",
        "data.users=BCD",
        "data.trials_per_user=[2,2]",
        "data.mean_duration_s=30",
        "latency_windows=0",
        "figures=false",
        "model.net.channels=8",
        "model.net.n_layers=3",
        "task.datamodule.chunk=300",
        "task.datamodule.val=none",
    ]

    def compose_run(out: Path, *extra: str):
        return run(compose_cfg(*base, *extra, f"output_dir={out}"))

    decoder = ["model.decoder=hysteresis", "model.decoder_params={k: 10, lag: 9}"]
    results = compose_run(tmp_path / "fixed", *decoder)
    fold = json.loads((tmp_path / "fixed" / "folds" / "fold_B.json").read_text())
    assert fold["fold"]["val"] == [] and len(fold["fold"]["train"]) == 4  # every C, D trial
    choice = fold["model_selection"]
    assert (choice["epochs_run"], choice["selected"]) == (3, "last")
    assert choice["checkpoint"].endswith("fold_B/checkpoints/best.ckpt")  # reusable
    assert fold["decoder"]["chosen"] == {
        "kind": "hysteresis",
        "params": {"k": 10, "lag": 9},
        "lag_ms": pytest.approx(300.0),
    }
    assert results["per_fold"]["B"]["decoder_lag_ms"] == pytest.approx(300.0)
    with pytest.raises(ConfigError, match="decoder_params"):  # a choice needs validation
        compose_run(tmp_path / "auto", "model.decoder=auto", "model.decoder_params=null")
    with pytest.raises(ConfigError, match="takes \\['k', 'lag'\\]"):
        compose_run(tmp_path / "bad", "+model.decoder_params.width=3")
