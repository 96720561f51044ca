"""A LightningModule's network, configured apart (``model.net``) and built with the data's sizes.

Hydra instantiates ``model.net`` as a partial (its class and settings; ``_partial_: true``) and
the LightningModule receives it and calls it with what only the data knows (``in_dim``,
``n_classes``, ...). The checkpoint keeps the network's class and settings under
``hyper_parameters.net`` (plain values), from which :func:`build_net` builds it again.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from typing import Any

from torch import nn

from surgact.errors import ConfigError
from surgact.utils.registry import network_class

NetFactory = Callable[..., nn.Module]


def net_settings(net: NetFactory | Mapping[str, Any]) -> dict[str, Any]:
    """``{"_target_": <class path>, **settings}`` of a network partial (or such a mapping)."""
    if isinstance(net, Mapping):
        return dict(net)
    if not isinstance(net, functools.partial) or net.args or not isinstance(net.func, type):
        raise ConfigError(f"model.net: a network class with its settings (a partial), got {net!r}")
    return {"_target_": f"{net.func.__module__}.{net.func.__qualname__}", **net.keywords}


def build_net(net: NetFactory | Mapping[str, Any], **sizes: Any) -> tuple[nn.Module, dict]:
    """The network of ``net`` (a partial from Hydra, or the settings a checkpoint kept) built
    with the data-derived ``sizes``, and its settings (:func:`net_settings`). Its class is looked
    up by its exact name in surgact's registry (:data:`surgact.utils.registry.NETWORKS`)."""
    settings = net_settings(net)
    cls = network_class(settings.get("_target_"), "model.net._target_")
    kwargs = {k: v for k, v in settings.items() if k != "_target_"}
    if any(str(k).startswith("_") for k in kwargs):
        raise ConfigError(f"model.net: unexpected {sorted(kwargs)} (only plain settings here)")
    return cls(**kwargs, **sizes), settings
