"""Reading a run's folder: where a fold's checkpoint is, the run's header (config, data hash), the
recognition checkpoint a prediction run of the same fold pairs with, and the checkpoints
themselves loaded as inference graphs (with their surgact meta)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from surgact.data.features import GESTURE_PART
from surgact.errors import ConfigError, DataError
from surgact.experiment.checkpoints import load_module, read_checkpoint
from surgact.experiment.identity import module_causality
from surgact.experiment.run_folder import RunFolder, fold_name
from surgact.runtime.graphs import PredictionGraph, RecognitionGraph

if TYPE_CHECKING:
    from surgact.runtime.bounded_stream import BoundedFutureStep


def check_fold_name(fold: str) -> str:
    """``fold`` when it is a plain fold key (:func:`surgact.experiment.run_folder.fold_name`)."""
    return fold_name(fold)


def fold_checkpoint(run_dir: str | Path, fold: str) -> Path:
    """The fold's ``best.ckpt``, refused when a link takes it outside the run folder."""
    folder = RunFolder(run_dir)
    return folder.inside(folder.best_checkpoint(fold), "checkpoint")


def run_header(run_dir: str | Path, fold: str) -> dict[str, Any]:
    """Resolved config and data hash of a run (the fold JSON's header, else ``results.json``),
    with ``_path``: the file it came from. A fold JSON must be the fold it is filed as; every
    record is read through the run folder (regular file, caps, schema)."""
    folder = RunFolder(run_dir)
    for path, read in (
        (folder.fold_record(fold), lambda: folder.read_fold(fold)),
        (folder.results, folder.read_results),
    ):
        if os.path.lexists(path):
            try:
                header = read()
            except DataError as error:
                raise ConfigError(str(error)) from None
            if isinstance(header.get("config"), dict):
                return {**header, "_path": str(path)}
    raise ConfigError(f"{run_dir}: no results.json or folds/fold_{fold}.json with a config")


def recognition_checkpoint_of(run_dir: Path, fold: str, meta: Mapping[str, Any]) -> Path:
    """Where a prediction run's recognition checkpoint of ``fold`` lives."""
    candidates = []
    if meta.get("recognition_checkpoint"):
        candidates.append(Path(str(meta["recognition_checkpoint"])))
    try:
        task = run_header(run_dir, fold)["config"].get("task", {})
        if (task.get("recognition") or {}).get("dir"):
            folds = RunFolder.of_folds(str(task["recognition"]["dir"]))
            candidates.append(folds.best_checkpoint(fold))
    except ConfigError:
        pass
    name = "_".join(str(p) for p in meta["features"] if p != GESTURE_PART)
    candidates.append(fold_checkpoint(RunFolder(run_dir).nested("recognition", name).root, fold))
    for path in candidates:
        if path.is_file():
            return path
    raise ConfigError(
        f"prediction run {run_dir}: no recognition checkpoint for fold {fold} (looked at "
        f"{[str(c) for c in candidates]}); pass recognition_run= the recognition run's folder"
    )


# ----- loading trained checkpoints -------------------------------------------------------------
def checkpoint_meta(path: str | Path) -> dict[str, Any]:
    """The surgact meta (features, classes, fold, normalizer, windows) of a checkpoint (read with
    ``weights_only=True``: see :mod:`surgact.experiment.checkpoints`)."""
    meta = read_checkpoint(path)["hyper_parameters"].get("meta")
    if not meta:
        raise ConfigError(f"checkpoint {path}: no surgact meta in it (not a surgact run?)")
    return dict(meta)


def load_recognition(
    path: str | Path,
) -> tuple[RecognitionGraph | BoundedFutureStep, dict[str, Any]]:
    """The recognition graph (eval mode) and meta of a recognition checkpoint: a
    :class:`~surgact.runtime.bounded_stream.BoundedFutureStep` for a bounded-future offline
    recognizer (``model.net.future`` set: one call per frame block), a
    :class:`RecognitionGraph` for the window model."""
    from surgact.experiment.checkpoints import recognition_class

    meta = checkpoint_meta(path)
    if meta.get("task") != "recognition":
        raise ConfigError(f"checkpoint {path}: a {meta.get('task')!r} checkpoint, not recognition")
    cls = recognition_class(path, meta)
    if module_causality(f"{cls.__module__}.{cls.__qualname__}") == "offline":
        future = (read_checkpoint(path)["hyper_parameters"].get("net") or {}).get("future")
        if future is None:
            raise ConfigError(
                f"checkpoint {path}: an offline recognizer (model.net.future=null: it sees the "
                "whole trial, not real time) cannot be streamed or exported; train it with a "
                "finite model.net.future (e.g. 30: 1 s; 0: none)"
            )
        from surgact.runtime.bounded_stream import BoundedFutureStep

        module = load_module(cls, path)
        return BoundedFutureStep(module.net).eval(), {"window": 30, **meta}
    module = load_module(cls, path)
    net, window = getattr(module, "net", module), int(meta.get("window", 30))
    return RecognitionGraph(net, window).eval(), meta


def load_prediction(path: str | Path) -> tuple[PredictionGraph, dict[str, Any]]:
    """The prediction graph (eval mode) and meta of a prediction checkpoint."""
    from surgact.models.prediction import PredictionModule

    meta = checkpoint_meta(path)
    if meta.get("task") != "prediction":
        raise ConfigError(f"checkpoint {path}: a {meta.get('task')!r} checkpoint, not prediction")
    module = load_module(PredictionModule, path)
    offset = module.hparams.target_mode == "offset"
    graph = PredictionGraph(
        module.net, module.target_mean, module.target_std, offset, int(module.hparams.obs)
    ).eval()
    return graph, meta


def load_bounded_step(path: str | Path) -> tuple[BoundedFutureStep, dict[str, Any]]:
    """The streaming step and meta (the fold's normalizer: ``scaler_mean`` / ``scaler_scale``,
    features, classes) of a bounded-future ``model=recognition_offline`` checkpoint, through the
    runtime's one loader (:func:`load_recognition`)."""
    from surgact.runtime.bounded_stream import BoundedFutureStep

    graph, meta = load_recognition(path)
    if not isinstance(graph, BoundedFutureStep):
        raise ConfigError(f"checkpoint {path}: not a bounded-future offline recognizer")
    return graph, meta
