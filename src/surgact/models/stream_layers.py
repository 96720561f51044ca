"""Layers of the streaming recognizer, each usable offline (whole sequence) and in steps.

Every layer here has two forms of the same arithmetic: ``forward`` over a whole ``[B, C, T]``
sequence (training, offline evaluation), and ``step(x, state) -> (y, new_state)`` over the next
``W`` frames given the carried state (streaming, ONNX export). The state of a causal convolution
is the last ``(k - 1) * dilation`` frames of its input, so feeding a sequence in pieces of any
length through ``step`` gives the same outputs as ``forward`` over the whole of it.
``CategoricalInputs`` works frame by frame (``[B, T, F]``, no state): one form serves both.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from surgact.errors import ConfigError


class CausalConv1d(nn.Conv1d):
    """A 1-D convolution that sees the current and past frames only (left zero padding)."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, dilation: int = 1) -> None:
        super().__init__(c_in, c_out, kernel_size, dilation=dilation)
        self.context = (kernel_size - 1) * dilation

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(F.pad(x, (self.context, 0)))

    def initial_state(self, batch: int = 1) -> torch.Tensor:
        return torch.zeros(batch, self.in_channels, self.context)

    def step(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        full = torch.cat([state, x], dim=2)
        return self._conv_forward(full, self.weight, self.bias), full[:, :, -self.context :]


class CausalResidualLayer(nn.Module):
    """MS-TCN's dilated residual layer with a causal convolution."""

    def __init__(self, channels: int, kernel_size: int, dilation: int, dropout: float) -> None:
        super().__init__()
        self.conv = CausalConv1d(channels, channels, kernel_size, dilation)
        self.mix = nn.Conv1d(channels, channels, 1)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.dropout(self.mix(F.relu(self.conv(x))))

    def step(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h, new_state = self.conv.step(x, state)
        return x + self.mix(F.relu(h)), new_state


class CausalStage(nn.Module):
    """One MS-TCN stage: 1x1 in, dilated causal residual layers (dilation 2^i), 1x1 to logits."""

    def __init__(
        self,
        in_dim: int,
        channels: int,
        n_classes: int,
        n_layers: int,
        kernel_size: int = 3,
        dropout: float = 0.2,
    ) -> None:
        super().__init__()
        self.inp = nn.Conv1d(in_dim, channels, 1)
        self.layers = nn.ModuleList(
            CausalResidualLayer(channels, kernel_size, 2**i, dropout) for i in range(n_layers)
        )
        self.out = nn.Conv1d(channels, n_classes, 1)

    @property
    def receptive_field(self) -> int:
        return 1 + sum(layer.conv.context for layer in self.layers)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.inp(x)
        for layer in self.layers:
            h = layer(h)
        return h, self.out(h)

    def initial_state(self, batch: int = 1) -> list[torch.Tensor]:
        return [layer.conv.initial_state(batch) for layer in self.layers]

    def step(
        self, x: torch.Tensor, state: Sequence[torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
        h = self.inp(x)
        new_state = []
        for layer, s in zip(self.layers, state, strict=True):
            h, s = layer.step(h, s)
            new_state.append(s)
        return h, self.out(h), new_state


class WindowRefiner(nn.Module):
    """The 1 s lookahead: each frame's logits from its own causal features and its window's.

    Within a window (a group of consecutive frames) every frame sees the window's mean feature
    and the causal feature of the window's last frame (which has seen the whole window and the
    past), so frame ``t``'s label uses frames up to the end of ``t``'s window and no further.
    ``forward_window`` takes one window ``[B, C, W]`` of any length ``W``.
    """

    def __init__(self, channels: int, n_classes: int, hidden: int, dropout: float) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv1d(3 * channels, hidden, 1),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Conv1d(hidden, n_classes, 1),
        )

    def forward_window(self, h: torch.Tensor) -> torch.Tensor:
        length = h.shape[2]
        last = h[:, :, -1:].expand(-1, -1, length)
        mean = h.mean(dim=2, keepdim=True).expand(-1, -1, length)
        return self.net(torch.cat([h, last, mean], dim=1))

    def forward(self, h: torch.Tensor, window: int) -> torch.Tensor:
        """Whole sequences ``[B, C, T]``: tumbling windows from frame 0, the rest as one window."""
        batch, channels, length = h.shape
        full = (length // window) * window
        parts = []
        if full:
            grouped = h[:, :, :full].reshape(batch, channels, full // window, window)
            grouped = grouped.permute(0, 2, 1, 3).reshape(-1, channels, window)
            out = self.forward_window(grouped)
            out = out.reshape(batch, full // window, -1, window).permute(0, 2, 1, 3)
            parts.append(out.reshape(batch, -1, full))
        if full < length:
            parts.append(self.forward_window(h[:, :, full:]))
        return torch.cat(parts, dim=2)


class RelativeToStart(nn.Module):
    """Chosen columns minus their value at the trial's first frame (e.g. tool positions).

    Removes each trial's (and so each surgeon's) set-up offset, causally: the first frame is
    known from the start. In steps the origin and a "started" flag are the carried state.
    """

    def __init__(self, in_dim: int, columns: Sequence[int]) -> None:
        super().__init__()
        mask = torch.zeros(in_dim)
        mask[list(columns)] = 1.0
        self.register_buffer("mask", mask, persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x - x[:, :1] * self.mask

    def initial_state(self, batch: int = 1) -> list[torch.Tensor]:
        return [torch.zeros(batch, 1, len(self.mask)), torch.zeros(batch, 1, 1)]

    def step(self, x: torch.Tensor, state: Sequence[torch.Tensor]):
        origin, started = state
        origin = started * origin + (1 - started) * x[:, :1] * self.mask
        return x - origin, [origin, torch.ones_like(started)]


class CategoricalInputs(nn.Module):
    """Numeric columns pass through; columns of category codes become one-hot blocks.

    ``categorical`` lists ``(column, codes)`` pairs (e.g. the COMPASS states, which the data
    module leaves unscaled). ``[B, T, F] -> [B, T, F']``, as gathers and comparisons only.
    """

    def __init__(self, in_dim: int, categorical: Sequence[Sequence] = ()) -> None:
        super().__init__()
        columns = {int(c): [float(v) for v in codes] for c, codes in categorical}
        if any(not 0 <= c < in_dim for c in columns):
            raise ConfigError(f"categorical columns {sorted(columns)} outside 0..{in_dim - 1}")
        numeric = [c for c in range(in_dim) if c not in columns]
        self.register_buffer("numeric", torch.tensor(numeric, dtype=torch.long), persistent=False)
        self.register_buffer(
            "cat_columns",
            torch.tensor([c for c, codes in columns.items() for _ in codes], dtype=torch.long),
            persistent=False,
        )
        self.register_buffer(
            "cat_codes",
            torch.tensor([v for codes in columns.values() for v in codes]),
            persistent=False,
        )
        self.out_dim = len(numeric) + len(self.cat_codes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if len(self.cat_codes) == 0:
            return x
        onehot = (x.index_select(2, self.cat_columns) == self.cat_codes).to(x.dtype)
        return torch.cat([x.index_select(2, self.numeric), onehot], dim=2)


class GRUStage(nn.Module):
    """A causal recurrent first stage: GRU over the frames, 1x1 to logits."""

    def __init__(self, in_dim: int, hidden: int, n_classes: int, n_layers: int) -> None:
        super().__init__()
        self.gru = nn.GRU(in_dim, hidden, n_layers, batch_first=True)
        self.out = nn.Conv1d(hidden, n_classes, 1)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.gru(x.transpose(1, 2))[0].transpose(1, 2)
        return h, self.out(h)

    def initial_state(self, batch: int = 1) -> list[torch.Tensor]:
        return [torch.zeros(self.gru.num_layers, batch, self.gru.hidden_size)]

    def step(self, x: torch.Tensor, state: Sequence[torch.Tensor]):
        h, new = self.gru(x.transpose(1, 2), state[0])
        h = h.transpose(1, 2)
        return h, self.out(h), [new]
