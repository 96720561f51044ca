"""Gesture recognition: TCN transform -> transformer encoder -> per-frame gesture logits."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import lightning as L
import torch
import torch.nn.functional as F
from torch import nn
from torchmetrics.classification import MulticlassAccuracy

from surgact.config import heads_divide, register_model_schema, setting
from surgact.errors import ConfigError
from surgact.models.encoder import SinusoidalPositions, adam_with_noam, transformer_encoder
from surgact.models.tcn import TemporalConvTransform

SCORING = ("frame", "window")


@register_model_schema(
    "surgact.models.recognition.RecognitionModule", heads_divide("d_model", "n_heads")
)
@dataclasses.dataclass
class RecognitionSchema:
    """The settings of ``model=recognition`` and their ranges (checked before any data is read)."""

    d_model: int = setting(ge=1)
    n_layers: int = setting(ge=1)
    n_heads: int = setting(ge=1)
    ff_dim: int = setting(ge=1)
    dropout: float = setting(ge=0.0, lt=1.0)
    tcn_channels: list[int] = setting(ge=1)
    kernel_size: int = setting(ge=1)
    pool_kernel: int = setting(ge=1)
    pool_stride: int = setting(ge=1)
    scoring: str = setting(choices=SCORING)
    lr_factor: float = setting(gt=0.0)
    warmup_steps: int = setting(ge=1)
    weight_decay: float = setting(ge=0.0)


class GestureRecognizer(nn.Module):
    """``[B, T, D]`` features -> ``[B, T, C]`` logits (frame scoring) or ``[B, C]`` (window)."""

    def __init__(
        self,
        in_dim: int,
        n_classes: int,
        d_model: int = 60,
        n_layers: int = 3,
        n_heads: int = 2,
        ff_dim: int = 128,
        dropout: float = 0.1,
        tcn_channels: Sequence[int] = (64, 64),
        kernel_size: int = 5,
        pool_kernel: int = 3,
        pool_stride: int = 1,
        scoring: str = "frame",
    ) -> None:
        super().__init__()
        if scoring not in SCORING:
            raise ConfigError(f"model.scoring={scoring!r}: choose one of {SCORING}")
        self.scoring = scoring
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


class RecognitionModule(L.LightningModule):
    """Lightning wrapper: cross-entropy per frame (or per window), Adam + Noam schedule.

    ``n_classes``: the number of gesture classes, or a list of class counts, one per output
    variable (the COMPASS states of ``model=context``): one block of logits each, the loss the
    mean of the blocks' cross-entropies, predictions ``[B, T, V]``.
    """

    def __init__(
        self,
        in_dim: int,
        n_classes: int | Sequence[int],
        d_model: int,
        n_layers: int,
        n_heads: int,
        ff_dim: int,
        dropout: float,
        tcn_channels: Sequence[int],
        kernel_size: int,
        pool_kernel: int,
        pool_stride: int,
        lr_factor: float,
        warmup_steps: int,
        weight_decay: float,
        scoring: str = "frame",
        meta: dict | None = None,
    ) -> None:
        super().__init__()
        # meta (features, classes, fold, scaler) travels in the checkpoint for safe reuse.
        self.save_hyperparameters()
        self.per_variable = not isinstance(n_classes, int)
        self.blocks = [int(k) for k in n_classes] if self.per_variable else [int(n_classes)]
        if self.per_variable and scoring != "frame":
            raise ConfigError(f"model.scoring={scoring!r}: per-variable outputs score frames")
        self.net = GestureRecognizer(
            in_dim, sum(self.blocks), d_model, n_layers, n_heads, ff_dim, dropout,
            list(tcn_channels), kernel_size, pool_kernel, pool_stride, scoring,
        )  # fmt: skip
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
        hp = self.hparams
        return adam_with_noam(
            self.parameters(), hp.d_model, hp.warmup_steps, hp.lr_factor, hp.weight_decay
        )
