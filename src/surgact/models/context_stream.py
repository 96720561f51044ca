"""Streaming context recognition: the streaming gesture recognizer's backbone
(``StreamRecognizer``: a causal TCN over the trial's whole past, 1 s lookahead) with one block of
logits per COMPASS state variable.

The holding, contact and needle states last many seconds and follow from what came before, which
the 1 s window model (``model=context``) cannot see. Loss: on every stage, the mean of the
variables' cross-entropies (optionally class-balanced) plus the MS-TCN smoothing loss of each
variable's block. Streaming (``net.streaming_graph()``) is the gesture recognizer's contract: the
logits of all blocks side by side, ``[1, W, sum(n_states)]``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated

import torch
import torch.nn.functional as F
from torchmetrics import Metric
from torchmetrics.classification import MulticlassAccuracy

from surgact.config import Bounds
from surgact.models.context_offline import balanced_weights
from surgact.models.network import NetFactory
from surgact.models.optim import Factory, injected
from surgact.models.recognition_stream import IGNORE, StreamModule, smoothing_loss


class ContextStreamModule(StreamModule):
    """``[B, T, F]`` frame features -> per-variable logits; predictions ``[B, T, V]``."""

    def __init__(
        self,
        in_dim: int,
        n_classes: Sequence[int],
        net: NetFactory,
        optimizer: Factory,
        scheduler: Factory | None,
        smooth_weight: Annotated[float, Bounds(ge=0.0)],
        smooth_tau: Annotated[float, Bounds(gt=0.0)],
        relative_positions: bool,
        class_balance: Annotated[float, Bounds(ge=0.0)],
        categorical: Sequence[Sequence] = (),
        position_columns: Sequence[int] = (),
        class_counts: Sequence[Sequence[int]] | None = None,
        meta: dict | None = None,
        val_metrics: Metric | None = None,
    ) -> None:
        """``class_counts``: training frames per state of each variable (the fold runner passes
        them), weighted by ``class_balance`` (0: plain cross-entropy). ``val_metrics``: a metric
        updated with one validation trial's ``[T, V]`` predictions and targets whose ``compute``
        gives ``acc``, ``f1``, ``edit`` (``surgact.metrics.ContextMetrics``; default: accuracy)."""
        super().__init__()
        self.save_hyperparameters(ignore=["net", "val_metrics", "optimizer", "scheduler"])
        self.hparams["optimizer"], self.hparams["scheduler"] = injected(optimizer, scheduler)
        self.n_states = [int(k) for k in n_classes]  # one class count per state variable
        self._build_backbone(net, in_dim, self.n_states)
        counts = class_counts or [[1] * k for k in self.n_states]
        for j, c in enumerate(counts):
            self.register_buffer(f"weight_{j}", balanced_weights(c, class_balance), False)
        self.val_metrics = val_metrics
        self.val_acc = torch.nn.ModuleList(
            MulticlassAccuracy(k, average="micro") for k in self.n_states
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Final logits of every variable side by side ``[B, T, sum(n_states)]``."""
        return self.net(x)[-1]

    def split(self, logits: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return torch.split(logits, self.n_states, dim=-1)

    def frame_predictions(self, x: torch.Tensor) -> torch.Tensor:
        """State class index of every variable per frame ``[B, T, V]``."""
        return torch.stack([block.argmax(-1) for block in self.split(self(x))], dim=-1)

    def _loss(self, outputs: list[torch.Tensor], y: torch.Tensor) -> torch.Tensor:
        mask = y[..., 0] != IGNORE
        hp = self.hparams
        loss = torch.zeros((), device=y.device)
        for logits in outputs:
            blocks = self.split(logits)
            ce = [
                F.cross_entropy(
                    b.reshape(-1, b.shape[-1]),
                    y[..., j].reshape(-1),
                    weight=getattr(self, f"weight_{j}"),
                    ignore_index=IGNORE,
                )
                for j, b in enumerate(blocks)
            ]
            loss = loss + torch.stack(ce).mean()
            if hp.smooth_weight:
                smooth = torch.stack([smoothing_loss(b, mask, hp.smooth_tau) for b in blocks])
                loss = loss + hp.smooth_weight * smooth.mean()
        return loss

    def validation_step(self, batch: tuple[torch.Tensor, torch.Tensor], _: int) -> None:
        x, y = batch  # one whole validation trial
        outputs = self.net(x)
        self.log("val/loss", self._loss(outputs[-1:], y), on_epoch=True, batch_size=y.shape[1])
        pred = torch.stack([b.argmax(-1) for b in self.split(outputs[-1])], dim=-1)[0]
        if self.val_metrics is not None:
            self.val_metrics.update(pred, y[0])
        for j, acc in enumerate(self.val_acc):
            acc.update(pred[:, j], y[0, :, j])

    def on_validation_epoch_end(self) -> None:
        if self.val_metrics is not None:
            scores = {k: float(self.val_metrics.compute()[k]) for k in ("acc", "f1", "edit")}
            self.val_metrics.reset()
        else:
            scores = {"acc": 100 * float(torch.stack([a.compute() for a in self.val_acc]).mean())}
        for acc in self.val_acc:
            acc.reset()
        if self.trainer.sanity_checking:
            return
        for name, value in scores.items():
            self.log(f"val/{name}", value, prog_bar=name == "acc")
        # one number for model selection: the mean over the metrics of the variables' means
        self.log("val/score", sum(scores.values()) / len(scores))
