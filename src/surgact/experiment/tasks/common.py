"""What both tasks do per fold: build loggers, callbacks and the Trainer, fit, restore the best."""

from __future__ import annotations

import inspect
import logging
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import lightning as L
import matplotlib.pyplot as plt
import numpy as np
import torch
from hydra.errors import InstantiationException
from hydra.utils import get_class, instantiate
from lightning.fabric.utilities.exceptions import MisconfigurationException
from lightning.pytorch.callbacks import Callback, EarlyStopping, ModelCheckpoint, TQDMProgressBar
from lightning.pytorch.loggers import Logger, MLFlowLogger, TensorBoardLogger
from omegaconf import DictConfig, OmegaConf

from surgact.config import MAX_PARAMETERS
from surgact.data.datamodule import FoldDataModule
from surgact.data.trial import Trial
from surgact.errors import ConfigError
from surgact.experiment.checkpoints import AtomicCheckpointIO, read_checkpoint
from surgact.experiment.fold_resume import RandomState, resume_checkpoint
from surgact.experiment.identity import identity, model_label
from surgact.experiment.output import clear_fold_logs
from surgact.experiment.run_folder import checkpoints_in
from surgact.metrics import segmentation_metrics, window_metrics
from surgact.utils.figures import timeline_figure
from surgact.utils.latency import measure_latency

log = logging.getLogger(__name__)


def run_identity(cfg: DictConfig) -> dict[str, Any]:
    """``model`` and ``causality`` of the run (:func:`surgact.experiment.identity.identity`)."""
    model = OmegaConf.to_container(cfg.model, resolve=True)
    return identity({"model": model, "task": {"name": cfg.task.name}})


def build_datamodule(
    cfg: DictConfig, trials: list[Trial], user: str, task: str, **extra: Any
) -> FoldDataModule:
    """The fold's data module of ``task.datamodule`` (set up for fitting); ``extra``: further
    arguments (e.g. prediction's ``test_observed_gestures``)."""
    dm = instantiate(cfg.task.datamodule)(
        trials=trials,
        parts=list(cfg.features.parts),
        classes=list(cfg.data.classes),
        held_out=user,
        seed=cfg.seed,
        protocol=cfg.get("fold_protocol", "louo"),
        **extra,
    )
    if dm.task != task:
        raise ConfigError(
            f"task={task}: task.datamodule._target_ {type(dm).__name__} is the data of "
            f"task={dm.task or '?'}"
        )
    dm.setup("fit")
    return dm


def build_module(
    cfg: DictConfig, dm: FoldDataModule, offered: dict[str, Callable[[], Any]], **inputs: Any
) -> L.LightningModule:
    """The model of ``cfg.model`` (a partial: its settings) given ``inputs``, the data module's
    :meth:`~surgact.data.datamodule.FoldDataModule.model_inputs` and, of the ``offered`` ones
    (name -> how to make it), those its constructor declares (e.g. a sequence model's
    ``val_metrics``)."""
    factory = instantiate(cfg.model)
    declared = inspect.signature(factory.func).parameters
    made = {name: make() for name, make in offered.items() if name in declared}
    check_model_size(lambda: factory(**inputs, **dm.model_inputs(), **made))
    return factory(**inputs, **dm.model_inputs(), **made)


def check_model_size(build: Callable[[], torch.nn.Module]) -> None:
    """ConfigError (one line) when the model ``build`` makes holds more than
    :data:`~surgact.config.MAX_PARAMETERS` parameters: each setting is bounded, but together
    (width x layers x stages) they could still ask for tens of GB. Counted on torch's ``meta``
    device (shapes only, nothing allocated; the random state is left as it was)."""
    try:
        with torch.random.fork_rng(devices=[]), torch.device("meta"):
            count = sum(p.numel() for p in build().parameters())
    except Exception:  # a model that cannot be built without data: Lightning's own limits
        return
    if count > MAX_PARAMETERS:
        raise ConfigError(
            f"model: {count:,} parameters, more than {MAX_PARAMETERS:,} "
            f"(about {count * 4 / 2**30:.0f} GiB of float32 weights); choose smaller settings "
            "(model.net.d_model, channels, layers, stages, n_models)"
        )


def build_loggers(cfg: DictConfig, user: str, resuming: bool = False) -> list[Logger]:
    """The configured loggers, writing under ``<output_dir>/<logger>/fold_<user>`` (MLflow: a
    run named ``fold_<user>``). A fold that restarts has its earlier log folders cleared, so an
    interrupted attempt's event files do not sit beside the new ones; a fold that continues an
    interrupted fit (``resuming``) keeps them."""
    loggers = [fold_logger(c, user) for c in (cfg.get("logger") or {}).values() if c]
    if not resuming:
        clear_fold_logs(
            [lg.log_dir for lg in loggers if getattr(lg, "log_dir", None)], Path(cfg.output_dir)
        )
    return loggers


class FoldProgressBar(TQDMProgressBar):
    """Lightning's progress bar without ``v_num``: the loggers' version is the fold's name,
    ``fold_<U>``, which the bar would cut to ``ld_<U>``."""

    def get_metrics(self, trainer: L.Trainer, pl_module: L.LightningModule) -> dict[str, Any]:
        items = super().get_metrics(trainer, pl_module)
        items.pop("v_num", None)
        return items


def check_accelerator(trainer: DictConfig) -> None:
    """ConfigError (one line) for a GPU trainer on a machine where torch sees no GPU, or half
    precision on the CPU, before anything is read or written (Lightning would fail later)."""
    accelerator = str(trainer.get("accelerator", "cpu"))
    cuda, mps = torch.cuda.is_available(), torch.backends.mps.is_available()
    if accelerator == "cuda" and not cuda or accelerator == "gpu" and not (cuda or mps):
        raise ConfigError(
            f"trainer.accelerator={accelerator} (trainer=gpu): torch {torch.__version__} sees no "
            "GPU on this machine; use the default CPU trainer or trainer.accelerator=auto"
        )
    on_cpu = accelerator == "cpu" or accelerator == "auto" and not (cuda or mps)
    precision = str(trainer.get("precision", "32-true"))
    if on_cpu and precision in ("16", "16-mixed", "16-true"):
        raise ConfigError(
            f"trainer.precision={precision}: half precision needs a GPU; on the CPU use "
            "bf16-mixed or the default 32-true"
        )


class LearningCheck(Callback):
    """Stop a fit whose training loss or validation metrics are no longer finite numbers (e.g.
    ``model.scheduler.lr_factor=1e30``): ConfigError at once, instead of a NaN model that
    records scores (EarlyStopping would only stop quietly, and the epoch kept would look like a
    result)."""

    def on_train_batch_end(
        self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any, batch: Any, i: int
    ) -> None:
        loss = outputs.get("loss") if isinstance(outputs, dict) else outputs
        if isinstance(loss, torch.Tensor) and not bool(torch.isfinite(loss.detach()).all()):
            raise ConfigError(
                f"training diverged: the training loss is {float(loss.detach().float().mean())} "
                f"at epoch {trainer.current_epoch}, step {trainer.global_step} (too high a "
                "learning rate, e.g. model.scheduler.lr_factor / model.optimizer.lr?); no result "
                "is recorded"
            )

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking:
            return
        for name, value in trainer.callback_metrics.items():
            if name.startswith("val/") and not bool(torch.isfinite(value).all()):
                raise ConfigError(
                    f"training diverged: {name} is {float(value)} at epoch "
                    f"{trainer.current_epoch}; no result is recorded"
                )


def check_training_settings(cfg: DictConfig) -> None:
    """ConfigError (one line), before anything is read or written, for trainer settings whose
    fit would not be a result: ``fast_dev_run`` (one batch, no checkpoint), and no validation
    batch (``limit_val_batches=0``) while model selection or early stopping watches a
    validation metric."""
    trainer = cfg.get("trainer") or {}
    if trainer.get("fast_dev_run"):
        raise ConfigError(
            f"trainer.fast_dev_run={trainer.get('fast_dev_run')}: a debugging run of a few "
            "batches is not a result; use experiment=smoke for a quick real run"
        )
    val = (cfg.task.get("datamodule") or {}).get("val", "trial")
    limit = trainer.get("limit_val_batches")
    if val != "none" and limit is not None and not isinstance(limit, bool) and limit == 0:
        watching = [
            f"callbacks.{name}"
            for name, c in (cfg.get("callbacks") or {}).items()
            if c and str(c.get("monitor") or "").startswith("val/")
        ]
        if watching:
            raise ConfigError(
                f"trainer.limit_val_batches={limit}: {', '.join(watching)} watch a validation "
                "metric that would never be computed; give validation batches, or "
                "task.datamodule.val=none (no validation split: the last epoch is kept)"
            )


def build_trainer(
    cfg: DictConfig, fold_dir: Path, user: str, validated: bool = True
) -> tuple[L.Trainer, list[Logger]]:
    """A Trainer with the fold's loggers (:func:`build_loggers`) and callbacks.

    ``validated=False`` (no validation split, ``task.datamodule.val=none``): nothing monitors a
    validation metric: no early stopping, and the checkpoint holds the last epoch.

    The checkpoint callback also keeps the last epoch's training state (``last.ckpt``) and the
    random states travel with it (:mod:`surgact.experiment.fold_resume`): an interrupted fit
    continues where it stopped."""
    checkpoints = checkpoints_in(fold_dir)
    resuming = resume_checkpoint(checkpoints) is not None
    loggers = build_loggers(cfg, user, resuming)
    callbacks: list[Any] = [LearningCheck(), RandomState()]
    if cfg.trainer.get("enable_progress_bar", True):
        callbacks.append(FoldProgressBar())
    for c in (cfg.get("callbacks") or {}).values():
        if not c:
            continue
        if c["_target_"].endswith("ModelCheckpoint"):
            last = {} if validated else {"monitor": None}
            callbacks.append(instantiate(c, dirpath=str(checkpoints), save_last=True, **last))
        elif not validated and str(c.get("monitor", "")).startswith("val/"):
            continue
        else:
            callbacks.append(instantiate(c))
    no_val = {} if validated else {"limit_val_batches": 0}  # no empty validation loop
    # Lightning's own fallback folder (a profiler's, without loggers) is the fold's, never the
    # working directory (check_inside_output refuses a default_root_dir outside the run)
    if cfg.trainer.get("default_root_dir") is None:
        no_val["default_root_dir"] = str(fold_dir)
    # every checkpoint is written atomically (temporary file + rename)
    try:
        trainer = instantiate(
            cfg.trainer,
            logger=loggers or False,
            callbacks=callbacks,
            plugins=[AtomicCheckpointIO()],
            **no_val,
        )
    except InstantiationException as error:  # a trainer setting Lightning refuses
        cause = error.__cause__ or error
        raise ConfigError(f"trainer: {type(cause).__name__}: {cause}".splitlines()[0]) from None
    return trainer, loggers


def fold_logger(conf: DictConfig, user: str) -> Logger:
    """The logger ``conf`` builds, named after the fold: its ``version`` (TensorBoard, CSV), its
    ``run_name`` (MLflow) or its run's ``name`` (W&B, whose ``version`` is a run id that must
    stay unique) is ``fold_<user>``."""
    accepted = inspect.signature(get_class(conf._target_)).parameters
    keys = ("name",) if str(conf._target_).endswith("WandbLogger") else ("version", "run_name")
    name = next((k for k in keys if k in accepted), None)
    return instantiate(conf, **({name: f"fold_{user}"} if name else {}))


def one_epoch_steps(trainer: L.Trainer, datamodule: L.LightningDataModule) -> int:
    """Optimizer steps of one epoch over the whole training set (every batch of the training
    loader, whatever ``limit_train_batches`` says; gradient accumulation counted)."""
    batches = len(datamodule.train_dataloader())
    return math.ceil(batches / max(1, int(trainer.accumulate_grad_batches)))


def check_trained(trainer: L.Trainer, epoch_steps: int | None = None, failed: bool = False) -> None:
    """ConfigError unless the fit took at least one optimizer step, and (``epoch_steps``) at
    least as many as one epoch of the training set: whatever Trainer setting caused fewer
    (``max_steps``, ``limit_train_batches``, ``max_time``, ...), a model that never saw its
    training set once is not a result. ``failed``: the fit raised (Lightning then calls it
    interrupted); only a fit stopped by SIGTERM or Ctrl-C is let through."""
    if trainer.interrupted and not failed:
        return
    needed = max(1, epoch_steps or 0)
    if trainer.global_step >= needed:
        return
    given = {
        "max_epochs": trainer.max_epochs,
        "max_steps": trainer.max_steps,
        "limit_train_batches": trainer.limit_train_batches,
    }
    shown = ", ".join(f"{k}={v}" for k, v in given.items())
    if trainer.global_step == 0:
        raise ConfigError(
            f"training took no optimizer step (trainer: {shown}): an untrained model is not a "
            "result; give trainer settings that train"
        )
    raise ConfigError(
        f"training took {trainer.global_step} optimizer steps, fewer than one epoch of the "
        f"training set ({needed}; trainer: {shown}): a model that never saw its training set "
        "once is not a result; give trainer settings that train at least one whole epoch"
    )


def library_refusal(trainer: L.Trainer, error: BaseException) -> str | None:
    """The one line of a fit Lightning refused for its settings (None: another failure, which
    stays a traceback): a ``MisconfigurationException`` (``limit_train_batches=0.01`` of 4
    batches, a ``ModelCheckpoint`` monitor that is never logged) or an ``EarlyStopping`` whose
    ``monitor`` names no logged metric, with the callbacks' settings that name it."""
    text = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    watching = [
        f"{type(c).__name__}(monitor={c.monitor!r})"
        for c in trainer.callbacks
        if isinstance(c, (EarlyStopping, ModelCheckpoint)) and c.monitor and c.monitor in str(error)
    ]
    if isinstance(error, MisconfigurationException):
        return f"trainer and callbacks: Lightning refused the fit: {text}"
    if watching and "not available" in text:
        return (
            f"{', '.join(watching)}: the metric is never logged ({text}); monitor one the "
            "model logs (callbacks.<name>.monitor)"
        )
    return None


def fit_and_restore_best(
    trainer: L.Trainer, module: L.LightningModule, datamodule: L.LightningDataModule
) -> tuple[L.LightningModule, dict[str, Any]]:
    """Fit, then reload the checkpoint chosen on validation loss (training users only).

    Without a validation split (``val: none``) the last epoch is kept. Returns the model in eval
    mode and a description of the choice (epoch, checkpoint path, monitored score).
    """
    checkpoint = next((c for c in trainer.callbacks if isinstance(c, ModelCheckpoint)), None)
    where = checkpoint.dirpath if checkpoint is not None else None
    interrupted = resume_checkpoint(where) if where else None
    try:
        trainer.fit(module, datamodule=datamodule, ckpt_path=interrupted)
    except (RuntimeError, MisconfigurationException) as error:
        # e.g. EarlyStopping's metric missing after a fit cut short: say why
        check_trained(trainer, one_epoch_steps(trainer, datamodule), failed=True)
        refused = library_refusal(trainer, error)
        if refused is not None:
            raise ConfigError(refused) from None
        raise
    check_trained(trainer, one_epoch_steps(trainer, datamodule))
    if checkpoint is not None and checkpoint.last_model_path:
        Path(checkpoint.last_model_path).unlink(missing_ok=True)  # finished: nothing to resume
    trained_on = str(trainer.strategy.root_device)  # e.g. cpu, cuda:0 (trainer.accelerator)
    choice: dict[str, Any] = {
        "epochs_run": trainer.current_epoch,
        "selected": "last",
        "device": trained_on,
    }
    if checkpoint is not None and checkpoint.best_model_path and checkpoint.monitor is None:
        choice["checkpoint"] = checkpoint.best_model_path  # the last epoch's, kept for reuse
    elif checkpoint is not None and checkpoint.best_model_path:
        state = read_checkpoint(checkpoint.best_model_path)  # weights_only=True
        module.load_state_dict(state["state_dict"])
        choice = {
            "epochs_run": trainer.current_epoch,
            "selected": "best_val",
            "monitor": checkpoint.monitor,
            "best_score": float(checkpoint.best_model_score),
            "best_epoch": int(state["epoch"]),
            "checkpoint": checkpoint.best_model_path,
            "device": trained_on,
        }
    module.eval()
    return module, choice


def window_latency(module: L.LightningModule, dm: Any, n_runs: int) -> float:
    """p50 ms of one 1 s window at batch 1 (a window model; the offline network streams by
    frame blocks, which ``surgact bench latency --run`` times)."""
    example = dm.test_set.tensors[0][:1]
    return measure_latency(lambda: module(example), n_runs=n_runs)["p50_ms"]


def score_trials(
    metric: Any, predictions: dict[str, np.ndarray], targets: dict[str, np.ndarray]
) -> dict[str, float]:
    """Update a torchmetrics metric (or collection) once per trial, then compute it."""
    for name, target in targets.items():
        metric.update(torch.as_tensor(predictions[name]), torch.as_tensor(target))
    return {k: float(v) for k, v in metric.compute().items()}


def score_sequences(
    predictions: dict[str, np.ndarray],
    targets: dict[str, np.ndarray],
    window: int | None = None,
) -> dict[str, float]:
    """Accuracy, edit and F1@k pooled over the trials of one fold (percent); with ``window``
    (frames per 1 s), also ``window_acc`` / ``window_edit`` (the public code's window scoring)."""
    metrics = score_trials(segmentation_metrics(), predictions, targets)
    if window is not None:
        metrics.update(score_trials(window_metrics(window), predictions, targets))
    return metrics


def checkpoint_meta(cfg: DictConfig, dm: Any, data_hash: str, task: str) -> dict[str, Any]:
    """What every checkpoint carries to be reused safely: features, classes, fold, normalizer.

    Checked on reuse (end-to-end prediction, streaming, ``surgact.experiment.checkpoints``).
    """
    assert dm.scaler is not None
    return {
        "task": task,
        "module": str(cfg.model.get("_target_", "")),  # the LightningModule class to load it
        "features": list(cfg.features.parts),
        "classes": list(cfg.data.classes),
        "held_out": dm.held_out,
        "fold_protocol": dm.fold.protocol,
        "train_trials": list(dm.fold.train),
        "val_trials": list(dm.fold.val),
        "data_hash": data_hash,
        "scaler_mean": dm.scaler.mean_.tolist(),
        "scaler_scale": dm.scaler.scale_.tolist(),
    }


def fold_split(dm: Any) -> dict[str, list[str]]:
    """The trial names of a fold, as recorded in its result file."""
    return {"train": list(dm.fold.train), "val": list(dm.fold.val), "test": list(dm.fold.test)}


def model_params(model: DictConfig) -> dict[str, Any]:
    """The model's settings as flat names (``d_model``, the network's as ``net.d_model``), without
    Hydra's ``_target_``-style keys: the hparams a run of several settings is sorted by."""
    flat: dict[str, Any] = {}
    for key, value in OmegaConf.to_container(model).items():
        if key.startswith("_"):
            continue
        if isinstance(value, dict):
            flat.update({f"{key}.{k}": v for k, v in value.items() if not k.startswith("_")})
        else:
            flat[key] = value
    return flat


def log_final(
    loggers: list[Logger], cfg: DictConfig, metrics: dict[str, float], figures: dict[str, Any]
) -> None:
    """Final metrics (the test user's under ``test/``, the chosen model's validation scores
    ``val_*`` under ``chosen/``) as TensorBoard hparams metrics, with numbers kept numeric (so
    the hparams table sorts), and the per-trial figures (then closed)."""
    params = {
        **run_identity(cfg),  # model option and causality: runs of several models side by side
        "features": cfg.features.name,
        "task": cfg.task.name,
        "data": cfg.data.name,
        "seed": cfg.seed,
        **{f"model.{k}": hparam_value(v) for k, v in model_params(cfg.model).items()},
    }
    tags = {k: f"chosen/{k}" if k.startswith("val_") else f"test/{k}" for k in metrics}
    for logger in loggers:
        if isinstance(logger, TensorBoardLogger):
            logger.log_hyperparams(params, {tags[k]: v for k, v in metrics.items()})
            for tag, fig in figures.items():
                logger.experiment.add_figure(tag, fig)
            logger.experiment.flush()
        else:  # MLflow allows no "@" in names: f1@10 -> f1_at_10
            names = {
                k: tags[k].replace("@", "_at_") if isinstance(logger, MLFlowLogger) else tags[k]
                for k in metrics
            }
            logger.log_metrics({names[k]: v for k, v in metrics.items()})
            logger.save()
            if type(logger).__name__ == "WandbLogger":  # one W&B run per fold: close this one
                logger.experiment.finish()
    for fig in figures.values():
        plt.close(fig)


def hparam_value(value: Any) -> int | float | bool | str:
    """A config value as a TensorBoard hparam: numbers and booleans as they are, anything else
    (lists, None, strings) as text."""
    if isinstance(value, (bool, int, float)):
        return value
    return str(value)


def recognition_result(
    loggers: list[Logger],
    cfg: DictConfig,
    dm: Any,
    user: str,
    metrics: dict[str, float],
    choice: dict[str, Any],
    stitched: dict[str, np.ndarray],
    targets: dict[str, np.ndarray],
    **extra: Any,
) -> dict[str, Any]:
    """A recognition fold's end: timelines and test metrics to the loggers, and the fold result
    (metrics, model choice, split, stitched per-trial predictions; ``extra`` entries when set)."""
    names = [f"G{g}" for g in dm.classes]
    ident = run_identity(cfg)
    label = f"{cfg.features.name}, {model_label(ident['model'], ident['causality'])}"
    figures = (
        {
            f"timeline/{name}": timeline_figure(target, stitched[name], names, f"{name} ({label})")
            for name, target in targets.items()
        }
        if cfg.figures
        else {}
    )
    log_final(loggers, cfg, metrics, figures)
    return {
        "held_out": user,
        "metrics": metrics,
        "model_selection": choice,
        **{key: value for key, value in extra.items() if value},
        "fold": fold_split(dm),
        "predictions": {
            name: {"pred": stitched[name].tolist(), "target": targets[name].tolist()}
            for name in targets
        },
        "classes": [int(c) for c in dm.classes],
    }
