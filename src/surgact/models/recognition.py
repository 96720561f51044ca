"""Gesture recognition: TCN transform -> transformer encoder -> per-frame gesture logits."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated

import lightning as L
import torch
import torch.nn.functional as F
from torch import nn
from torchmetrics.classification import MulticlassAccuracy

from surgact.config import (
    MAX_HEADS,
    MAX_KERNEL,
    MAX_LAYERS,
    MAX_WIDTH,
    Bounds,
    heads_divide,
    register_checks,
)
from surgact.errors import ConfigError
from surgact.models.encoder import SinusoidalPositions, transformer_encoder
from surgact.models.network import NetFactory, build_net
from surgact.models.optim import Factory, configure, injected
from surgact.models.tcn import TemporalConvTransform

SCORING = ("frame", "window")


class GestureRecognizer(nn.Module):
    """``[B, T, D]`` features -> ``[B, T, C]`` logits (frame scoring) or ``[B, C]`` (window)."""

    def __init__(
        self,
        in_dim: int,
        n_classes: int,
        d_model: Annotated[int, Bounds(ge=1, le=MAX_WIDTH)],
        n_layers: Annotated[int, Bounds(ge=1, le=MAX_LAYERS)],
        n_heads: Annotated[int, Bounds(ge=1, le=MAX_HEADS)],
        ff_dim: Annotated[int, Bounds(ge=1, le=MAX_WIDTH)],
        dropout: Annotated[float, Bounds(ge=0.0, lt=1.0)],
        tcn_channels: Annotated[Sequence[int], Bounds(ge=1, le=MAX_WIDTH)],
        kernel_size: Annotated[int, Bounds(ge=1, le=MAX_KERNEL)],
        pool_kernel: Annotated[int, Bounds(ge=1, le=MAX_KERNEL)],
        pool_stride: Annotated[int, Bounds(ge=1, le=MAX_KERNEL)],
        scoring: Annotated[str, Bounds(choices=SCORING)],
    ) -> None:
        super().__init__()
        if scoring not in SCORING:
            raise ConfigError(f"model.net.scoring={scoring!r}: choose one of {SCORING}")
        self.scoring = scoring
        self.d_model = d_model
        self.tcn = TemporalConvTransform(
            in_dim, tcn_channels, d_model, kernel_size, pool_kernel, pool_stride, dropout
        )
        self.positions = SinusoidalPositions(d_model)
        self.encoder = transformer_encoder(d_model, n_layers, n_heads, ff_dim, dropout)
        self.head = nn.Linear(d_model, n_classes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        length = x.shape[1]
        h = self.encoder(self.positions(self.tcn(x)))
        if self.scoring == "window":
            return self.head(h.max(dim=1).values)
        if h.shape[1] != length:  # strided pooling: bring the sequence back to frame rate
            h = F.interpolate(h.transpose(1, 2), size=length, mode="nearest").transpose(1, 2)
        return self.head(h)


def window_majority(labels: torch.Tensor, n_classes: int) -> torch.Tensor:
    """The most frequent label of each window ``[B, T] -> [B]`` (ties: the smallest class)."""
    return F.one_hot(labels, n_classes).sum(dim=1).argmax(dim=1)


register_checks(GestureRecognizer, heads_divide("d_model", "n_heads"))


class RecognitionModule(L.LightningModule):
    """Lightning wrapper: cross-entropy per frame (or per window), Adam + Noam schedule.

    ``net``: the network's class and settings (``model.net``, a partial that Hydra builds;
    :mod:`surgact.models.network`), given ``in_dim`` and the class count here. ``n_classes``:
    the number of gesture classes, or a list of class counts, one per output variable (the
    COMPASS states of ``model=context``): one block of logits each, the loss the mean of the
    blocks' cross-entropies, predictions ``[B, T, V]``.
    """

    def __init__(
        self,
        in_dim: int,
        n_classes: int | Sequence[int],
        net: NetFactory,
        optimizer: Factory,
        scheduler: Factory | None,
        meta: dict | None = None,
    ) -> None:
        super().__init__()
        # meta (features, classes, fold, scaler) travels in the checkpoint for safe reuse.
        self.save_hyperparameters(ignore=["net", "optimizer", "scheduler"])
        self.hparams["optimizer"], self.hparams["scheduler"] = injected(optimizer, scheduler)
        self.per_variable = not isinstance(n_classes, int)
        self.blocks = [int(k) for k in n_classes] if self.per_variable else [int(n_classes)]
        self.net, self.hparams["net"] = build_net(net, in_dim=in_dim, n_classes=sum(self.blocks))
        if self.per_variable and self.net.scoring != "frame":
            raise ConfigError(
                f"model.net.scoring={self.net.scoring!r}: per-variable outputs score frames"
            )
        self.n_classes = sum(self.blocks)
        self.n_states = self.blocks  # the per-variable class counts (model=context)
        accuracies = [MulticlassAccuracy(k, average="micro") for k in self.blocks]
        self.val_acc = torch.nn.ModuleList(accuracies) if self.per_variable else accuracies[0]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)

    def split(self, logits: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The logits of each output variable."""
        return torch.split(logits, self.blocks, dim=-1)

    def _loss(self, logits: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        if self.per_variable:
            losses = [
                F.cross_entropy(block.reshape(-1, block.shape[-1]), y[..., j].reshape(-1))
                for j, block in enumerate(self.split(logits))
            ]
            return torch.stack(losses).mean()
        if self.net.scoring == "window":
            return F.cross_entropy(logits, window_majority(y, self.n_classes))
        return F.cross_entropy(logits.reshape(-1, self.n_classes), y.reshape(-1))

    def frame_predictions(self, x: torch.Tensor) -> torch.Tensor:
        """Class index per frame ``[B, T]`` (per variable: ``[B, T, V]``); window scoring
        repeats the window's label."""
        logits = self(x)
        if self.per_variable:
            return torch.stack([block.argmax(-1) for block in self.split(logits)], dim=-1)
        if self.net.scoring == "window":
            return logits.argmax(-1, keepdim=True).expand(-1, x.shape[1])
        return logits.argmax(-1)

    def training_step(self, batch: tuple[torch.Tensor, torch.Tensor], _: int) -> torch.Tensor:
        x, y = batch
        loss = self._loss(self(x), y)
        self.log("train/loss", loss, on_step=False, on_epoch=True, prog_bar=True)
        return loss

    def validation_step(self, batch: tuple[torch.Tensor, torch.Tensor], _: int) -> None:
        x, y = batch
        if not self.per_variable:
            self.log("val/loss", self._loss(self(x), y), on_epoch=True, prog_bar=True)
            self.val_acc(self.frame_predictions(x).reshape(-1), y.reshape(-1))
            self.log("val/acc", self.val_acc, on_epoch=True, prog_bar=True)
            return
        logits = self(x)
        self.log("val/loss", self._loss(logits, y), on_epoch=True, prog_bar=True)
        for j, (block, acc) in enumerate(zip(self.split(logits), self.val_acc, strict=True)):
            acc(block.argmax(-1).reshape(-1), y[..., j].reshape(-1))
            self.log(f"val/acc_{j}", acc, on_epoch=True)

    def predict_step(self, batch: tuple[torch.Tensor, ...], _: int) -> torch.Tensor:
        return self.frame_predictions(batch[0])

    def configure_optimizers(self):
        return configure(self.parameters(), self.hparams.optimizer, self.hparams.scheduler)
