"""The inference graphs that wrap the trained networks for streaming and export.

Inputs are *normalized* features; the fitted normalizers stay outside, in numpy, so that the
stream normalizes exactly like the offline evaluation:

- :class:`RecognitionGraph`: window ``x [B, W, D]`` -> ``logits [B, W, C]``, ``classes [B, W]``;
- :class:`PredictionGraph`: ``x_obs [B, obs, D]``, ``g_obs [B, obs]``, ``pos_last [B, 6]`` ->
  future ``logits [B, pred, C]``, ``classes [B, pred]``, ``positions [B, pred, 6]`` (metres);
- :class:`PipelineGraph`: both in one call; the prediction model observes the recognized
  classes of the window, downsampled like the offline evaluation (``classes[:, ::downsample]``);
- :class:`ErrorGraph`: one step of the online error detector, its GRU state in and out
  (run by :mod:`surgact.runtime.error_stream`).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from surgact.data.trial import FPS
from surgact.errors import ConfigError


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


class ErrorGraph(nn.Module):
    """One step of the online error detector with its GRU state as input and output."""

    state_names = ("h",)
    input_names = ("x", "gesture", "elapsed", "h")
    output_names = ("prob", "next_h")
    # static shapes: torch.export specializes the GRU's step length; one stream step per call
    # (a window, or a bounded recognizer's block: ErrorStage.frames), a window stream's partial
    # tail runs eager (ErrorStage.tail_probabilities)
    dynamic_axes: dict[str, dict[int, str]] = {}

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net.eval()
        gru = net.gru
        self.n_gestures = int(net.n_gestures)
        self._initial = torch.zeros(gru.num_layers, 1, gru.hidden_size)

    def initial_state(self) -> tuple[torch.Tensor, ...]:
        return (self._initial.clone(),)

    def forward(
        self, x: torch.Tensor, gesture: torch.Tensor, elapsed: torch.Tensor, h: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        logits, next_h = self.net(x, gesture, elapsed, h)
        return torch.sigmoid(logits), next_h

    def example_window(
        self, in_dim: int, frames: int = 30, seed: int = 0
    ) -> tuple[np.ndarray, ...]:
        """Random inputs of one step of ``frames`` frames (without the state)."""
        rng = np.random.default_rng(seed)
        x = rng.standard_normal((1, frames, in_dim), dtype=np.float32)
        gesture = rng.integers(-1, self.n_gestures, size=(1, frames), dtype=np.int64)
        elapsed = (np.arange(frames, dtype=np.float32) / FPS)[None] + np.float32(seed)
        return x, gesture, np.ascontiguousarray(elapsed)
