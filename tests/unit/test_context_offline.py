"""model=context_offline: the bounded-future offline network with one output block per COMPASS
state variable; its streaming step against the whole-trial forward, its causality, its loss,
and the live context path (kinematics -> context -> gestures) against the whole-trial
evaluation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from factories import module_kwargs
from test_recognition_offline import SMALL

from surgact.data.compass import CONTEXT_WIDTH
from surgact.errors import ConfigError
from surgact.models.context_offline import OfflineContextModule, balanced_weights
from surgact.models.recognition_offline import OfflineEnsemble, block_softmax
from surgact.runtime.bounded_stream import BoundedFutureStep, stream_trial
from surgact.runtime.context_pipeline import ContextStreamingPipeline
from surgact.runtime.pipeline import StreamingPipeline

STATES = [4, 4, 4, 4, 3]
K14 = 14


def make_module(
    future: int | None, frame_step: int = 3, n_models: int = 1, in_dim: int = 6
) -> OfflineContextModule:
    torch.manual_seed(0)
    net = dict(channels=8, n_layers=4, n_stages=2, frame_step=frame_step, future=future)
    net.update(n_models=n_models, feature_dropout=0.2)
    module = OfflineContextModule(in_dim, STATES, **module_kwargs("context_offline", net=net))
    return module.eval()


@pytest.mark.parametrize(("future", "frame_step", "n_models"), [(0, 3, 1), (6, 3, 2), (0, 6, 2)])
def test_streaming_gives_the_whole_trial_states(future, frame_step, n_models) -> None:
    module = make_module(future, frame_step, n_models)
    x = torch.randn(97, 6, generator=torch.Generator().manual_seed(1))  # a partial last block
    step = BoundedFutureStep(module.net)
    assert step.blocks == STATES and step.delay == future // frame_step
    with torch.no_grad():
        offline = module(x[None])[0]
        states = module.frame_predictions(x[None])[0]
    streamed = stream_trial(step, x)
    assert offline.shape == streamed.shape == (97, sum(STATES))
    torch.testing.assert_close(streamed, offline, rtol=0, atol=1e-5)
    blocks = streamed.split(STATES, dim=-1)
    assert torch.equal(states, torch.stack([b.argmax(-1) for b in blocks], dim=-1))
    for b in blocks:  # each block its own distribution
        torch.testing.assert_close(b.exp().sum(-1), torch.ones(97))
    _, classes, _ = step(*(torch.from_numpy(a) for a in step.example_inputs(6)))
    assert classes.shape == (1, frame_step, len(STATES))


@pytest.mark.parametrize("future", [0, 6])
def test_a_state_does_not_change_when_frames_after_its_future_change(future) -> None:
    module = make_module(future, frame_step=3)
    x = torch.randn(90, 6, generator=torch.Generator().manual_seed(2))
    t = 40  # block 13 (frames 39-41): the label reads frames up to 41 + future
    last = (t // 3 + 1) * 3 - 1 + future
    changed = x.clone()
    changed[last + 1 :] = torch.randn(90 - last - 1, 6)
    with torch.no_grad():
        before, after = module(x[None])[0], module(changed[None])[0]
    torch.testing.assert_close(after[: t + 1], before[: t + 1], rtol=0, atol=1e-6)
    assert not torch.allclose(after[last + 1 :], before[last + 1 :])  # later labels do change
    if future:  # a frame within the future does reach the label
        nearer = x.clone()
        nearer[last] += 5.0
        with torch.no_grad():
            assert not torch.allclose(module(nearer[None])[0][t], before[t])


def test_later_stages_read_each_variables_own_softmax() -> None:
    probs = block_softmax(torch.randn(2, sum(STATES), 11), STATES, 1)
    sums = torch.stack([b.sum(1) for b in probs.split(STATES, dim=1)])
    torch.testing.assert_close(sums, torch.ones(len(STATES), 2, 11))
    net = OfflineEnsemble(6, STATES, n_models=1, **{**SMALL, "future": 0, "future_spread": "even"})
    assert net.blocks == STATES and net.members[0].stages[-1].out.out_channels == sum(STATES)


def test_the_loss_weights_each_variable_and_trains() -> None:
    counts = [[10, 0, 5, 5], [1, 1, 1, 1], [4, 4, 4, 4], [9, 1, 0, 0], [3, 3, 3]]
    module = make_module(0)
    kwargs = module_kwargs("context_offline", net=dict(channels=8, n_layers=4, future=0))
    weighted = OfflineContextModule(6, STATES, class_counts=counts, **kwargs)
    torch.testing.assert_close(weighted.weight_0, balanced_weights(counts[0], 0.5))
    assert weighted.weight_0[1] == 0 and weighted.weight_3[2] == 0  # unseen states: no weight
    x = torch.randn(2, 40, 6)
    y = torch.stack([torch.randint(0, k, (2, 40)) for k in STATES], dim=-1)
    y[1, 30:] = -100  # padding
    module.train()
    loss = module._loss(module.net(x), y)
    assert torch.isfinite(loss) and loss > 0
    loss.backward()
    assert all(p.grad is not None for p in module.net.parameters() if p.requires_grad)


def _live(ctx_future: int, ctx_step: int, rec_step: int, rec_future: int = 12):  # noqa: ANN202
    """The live path of an untrained context recognizer (K14 in) and an untrained bounded
    gesture recognizer on ``[k14, ci]``, with their normalizers."""
    context = make_module(ctx_future, ctx_step, n_models=2, in_dim=K14)
    torch.manual_seed(3)
    settings = {**SMALL, "frame_step": rec_step, "future": rec_future, "future_spread": "even"}
    gestures = OfflineEnsemble(K14 + CONTEXT_WIDTH, 4, n_models=1, **settings).eval()
    rng = np.random.default_rng(4)
    ctx_meta = {
        "features": ["k14"],
        "held_out": "B",
        "window": 30,
        "scaler_mean": rng.normal(size=K14).tolist(),
        "scaler_scale": rng.uniform(0.5, 2.0, K14).tolist(),
    }
    rec_meta = {
        "features": ["k14", "ci"],
        "classes": [1, 2, 3, 4],
        "window": 30,
        "held_out": "B",
        # ci columns are never normalized
        "scaler_mean": [*rng.normal(size=K14).tolist(), *[0.0] * CONTEXT_WIDTH],
        "scaler_scale": [*rng.uniform(0.5, 2.0, K14).tolist(), *[1.0] * CONTEXT_WIDTH],
    }
    inner = StreamingPipeline(BoundedFutureStep(gestures), rec_meta)
    live = ContextStreamingPipeline(BoundedFutureStep(context.net).eval(), ctx_meta, inner)
    return live, context, gestures, ctx_meta, rec_meta


def _normalized(x: np.ndarray, meta: dict) -> torch.Tensor:
    mean, scale = np.asarray(meta["scaler_mean"]), np.asarray(meta["scaler_scale"])
    return torch.from_numpy(((x - mean) / scale).astype(np.float32))


@pytest.mark.parametrize("length", [97, 90, 23])
@pytest.mark.parametrize(("ctx_step", "rec_step"), [(3, 3), (3, 6)])
def test_the_live_path_gives_the_whole_trial_evaluation(length, ctx_step, rec_step) -> None:
    live, context, gestures, ctx_meta, rec_meta = _live(0, ctx_step, rec_step)
    x = np.random.default_rng(5).normal(size=(length, K14))
    with torch.no_grad():  # the offline evaluation: states of the whole trial, then gestures
        states = context.frame_predictions(_normalized(x, ctx_meta)[None])[0].numpy()
        hot = np.concatenate([np.eye(k)[states[:, j]] for j, k in enumerate(STATES)], axis=1)
        full = np.concatenate([x, hot], axis=1)
        labels = gestures.predict(_normalized(full, rec_meta)[None])[0].argmax(-1).numpy()
    for _ in range(2):  # and again after reset: nothing carried over
        live.reset()
        results = [r for frame in x if (r := live.push(frame)) is not None]
        tail = live.flush()
        results += [tail] if tail is not None else []
        starts = [r.start for r in results]
        assert starts == sorted(starts) and sum(len(r.gestures) for r in results) == length
        np.testing.assert_array_equal(np.concatenate([r.gestures for r in results]), labels)
        np.testing.assert_array_equal(np.concatenate([r.context for r in results]), states)


def test_the_live_path_refuses_what_it_cannot_stream() -> None:
    with pytest.raises(ConfigError, match="model.net.future=0"):
        _live(3, 3, 3)  # the states of a block one block late
    with pytest.raises(ConfigError, match="frame step 6"):
        _live(0, 6, 3)  # a gesture block could end inside the context's partial last block
    module = make_module(None)
    with pytest.raises(ConfigError, match="cannot stream"):
        BoundedFutureStep(module.net)
