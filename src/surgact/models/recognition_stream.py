"""The LightningModules of the whole-trial gesture recognizers and their loss.

``StreamRecognitionModule`` (``model=recognition_stream``) trains a
:class:`~surgact.models.stream_network.StreamEnsemble` (the causal recognizer and its seed
ensemble, :mod:`surgact.models.stream_network`): cross-entropy on every stage + MS-TCN's
smoothing loss, each member its own loss. ``StreamModule`` and ``GestureSequenceModule`` are
what it shares with ``model=context_stream`` and ``model=recognition_offline``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated

import lightning as L
import torch
import torch.nn.functional as F
from torchmetrics import MetricCollection
from torchmetrics.classification import MulticlassAccuracy

from surgact.config import Bounds
from surgact.models.network import NetFactory, build_net
from surgact.models.optim import Factory, configure, injected
from surgact.models.stream_network import StreamEnsemble

IGNORE = -100  # label of padding frames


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
    ``net``: a :class:`~surgact.models.stream_network.StreamEnsemble` (each member its own loss,
    their mean; the prediction their log mean probability) or, in checkpoints from before it, a
    :class:`~surgact.models.stream_network.StreamRecognizer`.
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
