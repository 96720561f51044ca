"""The preflight: every rule that needs only the config, run at once before anything is read,
allocated or claimed, every problem reported in one message (:class:`ConfigProblems`, a line
each).

The rules are the config schema and bounds (:func:`surgact.config.problems`: types, ranges,
missing extras of the loggers), then the rules between settings, each stated once, here or by
the code that defines its choices: the learning task and the model that serves it
(:mod:`surgact.utils.registry`), the fold protocol (:data:`surgact.data.folds.PROTOCOLS`) and
what it can serve (inferred context and per-fold video features are built per LOUO fold), the
surgical task (:mod:`surgact.data.jigsaws_surgical_tasks`), the feature group a task may read
(task=context
must not see the context it recognizes), the prediction target
(:data:`surgact.data.forecast.TARGET_MODES`), the inner folds of inferred context, the crop
augmentation, the trainer (a GPU that is not there, a fit that would prove nothing), the
recognizer of end-to-end prediction (a real-time one), the objective (a metric name the task
records, :mod:`surgact.experiment.metric_names`), and where loggers and the profiler write. Data
is checked after loading (:mod:`surgact.experiment.fold_data`).
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

import surgact.models.baselines  # noqa: F401  registers the name-keyed model schemas (errors_hgb, ...)
from surgact.config import ConfigProblems, problems
from surgact.errors import ConfigError, SurgactError, report

Rule = Callable[[DictConfig], list[str]]


# ----- the objective ------------------------------------------------------------------------------
DEFAULT_OBJECTIVE = "acc"  # conf/train.yaml's objective


def tuning() -> bool:
    """Whether this job runs under the Optuna sweeper (which optimizes what the job returns)."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return False
    sweeper = HydraConfig.get().get("sweeper") or {}
    return "optuna" in str(sweeper.get("_target_", "")).lower()


def check_objective(objective: str, tuning: bool, names: Collection[str], task: str = "") -> None:
    """An objective that names no metric the run's learning task records (``names``: from the
    metric code, :func:`surgact.experiment.metric_names.recorded_metric_names`); in a
    hyper-parameter search, anything but a validation score (never the test user's). The
    default ``acc`` passes a plain run of a task without it (``task=errors``): the run then
    returns nothing (``surgact.train.objective_value``)."""
    if objective not in names and (tuning or objective != DEFAULT_OBJECTIVE):
        examples = ", ".join(n for n in ("acc", "val_acc", "edit", "f1@10", "auc") if n in names)
        raise ConfigError(
            f"objective={objective!r}: not a metric name of task={task} ({len(names)} names, "
            f"e.g. {examples or ', '.join(sorted(names)[:4])}: surgact.experiment.metric_names)"
        )
    if tuning and not objective.startswith("val_"):
        raise ConfigError(
            f"objective={objective!r}: an Optuna sweep must optimize a validation score of the "
            "training users (e.g. objective=val_acc), never a test metric"
        )


# ----- the rules between settings -----------------------------------------------------------------
def _parts(cfg: DictConfig) -> list[str]:
    features = cfg.get("features") or {}
    return [str(p) for p in features.get("parts") or []]


def _task(cfg: DictConfig) -> str:
    return str((cfg.get("task") or {}).get("name"))


def _learning_task(cfg: DictConfig) -> list[str]:
    """The learning task is one surgact runs, and the model serves it."""
    from surgact.utils.registry import check_model_fits_task

    check_model_fits_task(OmegaConf.to_container(cfg.model, resolve=False), _task(cfg))
    return []


# Config keys renamed: the surgical task is data.surgical_task (task= is the learning task). A
# config or an override that still names an old key is refused naming the new one, no shim.
RENAMED_KEYS = {
    "data.task": "data.surgical_task",  # old-key
    "data.tasks": "data.surgical_tasks",  # old-key
    "data.source.task": "data.surgical_task",  # old-key
    "data.source.tasks": "data.surgical_tasks",  # old-key
    "data.per_task": "data.per_surgical_task",  # old-key
}


def renamed(old: str) -> str:
    """The refusal of a renamed config key (one line)."""
    return f"{old}: renamed {RENAMED_KEYS[old]} (the surgical task; task= is the learning task)"


def renamed_override(argv: list[str]) -> str | None:
    """The problem of a command-line override that names a renamed key (Hydra would refuse it
    in several lines, without the new name)."""
    for arg in argv:
        key = arg.lstrip("+~").partition("=")[0]
        if key in RENAMED_KEYS:
            return renamed(key)
    return None


def _surgical_task(cfg: DictConfig) -> list[str]:
    from surgact.data.jigsaws_surgical_tasks import SURGICAL_TASKS

    old = [
        k
        for k in RENAMED_KEYS
        if OmegaConf.select(cfg, k, default=None, throw_on_resolution_failure=False) is not None
    ]
    if old:
        return [renamed(k) for k in old]
    task = (cfg.get("data") or {}).get("surgical_task")
    if task is not None and task not in SURGICAL_TASKS:
        return [
            f"data.surgical_task={task!r}: not a JIGSAWS task; choose one of {list(SURGICAL_TASKS)}"
        ]
    return []


def _protocol(cfg: DictConfig) -> list[str]:
    """The protocol is one of :data:`PROTOCOLS`; features built per LOUO fold need louo."""
    from surgact.data.features import INFERRED_CONTEXT_PART
    from surgact.data.folds import PROTOCOLS

    protocol = str(cfg.get("fold_protocol", "louo"))
    if protocol not in PROTOCOLS:
        return [f"fold_protocol={protocol!r}: choose one of {list(PROTOCOLS)}"]
    if protocol == "louo":
        return []
    found = []
    if INFERRED_CONTEXT_PART in _parts(cfg):
        found.append(
            f"fold_protocol={protocol}: feature ci (inferred context) is built per LOUO fold "
            "(its recognizers hold out users); use fold_protocol=louo or the annotated c"
        )
    if _per_fold_video(cfg):
        found.append(
            f"fold_protocol={protocol}: these video features are stored per LOUO fold (one per "
            "held-out user), so they cannot serve other protocols' folds"
        )
    return found


def _per_fold_video(cfg: DictConfig) -> bool:
    from surgact.experiment.fold_data import config_source, needed_modalities

    try:
        source = config_source(cfg)
        return bool(getattr(source, "needs_fold", lambda _: False)(needed_modalities(cfg)))
    except SurgactError:  # a source that cannot be built: the data check names the problem
        return False


def _features_of_task(cfg: DictConfig) -> list[str]:
    """task=context recognizes the context from the frames: it must not read it (``c``, ``ci``)
    nor the gestures (``g``)."""
    from surgact.data.features import CONTEXT_PART, GESTURE_PART, INFERRED_CONTEXT_PART

    leaks = {CONTEXT_PART, INFERRED_CONTEXT_PART, GESTURE_PART} & set(_parts(cfg))
    if _task(cfg) == "context" and leaks:
        return [
            f"task=context recognizes the context from the frames: features {_parts(cfg)} "
            f"must not hold {sorted(leaks)} (use e.g. features=k14)"
        ]
    return []


def _trajectory_target(cfg: DictConfig) -> list[str]:
    from surgact.data.forecast import TARGET_MODES

    target = ((cfg.get("task") or {}).get("datamodule") or {}).get("trajectory_target")
    if target is not None and target not in TARGET_MODES:
        return [f"task.datamodule.trajectory_target={target!r}: choose one of {list(TARGET_MODES)}"]
    return []


def _inner_folds(cfg: DictConfig) -> list[str]:
    """Inferred context's inner folds: null (one per training user) or at least 2 groups."""
    from surgact.data.features import INFERRED_CONTEXT_PART

    if INFERRED_CONTEXT_PART not in _parts(cfg):
        return []
    value = ((cfg.get("task") or {}).get("context") or {}).get("inner_folds")
    if value is None or isinstance(value, int) and not isinstance(value, bool) and value >= 2:
        return []
    return [f"task.context.inner_folds={value!r}: null or an integer >= 2"]


def _augmentation(cfg: DictConfig) -> list[str]:
    """A crop augmentation the feature group cannot take (its k14 transforms need k14)."""
    from surgact.data.augmentation import refusal

    node = ((cfg.get("task") or {}).get("datamodule") or {}).get("augmentation")
    if isinstance(node, DictConfig) and "parts" in (cfg.get("features") or {}):
        settings = OmegaConf.to_container(node, resolve=True)
        assert isinstance(settings, dict)
        problem = refusal(settings, _parts(cfg))
        return [problem] if problem else []
    return []


def _trainer(cfg: DictConfig) -> list[str]:
    """A GPU trainer without a GPU, a fit that would prove nothing (``fast_dev_run``,
    ``overfit_batches``, no validation batch under early stopping)."""
    from surgact.experiment.tasks.common import check_accelerator, check_training_settings

    found = _lines(lambda c: check_accelerator(c.trainer), cfg)
    found += _lines(check_training_settings, cfg)
    overfit = (cfg.get("trainer") or {}).get("overfit_batches")
    if overfit and not isinstance(overfit, bool):  # trains and validates on the same batches
        found.append(
            f"trainer.overfit_batches={overfit}: a debugging fit of a few batches, validated on "
            "its own training batches, is not a result; use experiment=smoke for a quick real run"
        )
    return found


def _optimizer(cfg: DictConfig) -> list[str]:
    """The optimizer and its schedule as torch builds them, over one stand-in parameter (no
    model, no data): a setting torch refuses (``model.optimizer.betas=[1.5,0.9]``, a
    schedule's argument) is one line here, not a traceback once the first fold trains."""
    import torch

    from surgact.models.optim import configure

    model = cfg.get("model")
    if not isinstance(model, DictConfig) or not isinstance(model.get("optimizer"), DictConfig):
        return []
    settings = {}
    for key in ("optimizer", "scheduler"):
        node = model.get(key)
        if isinstance(node, DictConfig):
            value = OmegaConf.to_container(node, resolve=True)
            assert isinstance(value, dict)
            if not str(value.get("_target_", "")).startswith(("torch.optim.", "surgact.models.")):
                return []  # built by Hydra from the user's own config, never called here
            settings[key] = {
                k: v for k, v in value.items() if not k.startswith("_") or k == "_target_"
            }
    try:
        configure(
            [torch.nn.Parameter(torch.zeros(1))], settings["optimizer"], settings.get("scheduler")
        )
    except (ValueError, TypeError, AttributeError, ImportError) as error:
        shown = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        return [f"model.optimizer / model.scheduler: torch refuses them: {shown}"]
    return []


def _end_to_end_recognizer(cfg: DictConfig) -> list[str]:
    """End-to-end prediction's recognizer (task.recognition): its overrides touch its model
    only, and one trained here is real time (recognition_offline needs a finite future)."""
    from surgact.experiment.tasks.prediction import recognizer_problems

    return recognizer_problems(cfg)


def _objective(cfg: DictConfig) -> list[str]:
    from surgact.experiment.metric_names import recorded_metric_names

    names = recorded_metric_names(cfg)
    check_objective(str(cfg.get("objective") or "acc"), tuning(), names, _task(cfg))
    return []


def _outputs(cfg: DictConfig) -> list[str]:
    """Every place a logger, the profiler or the Trainer writes lies inside ``output_dir``."""
    from surgact.experiment.output import check_inside_output

    check_inside_output(cfg, Path(str(cfg.output_dir)))
    return []


RULES: tuple[Rule, ...] = (
    _objective,
    _learning_task,
    _surgical_task,
    _protocol,
    _features_of_task,
    _trajectory_target,
    _inner_folds,
    _augmentation,
    _trainer,
    _optimizer,
    _end_to_end_recognizer,
)


def _lines(rule: Callable[[DictConfig], Any], cfg: DictConfig) -> list[str]:
    """The problems a rule returns, or the lines of the ConfigError it raises."""
    try:
        return list(rule(cfg) or [])
    except ConfigProblems as error:
        return list(error.problems)
    except ConfigError as error:
        return [line for line in str(error).splitlines() if line.strip()]


def preflight_problems(cfg: DictConfig, outputs: bool = True) -> list[str]:
    """Every problem of the config, in order, once each (``[]``: it may run). ``outputs``:
    also check where loggers and the profiler write (needs ``output_dir`` resolved)."""
    found = problems(cfg)
    if any(p.endswith("=...") for p in found):  # missing values: the rules would trip on them
        return found
    if not all(k in cfg for k in ("task", "model", "trainer")):  # no run's config: its schema
        return found
    for rule in (*RULES, *((_outputs,) if outputs else ())):
        try:
            found += _lines(rule, cfg)
        except Exception:  # a rule tripping over a setting the schema already refused
            if not found:
                raise
    return list(dict.fromkeys(found))


# The job config (its YAML, unresolved) that :class:`OutputFolderCheck` passed, until the run
# of that job takes it (or the job ends): that run then checks only where its outputs go, so the
# rules run once per ``python train.py``. One job's mark at most, never another config's.
_passed_by_callback: str | None = None


def _take_mark(cfg: DictConfig) -> bool:
    """Whether the Hydra callback passed this very config; the mark is used up either way."""
    global _passed_by_callback
    mark, _passed_by_callback = _passed_by_callback, None
    return mark is not None and mark == OmegaConf.to_yaml(cfg)


def preflight(cfg: DictConfig, outputs: bool = True) -> None:
    """Raise :class:`ConfigProblems` (every problem in one message) unless ``cfg`` may run. A
    job whose config the Hydra callback already passed (``python train.py``) is checked only
    where its outputs go; every other call (tests, benchmarks, a multirun's jobs) runs every
    rule."""
    if _take_mark(cfg):
        found = _lines(_outputs, cfg) if outputs else []
    else:
        found = preflight_problems(cfg, outputs)
    if found:
        raise ConfigProblems(found)


class OutputFolderCheck(Callback):
    """Hydra callback: refuse a bad config (the preflight: every problem at once, e.g.
    ``features.name=../x``, which would move the run dir) and an unwritable run / sweep folder,
    one line each, before Hydra creates the folder."""

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        from surgact.experiment.output import _hydra_select, _refuse_unwritable

        task_cfg = OmegaConf.masked_copy(config, [k for k in config if k != "hydra"])
        # the preflight (names that become parts of the run dir among them); where the loggers
        # write is checked by the run, once output_dir is known
        found = preflight_problems(task_cfg, outputs=False)
        if found:
            report(ConfigProblems(found))
            raise SystemExit(2)
        _refuse_unwritable(_hydra_select(config, "hydra.run.dir"), "hydra.run.dir")
        global _passed_by_callback
        _passed_by_callback = OmegaConf.to_yaml(task_cfg)  # the job's run skips these rules

    def on_run_end(self, config: DictConfig, **kwargs: Any) -> None:
        global _passed_by_callback
        _passed_by_callback = None  # a job that failed before its preflight leaves no mark

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        from surgact.experiment.output import _hydra_select, _refuse_unwritable

        _refuse_unwritable(_hydra_select(config, "hydra.sweep.dir"), "hydra.sweep.dir")
