"""Small hand-made Trials for unit tests (no files, no generator)."""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from hydra.utils import get_class

from surgact.config import model_settings
from surgact.data.trial import Trial


def make_trial(
    name: str,
    n_frames: int = 120,
    gestures: list[tuple[int, int, int]] | None = None,
    seed: int = 0,
    offset: float = 0.0,
) -> Trial:
    """A trial whose kinematics are noise plus ``offset``; gestures as (start, end_excl, id)."""
    rng = np.random.default_rng(seed)
    labels = np.zeros(n_frames, dtype=np.int64)
    for start, end, gesture in gestures or [(0, n_frames, 1)]:
        labels[start:end] = gesture
    kinematics = (rng.normal(size=(n_frames, 76)) + offset).astype(np.float32)
    context = rng.integers(0, 3, size=(n_frames, 5)).astype(np.int64)
    user = name.split("_")[1][0]
    return Trial(name=name, user=user, kinematics=kinematics, gestures=labels, context=context)


def make_dataset(users: str = "BCD", trials_per_user: int = 3, n_frames: int = 120) -> list[Trial]:
    """Trials whose kinematics offset encodes the user (B -> 1, C -> 2, ...)."""
    trials = []
    for u, user in enumerate(users):
        for k in range(1, trials_per_user + 1):
            segments = [(0, n_frames // 2, 1), (n_frames // 2, n_frames, 2)]
            trials.append(
                make_trial(
                    f"Suturing_{user}{k:03d}",
                    n_frames,
                    segments,
                    seed=10 * u + k,
                    offset=float(u + 1),
                )
            )
    return trials


def net_kwargs(option: str, **changes: Any) -> dict[str, Any]:
    """The network settings of model option ``conf/model/<option>.yaml`` (its ``net``, as Hydra
    composes it) with ``changes``: what a test passes to the network class itself."""
    settings = model_settings(option)["net"]
    return {**{k: v for k, v in settings.items() if not k.startswith("_")}, **changes}


def member_kwargs(option: str, **changes: Any) -> dict[str, Any]:
    """:func:`net_kwargs` of a seed-ensemble option without ``n_models``: the settings of one
    member (e.g. the ``StreamRecognizer`` of ``model=recognition_stream``)."""
    return {k: v for k, v in net_kwargs(option, **changes).items() if k != "n_models"}


def module_kwargs(option: str, net: dict[str, Any] | None = None, **changes: Any) -> dict[str, Any]:
    """The LightningModule settings of model option ``<option>`` with ``changes``, its ``net``
    a partial of the option's network with the ``net`` changes."""
    settings = model_settings(option)
    target = get_class(settings["net"]["_target_"])
    kept = {k: v for k, v in settings.items() if not k.startswith("_") and k != "net"}
    return {
        **kept,
        "net": functools.partial(target, **net_kwargs(option, **(net or {}))),
        **changes,
    }
