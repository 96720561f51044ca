"""Scores of predicted futures around gesture changes (prediction windows, not stitched trials).

One second ahead, "the current gesture continues" is right on most steps, so accuracy over the
whole horizon hides what a forecaster is for: the changes. Every ``update`` takes a batch of
prediction windows: the predicted and true future gestures ``[N, P]`` and the *true* gesture of
the last observed step ``[N]`` (the "current" gesture; ground truth even when the model was fed
recognized gestures). Definitions (all pooled over the windows seen since the last reset):

* a **change window** is one whose true future holds a gesture other than the current one;
  a **stable window** is any other one.
* ``change_acc``: step accuracy over all ``P`` steps of the change windows; ``stable_acc`` the
  same over the stable windows.
* ``changed_acc``: accuracy over the steps whose true gesture differs from the current one
  (persistence scores 0 here by construction).
* ``change_time_err_ms``: over the change windows, ``|k_pred - k_true| * step_ms`` where
  ``k_true`` is the first future step whose true gesture differs from the current one and
  ``k_pred`` the first step whose predicted gesture does; a window predicted to change nowhere
  counts ``k_pred = P`` (just after the horizon: a lower bound of its real error).
* ``change_recall``: share of change windows predicted to change somewhere in the horizon;
  ``false_change_rate``: share of stable windows predicted to change.
* ``acc_step_<k>`` (k = 1..P): accuracy at future step ``k`` over all windows.
* ``change_windows``: how many change windows were scored (their share of all windows is
  ``change_window_share`` in percent).

Accuracies and rates are in percent; a score without any window to average is ``nan``.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric

from surgact.data.forecast import first_change

__all__ = ["TransitionScores", "first_change"]


class TransitionScores(Metric):
    """The change-aware scores of the module docstring (``compute`` returns a dict)."""

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    def __init__(self, pred_steps: int, step_ms: float = 100.0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if pred_steps < 1:
            raise ValueError(f"pred_steps must be >= 1, got {pred_steps}")
        self.pred_steps = int(pred_steps)
        self.step_ms = float(step_ms)
        zeros = torch.zeros(self.pred_steps, dtype=torch.long)
        self.add_state("step_correct", default=zeros.clone(), dist_reduce_fx="sum")
        for name in (
            "windows",
            "change_windows",
            "change_correct",
            "stable_correct",
            "changed_steps",
            "changed_correct",
            "change_detected",
            "false_changes",
        ):
            self.add_state(name, default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state(
            "time_err_steps", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum"
        )

    def update(self, pred: Tensor, target: Tensor, current: Tensor) -> None:
        """Add windows: ``pred``/``target`` ``[N, P]`` class indices, ``current`` ``[N]``."""
        pred, target, current = (torch.as_tensor(a).long() for a in (pred, target, current))
        if pred.shape != target.shape or pred.ndim != 2 or pred.shape[1] != self.pred_steps:
            raise ValueError(
                f"expected pred and target [N, {self.pred_steps}], got {tuple(pred.shape)} and "
                f"{tuple(target.shape)}"
            )
        if current.shape != (pred.shape[0],):
            raise ValueError(f"current must be [{pred.shape[0]}], got {tuple(current.shape)}")
        correct = pred == target
        k_true, k_pred = first_change(target, current), first_change(pred, current)
        change = k_true < self.pred_steps
        predicted_change = k_pred < self.pred_steps
        changed = target != current[:, None]
        self.step_correct += correct.sum(dim=0)
        self.windows += pred.shape[0]
        self.change_windows += change.sum()
        self.change_correct += correct[change].sum()
        self.stable_correct += correct[~change].sum()
        self.changed_steps += changed.sum()
        self.changed_correct += (correct & changed).sum()
        self.change_detected += (change & predicted_change).sum()
        self.false_changes += (~change & predicted_change).sum()
        self.time_err_steps += (k_pred - k_true).abs()[change].sum()

    def compute(self) -> dict[str, Tensor]:
        def pct(num: Tensor, den: Tensor | int) -> Tensor:
            den = torch.as_tensor(den)
            if int(den) == 0:
                return torch.tensor(float("nan"))
            return (num.double() / den * 100.0).float()

        p, n, nc = self.pred_steps, self.windows, self.change_windows
        ns = n - nc
        if int(nc):
            err = (self.time_err_steps.double() / nc * self.step_ms).float()
        else:
            err = torch.tensor(float("nan"))
        out = {
            "change_acc": pct(self.change_correct, nc * p),
            "changed_acc": pct(self.changed_correct, self.changed_steps),
            "stable_acc": pct(self.stable_correct, ns * p),
            "change_time_err_ms": err,
            "change_recall": pct(self.change_detected, nc),
            "false_change_rate": pct(self.false_changes, ns),
            "change_windows": nc.clone(),
            "change_window_share": pct(nc, n),
        }
        for k in range(p):
            out[f"acc_step_{k + 1}"] = pct(self.step_correct[k], n)
        return out
