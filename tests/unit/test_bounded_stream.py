"""The streaming form of a bounded-future offline recognizer: block by block from ring buffers,
the same log-probabilities as the whole-trial forward (eager, ``torch.export``, ONNX)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_recognition_offline import SMALL

from surgact.errors import ConfigError
from surgact.models.recognition_offline import OfflineEnsemble
from surgact.runtime.backends import OnnxRunner, to_exported, to_onnx
from surgact.runtime.bounded_stream import BoundedFutureStep, stream_trial


def make_ensemble(future: int | None, frame_step: int, n_models: int = 1) -> OfflineEnsemble:
    torch.manual_seed(0)
    settings = {**SMALL, "n_layers": 5, "n_stages": 3, "frame_step": frame_step}
    settings["feature_dropout"] = 0.2
    ensemble = OfflineEnsemble(
        5, 4, n_models=n_models, **settings, future=future, future_spread="even"
    )
    return ensemble.eval()


def whole_trial(net: OfflineEnsemble, x: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return net.predict(x[None])[0]


@pytest.mark.parametrize(
    ("future", "frame_step", "n_models"), [(30, 6, 1), (0, 6, 1), (13, 1, 1), (12, 3, 2)]
)
def test_streaming_gives_the_whole_trial_forward(future, frame_step, n_models):
    net = make_ensemble(future, frame_step, n_models)
    x = torch.randn(97, 5)  # not a whole number of blocks: the tail block is padded
    step = BoundedFutureStep(net)
    assert step.delay == future // frame_step and step.future_frames == step.delay * frame_step
    torch.testing.assert_close(stream_trial(step, x), whole_trial(net, x), rtol=0, atol=1e-5)


def _example(step: BoundedFutureStep) -> list[np.ndarray]:
    return step.example_inputs(5)


@pytest.mark.slow
def test_the_exported_step_streams_the_same():
    net = make_ensemble(12, 3)
    step = BoundedFutureStep(net)
    x = torch.randn(50, 5)
    reference = whole_trial(net, x)
    program = to_exported(step, _example(step), dynamic_batch=False).module()
    torch.testing.assert_close(stream_trial(step, x, program), reference, rtol=0, atol=1e-5)
    onnx = OnnxRunner(to_onnx(step, _example(step), dynamic_batch=False, export_forms=False))

    def run(*inputs: torch.Tensor) -> list[torch.Tensor]:
        outputs = onnx(*(np.ascontiguousarray(t.numpy()) for t in inputs))
        return [torch.from_numpy(np.asarray(o)) for o in outputs]

    torch.testing.assert_close(stream_trial(step, x, run), reference, rtol=0, atol=1e-4)


def test_a_whole_trial_network_does_not_stream():
    with pytest.raises(ConfigError, match="model.net.future=null"):
        BoundedFutureStep(make_ensemble(None, 6))
