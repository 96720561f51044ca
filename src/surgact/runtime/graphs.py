"""The inference graphs that wrap the trained networks for streaming and export.

Inputs are *normalized* features; the fitted normalizers stay outside, in numpy, so that the
stream normalizes exactly like the offline evaluation:

- :class:`RecognitionGraph`: window ``x [B, W, D]`` -> ``logits [B, W, C]``, ``classes [B, W]``;
- :class:`PredictionGraph`: ``x_obs [B, obs, D]``, ``g_obs [B, obs]``, ``pos_last [B, 6]`` ->
  future ``logits [B, pred, C]``, ``classes [B, pred]``, ``positions [B, pred, 6]`` (metres);
- :class:`PipelineGraph`: both in one call; the prediction model observes the recognized
  classes of the window, downsampled like the offline evaluation (``classes[:, ::downsample]``).
"""

from __future__ import annotations

import torch
from torch import nn

from surgact.errors import ConfigError
from surgact.models.stream_graph import is_stateful
from surgact.models.stream_network import plain_recognizer


class RecognitionGraph(nn.Module):
    """Normalized window ``[B, W, D]`` -> ``(logits [B, W, C], classes [B, W])``."""

    input_names = ("x",)
    output_names = ("logits", "classes")

    def __init__(self, net: nn.Module, window: int = 30) -> None:
        super().__init__()
        self.net = net
        self.window = int(window)
        self.window_scoring = getattr(net, "scoring", "frame") == "window"

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logits = self.net(x)
        if self.window_scoring:  # one label per window, repeated on every frame
            logits = logits.unsqueeze(1).expand(-1, x.shape[1], -1)
        return logits, logits.argmax(-1)


class PredictionGraph(nn.Module):
    """``(x_obs, g_obs, pos_last)`` -> future ``(logits, classes, positions in metres)``.

    Positions are computed as in ``PredictionModule.to_metres``: de-normalized regression output,
    plus the last observed position for the ``offset`` target.
    """

    input_names = ("x_obs", "g_obs", "pos_last")
    output_names = ("logits", "classes", "positions")

    def __init__(
        self,
        net: nn.Module,
        target_mean: torch.Tensor,
        target_std: torch.Tensor,
        offset: bool,
        obs: int = 10,
    ) -> None:
        super().__init__()
        if getattr(net, "history", ()) or getattr(net, "gesture_head_kind", "steps") != "steps":
            raise ConfigError(
                f"prediction model with gesture history {list(net.history)} and gesture head "
                f"{net.gesture_head_kind!r}: streaming and export take the 1 s window and the "
                "steps head only (model.net.history=[] model.net.gesture_head=steps)"
            )
        self.net = net
        self.obs = int(obs)
        self.n_classes = int(net.gesture_head.out_features)
        self.use_gestures = bool(getattr(net, "use_gestures", True))
        self.offset = offset
        self.register_buffer("target_mean", target_mean.detach().clone().float())
        self.register_buffer("target_std", target_std.detach().clone().float())

    def forward(
        self, x_obs: torch.Tensor, g_obs: torch.Tensor, pos_last: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        logits, y = self.net(x_obs, g_obs if self.use_gestures else None)
        positions = y * self.target_std + self.target_mean
        if self.offset:
            positions = positions + pos_last.unsqueeze(1)
        return logits, logits.argmax(-1), positions


class PipelineGraph(nn.Module):
    """Recognition then prediction of one window in a single call.

    Inputs: ``x [B, W, D]`` (normalized with the recognition normalizer), ``x_obs [B, obs, D]``
    (the window downsampled, normalized with the prediction normalizer), ``pos_last [B, 6]``.
    """

    input_names = ("x", "x_obs", "pos_last")
    output_names = ("logits", "classes", "future_logits", "future_classes", "positions")

    def __init__(self, recognition: RecognitionGraph, prediction: PredictionGraph, downsample: int):
        super().__init__()
        if recognition.window != prediction.obs * int(downsample):
            raise ConfigError(
                f"streaming needs the recognition window ({recognition.window} frames) to be the "
                f"prediction's observation ({prediction.obs} steps x {downsample})"
            )
        self.recognition = recognition
        self.prediction = prediction
        self.downsample = int(downsample)

    def forward(
        self, x: torch.Tensor, x_obs: torch.Tensor, pos_last: torch.Tensor
    ) -> tuple[torch.Tensor, ...]:
        logits, classes = self.recognition(x)
        g_obs = classes[:, :: self.downsample]
        f_logits, f_classes, positions = self.prediction(x_obs, g_obs, pos_last)
        return logits, classes, f_logits, f_classes, positions


# ----- stateful recognition (models that carry the trial's past between windows) ---------------
class StatefulRecognitionGraph(nn.Module):
    """One step of a stateful recognizer: ``(x [1, W, D], *state) -> (logits [1, W, C],
    classes [1, W], *next_state)``.

    ``W`` (``window``) is the recognition window (30: a frame's label may use the frames up to
    the end of its 1 s window) or 1 for a model with ``lookahead=0`` (a label per frame on
    arrival). The step accepts any ``W`` up to the window (the partial tail window, see
    :mod:`surgact.runtime.pipeline`). Feeding a trial's windows in order, from
    ``initial_state()``, gives the network's offline per-frame logits.
    """

    def __init__(self, net: nn.Module, window: int = 30) -> None:
        super().__init__()
        if not is_stateful(net):
            raise ConfigError(f"{type(net).__name__} has no streaming_graph / initial_state")
        self.step = net.streaming_graph().eval()
        # for faster forms of known networks (surgact.runtime.tcn_ring; a one-member ensemble:
        # its member, whose step it is)
        self.net = plain_recognizer(net)
        self.state_names = [str(n) for n in net.state_names()]
        self._initial = tuple(s.detach().clone().float() for s in net.initial_state())
        if len(self._initial) != len(self.state_names):
            raise ConfigError(
                f"{type(net).__name__}: {len(self._initial)} initial state tensors "
                f"for {len(self.state_names)} state names"
            )
        lookahead = getattr(net, "lookahead", None)
        self.window = 1 if lookahead is not None and int(lookahead) == 0 else int(window)
        self.input_names = ("x", *self.state_names)
        self.output_names = ("logits", "classes", *(f"next_{n}" for n in self.state_names))
        # ONNX with a dynamic window length: the same file runs full windows and the tail.
        self.dynamic_axes = {n: {1: "frames"} for n in ("x", "logits", "classes")}

    def initial_state(self) -> tuple[torch.Tensor, ...]:
        return tuple(s.clone() for s in self._initial)

    def forward(self, x: torch.Tensor, *state: torch.Tensor) -> tuple[torch.Tensor, ...]:
        logits, *next_state = self.step(x, *state)
        return (logits, logits.argmax(-1), *next_state)


class StatefulPipelineGraph(nn.Module):
    """Stateful recognition then prediction of one window in a single call: the inputs of
    :class:`PipelineGraph` followed by the state, its outputs followed by the next state."""

    def __init__(
        self, recognition: StatefulRecognitionGraph, prediction: PredictionGraph, downsample: int
    ) -> None:
        super().__init__()
        if recognition.window != prediction.obs * int(downsample):
            raise ConfigError(
                f"one fused call per window needs the recognition step ({recognition.window} "
                f"frames) to be the prediction's observation ({prediction.obs} x {downsample})"
            )
        self.recognition, self.prediction = recognition, prediction
        self.downsample = int(downsample)
        self.window = recognition.window
        self.state_names = recognition.state_names
        self.input_names = (*PipelineGraph.input_names, *recognition.state_names)
        self.output_names = (*PipelineGraph.output_names, *recognition.output_names[2:])
        self.dynamic_axes: dict[str, dict[int, str]] = {}  # static: a full window per call

    def initial_state(self) -> tuple[torch.Tensor, ...]:
        return self.recognition.initial_state()

    def forward(
        self, x: torch.Tensor, x_obs: torch.Tensor, pos_last: torch.Tensor, *state: torch.Tensor
    ) -> tuple[torch.Tensor, ...]:
        logits, classes, *next_state = self.recognition(x, *state)
        g_obs = classes[:, :: self.downsample]
        f_logits, f_classes, positions = self.prediction(x_obs, g_obs, pos_last)
        return (logits, classes, f_logits, f_classes, positions, *next_state)
