"""A toy stateful recognizer: what :class:`~surgact.runtime.state.StateRunner` and the stateful
export (``surgact.commands.export.export_stateful``) take, the online error detector's contract.

``streaming_graph()`` is ``(x [1, W, F], *state) -> (logits [1, W, C], *next_state)``, with
``initial_state()`` and ``state_names()``. The toy has a causal dilated convolution (state: its
last input frames), a running mean over the whole past of the trial (state: a sum and a count),
and, unless ``lookahead=0``, the mean over the frame's own 1 s window (tumbling from the trial
start; the last window is the partial one ending at the trial's last frame). ``forward`` is the
offline computation over a whole trial, written independently of the streaming step.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class ToyStreamNet(nn.Module):
    def __init__(
        self,
        in_dim: int,
        n_classes: int,
        hidden: int = 8,
        kernel: int = 3,
        dilation: int = 4,
        window: int = 30,
        lookahead: int | None = None,
    ) -> None:
        super().__init__()
        self.conv = nn.Conv1d(in_dim, hidden, kernel, dilation=dilation)
        self.head = nn.Linear(3 * hidden, n_classes)
        self.past = (kernel - 1) * dilation
        self.window = window
        self.lookahead = window if lookahead is None else lookahead
        self.in_dim, self.hidden = in_dim, hidden

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Offline: ``[1, T, F]`` (a whole trial) -> ``[1, T, C]``."""
        h = F.relu(self.conv(F.pad(x.transpose(1, 2), (self.past, 0)))).transpose(1, 2)
        count = torch.arange(1, h.shape[1] + 1, dtype=h.dtype).view(1, -1, 1)
        running = h.cumsum(1) / count
        local = torch.zeros_like(h)
        if self.lookahead:
            for start in range(0, h.shape[1], self.window):
                part = h[:, start : start + self.window]
                local[:, start : start + self.window] = part.mean(1, keepdim=True)
        return self.head(torch.cat([h, running, local], dim=2))

    def streaming_graph(self) -> nn.Module:
        return ToyStep(self)

    def initial_state(self) -> tuple[torch.Tensor, ...]:
        return (
            torch.zeros(1, self.in_dim, self.past),
            torch.zeros(1, self.hidden),
            torch.zeros(1, 1),
        )

    def state_names(self) -> list[str]:
        return ["conv_past", "sum", "count"]


class ToyStep(nn.Module):
    def __init__(self, net: ToyStreamNet) -> None:
        super().__init__()
        self.net = net

    def forward(
        self, x: torch.Tensor, past: torch.Tensor, total: torch.Tensor, count: torch.Tensor
    ) -> tuple[torch.Tensor, ...]:
        frames = torch.cat([past, x.transpose(1, 2)], dim=2)  # [1, F, past + W]
        h = F.relu(self.net.conv(frames)).transpose(1, 2)  # [1, W, H]
        steps = torch.ones_like(h[:, :, :1]).cumsum(1) + count.unsqueeze(1)
        running = (h.cumsum(1) + total.unsqueeze(1)) / steps
        if self.net.lookahead:
            local = h.mean(1, keepdim=True).expand_as(h)
        else:
            local = torch.zeros_like(h)
        logits = self.net.head(torch.cat([h, running, local], dim=2))
        next_past = frames[:, :, frames.shape[2] - self.net.past :]
        return logits, next_past, total + h.sum(1), count + h.shape[1]


class ToyGraph(nn.Module):
    """The toy as a stateful graph: ``(x [1, W, F], *state) -> (logits [1, W, C], classes
    [1, W], *next_state)``, with ``initial_state()`` and its inputs' and outputs' names."""

    def __init__(self, net: ToyStreamNet, window: int = 30) -> None:
        super().__init__()
        self.step = net.streaming_graph().eval()
        self.state_names = [str(n) for n in net.state_names()]
        self._initial = tuple(s.detach().clone().float() for s in net.initial_state())
        self.window = int(window)
        self.input_names = ("x", *self.state_names)
        self.output_names = ("logits", "classes", *(f"next_{n}" for n in self.state_names))
        # ONNX with a dynamic window length: the same file runs full windows and the tail.
        self.dynamic_axes = {n: {1: "frames"} for n in ("x", "logits", "classes")}

    def initial_state(self) -> tuple[torch.Tensor, ...]:
        return tuple(s.clone() for s in self._initial)

    def forward(self, x: torch.Tensor, *state: torch.Tensor) -> tuple[torch.Tensor, ...]:
        logits, *next_state = self.step(x, *state)
        return (logits, logits.argmax(-1), *next_state)
