"""Context recognition on the bounded-future offline network (``model=context_offline``).

The five COMPASS states of every frame from the frame features a live system has, by the
gesture recognizer's network (:class:`~surgact.models.recognition_offline.OfflineEnsemble`:
the multi-stage TCN at ``frame_step``, its future bounded by ``model.net.future``) with one
output block per state variable, each its own softmax. A finite future streams
(:class:`~surgact.runtime.bounded_stream.BoundedFutureStep`, one call per frame block), which
the live context path (:mod:`surgact.runtime.context_pipeline`) runs before the gesture
recognizer: with ``future=0`` a frame's states are known at the end of its frame block.

Loss: on every member's every stage, the mean of the variables' cross-entropies (optionally
class-balanced) on every frame, plus the smoothing loss of each variable's block at the model's
frame rate; the members' mean.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated

import torch
import torch.nn.functional as F
from torchmetrics import Metric
from torchmetrics.classification import MulticlassAccuracy

from surgact.config import Bounds
from surgact.models.network import NetFactory
from surgact.models.optim import Factory, injected
from surgact.models.recognition_offline import IGNORE, SequenceModule, smoothing_loss


def balanced_weights(counts: Sequence[int], power: float) -> torch.Tensor:
    """Class weights ``(count / mean count) ** -power`` (classes never seen: weight 0), mean 1
    over the seen classes; ``power=0``: all ones."""
    c = torch.as_tensor([float(n) for n in counts])
    seen = c > 0
    w = torch.zeros_like(c)
    w[seen] = (c[seen] / c[seen].mean()) ** -power
    w[seen] = w[seen] / w[seen].mean()
    return w


class OfflineContextModule(SequenceModule):
    """``[B, T, F]`` frame features -> per-variable log-probabilities side by side
    ``[B, T, sum(n_states)]``; predictions ``[B, T, V]``."""

    def __init__(
        self,
        in_dim: int,
        n_classes: Sequence[int],
        net: NetFactory,
        optimizer: Factory,
        scheduler: Factory | None,
        smooth_weight: Annotated[float, Bounds(ge=0.0)],
        smooth_tau: Annotated[float, Bounds(gt=0.0)],
        class_balance: Annotated[float, Bounds(ge=0.0)],
        categorical: Sequence[Sequence] = (),
        position_columns: Sequence[int] = (),
        class_counts: Sequence[Sequence[int]] | None = None,
        meta: dict | None = None,
        val_metrics: Metric | None = None,
    ) -> None:
        """``net``: ``model.net``, an :class:`~surgact.models.recognition_offline.OfflineEnsemble`
        partial, built with one output block per variable (``n_classes``: their class counts).
        ``class_counts``: training frames per state of each variable (the fold runner passes
        them), weighted by ``class_balance`` (0: plain cross-entropy). ``position_columns``:
        passed by the fold runner to every sequence model; unused. ``val_metrics``: updated with
        one validation trial's ``[T, V]`` predictions and targets, its ``compute`` giving
        ``acc``, ``f1``, ``edit`` (``surgact.metrics.ContextMetrics``; default: accuracy)."""
        super().__init__()
        self.save_hyperparameters(ignore=["net", "val_metrics", "optimizer", "scheduler"])
        self.hparams["optimizer"], self.hparams["scheduler"] = injected(optimizer, scheduler)
        self.n_states = [int(k) for k in n_classes]
        self._build_backbone(net, in_dim, self.n_states)
        counts = class_counts or [[1] * k for k in self.n_states]
        for j, c in enumerate(counts):
            self.register_buffer(f"weight_{j}", balanced_weights(c, class_balance), False)
        self.val_metrics = val_metrics
        self.val_acc = torch.nn.ModuleList(
            MulticlassAccuracy(k, average="micro") for k in self.n_states
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Every variable's log-probabilities of every frame side by side (the members' mean)."""
        return self.net.predict(x)

    def split(self, logits: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return torch.split(logits, self.n_states, dim=-1)

    def frame_predictions(self, x: torch.Tensor) -> torch.Tensor:
        """State class index of every variable per frame ``[B, T, V]``."""
        return torch.stack([block.argmax(-1) for block in self.split(self(x))], dim=-1)

    def _loss(self, outputs: list[list[torch.Tensor]], y: torch.Tensor) -> torch.Tensor:
        hp = self.hparams
        step = self.net.frame_step
        mask = (y[..., 0] != IGNORE)[:, ::step]  # a block counts when its first frame does
        loss = torch.zeros((), device=y.device)
        for member, stages in zip(self.net.members, outputs, strict=True):
            for logits in stages:
                full = self.split(member.upsample(logits, y.shape[1]))
                ce = [
                    F.cross_entropy(
                        b.reshape(-1, b.shape[-1]),
                        y[..., j].reshape(-1),
                        weight=getattr(self, f"weight_{j}"),
                        ignore_index=IGNORE,
                    )
                    for j, b in enumerate(full)
                ]
                loss = loss + torch.stack(ce).mean()
                if hp.smooth_weight:
                    blocks = self.split(logits)
                    smooth = torch.stack([smoothing_loss(b, mask, hp.smooth_tau) for b in blocks])
                    loss = loss + hp.smooth_weight * smooth.mean()
        return loss / len(outputs)

    def validation_step(self, batch: tuple[torch.Tensor, torch.Tensor], _: int) -> None:
        x, y = batch  # one whole validation trial
        self.log("val/loss", self._loss(self.net(x), y), on_epoch=True, batch_size=y.shape[1])
        pred = self.frame_predictions(x)[0]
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
