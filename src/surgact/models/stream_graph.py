"""The streaming contract of a stateful network, and a trial streamed through it.

``graph(features[1, W, F], *state) -> (logits[1, W, C], *new_state)`` with
``graph.initial_state()`` (zeros, batch 1) and ``graph.state_names()``. Feed a trial's tumbling
windows in order (W = the network's ``lookahead``), then the remaining frames, if any, as one last
call with W = their number (< ``lookahead``); with ``lookahead=0`` any W works (e.g. 1 per
frame). A network offers it through ``streaming_graph()`` (:mod:`surgact.models.stream_network`).
"""

from __future__ import annotations

import torch
from torch import nn


def is_stateful(net: object) -> bool:
    """Whether a network streams with carried state: it offers the streaming contract
    (``streaming_graph()``, ``initial_state()``, ``state_names()``; e.g. ``StreamRecognizer``)."""
    return all(
        callable(getattr(net, a, None)) for a in ("streaming_graph", "initial_state", "state_names")
    )


class StreamingGraph(nn.Module):
    """The recognizer (or ensemble; ``net``: a ``StreamRecognizer`` or ``StreamEnsemble``) as
    one window step: ``(features, *state) -> (logits, *new_state)``."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net
        self.window = net.lookahead or 1

    def forward(self, features: torch.Tensor, *state: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return self.net.step(features, *state)

    def initial_state(self) -> tuple[torch.Tensor, ...]:
        return self.net.initial_state()

    def state_names(self) -> list[str]:
        return self.net.state_names()


def stream_trial(graph: StreamingGraph, features: torch.Tensor) -> torch.Tensor:
    """Logits ``[T, C]`` of one trial ``[T, F]`` fed window by window (then the remainder)."""
    state = graph.initial_state()
    out = []
    for start in range(0, features.shape[0], graph.window):
        logits, *state = graph(features[None, start : start + graph.window], *state)
        out.append(logits[0])
    return torch.cat(out)
