"""Streaming gesture recognition: a causal backbone over the whole past + a 1 s lookahead.

``StreamRecognizer`` labels every frame of a trial from the trial's whole past (carried state:
the causal convolutions' input buffers, or a GRU's hidden state) and, with ``lookahead`` > 0,
from the rest of the frame's tumbling window of ``lookahead`` frames (windows from the trial's
first frame; the frames after the last full window form one shorter window that ends at the
trial's last frame). ``lookahead=0`` is strictly causal: a label per frame on arrival.

Streaming contract (``streaming_graph``): ``graph(features[1, W, F], *state) -> (logits[1, W, C],
*new_state)`` with ``graph.initial_state()`` (zeros, batch 1) and ``graph.state_names()``. Feed a
trial's tumbling windows in order (W = ``lookahead``), then the remaining frames, if any, as one
last call with W = their number (< ``lookahead``); with ``lookahead=0`` any W works (e.g. 1 per
frame). The logits equal the offline ``forward`` over the whole trial (test_recognition_stream).

``n_classes`` may be a list of class counts: the logits are then one block per output variable
(e.g. the COMPASS states of ``model=context_stream``), side by side, and a later stage refines
each block's own softmax.

``StreamEnsemble`` (``model.net`` of ``model=recognition_stream``) is a seed ensemble of
``n_models`` such recognizers trained side by side, each with its own loss; its prediction is the
log of the mean of the members' probabilities, and it streams as one graph of the same contract
(every member on its own slice of the state). One member (the default) is the plain recognizer.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated

import lightning as L
import torch
import torch.nn.functional as F
from torch import nn
from torchmetrics import MetricCollection
from torchmetrics.classification import MulticlassAccuracy

from surgact.config import MAX_KERNEL, MAX_LAYERS, MAX_WIDTH, MAX_WINDOW, Bounds
from surgact.errors import ConfigError
from surgact.models.network import NetFactory, build_net
from surgact.models.optim import Factory, configure, injected
from surgact.models.stream_layers import CausalStage, RelativeToStart, WindowRefiner

BACKBONES = ("tcn", "gru")
IGNORE = -100  # label of padding frames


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


def is_stateful(net: object) -> bool:
    """Whether a network streams with carried state: it offers the streaming contract
    (``streaming_graph()``, ``initial_state()``, ``state_names()``; e.g. ``StreamRecognizer``)."""
    return all(
        callable(getattr(net, a, None)) for a in ("streaming_graph", "initial_state", "state_names")
    )


class StreamingGraph(nn.Module):
    """The recognizer (or ensemble) as one window step: ``(features, *state) -> (logits,
    *new_state)``."""

    def __init__(self, net: StreamRecognizer | StreamEnsemble) -> None:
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


def smoothing_loss(logits: torch.Tensor, mask: torch.Tensor, tau: float) -> torch.Tensor:
    """MS-TCN's truncated MSE between consecutive frames' log-probabilities ``[B, T, C]``."""
    logp = F.log_softmax(logits, dim=2)
    diff = (logp[:, 1:] - logp[:, :-1].detach()) ** 2
    both = (mask[:, 1:] & mask[:, :-1]).unsqueeze(2)
    loss = diff.clamp(max=tau**2) * both
    return loss.sum() / (both.sum() * logits.shape[2]).clamp(min=1)


class StreamModule(L.LightningModule):
    """What the gesture and the context stream modules share: the backbone, built from the
    saved hyper-parameters; the training step (``_loss`` over every stage; the training crops
    come augmented from the data module, ``task.datamodule.augmentation``); AdamW with cosine
    decay over the epochs."""

    def _build_backbone(self, net: NetFactory, in_dim: int, outputs: int | Sequence[int]) -> None:
        """``self.net``: ``net`` (``model.net``, the backbone's class and settings) built with the
        data's sizes and column roles."""
        hp = self.hparams
        sizes = {}
        if "relative_positions" in hp:  # the models with that setting (not the offline one)
            sizes["relative_columns"] = list(hp.position_columns) if hp.relative_positions else []
        self.net, self.hparams["net"] = build_net(
            net, in_dim=in_dim, n_classes=outputs, categorical=hp.categorical, **sizes
        )

    def _loss(self, outputs: list[torch.Tensor], y: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def training_step(self, batch: tuple[torch.Tensor, torch.Tensor], _: int) -> torch.Tensor:
        x, y = batch
        loss = self._loss(self.net(x), y)
        self.log("train/loss", loss, on_step=False, on_epoch=True, prog_bar=True)
        return loss

    def configure_optimizers(self):
        return configure(self.parameters(), self.hparams.optimizer, self.hparams.scheduler)


class GestureSequenceModule(StreamModule):
    """What the whole-trial gesture recognizers share (the streaming one here and the offline
    one, ``surgact.models.recognition_offline``): cross-entropy on every stage + smoothing loss,
    validation on whole trials (``val/score``), per-frame argmax predictions."""

    n_classes: int

    def _init_gestures(self, n_classes: int, val_metrics: MetricCollection | None) -> None:
        self.n_classes = n_classes
        self.val_metrics = val_metrics or MetricCollection(
            {"acc": MulticlassAccuracy(n_classes, average="micro")}
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Final logits ``[B, T, C]``: the network's prediction (an ensemble's: the log of its
        members' mean probability; argmax: the labels)."""
        return self.net.predict(x)

    def _loss(self, outputs: list[torch.Tensor], y: torch.Tensor) -> torch.Tensor:
        mask = y != IGNORE
        hp = self.hparams
        loss = torch.zeros((), device=y.device)
        for logits in outputs:
            loss = loss + F.cross_entropy(
                logits.reshape(-1, self.n_classes), y.reshape(-1), ignore_index=IGNORE
            )
            if hp.smooth_weight:
                loss = loss + hp.smooth_weight * smoothing_loss(logits, mask, hp.smooth_tau)
        return loss

    def validation_step(self, batch: tuple[torch.Tensor, torch.Tensor], _: int) -> None:
        x, y = batch  # one whole validation trial
        logits = self(x)
        loss = F.cross_entropy(logits.reshape(-1, self.n_classes), y.reshape(-1))
        self.log("val/loss", loss, on_epoch=True, prog_bar=True, batch_size=y.numel())
        self.val_metrics.update(logits[0].argmax(-1), y[0])

    def on_validation_epoch_end(self) -> None:
        if self.trainer.sanity_checking:
            self.val_metrics.reset()
            return
        scores = {k: float(v) for k, v in self.val_metrics.compute().items()}
        self.val_metrics.reset()
        for name, value in scores.items():
            self.log(f"val/{name}", value, prog_bar=name == "acc")
        if {"edit", "f1@10"} <= set(scores):
            # one number for model selection: frame accuracy and segment quality, equal weights
            self.log("val/score", (scores["acc"] + scores["edit"] + scores["f1@10"]) / 3)

    def frame_predictions(self, x: torch.Tensor) -> torch.Tensor:
        return self(x).argmax(-1)


class StreamRecognitionModule(GestureSequenceModule):
    """Lightning wrapper: cross-entropy on every stage + smoothing loss, Adam, cosine decay.
    ``net``: a :class:`StreamEnsemble` (each member its own loss, their mean; the prediction
    their log mean probability) or, in checkpoints from before it, a :class:`StreamRecognizer`.
    """

    def __init__(
        self,
        in_dim: int,
        n_classes: int,
        net: NetFactory,
        optimizer: Factory,
        scheduler: Factory | None,
        smooth_weight: Annotated[float, Bounds(ge=0.0)],
        smooth_tau: Annotated[float, Bounds(gt=0.0)],
        decoder: str,
        decoder_params: dict | None,
        relative_positions: bool,
        categorical: Sequence[Sequence] = (),
        position_columns: Sequence[int] = (),
        meta: dict | None = None,
        val_metrics: MetricCollection | None = None,
    ) -> None:
        """``val_metrics``: per-trial segmental metrics for validation (the fold runner passes
        ``surgact.metrics.segmentation_metrics()``; default: frame accuracy only). ``decoder``:
        the online decoder the fold runner chooses on validation (``surgact.models.decoding``),
        or fixes to ``decoder_params``."""
        super().__init__()
        self.save_hyperparameters(ignore=["net", "val_metrics", "optimizer", "scheduler"])
        self.hparams["optimizer"], self.hparams["scheduler"] = injected(optimizer, scheduler)
        self._build_backbone(net, in_dim, n_classes)
        self._init_gestures(n_classes, val_metrics)

    def _loss(
        self, outputs: list[torch.Tensor] | list[list[torch.Tensor]], y: torch.Tensor
    ) -> torch.Tensor:
        """The mean over the members of each one's loss (a plain recognizer: its own)."""
        members = outputs if isinstance(self.net, StreamEnsemble) else [outputs]
        loss = super()._loss(members[0], y)
        for stages in members[1:]:
            loss = loss + super()._loss(stages, y)
        return loss / len(members)
