"""surgact's own registry of the classes a config or a saved file may name.

Everything read back from disk (a run folder's ``results.json`` / ``folds/fold_<U>.json``, a
checkpoint's ``meta.module``) is rebuilt from these exact names only: no config read from a run
folder is passed to Hydra's ``instantiate`` (a ``_target_`` there could name any importable
callable, e.g. ``torch.load`` of a planted pickle). A name is looked up exactly, never by prefix,
so an attribute chain under ``surgact.`` is refused too.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Mapping
from typing import Any

from surgact.errors import ConfigError

# Dataset sources: the data config's ``_target_`` (a multi-task source's ``per_surgical_task``
# one of the others).
MULTI_SURGICAL_TASK_SOURCE = "surgact.data.multi_surgical_task.MultiSurgicalTaskSource"
SOURCES = (
    "surgact.data.jigsaws.JigsawsSource",
    "surgact.data.synthetic.SyntheticSource",
    MULTI_SURGICAL_TASK_SOURCE,
)
# Sources under the names the configs of earlier runs recorded (read as the new one; a config
# that still names one is refused by the config check, surgact.config.RENAMED_SOURCES, the same).
RENAMED_SOURCES = {"surgact.data.multitask.MultiTaskSource": MULTI_SURGICAL_TASK_SOURCE}
# LightningModules per task: the model config's ``_target_`` and a checkpoint's ``meta.module``.
TASK_MODULES: dict[str, tuple[str, ...]] = {
    "recognition": (
        "surgact.models.recognition.RecognitionModule",
        "surgact.models.recognition_offline.OfflineRecognitionModule",
    ),
    "prediction": ("surgact.models.prediction.PredictionModule",),
    "context": (
        "surgact.models.recognition.RecognitionModule",  # the window model, one head per state
        "surgact.models.context_offline.OfflineContextModule",
    ),
    "errors": (
        "surgact.models.error_detection.SegmentErrorModule",
        "surgact.models.error_detection.OnlineErrorModule",
    ),
}
# Networks a LightningModule builds (``model.net._target_``; a checkpoint keeps it in its
# ``hyper_parameters.net``).
NETWORKS = (
    "surgact.models.recognition.GestureRecognizer",
    "surgact.models.prediction.GesturePredictor",
    "surgact.models.recognition_offline.OfflineRecognizer",
    "surgact.models.recognition_offline.OfflineEnsemble",
    "surgact.models.error_detection.SegmentErrorNet",
    "surgact.models.error_detection.OnlineErrorNet",
)
# Classes of removed models -> what replaces them: a checkpoint or run folder that names one is
# refused in one line (no class of that name is importable any more)
REMOVED = {
    "surgact.models.recognition_stream.StreamRecognitionModule": "recognition_stream",
    "surgact.models.context_stream.ContextStreamModule": "context_stream",
    "surgact.models.stream_network.StreamRecognizer": "recognition_stream",
    "surgact.models.stream_network.StreamEnsemble": "recognition_stream",
}
# The model options removed, and the command that replaces each
REPLACED_OPTIONS = {
    "recognition_stream": "model=recognition_offline model.net.future=30 (1 s of future; 0: none)",
    "context_stream": "model=context_offline (task.context.model=context_offline for ci)",
}


def removed_model(name: str, where: str) -> ConfigError:
    """The one-line refusal of a removed model option (``name``: the option, e.g.
    ``recognition_stream``), naming its replacement."""
    return ConfigError(
        f"{where}: model={name} was removed; its runs and checkpoints no longer load. "
        f"Use {REPLACED_OPTIONS[name]} and train again"
    )


# Models that are no LightningModule, by ``model.name``, and the task each serves.
NAMED_MODELS = {"recognition_hgb": "recognition", "errors_prior": "errors", "errors_hgb": "errors"}


def _import(name: str) -> Any:
    """The class ``name`` (a registered name: ``<module>.<Class>``, never an attribute chain)."""
    module, _, attr = name.rpartition(".")
    cls = getattr(importlib.import_module(module), attr)
    assert f"{cls.__module__}.{cls.__qualname__}" == name, name  # the registry names classes
    return cls


def network_class(name: Any, where: str) -> type:
    """The network class ``name`` if it is exactly one of :data:`NETWORKS`; ConfigError naming
    ``where`` (the setting or file it came from) otherwise (no prefix: an attribute chain such as
    ``surgact.models.recognition.torch.nn.Identity`` is refused)."""
    if name in REMOVED:
        raise removed_model(REMOVED[str(name)], where)
    if name not in NETWORKS:
        raise ConfigError(f"{where}={name!r}: not a surgact network (allowed: {list(NETWORKS)})")
    return _import(str(name))


def module_class(name: str, task: str, where: str) -> type:
    """The LightningModule class ``name`` if it is registered for ``task``; ConfigError (naming
    ``where``: the file or setting it came from) otherwise."""
    allowed = TASK_MODULES.get(task, ())
    if name in REMOVED:
        raise removed_model(REMOVED[name], where)
    if name not in allowed:
        raise ConfigError(
            f"{where}: module {name!r} is not a surgact {task} model (allowed: {list(allowed)})"
        )
    return _import(name)


def check_model_fits_task(model: Mapping[str, Any] | None, task: str) -> None:
    """ConfigError unless the model config builds a model registered for ``task`` (e.g.
    ``task=prediction model=recognition`` is refused in one line)."""
    model = model or {}
    name, target = model.get("name"), model.get("_target_")
    if target is None and name in NAMED_MODELS:
        if NAMED_MODELS[name] != task:
            raise ConfigError(f"model={name}: a {NAMED_MODELS[name]} model, not for task={task}")
        return
    allowed = TASK_MODULES.get(task)
    if allowed is None:
        raise ConfigError(f"task.name={task!r}: choose one of {list(TASK_MODULES)}")
    if target not in allowed:
        fits = [t for t, names in TASK_MODULES.items() if target in names]
        what = f"a {fits[0]} model" if fits else "not a registered surgact model"
        raise ConfigError(
            f"model._target_={target!r}: {what}, not for task={task} "
            f"(task={task} takes {[a.rsplit('.', 1)[-1] for a in allowed]})"
        )


def _plain(value: Any, where: str) -> Any:
    """A config value with every nested ``_target_`` refused (only plain data passes)."""
    if isinstance(value, Mapping):
        if any(str(k).startswith("_") for k in value):
            raise ConfigError(f"{where}: unexpected {sorted(value)} (only plain settings here)")
        return {str(k): _plain(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v, where) for v in value]
    return value


def _taken(cls: type, node: Mapping[str, Any], where: str, skip: tuple[str, ...] = ()) -> dict:
    """The settings of ``node`` that ``cls``'s constructor takes (by its signature, ``skip``
    left out): the data node's own keys (``name``, ``classes``) are no source's settings."""
    params = inspect.signature(cls).parameters
    taken = {k: v for k, v in node.items() if k in params and k not in skip}
    return _plain(taken, where)  # type: ignore[no-any-return]


def build_source(node: Mapping[str, Any], where: str) -> Any:
    """The dataset source a (resolved, plain) data config describes, built from the registry:
    its ``_target_`` must be one of :data:`SOURCES`; the settings its constructor's signature
    takes are passed to it (plain values), the node's other keys (``name``, ``classes``) are
    the run's. A multi-task source's ``per_surgical_task`` names a registered single-task
    source, which gets the node's settings that it takes, per task."""
    if not isinstance(node, Mapping):
        raise ConfigError(f"{where}: not a data source config (expected a mapping)")
    target = node.get("_target_")
    target = RENAMED_SOURCES.get(target, target) if isinstance(target, str) else target
    if target is None and "source" in node:
        raise ConfigError(
            f"{where}.source: a config of the old layout (the source's settings are the data "
            "node's own now, e.g. data.users=..., not data.source.users=...): not read"
        )
    if target not in SOURCES:
        raise ConfigError(
            f"{where}._target_={target!r}: not a surgact data source (allowed: {list(SOURCES)})"
        )
    cls = _import(str(target))
    if target == MULTI_SURGICAL_TASK_SOURCE:
        # per_task: the setting's name in the configs runs recorded before its rename
        inner_target = node.get("per_surgical_task", node.get("per_task"))
        if inner_target not in SOURCES or inner_target == target:
            raise ConfigError(
                f"{where}.per_surgical_task={inner_target!r}: not a single-task surgact data "
                "source "
                f"(allowed: {[s for s in SOURCES if s != target]})"
            )
        inner = _import(str(inner_target))
        settings = _taken(inner, node, where, skip=("surgical_task",))

        def per_surgical_task(**given: Any) -> Any:
            return _construct(inner, given, str(inner_target), where)

        surgical_tasks = _plain(node.get("surgical_tasks"), f"{where}.surgical_tasks")
        return cls(surgical_tasks=surgical_tasks, per_surgical_task=per_surgical_task, **settings)
    return _construct(cls, _taken(cls, node, where), str(target), where)


def _construct(cls: type, settings: dict[str, Any], target: str, where: str) -> Any:
    try:
        return cls(**settings)
    except TypeError as error:
        raise ConfigError(f"{where}: settings do not fit {target}: {error}") from None
