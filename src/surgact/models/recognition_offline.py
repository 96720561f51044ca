"""Offline gesture recognition: an acausal multi-stage TCN over whole trials (not real time).

``OfflineRecognizer`` labels every frame of a trial from the whole trial, past and future, in the
MS-TCN++ manner: a prediction stage (non-causal dilated residual convolutions, or a
bidirectional GRU), then refinement stages over the previous stage's softmax, each trained with
cross-entropy plus the truncated-MSE smoothing loss over log-probabilities. ``frame_step`` > 1
runs the stages at a lower frame rate (the mean of each block of ``frame_step`` frames; the
logits are repeated back to every frame), which widens the receptive field and divides the cost.
``n_models`` > 1 is a seed ensemble: independent members trained side by side (each its own
loss), whose prediction is the mean of their probabilities.

``future`` bounds what a label may see of the future (bounded-future dilated convolutions):
``None`` (the default) is the whole trial, as above; an integer is a budget of 30 Hz frames,
``future // frame_step`` model frames, spread over the layers (:func:`stage_futures`): a layer
with future ``f`` pads ``f`` frames on the right and ``(kernel_size - 1) * dilation - f`` on the
left, so a stage's future is the sum of its layers' and the final output's the sum of its
stages'. With a budget of ``b`` model frames the label of frame ``t`` (block ``t // frame_step``)
depends on the input frames up to the end of its block plus ``b * frame_step`` frames, at most
``t + frame_step - 1 + future``: ``future=0`` waits only for the end of its block (0.2 s at
``frame_step`` 6). The block mean uses only its own block's frames.

``n_classes`` may be a list of class counts: one output block per variable
(``model=context_offline``: one per COMPASS state), each with its own softmax (a refinement
stage reads the softmax of every block, the ensemble mean is taken per block).

A whole-trial run (``future=None``) has no streaming graph: it cannot be streamed or exported
(``surgact.runtime.run_folder.load_recognition`` refuses it).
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
from surgact.data.sequences import IGNORE
from surgact.errors import ConfigError
from surgact.models.network import NetFactory, build_net
from surgact.models.optim import Factory, configure, injected

FIRST_STAGES = ("tcn", "bigru")
# how a finite future budget is shared among the stages (stage_futures)
FUTURE_SPREADS = ("even", "first")


def layer_futures(n_layers: int, kernel_size: int, budget: int) -> list[int]:
    """The future (model frames) of each of a stage's layers (dilation ``2**i``) for a stage
    budget: centred kernels from the first layer on while the budget lasts, the layer where it
    runs out gets what is left (a kernel shifted towards the past), every later layer is causal.
    A budget above a stage's centred future (the whole trial in practice) is capped there."""
    futures: list[int] = []
    for i in range(n_layers):
        f = min((kernel_size - 1) // 2 * 2**i, budget)
        futures.append(f)
        budget -= f
    return futures


def stage_futures(
    n_stages: int, n_layers: int, kernel_size: int, budget: int, spread: str
) -> list[list[int]]:
    """Each stage's :func:`layer_futures` for a model-frame ``budget`` over all stages (they run
    one after the other, so their futures add up): ``even`` splits it over the stages (the
    remainder to the first ones), ``first`` gives it all to the prediction stage."""
    if spread not in FUTURE_SPREADS:
        raise ConfigError(f"model.net.future_spread={spread!r}: choose one of {FUTURE_SPREADS}")
    if spread == "first":
        shares = [budget] + [0] * (n_stages - 1)
    else:
        shares = [budget // n_stages + (i < budget % n_stages) for i in range(n_stages)]
    return [layer_futures(n_layers, kernel_size, share) for share in shares]


def smoothing_loss(logits: torch.Tensor, mask: torch.Tensor, tau: float) -> torch.Tensor:
    """MS-TCN's truncated MSE between consecutive frames' log-probabilities ``[B, T, C]``."""
    logp = F.log_softmax(logits, dim=2)
    diff = (logp[:, 1:] - logp[:, :-1].detach()) ** 2
    both = (mask[:, 1:] & mask[:, :-1]).unsqueeze(2)
    loss = diff.clamp(max=tau**2) * both
    return loss.sum() / (both.sum() * logits.shape[2]).clamp(min=1)


def log_mean_probabilities(logits: Sequence[torch.Tensor], dim: int = -1) -> torch.Tensor:
    """A seed ensemble's prediction: the log of the mean of the members' softmax probabilities
    (``logits``: one tensor per member, same shapes) along ``dim``; one member: its
    log-softmax."""
    logp = [F.log_softmax(x, dim=dim) for x in logits]
    if len(logp) == 1:
        return logp[0]
    return torch.logsumexp(torch.stack(logp), dim=0) - torch.log(torch.tensor(float(len(logp))))


class CategoricalInputs(nn.Module):
    """Numeric columns pass through; columns of category codes become one-hot blocks.

    ``categorical`` lists ``(column, codes)`` pairs (e.g. the COMPASS states, which the data
    module leaves unscaled). ``[..., F] -> [..., F']`` (``[B, T, F]``; the stream's one row
    ``[1, F]``), as gathers and comparisons only.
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
        onehot = (x.index_select(-1, self.cat_columns) == self.cat_codes).to(x.dtype)
        return torch.cat([x.index_select(-1, self.numeric), onehot], dim=-1)


def output_blocks(n_classes: int | Sequence[int]) -> list[int]:
    """The class count of each output block: ``[n_classes]``, or one per variable."""
    return [int(n_classes)] if isinstance(n_classes, int) else [int(k) for k in n_classes]


def block_softmax(logits: torch.Tensor, blocks: Sequence[int], dim: int) -> torch.Tensor:
    """The softmax of each output block of ``logits`` along ``dim``."""
    if len(blocks) == 1:
        return F.softmax(logits, dim=dim)
    return torch.cat([F.softmax(b, dim=dim) for b in logits.split(list(blocks), dim)], dim)


class AcausalResidualLayer(nn.Module):
    """MS-TCN's dilated residual layer: a centred (past and future) dilated convolution, or,
    with ``future`` set, one that sees ``future`` frames ahead (padded ``future`` on the right,
    the rest of the kernel's span on the left)."""

    def __init__(
        self,
        channels: int,
        kernel_size: int,
        dilation: int,
        dropout: float,
        future: int | None = None,
    ) -> None:
        super().__init__()
        span = (kernel_size - 1) * dilation
        self.pad = None if future is None else (span - future, future)
        pad = span // 2 if future is None else 0
        self.conv = nn.Conv1d(channels, channels, kernel_size, padding=pad, dilation=dilation)
        self.mix = nn.Conv1d(channels, channels, 1)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = x if self.pad is None else F.pad(x, self.pad)
        return x + self.dropout(self.mix(F.relu(self.conv(h))))


class AcausalStage(nn.Module):
    """One MS-TCN stage: 1x1 in, dilated residual layers (dilation 2^i), 1x1 to logits.
    ``futures``: each layer's future (None: centred kernels)."""

    def __init__(
        self,
        in_dim: int,
        channels: int,
        n_classes: int,
        n_layers: int,
        kernel_size: int,
        dropout: float,
        futures: Sequence[int] | None = None,
    ) -> None:
        super().__init__()
        self.inp = nn.Conv1d(in_dim, channels, 1)
        per_layer = futures if futures is not None else [None] * n_layers
        self.layers = nn.Sequential(
            *(
                AcausalResidualLayer(channels, kernel_size, 2**i, dropout, f)
                for i, f in enumerate(per_layer)
            )
        )
        self.out = nn.Conv1d(channels, n_classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.layers(self.inp(x)))


class BiGRUStage(nn.Module):
    """A bidirectional recurrent prediction stage: ``[B, F, T]`` -> logits ``[B, C, T]``."""

    def __init__(
        self, in_dim: int, hidden: int, n_classes: int, n_layers: int, dropout: float
    ) -> None:
        super().__init__()
        self.gru = nn.GRU(
            in_dim,
            hidden,
            n_layers,
            batch_first=True,
            bidirectional=True,
            dropout=dropout if n_layers > 1 else 0.0,
        )
        self.dropout = nn.Dropout(dropout)
        self.out = nn.Conv1d(2 * hidden, n_classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.gru(x.transpose(1, 2))[0].transpose(1, 2)
        return self.out(self.dropout(h))


class OfflineRecognizer(nn.Module):
    """``[B, T, F]`` -> every stage's logits ``[B, T', C]`` at the model's frame rate
    (``T' = ceil(T / frame_step)``); :meth:`predict` gives the final logits of every frame.
    One member of :class:`OfflineEnsemble`, which the config names and checks."""

    def __init__(
        self,
        in_dim: int,
        n_classes: int | Sequence[int],
        first_stage: str,
        channels: int,
        n_layers: int,
        n_stages: int,
        kernel_size: int,
        gru_hidden: int,
        gru_layers: int,
        dropout: float,
        feature_dropout: float,
        frame_step: int,
        categorical: Sequence[Sequence] = (),
        future: int | None = None,
        future_spread: str = "even",
    ) -> None:
        super().__init__()
        if first_stage not in FIRST_STAGES:
            raise ConfigError(
                f"model.net.first_stage={first_stage!r}: choose one of {FIRST_STAGES}"
            )
        if kernel_size % 2 == 0:
            raise ConfigError(
                f"model.net.kernel_size={kernel_size}: must be odd (a centred kernel)"
            )
        if future is not None and first_stage != "tcn":
            raise ConfigError(
                f"model.net.future={future}: a bounded future needs model.net.first_stage=tcn "
                f"(got {first_stage!r}, which reads the whole trial)"
            )
        if future is not None and future < 0:
            raise ConfigError(f"model.net.future={future}: must be >= 0 or null (whole trial)")
        self.frame_step = int(frame_step)
        self.future = future
        self.blocks = output_blocks(n_classes)
        n_classes = sum(self.blocks)
        self.futures: list[list[int]] | None = (
            None
            if future is None
            else stage_futures(n_stages, n_layers, kernel_size, future // frame_step, future_spread)
        )
        futures = self.futures or [None] * n_stages
        self.inputs = CategoricalInputs(in_dim, categorical)
        self.feature_dropout = nn.Dropout1d(feature_dropout)  # whole feature channels
        width = self.inputs.out_dim
        first: nn.Module
        if first_stage == "bigru":
            first = BiGRUStage(width, gru_hidden, n_classes, gru_layers, dropout)
        else:
            first = AcausalStage(
                width, channels, n_classes, n_layers, kernel_size, dropout, futures[0]
            )
        later = (
            AcausalStage(n_classes, channels, n_classes, n_layers, kernel_size, dropout, f)
            for f in futures[1:]
        )
        self.stages = nn.ModuleList([first, *later])

    @property
    def future_frames(self) -> int | None:
        """The 30 Hz frames past the end of its block that a label sees (None: the whole trial)."""
        if self.futures is None:
            return None
        return sum(map(sum, self.futures)) * self.frame_step

    def downsample(self, x: torch.Tensor) -> torch.Tensor:
        """``[B, T, F]`` -> ``[B, ceil(T / step), F]``: the mean of each block of frames (the
        last block padded with the last frame, so no block reads a frame of another)."""
        step = self.frame_step
        if step == 1:
            return x
        extra = -x.shape[1] % step
        if extra:
            x = torch.cat([x, x[:, -1:].expand(-1, extra, -1)], dim=1)
        return x.reshape(x.shape[0], -1, step, x.shape[2]).mean(dim=2)

    def upsample(self, logits: torch.Tensor, length: int) -> torch.Tensor:
        """Model-rate ``[B, T', C]`` -> every frame ``[B, length, C]`` (each block's value)."""
        if self.frame_step == 1:
            return logits
        return logits.repeat_interleave(self.frame_step, dim=1)[:, :length]

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        h = self.feature_dropout(self.inputs(self.downsample(x)).transpose(1, 2))
        outputs: list[torch.Tensor] = []
        for i, stage in enumerate(self.stages):
            outputs.append(stage(h if i == 0 else block_softmax(outputs[-1], self.blocks, 1)))
        return [o.transpose(1, 2) for o in outputs]

    def predict(self, x: torch.Tensor) -> torch.Tensor:
        return self.upsample(self(x)[-1], x.shape[1])


class OfflineEnsemble(nn.Module):
    """``n_models`` independent recognizers (``model.net``); ``forward`` gives each member's
    stage logits (for its own loss), :meth:`predict` the log of the mean of their probabilities
    ``[B, T, C]``. ``future`` / ``future_spread``: :class:`OfflineRecognizer`'s, the same for
    every member; ``n_classes``: theirs (a list: one output block per variable)."""

    def __init__(
        self,
        in_dim: int,
        n_classes: int | Sequence[int],
        n_models: Annotated[int, Bounds(ge=1, le=MAX_LAYERS)],
        first_stage: Annotated[str, Bounds(choices=FIRST_STAGES)],
        channels: Annotated[int, Bounds(ge=1, le=MAX_WIDTH)],
        n_layers: Annotated[int, Bounds(ge=1, le=MAX_LAYERS)],
        n_stages: Annotated[int, Bounds(ge=1, le=MAX_LAYERS)],
        kernel_size: Annotated[int, Bounds(ge=1, le=MAX_KERNEL)],
        gru_hidden: Annotated[int, Bounds(ge=1, le=MAX_WIDTH)],
        gru_layers: Annotated[int, Bounds(ge=1, le=MAX_LAYERS)],
        dropout: Annotated[float, Bounds(ge=0.0, lt=1.0)],
        feature_dropout: Annotated[float, Bounds(ge=0.0, lt=1.0)],
        frame_step: Annotated[int, Bounds(ge=1, le=MAX_KERNEL)],
        future: Annotated[int | None, Bounds(ge=0, le=MAX_WINDOW)],
        future_spread: Annotated[str, Bounds(choices=FUTURE_SPREADS)],
        categorical: Sequence[Sequence] = (),
    ) -> None:
        super().__init__()
        self.frame_step = int(frame_step)
        self.future = future
        self.blocks = output_blocks(n_classes)
        self.members = nn.ModuleList(
            OfflineRecognizer(
                in_dim,
                n_classes,
                first_stage,
                channels,
                n_layers,
                n_stages,
                kernel_size,
                gru_hidden,
                gru_layers,
                dropout,
                feature_dropout,
                frame_step,
                categorical,
                future,
                future_spread,
            )
            for _ in range(n_models)
        )

    def forward(self, x: torch.Tensor) -> list[list[torch.Tensor]]:
        return [member(x) for member in self.members]

    def predict(self, x: torch.Tensor) -> torch.Tensor:
        """The log of the members' mean probability ``[B, T, sum(blocks)]``, per block."""
        logits = [m.predict(x) for m in self.members]
        if len(self.blocks) == 1:
            return log_mean_probabilities(logits, dim=-1)
        per_block = zip(*(x.split(self.blocks, dim=-1) for x in logits), strict=True)
        return torch.cat([log_mean_probabilities(list(b), dim=-1) for b in per_block], dim=-1)


class SequenceModule(L.LightningModule):
    """What the offline network's LightningModules share (gestures here, the COMPASS states in
    :mod:`surgact.models.context_offline`): the network, built from the saved hyper-parameters;
    the training step (``_loss`` over every member's every stage; the training trials come
    augmented from the data module, ``task.datamodule.augmentation``); the optimizer and its
    schedule (``model.optimizer``, ``model.scheduler``)."""

    def _build_backbone(self, net: NetFactory, in_dim: int, outputs: int | Sequence[int]) -> None:
        """``self.net``: ``net`` (``model.net``, the network's class and settings) built with
        the data's sizes and column roles."""
        self.net, self.hparams["net"] = build_net(
            net, in_dim=in_dim, n_classes=outputs, categorical=self.hparams.categorical
        )

    def _loss(self, outputs: list[list[torch.Tensor]], y: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def training_step(self, batch: tuple[torch.Tensor, torch.Tensor], _: int) -> torch.Tensor:
        x, y = batch
        loss = self._loss(self.net(x), y)
        self.log("train/loss", loss, on_step=False, on_epoch=True, prog_bar=True)
        return loss

    def configure_optimizers(self):
        return configure(self.parameters(), self.hparams.optimizer, self.hparams.scheduler)


class OfflineRecognitionModule(SequenceModule):
    """Lightning wrapper of :class:`OfflineEnsemble` (one member by default): every member's
    every stage gets cross-entropy on every frame + the smoothing loss at the model's rate."""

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
        distill: dict | None,
        categorical: Sequence[Sequence] = (),
        position_columns: Sequence[int] = (),
        meta: dict | None = None,
        val_metrics: MetricCollection | None = None,
    ) -> None:
        """``net``: ``model.net``, an :class:`OfflineEnsemble` partial. ``position_columns``:
        passed by the fold runner to every sequence model; unused. ``val_metrics``: per-trial
        segmental metrics for validation (the fold runner passes
        ``surgact.metrics.segmentation_metrics()``; default: frame accuracy only). ``decoder``:
        the online decoder of a bounded-future network's labels (``surgact.models.decoding``;
        ``none`` by default), chosen by the fold runner on validation or fixed to
        ``decoder_params``. ``distill``:
        ``model.distill`` (:meth:`set_teacher`); its ``weight`` and ``temperature`` are used
        here, the teacher is given by the fold runner."""
        super().__init__()
        self.save_hyperparameters(ignore=["net", "val_metrics", "optimizer", "scheduler"])
        self.hparams["optimizer"], self.hparams["scheduler"] = injected(optimizer, scheduler)
        self._build_backbone(net, in_dim, n_classes)
        self.n_classes = n_classes
        self.val_metrics = val_metrics or MetricCollection(
            {"acc": MulticlassAccuracy(n_classes, average="micro")}
        )
        self._teacher: list[nn.Module] = []  # a list: not a submodule, not in the checkpoint
        if distill and distill.get("teacher") is not None:
            weight, temperature = distill.get("weight"), distill.get("temperature")
            if not (isinstance(weight, (int, float)) and weight >= 0):
                raise ConfigError(f"model.distill.weight={weight!r}: a number >= 0")
            if not (isinstance(temperature, (int, float)) and temperature > 0):
                raise ConfigError(f"model.distill.temperature={temperature!r}: a number > 0")

    @property
    def distilling(self) -> bool:
        d = self.hparams.get("distill") or {}
        return d.get("teacher") is not None and bool(d.get("weight"))

    def set_teacher(self, teacher: nn.Module) -> None:
        """The fold's offline teacher (frozen, eval mode): its per-frame probabilities at the
        temperature supervise every stage of every member (a KL term beside the cross-entropy
        and smoothing)."""
        teacher.eval().requires_grad_(False)
        self._teacher = [teacher]

    def training_step(self, batch: tuple[torch.Tensor, torch.Tensor], _: int) -> torch.Tensor:
        x, y = batch
        outputs = self.net(x)
        loss = self._loss(outputs, y)
        if self.distilling:
            if not self._teacher:
                raise ConfigError("model.distill.teacher is set but no teacher was given")
            teacher = self._teacher[0].to(x.device)
            with torch.no_grad():
                target = teacher.predict(x)  # [B, T, C] logits of every frame
            kd = self._distill_loss(outputs, target, y)
            self.log("train/distill", kd, on_step=False, on_epoch=True)
            loss = loss + self.hparams.distill["weight"] * kd
        self.log("train/loss", loss, on_step=False, on_epoch=True, prog_bar=True)
        return loss

    def _distill_loss(
        self, outputs: list[list[torch.Tensor]], target: torch.Tensor, y: torch.Tensor
    ) -> torch.Tensor:
        """KL(teacher || student) of the tempered per-frame distributions, times ``T^2`` (the
        gradient scale of the cross-entropy), over the labelled frames, every member's every
        stage, averaged over the members."""
        temperature = float(self.hparams.distill["temperature"])
        mask = (y != IGNORE).to(target.dtype)
        teacher = F.log_softmax(target / temperature, dim=-1)
        loss = torch.zeros((), device=y.device)
        for member, stages in zip(self.net.members, outputs, strict=True):
            for logits in stages:
                student = F.log_softmax(member.upsample(logits, y.shape[1]) / temperature, -1)
                kl = F.kl_div(student, teacher, log_target=True, reduction="none").sum(-1)
                loss = loss + (kl * mask).sum() / mask.sum().clamp(min=1.0)
        return loss * temperature**2 / len(outputs)

    def _loss(self, outputs: list[list[torch.Tensor]], y: torch.Tensor) -> torch.Tensor:
        hp = self.hparams
        step = self.net.frame_step
        mask = (y != IGNORE)[:, ::step]  # a block counts when its first frame is labelled
        loss = torch.zeros((), device=y.device)
        for member, stages in zip(self.net.members, outputs, strict=True):
            for logits in stages:
                full = member.upsample(logits, y.shape[1])
                loss = loss + F.cross_entropy(
                    full.reshape(-1, self.n_classes), y.reshape(-1), ignore_index=IGNORE
                )
                if hp.smooth_weight:
                    loss = loss + hp.smooth_weight * smoothing_loss(logits, mask, hp.smooth_tau)
        return loss / len(outputs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Final log-probabilities ``[B, T, C]``: the log of the members' mean probability
        (argmax: the labels)."""
        return self.net.predict(x)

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
