"""Executional-error detectors of ``task=errors``.

* Segment mode (``model=errors``, :class:`SegmentErrorModule`): a gesture segment, resampled to a
  fixed number of steps, goes through a shared 1-D convolutional trunk (mean and max pooled, with
  the segment's log duration); one logit per gesture (the per-gesture heads: the row of the
  segment's gesture) says "erroneous", and one logit per gesture and error mode where the labels
  have modes (trained on the rated modes only, an auxiliary loss).
* Online mode (``model=errors_online``, :class:`OnlineErrorModule`): a causal GRU over the trial's
  frames (its features, the current gesture one-hot and the time since the gesture began)
  carries the past across gestures; at every frame its per-gesture head gives the probability
  that the current gesture is erroneous. The output at frame t depends on frames <= t only.
"""

from __future__ import annotations

import lightning as L
import torch
import torch.nn.functional as F
from torch import nn
from torchmetrics.classification import BinaryAUROC

from surgact.models.network import NetFactory, build_net
from surgact.models.optim import Factory, configure, injected


def _pos_weight(rate: float | None) -> torch.Tensor | None:
    if rate is None or not 0.0 < rate < 1.0:
        return None
    return torch.tensor((1.0 - rate) / rate)


class SegmentErrorNet(nn.Module):
    """Shared trunk over a resampled segment, per-gesture (and per-gesture-mode) heads."""

    def __init__(
        self,
        in_dim: int,
        n_gestures: int,
        n_modes: int,
        channels: int,
        kernel_size: int,
        n_layers: int,
        hidden: int,
        dropout: float,
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = in_dim
        for i in range(n_layers):
            dilation = 2**i
            layers += [
                nn.Conv1d(
                    width,
                    channels,
                    kernel_size,
                    padding=dilation * (kernel_size // 2),
                    dilation=dilation,
                ),
                nn.BatchNorm1d(channels),
                nn.ReLU(),
                nn.Dropout(dropout),
            ]
            width = channels
        self.trunk = nn.Sequential(*layers)
        self.embed = nn.Sequential(
            nn.Linear(2 * channels + 1 + n_gestures, hidden),
            nn.ReLU(),
            nn.Dropout(dropout),
        )
        self.n_gestures, self.n_modes = n_gestures, n_modes
        self.error_head = nn.Linear(hidden, n_gestures)
        self.mode_head = nn.Linear(hidden, n_gestures * n_modes) if n_modes else None

    def forward(
        self, x: torch.Tensor, log_duration: torch.Tensor, gesture: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``x [B, L, D]`` -> error logits ``[B]`` and mode logits ``[B, M]`` (or None)."""
        h = self.trunk(x.transpose(1, 2))
        pooled = torch.cat([h.mean(2), h.amax(2), log_duration[:, None]], dim=1)
        onehot = F.one_hot(gesture, self.n_gestures).to(x.dtype)
        z = self.embed(torch.cat([pooled, onehot], dim=1))
        rows = torch.arange(len(gesture))
        logit = self.error_head(z)[rows, gesture]
        modes = None
        if self.mode_head is not None:
            modes = self.mode_head(z).view(-1, self.n_gestures, self.n_modes)[rows, gesture]
        return logit, modes


class SegmentErrorModule(L.LightningModule):
    """Segment mode: BCE on "erroneous" (positives weighted by the training error rate), plus
    ``mode_weight`` times the BCE of the rated modes. Validation logs ``val/loss`` and
    ``val/auroc`` (the validation trials of the training users)."""

    def __init__(
        self,
        in_dim: int,
        gestures: list[int],
        modes: list[str],
        net: NetFactory,
        optimizer: Factory,
        scheduler: Factory | None,
        mode_weight: float,
        blend: dict,
        error_rate: float | None = None,
        meta: dict | None = None,
    ) -> None:
        """``blend``: ``model.blend`` of the config (the segment's probability mixed with the
        errors_hgb baseline's, as a plain mapping): the fold runner
        (:mod:`surgact.experiment.tasks.errors`) does the blend; the module only records it in
        its hyperparameters."""
        super().__init__()
        self.save_hyperparameters(ignore=["net", "optimizer", "scheduler"])
        self.hparams["optimizer"], self.hparams["scheduler"] = injected(optimizer, scheduler)
        sizes = {"in_dim": in_dim, "n_gestures": len(gestures), "n_modes": len(modes)}
        self.net, self.hparams["net"] = build_net(net, **sizes)
        self.register_buffer(
            "pos_weight", _pos_weight(error_rate) if error_rate else torch.tensor(1.0)
        )
        self.val_auroc = BinaryAUROC()

    def forward(self, x, log_duration, gesture):  # noqa: ANN001, ANN201
        return self.net(x, log_duration, gesture)

    def _loss(self, batch: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        x, dur, gesture, y, modes = batch
        logit, mode_logits = self(x, dur, gesture)
        loss = F.binary_cross_entropy_with_logits(logit, y, pos_weight=self.pos_weight)
        if mode_logits is not None and self.hparams.mode_weight > 0:
            rated = modes >= 0
            if rated.any():
                mode_loss = F.binary_cross_entropy_with_logits(
                    mode_logits[rated], modes[rated].to(mode_logits.dtype)
                )
                loss = loss + self.hparams.mode_weight * mode_loss
        return loss, logit

    def training_step(self, batch, batch_idx):  # noqa: ANN001, ANN201
        loss, _ = self._loss(batch)
        self.log("train/loss", loss, on_epoch=True, on_step=False, batch_size=len(batch[0]))
        return loss

    def validation_step(self, batch, batch_idx):  # noqa: ANN001, ANN201
        loss, logit = self._loss(batch)
        self.val_auroc.update(torch.sigmoid(logit), batch[3].long())
        self.log("val/loss", loss, on_epoch=True, on_step=False, batch_size=len(batch[0]))
        self.log("val/auroc", self.val_auroc, on_epoch=True, on_step=False)

    @torch.inference_mode()
    def probabilities(
        self, dataset: torch.utils.data.TensorDataset
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """P(erroneous) ``[N]`` and P(mode) ``[N, M]`` of a segment tensor set, in eval mode."""
        self.eval()
        x, dur, gesture = dataset.tensors[:3]
        logit, modes = self(x, dur, gesture)
        mode_p = torch.sigmoid(modes) if modes is not None else torch.zeros(len(x), 0)
        return torch.sigmoid(logit), mode_p

    def configure_optimizers(self):  # noqa: ANN201
        return configure(self.parameters(), self.hparams.optimizer, self.hparams.scheduler)


class OnlineErrorNet(nn.Module):
    """Causal GRU over frames -> a per-gesture "current gesture erroneous" logit per frame."""

    def __init__(
        self, in_dim: int, n_gestures: int, hidden: int, layers: int, dropout: float
    ) -> None:
        super().__init__()
        self.n_gestures = n_gestures
        self.inp = nn.Sequential(
            nn.Linear(in_dim + n_gestures + 1, hidden), nn.ReLU(), nn.Dropout(dropout)
        )
        self.gru = nn.GRU(hidden, hidden, num_layers=layers, batch_first=True)
        self.head = nn.Linear(hidden, n_gestures)

    def forward(
        self,
        x: torch.Tensor,
        gesture: torch.Tensor,
        elapsed: torch.Tensor,
        state: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``x [B, T, D]``, ``gesture [B, T]`` (-1: none), ``elapsed [B, T]`` s -> logits
        ``[B, T]`` (the current gesture's head) and the GRU state."""
        known = gesture.clamp(min=0)
        onehot = F.one_hot(known, self.n_gestures).to(x.dtype) * (gesture >= 0)[..., None]
        z = self.inp(torch.cat([x, onehot, torch.log1p(elapsed)[..., None]], dim=-1))
        h, state = self.gru(z, state)
        logits = self.head(h).gather(-1, known[..., None])[..., 0]
        return logits, state


class OnlineErrorModule(L.LightningModule):
    """Online mode: BCE at every frame inside a labelled segment (the segment's label), so the
    probability should rise as the evidence of an error comes in. Trains on crops of trials."""

    def __init__(
        self,
        in_dim: int,
        gestures: list[int],
        modes: list[str],
        net: NetFactory,
        optimizer: Factory,
        scheduler: Factory | None,
        max_false_alarms: float,
        error_rate: float | None = None,
        meta: dict | None = None,
    ) -> None:
        """``max_false_alarms``: the share of the validation trials' normal gestures the alarm
        threshold may flag (the fold runner chooses the threshold with it)."""
        super().__init__()
        if not 0.0 <= max_false_alarms <= 1.0:
            raise ValueError(f"max_false_alarms={max_false_alarms}: a share in [0, 1]")
        self.save_hyperparameters(ignore=["net", "optimizer", "scheduler"])
        self.hparams["optimizer"], self.hparams["scheduler"] = injected(optimizer, scheduler)
        self.net, self.hparams["net"] = build_net(net, in_dim=in_dim, n_gestures=len(gestures))
        self.register_buffer(
            "pos_weight", _pos_weight(error_rate) if error_rate else torch.tensor(1.0)
        )

    def forward(self, x, gesture, elapsed, state=None):  # noqa: ANN001, ANN201
        return self.net(x, gesture, elapsed, state)

    def _loss(self, batch: tuple[torch.Tensor, ...]) -> torch.Tensor:
        x, gesture, elapsed, target = batch
        logits, _ = self(x, gesture, elapsed)
        scored = target >= 0
        return F.binary_cross_entropy_with_logits(
            logits[scored], target[scored], pos_weight=self.pos_weight
        )

    def training_step(self, batch, batch_idx):  # noqa: ANN001, ANN201
        loss = self._loss(batch)
        self.log("train/loss", loss, on_epoch=True, on_step=False, batch_size=1)
        return loss

    def validation_step(self, batch, batch_idx):  # noqa: ANN001, ANN201
        self.log("val/loss", self._loss(batch), on_epoch=True, on_step=False, batch_size=1)

    @torch.inference_mode()
    def frame_probabilities(self, x, gesture, elapsed) -> torch.Tensor:  # noqa: ANN001
        """P(current gesture erroneous) ``[T]`` at every frame of one trial (``[T, D]`` etc.)."""
        self.eval()
        logits, _ = self(x[None], gesture[None], elapsed[None])
        return torch.sigmoid(logits[0])

    def configure_optimizers(self):  # noqa: ANN201
        return configure(self.parameters(), self.hparams.optimizer, self.hparams.scheduler)
