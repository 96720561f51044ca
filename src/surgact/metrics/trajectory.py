"""Per-coordinate errors of predicted tool-tip trajectories.

Inputs are positions in **metres**; RMSE and MAE are reported in **millimetres** and MAPE
in percent.  All errors are pooled over every sample (and every future step when the
input is ``[N, T, D]``) seen since the last reset.

MAPE is ``mean(|pred - target| / |target|) * 100`` over samples whose ``|target|`` is at
least ``eps`` (default 1e-6 m); the others are left out of MAPE and counted in the state
``mape_excluded`` (key ``mape_excluded`` of :meth:`TrajectoryErrors.compute`).  Note that
MAPE of *positions* is not translation invariant: it depends on where the coordinate
origin of the kinematic frame lies (a target near the origin inflates it).  It is kept
because it is what the reference paper reports; prefer RMSE/MAE for comparisons.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric

__all__ = ["DEFAULT_COORD_NAMES", "TrajectoryErrors"]

DEFAULT_COORD_NAMES: tuple[str, ...] = ("x1", "y1", "z1", "x2", "y2", "z2")


class TrajectoryErrors(Metric):
    """RMSE / MAE (mm) and MAPE (%) per coordinate, plus their means over coordinates.

    ``compute()`` returns a dict with keys ``rmse_<name>``, ``mae_<name>``, ``mape_<name>``
    for every coordinate name, ``rmse_mean``, ``mae_mean``, ``mape_mean`` (unweighted means
    of the per-coordinate values; ``mape_mean`` skips coordinates whose MAPE is undefined)
    and ``mape_excluded`` (total number of values left out of MAPE).  A coordinate whose
    every target is below ``eps`` gets ``mape_<name> = nan``.
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(
        self,
        names: Sequence[str] = DEFAULT_COORD_NAMES,
        eps: float = 1e-6,
        scale: float = 1000.0,
        **kwargs: Any,
    ) -> None:
        """``names``: coordinate names (last input dim); ``scale``: metres -> reported unit."""
        super().__init__(**kwargs)
        self.names = tuple(names)
        if not self.names or len(set(self.names)) != len(self.names):
            raise ValueError(f"names must be non-empty and unique, got {self.names}")
        if eps < 0:
            raise ValueError(f"eps must be >= 0, got {eps}")
        self.eps = float(eps)
        self.scale = float(scale)
        d = len(self.names)
        zeros = torch.zeros(d, dtype=torch.float64)
        self.add_state("sum_sq", default=zeros.clone(), dist_reduce_fx="sum")
        self.add_state("sum_abs", default=zeros.clone(), dist_reduce_fx="sum")
        self.add_state("sum_ape", default=zeros.clone(), dist_reduce_fx="sum")
        self.add_state("count", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("mape_count", default=torch.zeros(d, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state(
            "mape_excluded", default=torch.zeros(d, dtype=torch.long), dist_reduce_fx="sum"
        )

    def update(self, pred: Tensor, target: Tensor) -> None:
        """Add a batch: ``pred``/``target`` of shape ``[N, D]`` or ``[N, T, D]`` in metres."""
        if pred.shape != target.shape:
            raise ValueError(
                f"pred and target shapes differ: {tuple(pred.shape)} vs {tuple(target.shape)}"
            )
        d = len(self.names)
        if pred.ndim not in (2, 3) or pred.shape[-1] != d:
            raise ValueError(f"expected [N, {d}] or [N, T, {d}], got {tuple(pred.shape)}")
        p = pred.detach().reshape(-1, d).to(torch.float64)
        t = target.detach().reshape(-1, d).to(torch.float64)
        err = (p - t).abs()
        self.sum_sq += (err**2).sum(dim=0)
        self.sum_abs += err.sum(dim=0)
        self.count += p.shape[0]
        denom = t.abs()
        valid = denom >= self.eps
        ape = torch.where(valid, err / denom.clamp_min(max(self.eps, 1e-300)), 0.0)
        self.sum_ape += ape.sum(dim=0)
        self.mape_count += valid.sum(dim=0)
        self.mape_excluded += (~valid).sum(dim=0)

    def compute(self) -> dict[str, Tensor]:
        """Return the error dict described in the class docstring."""
        n = self.count.clamp_min(1).double()
        rmse = torch.sqrt(self.sum_sq / n) * self.scale
        mae = self.sum_abs / n * self.scale
        mape = torch.where(
            self.mape_count > 0,
            self.sum_ape / self.mape_count.clamp_min(1).double() * 100.0,
            torch.full_like(self.sum_ape, float("nan")),
        )
        out: dict[str, Tensor] = {}
        for i, name in enumerate(self.names):
            out[f"rmse_{name}"] = rmse[i].float()
            out[f"mae_{name}"] = mae[i].float()
            out[f"mape_{name}"] = mape[i].float()
        out["rmse_mean"] = rmse.mean().float()
        out["mae_mean"] = mae.mean().float()
        out["mape_mean"] = mape.nanmean().float()
        out["mape_excluded"] = self.mape_excluded.sum()
        return out
