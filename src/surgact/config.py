"""The config folder, and the typed schema every composed config is checked against.

``CONFIG_DIR`` is the repository's ``conf/`` (for every composer).

:func:`validate` checks a composed config once, before any data is read, and reports every
problem at once (one line each, in a :class:`ConfigProblems`). The schema is dataclasses: a field's
type is the type the setting must have, its ``metadata`` the allowed range (``ge``/``gt``/``le``/
``lt``, ``choices``, ``name``: a single path part). Each schema covers one config node
(``trainer``, ``task.datamodule``, ...); a model's schema is registered by the module that defines
the model (:func:`register_model_schema`, keyed by the model config's ``_target_`` or ``name``)
and found by importing that module, so a new model brings its own checks and a model without a
schema passes through to its own validation.
"""

from __future__ import annotations

import dataclasses
import importlib
import operator
import re
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from surgact.errors import ConfigError

CONFIG_DIR = str(Path(__file__).resolve().parents[2] / "conf")


def compose_config(overrides: Sequence[str] = (), name: str = "train") -> DictConfig:
    """``conf/<name>.yaml`` composed by Hydra with ``overrides``, its Hydra node included
    (``hydra.runtime.choices``: every group's chosen option). Works inside a Hydra app (its
    config search path) and outside one (``conf/`` of this checkout)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        return compose(name, overrides=list(overrides), return_hydra_config=True)
    with initialize_config_dir(CONFIG_DIR, version_base=None):
        return compose(name, overrides=list(overrides), return_hydra_config=True)


def model_settings(option: str) -> dict[str, Any]:
    """The settings of model option ``conf/model/<option>.yaml`` as Hydra composes them."""
    settings = OmegaConf.to_container(compose_config([f"model={option}"]).model, resolve=False)
    assert isinstance(settings, dict)
    return settings

NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")  # one path part: no '/', no '..'


class ConfigProblems(ConfigError):
    """Every problem of a config, one line each."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = problems
        super().__init__("\n".join(problems))


def setting(**bounds: Any) -> Any:
    """A schema field: its type is the annotation, ``bounds`` its range (ge/gt/le/lt, choices,
    name). Schemas describe configs and are never instantiated, so there is no default."""
    return dataclasses.field(default=None, metadata=bounds)


# ----- the schemas --------------------------------------------------------------------------------
@dataclasses.dataclass
class TopLevel:
    seed: int = setting()
    latency_windows: int = setting(ge=0)
    figures: bool = setting()
    resume: bool = setting()
    threads: int | None = setting(ge=1)
    fold_workers: int = setting(ge=1)
    fold_protocol: str = setting(choices=("louo", "loso", "loto"))  # as surgact.data.folds
    objective: str = setting()


@dataclasses.dataclass
class Trainer:
    # -1 (Lightning: forever) and 0 (an untrained model's results) are refused
    max_epochs: int = setting(ge=1)


@dataclasses.dataclass
class DataModule:
    window: int = setting(ge=1)
    train_stride: int = setting(ge=1)
    batch_size: int = setting(ge=1)
    eval_batch_size: int = setting(ge=1)
    num_workers: int = setting(ge=0)
    downsample: int = setting(ge=1)
    obs: int = setting(ge=1)
    pred: int = setting(ge=1)


@dataclasses.dataclass
class Names:
    """Settings that become parts of output paths (Hydra's run dir, logger folders)."""

    name: str = setting(name=True)


@dataclasses.dataclass
class Data:
    video_tolerance: int = setting(ge=0)
    # the tasks of surgact.data.jigsaws_tasks (this layer may not import it)
    task: str = setting(choices=("Suturing", "Needle_Passing", "Knot_Tying"))


MODEL_SCHEMAS: dict[str, tuple[type, Callable[[Mapping[str, Any]], list[str]] | None]] = {}


def register_model_schema(key: str, cross: Callable[[Mapping[str, Any]], list[str]] | None = None):
    """Class decorator: ``cls`` is the schema of model configs whose ``_target_`` (or ``name``)
    is ``key``; ``cross(node)`` returns problems between settings (e.g. heads vs width)."""

    def decorate(cls: type) -> type:
        MODEL_SCHEMAS[key] = (cls, cross)
        return cls

    return decorate


def heads_divide(width: str, *heads: str) -> Callable[[Mapping[str, Any]], list[str]]:
    """A cross check: every ``heads`` setting divides the ``width`` setting."""

    def check(node: Mapping[str, Any]) -> list[str]:
        d, problems = node.get(width), []
        for h in heads:
            n = node.get(h)
            ok = all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in (d, n))
            if ok and d % n:
                problems.append(f"model.{h}={n}: must divide model.{width}={d}")
        return problems

    return check


# ----- checking -----------------------------------------------------------------------------------
def _type_ok(value: Any, hint: Any) -> bool:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_type_ok(value, a) for a in args)
    if hint is type(None):
        return value is None
    if origin is list:
        return isinstance(value, (list, ListConfig)) and all(_type_ok(v, args[0]) for v in value)
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    return isinstance(value, hint)


def _type_name(hint: Any) -> str:
    return str(hint).replace("typing.", "").replace("<class '", "").replace("'>", "")


BOUNDS = (("ge", ">=", operator.ge), ("gt", ">", operator.gt), ("le", "<=", operator.le),
          ("lt", "<", operator.lt))  # fmt: skip


def _range_problem(value: Any, meta: Mapping[str, Any]) -> str | None:
    if "choices" in meta and value not in meta["choices"]:
        return f"choose one of {list(meta['choices'])}"
    if meta.get("name") and not (isinstance(value, str) and NAME.match(value)):
        return "must be a plain name (letters, digits, '_', '-', '.', '+'; no '/' or '..')"
    values = value if isinstance(value, (list, ListConfig)) else [value]
    for v in values:
        if v is None or not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        for key, text, holds in BOUNDS:
            if key in meta and not holds(v, meta[key]):
                return f"must be {text} {meta[key]}"
    return None


def check_node(node: Any, schema: type, prefix: str) -> list[str]:
    """Problems of the settings in ``node`` that ``schema`` declares (absent ones are skipped)."""
    if not isinstance(node, DictConfig):
        return []
    hints = typing.get_type_hints(schema)
    problems = []
    for field in dataclasses.fields(schema):
        key = f"{prefix}{field.name}"
        if field.name not in node:
            continue
        if OmegaConf.is_missing(node, field.name):
            problems.append(f"{key}: required, give {key}=...")
            continue
        try:
            value = node[field.name]
        except Exception as error:  # an interpolation that does not resolve
            problems.append(f"{key}: {str(error).splitlines()[0]}")
            continue
        if isinstance(value, DictConfig):
            continue
        if not _type_ok(value, hints[field.name]):
            problems.append(f"{key}={value!r}: must be {_type_name(hints[field.name])}")
            continue
        problem = _range_problem(value, field.metadata)
        if problem:
            problems.append(f"{key}={_show(value)}: {problem}")
    return problems


def _show(value: Any) -> str:
    if isinstance(value, ListConfig):
        value = OmegaConf.to_container(value)
    return repr(value) if isinstance(value, str) else str(value)


def _missing(node: Any, prefix: str) -> list[str]:
    """``???`` settings anywhere under ``node`` (e.g. ``data.root`` of ``data=jigsaws``)."""
    if not isinstance(node, DictConfig):
        return []
    problems = []
    for key in node:
        if OmegaConf.is_missing(node, key):
            problems.append(f"{prefix}{key}: required, give {prefix}{key}=...")
        elif isinstance(node._get_node(key), DictConfig):
            problems += _missing(node[key], f"{prefix}{key}.")
    return problems


def _fold_problems(fold: Any) -> list[str]:
    # fold keys: a user letter (louo), a trial number (loso, e.g. fold=2), a task (loto)
    give = "give all, a fold key (a user letter, e.g. B; a trial number; a task) or a list [B,C]"
    if isinstance(fold, int) and not isinstance(fold, bool):
        return []
    if isinstance(fold, str):
        return [] if fold else [f"fold='': {give}"]
    if not isinstance(fold, (list, ListConfig)) or not all(
        isinstance(u, str) or (isinstance(u, int) and not isinstance(u, bool)) for u in fold
    ):
        return [f"fold={_show(fold)}: {give}"]
    if not fold:
        return ["fold=[]: an empty list of folds; give all, a user letter or a list [B,C]"]
    twice = sorted({u for u in fold if list(fold).count(u) > 1})
    return [f"fold={_show(fold)}: user(s) {twice} listed twice"] if twice else []


def model_schema(model: Any) -> tuple[type, Callable | None] | None:
    """The registered schema of a model config (importing its module registers it)."""
    if not isinstance(model, DictConfig):
        return None
    key = model.get("_target_") or model.get("name")
    if not isinstance(key, str):
        return None
    if key not in MODEL_SCHEMAS and "." in key and key.startswith("surgact."):
        try:
            importlib.import_module(key.rsplit(".", 1)[0])
        except ImportError:
            return None  # instantiate will name the missing module
    return MODEL_SCHEMAS.get(key)


def problems(cfg: DictConfig) -> list[str]:
    """Every problem of a composed config (``[]``: fine)."""
    found = _missing(cfg, "")
    if found:  # the rest would trip over the same missing values
        return found
    found += check_node(cfg, TopLevel, "")
    if "fold" in cfg:
        found += _fold_problems(cfg.fold)
    found += check_node(cfg.get("trainer"), Trainer, "trainer.")
    task = cfg.get("task")
    if isinstance(task, DictConfig):
        found += check_node(task, Names, "task.")
        found += check_node(task.get("datamodule"), DataModule, "task.datamodule.")
    found += check_node(cfg.get("data"), Names, "data.")
    found += check_node(cfg.get("data"), Data, "data.")
    found += check_node(cfg.get("features"), Names, "features.")
    for name, logger in (cfg.get("logger") or {}).items():
        found += check_node(logger, Names, f"logger.{name}.")
    schema = model_schema(cfg.get("model"))
    if schema is not None:
        cls, cross = schema
        found += check_node(cfg.model, cls, "model.")
        if cross is not None:
            found += cross(cfg.model)
    return found


def validate(cfg: DictConfig) -> None:
    """Raise :class:`ConfigProblems` (every problem, one line each) unless ``cfg`` is valid."""
    found = problems(cfg)
    if found:
        raise ConfigProblems(found)
