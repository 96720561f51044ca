"""TCN feature transform (the encoder half of Lea et al.'s ED-TCN), as a plain nn.Module."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


class TemporalConvTransform(nn.Module):
    """Stack of temporal conv -> non-linearity -> pooling layers; the last conv outputs d_model.

    Input and output are ``[B, T, D]``. Convolutions are "same"-padded. ``pool_stride`` 1 keeps
    the time resolution (max-pool used as a local smoother, so every frame gets its own output);
    larger strides shorten the sequence by that factor per layer, as in ED-TCN.
    """

    def __init__(
        self,
        in_dim: int,
        channels: Sequence[int],
        out_dim: int,
        kernel_size: int = 5,
        pool_kernel: int = 3,
        pool_stride: int = 1,
        dropout: float = 0.1,
    ) -> None:
        super().__init__()
        widths = [in_dim, *channels, out_dim]
        layers: list[nn.Module] = []
        for c_in, c_out in zip(widths[:-1], widths[1:], strict=True):
            layers += [
                nn.Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2),
                nn.ReLU(),
                nn.MaxPool1d(pool_kernel, stride=pool_stride, padding=pool_kernel // 2),
                nn.Dropout(dropout),
            ]
        self.layers = nn.Sequential(*layers)
        self.out_dim = out_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layers(x.transpose(1, 2)).transpose(1, 2)
