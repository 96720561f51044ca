"""model=context_stream: the streaming recognizer with one output block per COMPASS state
variable; streaming parity, its data, its loss weights, a short task=context run."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from factories import assert_latency_row, compose_cfg, module_kwargs

from surgact.data.compass import context_indices
from surgact.data.sequences import IGNORE, ContextSequenceDataModule, pad_batch
from surgact.data.synthetic import SyntheticSource
from surgact.errors import ConfigError
from surgact.experiment.checkpoints import load_context_checkpoint
from surgact.experiment.loop import run
from surgact.models.context_stream import ContextStreamModule, balanced_weights
from surgact.models.stream_graph import stream_trial

STATES = [4, 4, 4, 4, 3]
SMALL = [
    "data.users=BCDE",
    "data.trials_per_user=[3,3]",
    "data.mean_duration_s=40",
    "figures=false",
]


def make_module(lookahead: int, backbone: str = "tcn") -> ContextStreamModule:
    torch.manual_seed(0)
    small = dict(
        backbone=backbone,
        channels=8,
        n_layers=4,
        gru_hidden=8,
        lookahead=lookahead,
        refine_hidden=8,
    )
    module = ContextStreamModule(6, STATES, **module_kwargs("context_stream", net=small))
    return module.eval()


@pytest.mark.parametrize("backbone", ["tcn", "gru"])
@pytest.mark.parametrize("lookahead", [30, 0])
def test_streaming_windows_reproduce_the_offline_states(lookahead, backbone) -> None:
    module = make_module(lookahead, backbone)
    x = torch.randn(97, 6, generator=torch.Generator().manual_seed(1))  # 3 windows + 7 frames
    with torch.no_grad():
        offline = module(x[None])[0]
        streamed = stream_trial(module.net.streaming_graph(), x)
        states = module.frame_predictions(x[None])[0]
    assert offline.shape == streamed.shape == (97, sum(STATES))
    torch.testing.assert_close(streamed, offline, atol=1e-5, rtol=1e-5)
    blocks = streamed.split(STATES, dim=-1)
    assert torch.equal(states, torch.stack([b.argmax(-1) for b in blocks], dim=-1))


def test_later_stages_refine_each_variables_own_softmax() -> None:
    net = make_module(30).net
    probs = net.probabilities(torch.randn(2, sum(STATES), 11))
    sums = torch.stack([b.sum(1) for b in probs.split(STATES, dim=1)])
    torch.testing.assert_close(sums, torch.ones(len(STATES), 2, 11))


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["eager", "onnx"])
def test_ring_form_of_the_context_step_equals_the_contract_graph(backend: str) -> None:
    if backend == "onnx":
        pytest.importorskip("onnxruntime")
    from surgact.runtime import tcn_ring
    from surgact.runtime.backends import bind
    from surgact.runtime.context_pipeline import StatefulContextGraph, frame_forms, ring_runner
    from surgact.runtime.state import StateRunner

    torch.manual_seed(0)
    module = ContextStreamModule(
        6,
        STATES,
        **module_kwargs("context_stream", net=dict(channels=8, n_layers=7, refine_hidden=8)),
    ).eval()
    graph = StatefulContextGraph(module.net.streaming_graph(), STATES).eval()
    x = np.zeros((1, 30, 6), dtype=np.float32)
    ring, plain = ring_runner(graph, backend, (x,)), StateRunner(graph, "eager", (x,))
    assert isinstance(ring, tcn_ring.RingRunner) and ring.form.n_far == 4  # d 32, 64; 2 stages
    frame_graph, window_graph = frame_forms(graph)  # the causal stages frame by frame
    x1, h = np.zeros((1, 1, 6), dtype=np.float32), np.zeros((1, 30, 8), dtype=np.float32)
    frames = tcn_ring.RingRunner(frame_graph, backend, (x1,))
    refine = bind(window_graph, backend, (h,))
    assert frames.form.n_far == 14  # every layer of both stages
    rng = np.random.default_rng(0)
    changed = 0
    for _ in range(40):  # 1200 frames: the rings (64 and 128 frames) wrap many times
        x[0] = rng.standard_normal((30, 6))
        (states, hot), (want_states, want_hot) = ring(), plain()
        np.testing.assert_array_equal(states, want_states)
        np.testing.assert_array_equal(hot, want_hot)
        for k in range(30):
            x1[0, 0] = x[0, k]
            h[0, k] = frames()[0][0]
        by_frame, by_frame_hot = refine()
        np.testing.assert_array_equal(by_frame, want_states)
        np.testing.assert_array_equal(by_frame_hot, want_hot)
        changed += len(np.unique(states[0], axis=0)) > 1
    assert changed > 5  # the states move within windows: the comparison is not of constants
    for got, want in zip(ring.contract_state(), plain.state, strict=True):
        np.testing.assert_allclose(got.numpy(), want, atol=1e-5)


def test_class_weights_balance_the_seen_states() -> None:
    w = balanced_weights([90, 10, 0], power=1.0)
    assert w[2] == 0 and w[1] == pytest.approx(9 * w[0]) and w[:2].mean() == pytest.approx(1.0)
    torch.testing.assert_close(balanced_weights([90, 10], 0.0), torch.ones(2))


def test_sequence_datamodule_of_context_targets_and_padding() -> None:
    trials = SyntheticSource(users="BCD", trials_per_user=(2, 2), mean_duration_s=30).load(
        ["kinematics", "context"]
    )
    classes = sorted({int(g) for t in trials for g in np.unique(t.gestures) if g})
    dm = ContextSequenceDataModule(trials, ["k14"], classes, "B", chunk=60)
    dm.setup("fit")
    test = dm.test_sequences[0]
    trial = next(t for t in trials if t.name == test.name)
    assert test.labels.shape == (trial.labeled_mask().sum(), 5)
    np.testing.assert_array_equal(test.labels, context_indices(trial.context[trial.labeled_mask()]))
    x, y = next(iter(dm.train_dataloader()))
    assert x.shape[1:] == (60, 14) and y.shape[1:] == (60, 5)
    xs, ys = pad_batch(
        [
            (torch.ones(3, 2), torch.zeros(3, 5, dtype=torch.long)),
            (torch.ones(5, 2), torch.ones(5, 5, dtype=torch.long)),
        ]
    )
    assert ys.shape == (2, 5, 5) and (ys[0, 3:] == IGNORE).all() and not xs[0, 3:].any()


@pytest.mark.slow
def test_short_context_stream_run_beats_the_majority_state(tmp_path) -> None:
    overrides = [
        *SMALL,
        "task=context",
        "model=context_stream",
        "features=k14",
        "fold=B",
        "trainer.max_epochs=6",
        "model.net.channels=16",
        "model.net.n_layers=6",
        "model.class_balance=0.5",
        "task.datamodule.chunk=600",
        "task.datamodule.batch_size=2",
        "latency_windows=3",
        "task.datamodule.val=trial",
        f"output_dir={tmp_path}",
    ]
    cfg = compose_cfg(*overrides)
    results = run(cfg)
    fold = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    metrics = results["per_fold"]["B"]
    target = np.concatenate([np.array(p["target"]) for p in fold["predictions"].values()])
    pred = np.concatenate([np.array(p["pred"]) for p in fold["predictions"].values()])
    assert pred.shape == target.shape and target.shape[1] == 5
    majority = np.mean([np.bincount(target[:, j]).max() / len(target) for j in range(5)]) * 100
    assert metrics["acc"] > majority + 5, f"acc {metrics['acc']:.1f}, majority {majority:.1f}"
    for key in ("f1", "edit", "val_acc", "val_f1", "val_edit", "ms_per_window"):
        assert key in metrics
    assert fold["model_selection"]["monitor"] == "val/score"
    module = load_context_checkpoint(fold["model_selection"]["checkpoint"])
    assert isinstance(module, ContextStreamModule)  # the checkpoint names its class
    assert module.hparams["meta"]["task"] == "context"
    assert sum(module.hparams["class_counts"][0]) > 0  # the training frames' states


@pytest.mark.slow
def test_k14_ci_with_the_streaming_context_recognizer(tmp_path) -> None:
    ctx = [
        "trainer.max_epochs=3",
        "model.net.channels=8",
        "model.net.n_layers=4",
        "task.datamodule.chunk=600",
    ]
    overrides = [
        *SMALL,
        "features=k14_ci",
        "fold=B",
        "trainer.max_epochs=1",
        "latency_windows=0",
        "task.context.inner_folds=2",
    ]
    cfg = compose_cfg(
        *overrides,
        f"task.context.overrides=[{','.join(repr(o) for o in ctx)}]",
        f"output_dir={tmp_path / 'first'}",
    )
    window = compose_cfg(
        *overrides,
        "task.context.model=context",
        f"task.context.dir={tmp_path}/first/context/k14/folds",
        f"output_dir={tmp_path / 'window'}",
    )
    assert cfg.task.context.model == "context_stream"  # the default recognizer of ci
    results = run(cfg)
    fold = json.loads((tmp_path / "first" / "folds" / "fold_B.json").read_text())
    for inner in [fold["context"], *fold["context"]["inner"].values()]:
        module = load_context_checkpoint(inner["checkpoint"])
        assert isinstance(module, ContextStreamModule)  # the streaming model labelled them
        assert module.hparams["net"]["channels"] == 8  # task.context.overrides applied
    context_fold = json.loads(
        Path(fold["context"]["checkpoint"]).parents[1].with_suffix(".json").read_text()
    )
    assert context_fold["model_selection"]["epochs_run"] == 3
    # the test trials' inferred-context accuracy, as the fold's context recognizer scored it
    assert results["per_fold"]["B"]["context_acc"] == fold["context"]["metrics"]["acc"]
    # the window model's run refuses the streaming model's checkpoints
    with pytest.raises(ConfigError, match="task.context.model builds"):
        run(window)


@pytest.mark.slow
@pytest.mark.parametrize("gesture_model", ["window model", "stream model"])
def test_live_pipeline_with_the_streaming_context_recognizer_matches_offline(
    tmp_path, gesture_model: str
) -> None:
    """Context (ring form) -> gestures (the window model, or ``model=recognition_stream`` in its
    fused ring form), replayed like the offline evaluation."""
    from surgact.data.features import frame_features
    from surgact.experiment.tasks.context import recognize_context
    from surgact.runtime.context_pipeline import (
        CONTEXT_MODES,
        ContextStreamingPipeline,
        StatefulContextGraph,
    )
    from surgact.runtime.tcn_ring import RingRunner

    # 6 layers: dilation 32 >= the 1 s window, so the context step runs the ring form
    ctx = [
        "trainer.max_epochs=2",
        "model.net.channels=8",
        "model.net.n_layers=6",
        "task.datamodule.chunk=600",
        "model.class_balance=0",
        "task.datamodule.val=trial",
    ]
    overrides = [
        *SMALL,
        "features=k14_ci",
        "fold=B",
        "trainer.max_epochs=1",
        "latency_windows=0",
        "task.context.inner_folds=2",
        f"output_dir={tmp_path}",
        f"task.context.overrides=[{','.join(repr(o) for o in ctx)}]",
    ]
    if gesture_model == "stream model":
        overrides += [
            "model=recognition_stream",
            "model.net.channels=8",
            "model.net.n_layers=6",
            "task.datamodule.chunk=600",
            "trainer.max_epochs=2",
        ]
    run(compose_cfg(*overrides))
    fold = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    source = SyntheticSource(users="BCDE", trials_per_user=(3, 3), mean_duration_s=40)
    trials = {t.name: t for t in source.load(["kinematics", "context"])}
    backends = ["eager"]
    try:
        import onnxruntime  # noqa: F401

        backends.append("onnx")
    except ImportError:
        pass
    for backend, mode in itertools.product(backends, CONTEXT_MODES):
        pipe = ContextStreamingPipeline.from_run(tmp_path, "B", backend, mode=mode)
        assert isinstance(pipe.context, StatefulContextGraph)
        if mode == "contract":
            assert not isinstance(pipe._state, RingRunner)
        else:  # frames: every layer of the causal stages far at W = 1; ring: dilation 32 only
            assert isinstance(pipe._state, RingRunner)
            assert pipe._state.form.n_far == {"frames": 12, "ring": 2}[mode]
        assert isinstance(pipe.inner._run, RingRunner) == (gesture_model == "stream model")
        module = load_context_checkpoint(pipe.checkpoints["context"])
        for name in sorted(fold["predictions"])[:2]:  # two trials: the state is reset between
            trial = trials[name]
            offline = recognize_context(module, pipe.ctx_meta, [trial], pipe.ctx_meta["classes"])
            pipe.reset()
            gestures, states = [], []
            for frame in frame_features(trial, ["k14"])[trial.labeled_mask()]:
                result = pipe.push(frame)
                if result is not None:
                    gestures.append(result.gestures)
                    states.append(result.context)
            tail = pipe.flush()
            if tail is not None:
                gestures.append(tail.gestures)
                states.append(tail.context)
            assert len(np.unique(offline[name], axis=0)) > 1  # the states change along the trial
            what = f"{backend}, {mode}"
            np.testing.assert_array_equal(np.concatenate(states), offline[name], err_msg=what)
            expected = fold["predictions"][name]["pred"]
            np.testing.assert_array_equal(np.concatenate(gestures), expected, err_msg=what)


@pytest.mark.slow
def test_bench_times_the_live_pipeline_with_either_context_recognizer() -> None:
    from surgact.commands import bench

    report = bench.bench_latency(["k14_ci"], ["eager"], n_runs=3)
    rows = {r["model"]: r for r in report["rows"]}
    for model in ("stream+context", "stream+context_stream"):
        assert_latency_row(rows[model])


@pytest.mark.slow
def test_bench_times_the_live_pipeline_with_the_stream_gesture_recognizer() -> None:
    from surgact.commands import bench

    report = bench.bench_latency(["k14_ci"], ["eager"], n_runs=3, model="recognition_stream")
    rows = {r["model"]: r for r in report["rows"]}
    name = "stream W=30: live context+rec+pred (context: {})"
    live = {mode: rows[name.format(mode)] for mode in ("frames", "ring", "contract")}
    assert live["frames"]["n"] == live["contract"]["n"] >= 20
    for row in live.values():  # the three context forms label every state alike
        assert_latency_row(row)
        assert row["states_differing"] == 0
    assert rows[name.format("frames") + ", push within a window"]["n"] > 500
