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
