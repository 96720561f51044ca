"""Gesture + trajectory prediction: transformer encoder-decoder with two heads (paper III-C).

Encoder: the observed features ``[B, obs, D]`` -> linear projection to ``d_model`` + sinusoidal
positions -> transformer encoder (no TCN transform). Decoder (non-autoregressive, one pass):
its input sequence is ``obs + pred`` tokens. Observed token ``t`` = projection of the raw
(normalized) input features at ``t`` + embedding of the observed gesture at ``t``; future token
``k`` = a learned query for horizon ``k`` + projection of [last observed features, embedding of
the last observed gesture]. Positions run on over both parts. The decoder self-attends over the
whole sequence (everything in it is observed, so no mask is needed) and cross-attends to the
encoder output (memory). The heads read the ``pred`` future tokens. Why: the decoder sees the
gestures and raw features of every observed step (not just a summary), the future tokens start
from the most recent state, and all steps come out of one forward pass (real-time friendly, no
exposure bias from feeding back its own predictions).

Persistence skip (``persistence_init``, with observed gestures only): the gesture logits get
``w * one_hot(last observed gesture)`` added, ``w`` learned (initialized to
``persistence_init``; 0 disables it). Gestures last seconds, so "the gesture continues" is the
right prior; the network learns the transitions on top of it instead of first having to learn
to copy its input. The trajectory counterpart is the ``offset`` target of the DataModule
(an output of zero means "the tool stays where it is").

Gesture history beyond the window (``history``, from the observed gestures of the whole trial
so far, see ``surgact.data.forecast``): ``elapsed`` (how long the current gesture has lasted,
as ``log1p`` and linear features of the seconds) and ``past`` (embeddings of the last
``past_segments`` gestures before the current one, one slot embedding each) are summed into a
context vector added to every future token. Why: when a gesture ends depends on how long it
has lasted, and what comes next on the Suturing grammar, neither visible in a 1 s window.
``pace`` (the mean length of the trial's completed gestures so far, its log, the current
gesture's elapsed time over it, and whether it is known yet): surgeons differ mostly in pace,
and a gesture's end is better told by how long it has lasted *for this surgeon*.

Gesture head (``gesture_head``): ``steps`` scores the classes of every future step;
``transition`` predicts *when* the gesture first changes (one of the ``pred`` steps, or "no
change in the horizon") and *to what* (a class other than the current one). The per-step
distribution is ``P(step k = current) = P(change after k)``, ``P(step k = c) = P(change at or
before k) * P(next = c)``: at most one change per horizon, no flicker by construction, and
"no change" is the easy default (its logit starts at ``no_change_init``). Trained with the
cross-entropy of the change time plus that of the next gesture (windows with a change only).
"""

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
    MAX_LAYERS,
    MAX_WIDTH,
    MAX_WINDOW,
    Bounds,
    heads_divide,
    register_checks,
)
from surgact.data.forecast import first_change, history_of
from surgact.models.encoder import SinusoidalPositions, transformer_encoder
from surgact.models.network import NetFactory, build_net
from surgact.models.optim import Factory, configure, injected

TARGET_MODES = ("offset", "absolute")
HISTORY_INPUTS = ("elapsed", "past", "pace")
GESTURE_HEADS = ("steps", "transition")
STEPS_PER_S = 10.0  # prediction timeline (10 Hz)


class GesturePredictor(nn.Module):
    """``(x_obs [B, obs, D], g_obs [B, obs])`` -> ``(logits [B, pred, C], y [B, pred, 6])``."""

    def __init__(
        self,
        in_dim: int,
        n_classes: int,
        d_model: Annotated[int, Bounds(ge=1, le=MAX_WIDTH)],
        enc_layers: Annotated[int, Bounds(ge=1, le=MAX_LAYERS)],
        enc_heads: Annotated[int, Bounds(ge=1, le=MAX_HEADS)],
        dec_layers: Annotated[int, Bounds(ge=1, le=MAX_LAYERS)],
        dec_heads: Annotated[int, Bounds(ge=1, le=MAX_HEADS)],
        ff_dim: Annotated[int, Bounds(ge=1, le=MAX_WIDTH)],
        dropout: Annotated[float, Bounds(ge=0.0, lt=1.0)],
        persistence_init: float,
        history: Sequence[str],
        past_segments: Annotated[int, Bounds(ge=0, le=MAX_WINDOW)],
        gesture_head: Annotated[str, Bounds(choices=GESTURE_HEADS)],
        no_change_init: float,
        pred: int = 10,
        use_gestures: bool = True,
        n_coords: int = 6,
    ) -> None:
        super().__init__()
        unknown = sorted(set(history) - set(HISTORY_INPUTS))
        if unknown:
            raise ValueError(f"history={list(history)}: unknown {unknown}, use {HISTORY_INPUTS}")
        if gesture_head not in GESTURE_HEADS:
            raise ValueError(f"gesture_head={gesture_head!r}: choose one of {GESTURE_HEADS}")
        if (history or gesture_head == "transition") and not use_gestures:
            raise ValueError("history and gesture_head=transition need observed gestures (g)")
        self.history = tuple(history)
        self.d_model = d_model
        self.gesture_head_kind = gesture_head
        self.pred = pred
        self.use_gestures = use_gestures
        self.input_proj = nn.Linear(in_dim, d_model)
        self.positions = SinusoidalPositions(d_model)
        self.encoder = transformer_encoder(d_model, enc_layers, enc_heads, ff_dim, dropout)
        self.raw_proj = nn.Linear(in_dim, d_model)
        self.gesture_emb = nn.Embedding(n_classes, d_model) if use_gestures else None
        self.queries = nn.Parameter(torch.randn(pred, d_model) * 0.02)
        self.state_proj = nn.Linear(in_dim + (d_model if use_gestures else 0), d_model)
        layer = nn.TransformerDecoderLayer(
            d_model, dec_heads, dim_feedforward=ff_dim, dropout=dropout, batch_first=True
        )
        self.decoder = nn.TransformerDecoder(layer, dec_layers)
        self.gesture_head = nn.Linear(d_model, n_classes)
        self.trajectory_head = nn.Linear(d_model, n_coords)
        self.n_classes = n_classes
        self.persistence = (
            nn.Parameter(torch.tensor(float(persistence_init)))
            if use_gestures and persistence_init and gesture_head == "steps"
            else None
        )
        self.elapsed_proj = nn.Linear(2, d_model) if "elapsed" in self.history else None
        self.pace_proj = nn.Linear(3, d_model) if "pace" in self.history else None
        self.past_segments = int(past_segments) if "past" in self.history else 0
        if self.past_segments:
            self.past_emb = nn.Embedding(n_classes + 1, d_model)  # index 0: no such segment
            self.past_slots = nn.Parameter(torch.randn(self.past_segments, d_model) * 0.02)
        if gesture_head == "transition":
            self.change_head = nn.Linear(d_model, 1)  # change at step k, one logit per step
            self.no_change_head = nn.Linear(d_model, 1)
            nn.init.constant_(self.no_change_head.bias, float(no_change_init))
            self.next_head = nn.Linear(d_model, n_classes)

    def context(self, history: dict[str, torch.Tensor] | None) -> torch.Tensor | None:
        """History context vector ``[B, d_model]`` (None when the model uses no history)."""
        if not self.history:
            return None
        if history is None:
            raise ValueError(f"this model uses gesture history {self.history}: pass history")
        parts = []
        if self.elapsed_proj is not None:
            seconds = history["elapsed"].float().unsqueeze(-1) / STEPS_PER_S
            parts.append(self.elapsed_proj(torch.cat([torch.log1p(seconds), seconds / 10], -1)))
        if self.past_segments:
            past = history["past"][:, : self.past_segments] + 1
            parts.append((self.past_emb(past) + self.past_slots).sum(1))
        if self.pace_proj is not None:
            pace = history["pace"].float()
            known = (pace > 0).to(pace.dtype)
            progress = history["elapsed"].float() / pace.clamp_min(1.0) * known
            features = [torch.log1p(pace / STEPS_PER_S), torch.log1p(progress), known]
            parts.append(self.pace_proj(torch.stack(features, -1)))
        return torch.stack(parts).sum(0)

    def future_states(
        self,
        x_obs: torch.Tensor,
        g_obs: torch.Tensor | None = None,
        history: dict[str, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """Decoder outputs of the future tokens ``[B, pred, d_model]``."""
        memory = self.encoder(self.positions(self.input_proj(x_obs)))
        observed = self.raw_proj(x_obs)
        state = [x_obs[:, -1]]
        if self.gesture_emb is not None:
            if g_obs is None:
                raise ValueError("this model uses observed gestures: pass g_obs")
            emb = self.gesture_emb(g_obs)
            observed = observed + emb
            state.append(emb[:, -1])
        future = self.queries.unsqueeze(0) + self.state_proj(torch.cat(state, -1)).unsqueeze(1)
        context = self.context(history)
        if context is not None:
            future = future + context.unsqueeze(1)
        tokens = self.positions(torch.cat([observed, future], dim=1))
        return self.decoder(tokens, memory)[:, -self.pred :]

    def transition_logits(
        self, h: torch.Tensor, g_obs: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Change-time logits ``[B, pred + 1]`` (last: no change) and next-gesture logits
        ``[B, C]`` (the current gesture excluded)."""
        pooled = h.mean(1)
        time = torch.cat([self.change_head(h).squeeze(-1), self.no_change_head(pooled)], -1)
        current = F.one_hot(g_obs[:, -1], self.n_classes).bool()
        following = self.next_head(pooled).masked_fill(current, float("-inf"))
        return time, following

    def step_log_probs(
        self, time: torch.Tensor, following: torch.Tensor, g_obs: torch.Tensor
    ) -> torch.Tensor:
        """Per-step class log-probabilities ``[B, pred, C]`` of the transition formulation."""
        changed_by = torch.cumsum(time.softmax(-1)[:, :-1], -1).clamp(0.0, 1.0)  # [B, pred]
        probs = changed_by.unsqueeze(-1) * following.softmax(-1).unsqueeze(1)
        current = F.one_hot(g_obs[:, -1], self.n_classes).to(probs.dtype).unsqueeze(1)
        probs = probs + (1.0 - changed_by).unsqueeze(-1) * current
        return torch.log(probs.clamp_min(1e-8))

    def gesture_logits(self, h: torch.Tensor, g_obs: torch.Tensor | None) -> torch.Tensor:
        if self.gesture_head_kind == "transition":
            return self.step_log_probs(*self.transition_logits(h, g_obs), g_obs)
        logits = self.gesture_head(h)
        if self.persistence is not None:
            last = F.one_hot(g_obs[:, -1], self.n_classes).to(logits.dtype)
            logits = logits + self.persistence * last.unsqueeze(1)
        return logits

    def forward(
        self,
        x_obs: torch.Tensor,
        g_obs: torch.Tensor | None = None,
        history: dict[str, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.future_states(x_obs, g_obs, history)
        return self.gesture_logits(h, g_obs), self.trajectory_head(h)


register_checks(GesturePredictor, heads_divide("d_model", "enc_heads", "dec_heads"))


class PredictionModule(L.LightningModule):
    """Multitask loss ``CE + traj_weight * cumulative L2``; Adam + the Noam schedule.

    The cumulative L2 is the squared error of the normalized regression target summed over the
    ``pred`` steps and 6 coordinates of a window, averaged over windows. ``target_*`` undo the
    DataModule's target normalization so that :meth:`predict_positions` returns metres.
    """

    def __init__(
        self,
        in_dim: int,
        n_classes: int,
        net: NetFactory,
        traj_weight: Annotated[float, Bounds(ge=0.0)],
        optimizer: Factory,
        scheduler: Factory | None,
        obs: int = 10,
        pred: int = 10,
        use_gestures: bool = True,
        target_mode: str = "offset",
        target_mean: Sequence[float] = (0.0,) * 6,
        target_std: Sequence[float] = (1.0,) * 6,
        meta: dict | None = None,
    ) -> None:
        """``net``: the network's class and settings (``model.net``, a partial that Hydra builds;
        :mod:`surgact.models.network`), given the data's sizes here."""
        super().__init__()
        if target_mode not in TARGET_MODES:
            raise ValueError(f"target_mode={target_mode!r}: choose one of {TARGET_MODES}")
        # meta (features, classes, fold, scalers) travels in the checkpoint for safe reuse.
        self.save_hyperparameters(ignore=["net", "optimizer", "scheduler"])
        self.hparams["optimizer"], self.hparams["scheduler"] = injected(optimizer, scheduler)
        self.net, self.hparams["net"] = build_net(
            net, in_dim=in_dim, n_classes=n_classes, pred=pred, use_gestures=use_gestures
        )
        self.n_classes = n_classes
        self.register_buffer("target_mean", torch.tensor(list(target_mean), dtype=torch.float32))
        self.register_buffer("target_std", torch.tensor(list(target_std), dtype=torch.float32))
        self.val_acc = MulticlassAccuracy(n_classes, average="micro")

    def forward(
        self,
        x_obs: torch.Tensor,
        g_obs: torch.Tensor | None = None,
        history: dict[str, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        return self.net(x_obs, g_obs, history)

    def to_metres(self, y: torch.Tensor, pos_obs: torch.Tensor) -> torch.Tensor:
        """Normalized regression output ``[B, pred, 6]`` -> positions in metres."""
        positions = y * self.target_std + self.target_mean
        if self.hparams.target_mode == "offset":
            positions = positions + pos_obs[:, -1:, :]
        return positions

    def predict_positions(
        self,
        x_obs: torch.Tensor,
        g_obs: torch.Tensor,
        pos_obs: torch.Tensor,
        history: dict[str, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Class index per future step ``[B, pred]`` and positions in metres ``[B, pred, 6]``."""
        logits, y = self(x_obs, g_obs, history)
        return logits.argmax(-1), self.to_metres(y, pos_obs)

    def _losses(self, batch: Sequence[torch.Tensor]) -> dict[str, torch.Tensor]:
        x_obs, g_obs, g_fut, y_fut = batch[:4]
        h = self.net.future_states(x_obs, g_obs, history_of(batch))
        y = self.net.trajectory_head(h)
        if self.net.gesture_head_kind == "transition":
            time, following = self.net.transition_logits(h, g_obs)
            k_change = first_change(g_fut, g_obs[:, -1])  # pred = no change in the horizon
            changed = k_change < g_fut.shape[1]
            index = k_change.clamp(max=g_fut.shape[1] - 1).unsqueeze(1)
            next_target = torch.where(changed, g_fut.gather(1, index).squeeze(1), -100)
            ce = F.cross_entropy(time, k_change)
            if changed.any():  # the next gesture is learned from windows with a change
                ce = ce + F.cross_entropy(following, next_target, ignore_index=-100)
            logits = self.net.step_log_probs(time, following, g_obs)
        else:
            logits = self.net.gesture_logits(h, g_obs)
            ce = F.cross_entropy(logits.reshape(-1, self.n_classes), g_fut.reshape(-1))
        l2 = ((y - y_fut) ** 2).sum(dim=(1, 2)).mean()
        return {
            "loss": ce + self.hparams.traj_weight * l2,
            "ce": ce,
            "l2": l2,
            "logits": logits,
            "y": y,
        }

    def training_step(self, batch: Sequence[torch.Tensor], _: int) -> torch.Tensor:
        out = self._losses(batch)
        self.log("train/loss", out["loss"], on_step=False, on_epoch=True, prog_bar=True)
        self.log("train/ce", out["ce"], on_step=False, on_epoch=True)
        self.log("train/l2", out["l2"], on_step=False, on_epoch=True)
        return out["loss"]

    def validation_step(self, batch: Sequence[torch.Tensor], _: int) -> None:
        out = self._losses(batch)
        self.log("val/loss", out["loss"], on_epoch=True, prog_bar=True)
        self.log("val/ce", out["ce"], on_epoch=True)
        self.log("val/l2", out["l2"], on_epoch=True)
        self.val_acc(out["logits"].argmax(-1).reshape(-1), batch[2].reshape(-1))
        self.log("val/acc", self.val_acc, on_epoch=True, prog_bar=True)
        metres = self.to_metres(out["y"], batch[4])
        rmse_mm = torch.sqrt(((metres - batch[5]) ** 2).mean()) * 1000.0
        self.log("val/rmse_mm", rmse_mm, on_epoch=True)

    def predict_step(self, batch: Sequence[torch.Tensor], _: int) -> tuple[torch.Tensor, ...]:
        return self.predict_positions(batch[0], batch[1], batch[4], history_of(batch))

    def configure_optimizers(self):
        return configure(self.parameters(), self.hparams.optimizer, self.hparams.scheduler)
