"""The causal gesture recognizer: a causal backbone over the whole past + a 1 s lookahead.

``StreamRecognizer`` labels every frame of a trial from the trial's whole past (carried state:
the causal convolutions' input buffers, or a GRU's hidden state) and, with ``lookahead`` > 0,
from the rest of the frame's tumbling window of ``lookahead`` frames (windows from the trial's
first frame; the frames after the last full window form one shorter window that ends at the
trial's last frame). ``lookahead=0`` is strictly causal: a label per frame on arrival. It streams
through :mod:`surgact.models.stream_graph` (``streaming_graph()``); the logits equal the offline
``forward`` over the whole trial (test_recognition_stream).

``n_classes`` may be a list of class counts: the logits are then one block per output variable
(e.g. the COMPASS states of ``model=context_stream``), side by side, and a later stage refines
each block's own softmax.

``StreamEnsemble`` (``model.net`` of ``model=recognition_stream``) is a seed ensemble of
``n_models`` such recognizers trained side by side, each with its own loss; its prediction is the
log of the mean of the members' probabilities, and it streams as one graph of the same contract
(every member on its own slice of the state). One member (the default) is the plain recognizer.
The LightningModule that trains them: :mod:`surgact.models.recognition_stream`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated

import torch
import torch.nn.functional as F
from torch import nn

from surgact.config import MAX_KERNEL, MAX_LAYERS, MAX_WIDTH, MAX_WINDOW, Bounds
from surgact.errors import ConfigError
from surgact.models.stream_graph import StreamingGraph
from surgact.models.stream_layers import (
    CategoricalInputs,
    CausalStage,
    GRUStage,
    RelativeToStart,
    WindowRefiner,
)

BACKBONES = ("tcn", "gru")


class StreamRecognizer(nn.Module):
    """``[B, T, F]`` -> per-stage logits ``[B, T, C]`` (the last one is the prediction)."""

    def __init__(
        self,
        in_dim: int,
        n_classes: int | Sequence[int],
        backbone: Annotated[str, Bounds(choices=BACKBONES)],
        channels: Annotated[int, Bounds(ge=1, le=MAX_WIDTH)],
        n_layers: Annotated[int, Bounds(ge=1, le=MAX_LAYERS)],
        n_stages: Annotated[int, Bounds(ge=1, le=MAX_LAYERS)],
        kernel_size: Annotated[int, Bounds(ge=1, le=MAX_KERNEL)],
        gru_hidden: Annotated[int, Bounds(ge=1, le=MAX_WIDTH)],
        gru_layers: Annotated[int, Bounds(ge=1, le=MAX_LAYERS)],
        dropout: Annotated[float, Bounds(ge=0.0, lt=1.0)],
        lookahead: Annotated[int, Bounds(ge=0, le=MAX_WINDOW)],
        refine_hidden: Annotated[int, Bounds(ge=1, le=MAX_WIDTH)],
        categorical: Sequence[Sequence] = (),
        relative_columns: Sequence[int] = (),
    ) -> None:
        super().__init__()
        # output blocks: one of n_classes, or one per variable (a list of class counts)
        self.blocks = (
            [int(n_classes)] if isinstance(n_classes, int) else [int(k) for k in n_classes]
        )
        n_classes = sum(self.blocks)
        if backbone not in BACKBONES:
            raise ConfigError(f"model.net.backbone={backbone!r}: choose one of {BACKBONES}")
        if lookahead < 0 or n_stages < 1:
            raise ConfigError(
                f"model.net.lookahead={lookahead}, n_stages={n_stages}: need >= 0, >= 1"
            )
        self.origin = RelativeToStart(in_dim, relative_columns) if relative_columns else None
        self.inputs = CategoricalInputs(in_dim, categorical)
        self.in_dropout = nn.Dropout(dropout)
        first: nn.Module
        if backbone == "gru":
            first = GRUStage(self.inputs.out_dim, gru_hidden, n_classes, gru_layers)
            width = gru_hidden
        else:
            first = CausalStage(
                self.inputs.out_dim, channels, n_classes, n_layers, kernel_size, dropout
            )
            width = channels
        later = [
            CausalStage(n_classes, channels, n_classes, n_layers, kernel_size, dropout)
            for _ in range(n_stages - 1)
        ]
        self.stages = nn.ModuleList([first, *later])
        self.lookahead = int(lookahead)
        final_width = channels if later else width
        self.refiner = (
            WindowRefiner(final_width, n_classes, refine_hidden, dropout) if lookahead else None
        )

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Offline, whole sequences from their first frame: every stage's logits ``[B, T, C]``."""
        if self.origin is not None:
            x = self.origin(x)
        h = self.in_dropout(self.inputs(x)).transpose(1, 2)
        outputs: list[torch.Tensor] = []
        for i, stage in enumerate(self.stages):
            h, logits = stage(h if i == 0 else self.probabilities(outputs[-1]))
            outputs.append(logits)
        if self.refiner is not None:
            outputs.append(self.refiner(h, self.lookahead))
        return [o.transpose(1, 2) for o in outputs]

    def predict(self, x: torch.Tensor) -> torch.Tensor:
        """The prediction: the last stage's logits ``[B, T, C]``."""
        return self(x)[-1]

    def probabilities(self, logits: torch.Tensor) -> torch.Tensor:
        """The softmax of each output block of ``[B, C, T]`` logits (a later stage's input)."""
        if len(self.blocks) == 1:
            return F.softmax(logits, dim=1)
        return torch.cat([F.softmax(b, dim=1) for b in logits.split(self.blocks, dim=1)], dim=1)

    def initial_state(self) -> tuple[torch.Tensor, ...]:
        first = self.origin.initial_state(1) if self.origin is not None else []
        return (*first, *(s for stage in self.stages for s in stage.initial_state(1)))

    def state_names(self) -> list[str]:
        names = ["origin", "started"] if self.origin is not None else []
        for i, stage in enumerate(self.stages):
            names += [f"stage{i}_state{j}" for j in range(len(stage.initial_state(1)))]
        return names

    def step(self, x: torch.Tensor, *state: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The next ``W`` frames ``[1, W, F]`` given the carried state (see the module doc)."""
        new_state: list[torch.Tensor] = []
        offset = 0
        if self.origin is not None:
            x, new_state = self.origin.step(x, state[:2])
            offset = 2
        h = self.inputs(x).transpose(1, 2)
        logits = h
        for i, stage in enumerate(self.stages):
            n = len(stage.initial_state(1))
            stage_in = h if i == 0 else self.probabilities(logits)
            h, logits, s = stage.step(stage_in, state[offset : offset + n])
            new_state += s
            offset += n
        if self.refiner is not None:
            logits = self.refiner.forward_window(h)
        return (logits.transpose(1, 2), *new_state)

    def streaming_graph(self) -> StreamingGraph:
        return StreamingGraph(self)


def log_mean_probabilities(logits: Sequence[torch.Tensor], dim: int = -1) -> torch.Tensor:
    """A seed ensemble's prediction: the log of the mean of the members' softmax probabilities
    (``logits``: one tensor per member, same shapes) along ``dim``; one member: its
    log-softmax."""
    logp = [F.log_softmax(x, dim=dim) for x in logits]
    if len(logp) == 1:
        return logp[0]
    return torch.logsumexp(torch.stack(logp), dim=0) - torch.log(torch.tensor(float(len(logp))))


class StreamEnsemble(nn.Module):
    """``n_models`` independent :class:`StreamRecognizer` members (the other settings: each
    member's). ``forward`` gives each member's stage logits (for its own loss), :meth:`predict`
    and :meth:`step` the log of the mean of the members' probabilities; the state is the
    members' state side by side (names prefixed ``m0_``, ``m1_``, ...).

    One member (``n_models=1``) is the plain recognizer: its logits, state and state names as
    they are (bit-identical results; the runtime's ring form applies to it, see
    :func:`plain_recognizer`)."""

    def __init__(
        self,
        in_dim: int,
        n_classes: int,
        n_models: Annotated[int, Bounds(ge=1, le=MAX_LAYERS)],
        backbone: Annotated[str, Bounds(choices=BACKBONES)],
        channels: Annotated[int, Bounds(ge=1, le=MAX_WIDTH)],
        n_layers: Annotated[int, Bounds(ge=1, le=MAX_LAYERS)],
        n_stages: Annotated[int, Bounds(ge=1, le=MAX_LAYERS)],
        kernel_size: Annotated[int, Bounds(ge=1, le=MAX_KERNEL)],
        gru_hidden: Annotated[int, Bounds(ge=1, le=MAX_WIDTH)],
        gru_layers: Annotated[int, Bounds(ge=1, le=MAX_LAYERS)],
        dropout: Annotated[float, Bounds(ge=0.0, lt=1.0)],
        lookahead: Annotated[int, Bounds(ge=0, le=MAX_WINDOW)],
        refine_hidden: Annotated[int, Bounds(ge=1, le=MAX_WIDTH)],
        categorical: Sequence[Sequence] = (),
        relative_columns: Sequence[int] = (),
    ) -> None:
        super().__init__()
        if n_models < 1:
            raise ConfigError(f"model.net.n_models={n_models}: need >= 1")
        self.members = nn.ModuleList(
            StreamRecognizer(
                in_dim,
                n_classes,
                backbone=backbone,
                channels=channels,
                n_layers=n_layers,
                n_stages=n_stages,
                kernel_size=kernel_size,
                gru_hidden=gru_hidden,
                gru_layers=gru_layers,
                dropout=dropout,
                lookahead=lookahead,
                refine_hidden=refine_hidden,
                categorical=categorical,
                relative_columns=relative_columns,
            )
            for _ in range(n_models)
        )
        self.lookahead = int(lookahead)
        self._n_state = [len(m.state_names()) for m in self.members]

    def forward(self, x: torch.Tensor) -> list[list[torch.Tensor]]:
        """Offline: every member's stage logits ``[B, T, C]``."""
        return [member(x) for member in self.members]

    def combine(self, logits: Sequence[torch.Tensor]) -> torch.Tensor:
        """The members' final logits ``[..., C]`` as one prediction: the log of their mean
        probability; a lone member's logits as they are (the same softmax and argmax)."""
        if len(logits) == 1:
            return logits[0]
        return log_mean_probabilities(logits, dim=-1)

    def predict(self, x: torch.Tensor) -> torch.Tensor:
        """Offline, whole sequences: the ensemble's logits ``[B, T, C]``."""
        return self.combine([member.predict(x) for member in self.members])

    def initial_state(self) -> tuple[torch.Tensor, ...]:
        return tuple(s for member in self.members for s in member.initial_state())

    def state_names(self) -> list[str]:
        if len(self.members) == 1:
            return self.members[0].state_names()
        return [f"m{i}_{n}" for i, m in enumerate(self.members) for n in m.state_names()]

    def step(self, x: torch.Tensor, *state: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The next ``W`` frames ``[1, W, F]``: every member steps on its own slice of the
        state; ``(ensemble logits, *every member's new state)``."""
        logits: list[torch.Tensor] = []
        new_state: list[torch.Tensor] = []
        offset = 0
        for member, n in zip(self.members, self._n_state, strict=True):
            out = member.step(x, *state[offset : offset + n])
            logits.append(out[0])
            new_state += out[1:]
            offset += n
        return (self.combine(logits), *new_state)

    def streaming_graph(self) -> StreamingGraph:
        return StreamingGraph(self)


def plain_recognizer(net: nn.Module) -> nn.Module:
    """The network the runtime's faster forms (:mod:`surgact.runtime.tcn_ring`) may stand in
    for: a one-member :class:`StreamEnsemble`'s member (its step is the member's), else
    ``net`` (an ensemble of several has no faster form: the contract graph streams it)."""
    if isinstance(net, StreamEnsemble) and len(net.members) == 1:
        return net.members[0]
    return net
