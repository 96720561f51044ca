"""The config folder, and the typed schema every composed config is checked against.

``CONFIG_DIR`` is the repository's ``conf/`` (for every composer).

:func:`validate` checks a composed config once, before any data is read, and reports every
problem at once (one line each, in a :class:`ConfigProblems`). Settings of the framework's own
nodes (``trainer``, ``task.datamodule``, ...) are checked against dataclasses here: a field's
type is the type the setting must have, its ``metadata`` the allowed range (``ge``/``gt``/``le``/
``lt``, ``choices``, ``name``: a single path part). A node that builds a surgact class
(``_target_``: the model, its ``net``) is checked against that class's constructor
(:func:`check_target`): the annotations are the types, ``Annotated[..., Bounds(...)]`` the
ranges, so a model declares each setting once, in its signature. A model option that names no
class registers a schema (:func:`register_model_schema`, by its ``name``).
"""

from __future__ import annotations

import collections.abc
import dataclasses
import importlib
import inspect
import math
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


def compose_checked(
    overrides: Sequence[str], command: str = "overrides", fixed: Sequence[str] = ()
) -> DictConfig:
    """``conf/train.yaml`` composed with command-line ``overrides`` (no Hydra node) for the
    commands that compose one themselves (evaluate, bench); a composition Hydra refuses
    (``data=nope``, ``trainer.max_epoch=1``) and a config :func:`validate` refuses are one
    :class:`ConfigError` (a line per problem), never a traceback. ``fixed``: the command's own
    overrides, applied first and not shown."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    try:
        if GlobalHydra.instance().is_initialized():
            cfg = compose("train", overrides=[*fixed, *overrides])
        else:
            with initialize_config_dir(CONFIG_DIR, version_base="1.3"):
                cfg = compose("train", overrides=[*fixed, *overrides])
    except (HydraException, OmegaConfBaseException) as error:
        lines = [line.strip() for line in str(error).splitlines() if line.strip()]
        shown = " ".join(lines[:12]) or type(error).__name__
        raise ConfigError(f"{command} {' '.join(overrides)}: {shown}") from None
    found = [p for p in problems(cfg) if not p.startswith("output_dir")]
    if found:
        raise ConfigProblems(found)
    return cfg


def model_settings(option: str, overrides: Sequence[str] = ()) -> dict[str, Any]:
    """The settings of model option ``conf/model/<option>.yaml`` as Hydra composes them (with
    ``overrides``, e.g. ``model.net.n_models=3``)."""
    composed = compose_config([f"model={option}", *overrides])
    settings = OmegaConf.to_container(composed.model, resolve=False)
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


# ----- the limits ---------------------------------------------------------------------------------
# Every size, duration and count a setting can take is bounded, so no setting can make an
# allocation or a loop unbounded: far above anything the models and data of this project use
# (a network 60-128 wide, kernels of 3-5, 1 s windows, trials of 1-5 min), far below a size that
# takes the machine down (``model.net.d_model=100000`` asks for 120 GB).
MAX_WIDTH = 4096  # channels, model width, hidden and feed-forward sizes
MAX_HEADS = 64
MAX_LAYERS = 64  # layers, stages, members of an ensemble
MAX_KERNEL = 255  # convolution and pooling kernels, strides (frames)
MAX_WINDOW = 3000  # frames of a window, a crop or a look-ahead (100 s at 30 Hz)
MAX_BATCH = 65536
MAX_COUNT = 1_000_000  # epochs, steps, iterations, timed windows
MAX_DURATION_S = 3600.0  # a generated trial's mean duration (s)
MAX_WORKERS = 256  # processes / data-loader workers
# Settings within their bounds can still multiply (width x layers x stages): the model a run
# builds is counted first (on torch's meta device) and refused above this many parameters
# (200 M float32 weights: 0.8 GB; the models here have 0.1-2 M).
MAX_PARAMETERS = 200_000_000
MAX_TIMED_WINDOWS = 100_000  # latency_windows: each is one timed forward pass
MAX_THREADS = 4096  # torch.set_num_threads takes a C int; far more threads crash OpenMP
MAX_SEED = 2**32 - 1  # the range seed_everything and numpy's generators accept


def count_arg(low: int, high: int) -> Callable[[str], int]:
    """An argparse ``type``: a whole number in ``[low, high]`` (the same limits as a setting's),
    so a command-line count (``--n``, ``--threads``, ``--repeats``) is bounded like a config's;
    argparse prints the one-line usage error otherwise."""
    import argparse

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{value} is not in [{low}, {high}]")
        return value

    return parse


# ----- the optional extras ------------------------------------------------------------------------
# An extra of pyproject.toml -> the modules it installs that surgact imports.
EXTRAS = {
    "export": ("onnx", "onnxruntime"),
    "mlflow": ("mlflow", "sqlalchemy", "alembic"),
    "wandb": ("wandb",),
}
# The logger classes that need an extra (the end of a logger's ``_target_``).
LOGGER_EXTRAS = {"MLFlowLogger": "mlflow", "WandbLogger": "wandb"}


def missing_extra(extra: str, what: str) -> str | None:
    """The one-line problem of ``what`` (a setting, a command) when the modules of ``extra`` are
    not installed, with the command that installs them; None when they are. Looked up without
    importing them (``find_spec``), so it is quick."""
    import importlib.util

    absent = [m for m in EXTRAS[extra] if importlib.util.find_spec(m) is None]
    if not absent:
        return None
    return (
        f'{what} needs the {extra} extra ({", ".join(absent)} missing): pip install -e ".[{extra}]"'
    )


def require_extra(extra: str, what: str) -> None:
    """ConfigError (:func:`missing_extra`) unless ``extra`` is installed."""
    problem = missing_extra(extra, what)
    if problem:
        raise ConfigError(problem)


def _logger_extras(loggers: Any) -> list[str]:
    found = []
    for name, logger in (loggers or {}).items():
        target = str((logger or {}).get("_target_", "")) if isinstance(logger, DictConfig) else ""
        extra = LOGGER_EXTRAS.get(target.rpartition(".")[2])
        problem = missing_extra(extra, f"logger.{name} ({target})") if extra else None
        found += [problem] if problem else []
    return found


# ----- the schemas --------------------------------------------------------------------------------
@dataclasses.dataclass
class TopLevel:
    seed: int = setting(ge=0, le=MAX_SEED)  # the range seed_everything accepts
    latency_windows: int = setting(ge=0, le=MAX_TIMED_WINDOWS)
    figures: bool = setting()
    resume: bool = setting()
    threads: int | None = setting(ge=1, le=MAX_THREADS)
    fold_workers: int = setting(ge=1, le=MAX_WORKERS)
    fold_protocol: str = setting()  # its choices: surgact.data.folds (the preflight)
    objective: str = setting()


@dataclasses.dataclass
class Trainer:
    """Every count and size of Lightning's Trainer a config can set (a 0 that Lightning divides
    by, a negative, an unbounded count: one line here, not a traceback or a hang later)."""

    # -1 (Lightning: forever) and 0 (an untrained model's results) are refused
    max_epochs: int = setting(ge=1, le=MAX_COUNT)
    max_steps: int = setting(ge=-1, le=MAX_COUNT * 100)  # -1: Lightning's "no limit"
    min_epochs: int | None = setting(ge=0, le=MAX_COUNT)
    min_steps: int | None = setting(ge=0, le=MAX_COUNT * 100)
    # one device per fold: folds train side by side with fold_workers, not as DDP processes
    devices: int = setting(ge=1, le=1)
    num_nodes: int = setting(ge=1, le=1)
    accumulate_grad_batches: int = setting(ge=1, le=MAX_BATCH)
    check_val_every_n_epoch: int | None = setting(ge=1, le=MAX_COUNT)
    val_check_interval: int | float | None = setting(gt=0, le=MAX_COUNT)
    log_every_n_steps: int = setting(ge=1, le=MAX_COUNT)
    num_sanity_val_steps: int = setting(ge=-1, le=MAX_COUNT)  # -1: every validation batch
    gradient_clip_val: int | float | None = setting(ge=0)
    limit_train_batches: int | float | None = setting(ge=0, le=MAX_COUNT)
    limit_val_batches: int | float | None = setting(ge=0, le=MAX_COUNT)
    limit_test_batches: int | float | None = setting(ge=0, le=MAX_COUNT)
    limit_predict_batches: int | float | None = setting(ge=0, le=MAX_COUNT)
    overfit_batches: int | float = setting(ge=0, le=MAX_COUNT)


@dataclasses.dataclass
class EarlyStopping:
    """Lightning's ``EarlyStopping`` (``callbacks.early_stopping``): a negative patience or a
    NaN ``min_delta`` would stop or never stop a fit for no reason a run records."""

    patience: int = setting(ge=0, le=MAX_COUNT)
    min_delta: int | float = setting(ge=0)
    stopping_threshold: int | float | None = setting()
    divergence_threshold: int | float | None = setting()


@dataclasses.dataclass
class ModelCheckpoint:
    """Lightning's ``ModelCheckpoint`` (``callbacks.model_checkpoint``)."""

    save_top_k: int = setting(ge=-1, le=MAX_COUNT)
    every_n_epochs: int | None = setting(ge=0, le=MAX_COUNT)
    every_n_train_steps: int | None = setting(ge=0, le=MAX_COUNT)


# The Lightning callbacks whose counts are checked, by the end of their ``_target_``.
CALLBACK_SCHEMAS = {"EarlyStopping": EarlyStopping, "ModelCheckpoint": ModelCheckpoint}


@dataclasses.dataclass
class DataModule:
    window: int = setting(ge=1, le=MAX_WINDOW)
    train_stride: int = setting(ge=1, le=MAX_WINDOW)
    batch_size: int = setting(ge=1, le=MAX_BATCH)
    eval_batch_size: int = setting(ge=1, le=MAX_BATCH)
    num_workers: int = setting(ge=0, le=MAX_WORKERS)
    downsample: int = setting(ge=1, le=MAX_KERNEL)
    obs: int = setting(ge=1, le=MAX_WINDOW)
    pred: int = setting(ge=1, le=MAX_WINDOW)
    chunk: int | None = setting(ge=1, le=MAX_WINDOW * 10)
    chunks_per_trial: int = setting(ge=1, le=MAX_BATCH)


@dataclasses.dataclass
class Names:
    """Settings that become parts of output paths (Hydra's run dir, logger folders)."""

    name: str = setting(name=True)


@dataclasses.dataclass
class Data:
    """The data node's own keys; its other keys are the settings of the source it builds (its
    ``_target_``), checked against that class's constructor (:func:`check_target`)."""

    name: str = setting(name=True)  # a part of the run folder's path
    classes: list[int] = setting(ge=1, unique=True)  # gesture ids: [1, 2], not [G1, G2]


DATA_KEYS = tuple(f.name for f in dataclasses.fields(Data))


class Bounds(dict):
    """The allowed values of a constructor argument, in its annotation (the one declaration of
    the setting): ``d_model: Annotated[int, Bounds(ge=1)]``; keys ge/gt/le/lt, choices."""

    def __hash__(self) -> int:  # typing.Annotated hashes its metadata
        return hash(tuple(sorted((k, str(v)) for k, v in self.items())))


CrossCheck = Callable[[Mapping[str, Any], str], list[str]]
# Checks between the settings of one class (e.g. heads vs width), by the class's path.
CROSS_CHECKS: dict[str, CrossCheck] = {}
# Schemas of model options that are no class (``name``-keyed, e.g. the HGB baseline).
MODEL_SCHEMAS: dict[str, tuple[type, CrossCheck | None]] = {}


def register_checks(cls: type, check: CrossCheck) -> None:
    """``check(node, prefix)`` returns the problems between settings of ``cls``'s configs."""
    CROSS_CHECKS[f"{cls.__module__}.{cls.__qualname__}"] = check


def register_model_schema(key: str, cross: CrossCheck | None = None):
    """Class decorator: ``cls`` is the schema of model configs whose ``name`` is ``key`` (an
    option that names no class to build)."""

    def decorate(cls: type) -> type:
        MODEL_SCHEMAS[key] = (cls, cross)
        return cls

    return decorate


def heads_divide(width: str, *heads: str) -> CrossCheck:
    """A cross check: every ``heads`` setting divides the ``width`` setting."""

    def check(node: Mapping[str, Any], prefix: str) -> list[str]:
        d, problems = node.get(width), []
        for h in heads:
            n = node.get(h)
            ok = all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in (d, n))
            if ok and d % n:
                problems.append(f"{prefix}{h}={n}: must divide {prefix}{width}={d}")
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
    if origin in (list, tuple, collections.abc.Sequence):
        if not isinstance(value, (list, tuple, ListConfig)):
            return False
        return not args or args[-1] is Ellipsis or all(_type_ok(v, args[0]) for v in value)
    if origin is not None or not isinstance(hint, type):
        return True  # a form the settings of a config cannot be checked against here
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    return isinstance(value, hint)


def _type_name(hint: Any) -> str:
    return str(hint).replace("typing.", "").replace("<class '", "").replace("'>", "")


BOUNDS = (
    ("ge", ">=", operator.ge),
    ("gt", ">", operator.gt),
    ("le", "<=", operator.le),
    ("lt", "<", operator.lt),
)


def _range_problem(value: Any, meta: Mapping[str, Any]) -> str | None:
    if "choices" in meta and value not in meta["choices"]:
        return f"choose one of {list(meta['choices'])}"
    if meta.get("name") and not (isinstance(value, str) and NAME.match(value)):
        return "must be a plain name (letters, digits, '_', '-', '.', '+'; no '/' or '..')"
    if meta.get("unique") and isinstance(value, (list, ListConfig)):
        items = list(value)
        twice = sorted({v for v in items if items.count(v) > 1})
        if twice:
            return f"{twice} listed twice"
    values = value if isinstance(value, (list, ListConfig)) else [value]
    for v in values:
        if v is None or not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        if isinstance(v, float) and not math.isfinite(v):
            return "must be a finite number"
        for key, text, holds in BOUNDS:
            if key in meta and not holds(v, meta[key]):
                return f"must be {text} {meta[key]}"
    return None


def _read(node: DictConfig, key: Any, where: str) -> tuple[Any, str | None]:
    """``node[key]``, or (None and) the one-line problem of ``where`` when it is an
    interpolation that does not resolve."""
    try:
        return node[key], None
    except Exception as error:  # an interpolation that does not resolve
        return None, f"{where}: {str(error).splitlines()[0]}"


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
        value, problem = _read(node, field.name, key)
        if problem:
            problems.append(problem)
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
    # fold keys: a user letter (louo), a trial number (loso, e.g. fold=2), a surgical task (loto)
    give = (
        "give all, a fold key (a user letter, e.g. B; a trial number; a surgical task) or a list "
        "[B,C]"
    )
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


def _file_name_problems(node: Any, key: str, prefix: str) -> list[str]:
    """A setting that becomes a file name inside a fixed folder (e.g. a checkpoint's
    ``filename`` under ``fold_<U>/checkpoints``): relative, without ``..`` parts."""
    if not isinstance(node, DictConfig) or key not in node:
        return []
    value, problem = _read(node, key, f"{prefix}{key}")
    if problem:
        return [problem]
    if value is None:
        return []
    if not isinstance(value, str):
        return [f"{prefix}{key}={value!r}: must be a file name (a string)"]
    text = value
    parts = Path(text).parts
    if not text or Path(text).is_absolute() or ".." in parts or "\\" in text:
        return [f"{prefix}{key}={text!r}: must stay inside its folder (a relative name, no '..')"]
    return []


def _target_class(target: Any) -> type | None:
    """The surgact class a ``_target_`` names (None: another package's, or not importable; then
    instantiate names the problem)."""
    if not (isinstance(target, str) and target.startswith("surgact.") and "." in target):
        return None
    module, _, name = target.rpartition(".")
    try:
        found = getattr(importlib.import_module(module), name, None)
    except ImportError:
        return None
    return found if isinstance(found, type) else None


def _declared(cls: type) -> tuple[Mapping[str, inspect.Parameter], dict[str, Any]]:
    """The constructor's parameters and their annotations (``Annotated`` kept)."""
    params = inspect.signature(cls).parameters
    try:
        hints = typing.get_type_hints(cls.__init__, include_extras=True)
    except Exception:  # an annotation only a type checker resolves: no type checks
        hints = {}
    return params, hints


def check_target(
    node: Any, prefix: str, skip: Sequence[str] = (), target: str | None = None
) -> list[str]:
    """Problems of a config node that builds a surgact class (``_target_``, or ``target``),
    checked against the class's constructor: a setting it does not take, a value of another
    type than its annotation or outside its :class:`Bounds`, a cross check of the class; nested
    nodes (e.g. ``model.net``) likewise. ``skip``: keys of the node that are not the class's
    (the data node's ``name`` and ``classes``)."""
    if not isinstance(node, DictConfig):
        return []
    if str(node.get("_target_", "")).startswith("torch.optim."):
        return _optimizer_problems(node, prefix)
    cls = _target_class(target or node.get("_target_"))
    if cls is None:
        return []
    params, hints = _declared(cls)
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    found = []
    for key in node:
        key = str(key)
        if key.startswith("_") or key in skip:
            continue
        where = f"{prefix}{key}"
        if key not in params and not takes_any:
            names = ", ".join(n for n in params if n != "self")
            found.append(f"{where}: {cls.__name__} takes no such setting (it takes {names})")
            continue
        if OmegaConf.is_missing(node, key):
            found.append(f"{where}: required, give {where}=...")
            continue
        value, problem = _read(node, key, where)
        if problem:
            found.append(problem)
            continue
        if isinstance(value, DictConfig):
            found += check_target(value, f"{where}.")
            continue
        if OmegaConf.is_interpolation(node, key):  # a copy, checked where it is declared
            continue
        hint = hints.get(key)
        if hint is None:
            continue
        meta: dict[str, Any] = {}
        if typing.get_origin(hint) is typing.Annotated:
            hint, *extras = typing.get_args(hint)
            for extra in extras:
                meta.update(extra if isinstance(extra, Bounds) else {})
        if not _type_ok(value, hint):
            found.append(f"{where}={value!r}: must be {_type_name(hint)}")
            continue
        problem = _range_problem(value, meta)
        if problem:
            found.append(f"{where}={_show(value)}: {problem}")
    cross = None if target else CROSS_CHECKS.get(f"{cls.__module__}.{cls.__qualname__}")
    return found + (cross(node, prefix) if cross is not None else [])


def _optimizer_problems(node: DictConfig, prefix: str) -> list[str]:
    """A torch optimizer's or schedule's numbers (``model.optimizer``, ``model.scheduler``):
    finite and >= 0, the learning rate > 0 (torch itself checks the rest when it builds them)."""
    found = []
    for key in node:
        if str(key).startswith("_") or OmegaConf.is_missing(node, key):
            continue
        value, problem = _read(node, key, f"{prefix}{key}")
        if problem:
            found.append(problem)
            continue
        if OmegaConf.is_interpolation(node, key):  # a copy, checked where it is declared
            continue
        problem = _range_problem(value, {"gt": 0.0} if key == "lr" else {"ge": 0.0})
        if problem:
            found.append(f"{prefix}{key}={_show(value)}: {problem}")
    return found


def saved_window_problem(hparams: Mapping[str, Any]) -> str | None:
    """The problem of a checkpoint's ``meta.window`` (None: fine or absent)."""
    meta = hparams.get("meta")
    window = meta.get("window") if isinstance(meta, Mapping) else None
    if window is None or isinstance(window, int) and not isinstance(window, bool):
        if window is None or 1 <= window <= MAX_WINDOW:
            return None
    return f"meta.window={window!r}: must be a whole number in [1, {MAX_WINDOW}]"


def saved_settings_problems(cls: type, hparams: Mapping[str, Any]) -> list[str]:
    """Problems of the settings a checkpoint saved for ``cls`` (its hyper-parameters, the
    network's among them, and ``meta.window``), checked against the same bounds as a config's,
    so a file read back allocates no more than a run could ask for."""
    target = f"{cls.__module__}.{cls.__qualname__}"
    found = []
    for key in ("in_dim", "n_classes"):
        values = hparams.get(key)
        for v in values if isinstance(values, (list, tuple)) else [values]:
            if v is not None and not (isinstance(v, int) and 1 <= v <= MAX_WIDTH):
                found.append(f"hyper_parameters.{key}={values!r}: must be in [1, {MAX_WIDTH}]")
    window = saved_window_problem(hparams)
    found += [window] if window else []
    settings = {k: v for k, v in hparams.items() if k not in ("meta", "in_dim", "n_classes")}
    try:
        node = OmegaConf.create({"_target_": target, **settings})
    except Exception as error:  # a value a config cannot hold: no setting a run writes
        return [*found, f"hyper_parameters: {type(error).__name__}: {error}".splitlines()[0]]
    return found + check_target(node, "hyper_parameters.")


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
        datamodule = task.get("datamodule")
        found += check_node(datamodule, DataModule, "task.datamodule.")
        if isinstance(datamodule, DictConfig):  # e.g. the sequence models' crop augmentation
            found += check_target(datamodule.get("augmentation"), "task.datamodule.augmentation.")
    data = cfg.get("data")
    found += check_node(data, Data, "data.")
    found += _data_source_problems(data)
    found += check_node(cfg.get("features"), Names, "features.")
    for name, logger in (cfg.get("logger") or {}).items():
        found += check_node(logger, Names, f"logger.{name}.")
    found += _logger_extras(cfg.get("logger"))  # logger=mlflow without mlflow: before any data
    for name, callback in (cfg.get("callbacks") or {}).items():
        found += _file_name_problems(callback, "filename", f"callbacks.{name}.")
        if isinstance(callback, DictConfig):
            schema = CALLBACK_SCHEMAS.get(str(callback.get("_target_", "")).rpartition(".")[2])
            found += check_node(callback, schema, f"callbacks.{name}.") if schema else []
    model = cfg.get("model")
    found += check_target(model, "model.")
    schema = MODEL_SCHEMAS.get(str(model.get("name"))) if isinstance(model, DictConfig) else None
    if schema is not None:
        cls, cross = schema
        found += check_node(model, cls, "model.")
        if cross is not None:
            found += cross(model, "model.")
    return found


# Data sources renamed, old ``_target_`` -> new (surgact.utils.registry.RENAMED_SOURCES, which
# reads the configs earlier runs recorded, holds the same): a config that names one is refused.
RENAMED_SOURCES = {
    "surgact.data.multitask.MultiTaskSource": (
        "surgact.data.multi_surgical_task.MultiSurgicalTaskSource"
    ),
}


def _data_source_problems(data: Any) -> list[str]:
    """The data node builds its source (``_target_``): its settings other than
    :data:`DATA_KEYS` are the source's, checked against its constructor (a removed key, such as
    the old ``data.source``, is named in one line)."""
    if not isinstance(data, DictConfig):
        return []
    found = []
    if "source" in data:
        found.append(
            "data.source: removed; the source's settings are the data node's own "
            "(data.users=..., not data.source.users=...), data._target_ names the source"
        )
    old = data.get("_target_")
    if old in RENAMED_SOURCES:
        return [
            *found,
            f"data._target_={old}: renamed {RENAMED_SOURCES[old]} (several surgical tasks as one "
            "source; task= is the learning task)",
        ]
    if _target_class(data.get("_target_")) is None:
        return [*found, f"data._target_={data.get('_target_')!r}: name a surgact data source"]
    return found + check_target(data, "data.", skip=(*DATA_KEYS, "source"))


def validate(cfg: DictConfig) -> None:
    """Raise :class:`ConfigProblems` (every problem, one line each) unless ``cfg`` is valid."""
    found = problems(cfg)
    if found:
        raise ConfigProblems(found)
