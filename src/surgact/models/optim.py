"""A LightningModule's optimizer and learning-rate schedule, configured apart and injected.

Hydra instantiates ``model.optimizer`` (e.g. ``torch.optim.AdamW``) and ``model.scheduler``
(e.g. ``torch.optim.lr_scheduler.CosineAnnealingLR``, :class:`NoamSchedule`, or null) as
partials (``_partial_: true``); the module keeps their settings and :func:`configure` builds them
over its parameters in ``configure_optimizers``. The checkpoint keeps each one's class and
settings under ``hyper_parameters.optimizer`` / ``.scheduler`` (plain values).
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable, Iterable, Mapping
from typing import Annotated, Any

import torch

from surgact.config import MAX_COUNT, Bounds
from surgact.errors import ConfigError

Factory = Callable[..., Any]


def factory_settings(factory: Factory | Mapping[str, Any] | None, key: str) -> dict | None:
    """``{"_target_": <class path>, **settings}`` of an optimizer or scheduler partial (or such
    a mapping, as a checkpoint keeps it; None: none)."""
    if factory is None or isinstance(factory, Mapping):
        return None if factory is None else dict(factory)
    if not isinstance(factory, functools.partial) or factory.args:
        raise ConfigError(f"{key}: a class with its settings (a partial), got {factory!r}")
    func = factory.func
    return {"_target_": f"{func.__module__}.{func.__qualname__}", **factory.keywords}


def _build(settings: Mapping[str, Any], *args: Any) -> Any:
    module, _, name = str(settings["_target_"]).rpartition(".")
    cls = getattr(importlib.import_module(module), name)
    return cls(*args, **{k: v for k, v in settings.items() if k != "_target_"})


def configure(
    params: Iterable[torch.nn.Parameter], optimizer: Mapping[str, Any], scheduler: Mapping | None
) -> Any:
    """What ``configure_optimizers`` returns: the optimizer over ``params`` and, if given, its
    schedule, stepped per ``interval`` (the schedule class's, else once an epoch)."""
    built = _build(optimizer, params)
    if scheduler is None:
        return built
    schedule = _build(scheduler, built)
    interval = getattr(schedule, "interval", "epoch")
    return {"optimizer": built, "lr_scheduler": {"scheduler": schedule, "interval": interval}}


def noam_lambda(d_model: int, warmup_steps: int, factor: float = 1.0):
    """Warm-up then inverse-square-root decay (Vaswani et al.), as a LambdaLR multiplier."""

    def rate(step: int) -> float:
        step = max(step, 1)
        return factor * d_model**-0.5 * min(step**-0.5, step * warmup_steps**-1.5)

    return rate


class NoamSchedule(torch.optim.lr_scheduler.LambdaLR):
    """The Noam schedule, stepped every optimizer step: the optimizer's rate (1.0 in the
    config) times ``lr_factor * d_model**-0.5 * min(step**-0.5, step * warmup_steps**-1.5)``."""

    interval = "step"

    def __init__(
        self,
        optimizer: torch.optim.Optimizer,
        d_model: Annotated[int, Bounds(ge=1)],
        warmup_steps: Annotated[int, Bounds(ge=1, le=MAX_COUNT)],
        lr_factor: Annotated[float, Bounds(gt=0.0)],
    ) -> None:
        super().__init__(optimizer, noam_lambda(d_model, warmup_steps, lr_factor))


def injected(optimizer: Factory | Mapping | None, scheduler: Factory | Mapping | None):
    """The settings a module keeps of its injected optimizer and schedule (its hparams)."""
    return factory_settings(optimizer, "model.optimizer"), factory_settings(
        scheduler, "model.scheduler"
    )
