"""A stateful TCN recognizer with a 1 s lookahead, stepped frame by frame (``frames=True`` of
:class:`~surgact.runtime.pipeline.StreamingPipeline`).

Its causal stages only look back, so they can run on each frame as it arrives: the ring form at
``W = 1`` (:class:`~surgact.runtime.tcn_ring.TCNRingForm`: every layer's past taps lie before
the frame, all in rings) gives the frame's last-stage features, kept in a ``[1, W, C]`` buffer.
The completed window then runs only the lookahead refiner over those rows (fused with the
prediction graph when there is one: :class:`RefinerGraph`), instead of the whole network over
30 frames. The labels are those of the window call (``tests/unit/test_stream_tcn.py``); the work
moves from the window's last push to every push.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from surgact.errors import ConfigError
from surgact.runtime import tcn_ring
from surgact.runtime.backends import bind
from surgact.runtime.graphs import StatefulPipelineGraph
from surgact.runtime.state import StateRunner, StepRunner


class FrameGraph(nn.Module):
    """A ring form's causal stages over one frame: ``(x [1, 1, F], far_past) -> (h [1, C],
    far_inputs)`` (``form``: a :class:`~surgact.runtime.tcn_ring.TCNRingForm` at ``W = 1``;
    ``input_name``: the frame input's name in an export)."""

    def __init__(self, form: tcn_ring.TCNRingForm, input_name: str = "x") -> None:
        super().__init__()
        if form.W != 1 or form.near_context:
            raise ConfigError("the frame form runs one frame with every layer's past in rings")
        self.recognition = form
        self.input_names = (input_name, *form.state_names)
        self.output_names = ("h", *form.output_names[2:])

    def initial_state(self) -> tuple[torch.Tensor, ...]:
        return self.recognition.initial_state()

    def forward(self, x: torch.Tensor, *state: torch.Tensor) -> tuple[torch.Tensor, ...]:
        h, _, new, next_near = self.recognition.backbone(x, *state)
        return (h, new, *next_near)


class RefinerGraph(nn.Module):
    """The lookahead refiner over a window of :class:`FrameGraph` features, then the prediction
    graph on its labels: the inputs and outputs of
    :class:`~surgact.runtime.graphs.StatefulPipelineGraph` with ``h_window [1, W, C]`` for
    ``x`` and no state (without ``prediction``: ``h_window -> (logits, classes)``)."""

    def __init__(
        self, form: tcn_ring.TCNRingForm, prediction: nn.Module | None, downsample: int
    ) -> None:
        super().__init__()
        self.form, self.prediction, self.downsample = form, prediction, int(downsample)
        pred = ("x_obs", "g_obs", "pos_last") if prediction is not None else ()
        self.input_names = ("h_window", *(n for n in pred if n != "g_obs"))
        self.output_names = ("logits", "classes") + (
            ("future_logits", "future_classes", "positions") if prediction is not None else ()
        )

    def forward(self, h: torch.Tensor, *observed: torch.Tensor) -> tuple[torch.Tensor, ...]:
        logits = self.form.refined(h[0]).unsqueeze(0)
        classes = logits.argmax(-1)
        if self.prediction is None:
            return logits, classes
        x_obs, pos_last = observed
        future = self.prediction(x_obs, classes[:, :: self.downsample], pos_last)
        return (logits, classes, *future)


class FrameStepper:
    """Runs a recognizer frame by frame: ``x1`` (the frame, normalized by the caller), then
    ``frame(k)`` stores its features at row ``k`` of the window; calling the stepper runs the
    refiner (+ prediction) over the window, like the fused call (same outputs)."""

    @staticmethod
    def supports(net: nn.Module) -> bool:
        """Whether ``net`` is a one-block TCN the ring form knows, with a lookahead refiner."""
        return (
            tcn_ring.TCNRingForm.supports(net)
            and len(getattr(net, "blocks", [1])) == 1
            and bool(getattr(net, "lookahead", 0))
            and net.refiner is not None
        )

    def __init__(
        self,
        net: nn.Module,
        prediction: nn.Module | None,
        downsample: int,
        in_dim: int,
        window: int,
        backend: str,
        observed: Sequence[np.ndarray] = (),
    ) -> None:
        form = tcn_ring.TCNRingForm(net, 1).eval()
        self.x1 = np.zeros((1, 1, in_dim), dtype=np.float32)
        self.frames = tcn_ring.RingRunner(FrameGraph(form).eval(), backend, (self.x1,))
        self.h = np.zeros((1, window, form.C), dtype=np.float32)
        self.graph = RefinerGraph(form, prediction, downsample).eval()
        self._run = bind(self.graph, backend, (self.h, *observed))

    def reset(self) -> None:
        self.frames.reset()

    def frame(self, k: int) -> None:
        self.h[0, k] = self.frames()[0][0]

    def __call__(self) -> tuple[np.ndarray, ...]:
        return self._run()

    @torch.inference_mode()
    def tail(self, left: int) -> np.ndarray:
        """Classes ``[left]`` of the frames after the last full window (already stepped)."""
        form = self.graph.form
        return form.refined(torch.from_numpy(self.h[0, :left].copy())).argmax(-1).numpy()


def step_runner(pipe: Any, backend: str, inputs: tuple, fused: bool = True) -> StepRunner:
    """How the stateful recognizer of a :class:`~surgact.runtime.pipeline.StreamingPipeline`
    ``pipe`` steps over ``inputs`` (fused with its prediction when ``pipe.pipeline`` is): frame
    by frame (:class:`FrameStepper`) with ``pipe.frames`` and a 1 s lookahead TCN; else one call
    per step through the TCN ring form when the network is one it knows, or the contract graph."""
    net, fused = pipe.recognition.net, fused and pipe.pipeline is not None
    if pipe.frames and pipe.step == pipe.window > 1 and FrameStepper.supports(net):
        prediction = pipe.prediction if fused else None
        return FrameStepper(
            net,
            prediction,
            getattr(pipe, "downsample", 1),
            pipe.in_dim,
            pipe.step,
            backend,
            inputs[1:] if fused else (),
        )
    form = None
    if tcn_ring.TCNRingForm.supports(net):
        form = tcn_ring.TCNRingForm(net, pipe.step).eval()
    if form is None or not form.n_far:
        graph = pipe.pipeline if fused else pipe.recognition
        return StateRunner(graph.eval(), backend, inputs)
    if fused:
        form = StatefulPipelineGraph(form, pipe.prediction, pipe.downsample).eval()
    return tcn_ring.RingRunner(form, backend, inputs)
