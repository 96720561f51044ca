"""A finished recognition run's fold models, applied to frames they have never seen.

Everything is read from the run folder as data: ``results.json`` (which folds finished, the
model, the data task) and each fold's ``checkpoints/best.ckpt`` through
:func:`surgact.experiment.checkpoints.load_recognition_checkpoint` (``weights_only=True``, the
checkpoint's meta checked against the run: features, classes, fold). No config of the run folder
is ever instantiated. A frame's probabilities are computed as the run's offline evaluation does:
the fold's scaler, the window model over tumbling 1 s windows (plus one window ending at the
last frame) stitched back, a sequence model over the whole recording; features with inferred
context (``ci``) are completed by the fold's own context recognizer.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from surgact.data import windows
from surgact.data.compass import context_classes, context_one_hot
from surgact.data.features import (
    CONTEXT_PART,
    GESTURE_PART,
    INFERRED_CONTEXT_PART,
    KINEMATIC_PARTS,
)
from surgact.errors import ConfigError, DataError
from surgact.experiment.checkpoints import load_context_checkpoint, load_recognition_checkpoint
from surgact.experiment.identity import causality, model_name
from surgact.experiment.run_folder import RunFolder
from surgact.models.recognition import RecognitionModule
from surgact.utils.registry import TASK_MODULES


@dataclass
class Recording:
    """Frames of one recording, all modalities aligned: what a fold model reads."""

    name: str
    kinematics: np.ndarray  # [T, 76], JIGSAWS column order
    source: str  # the file it came from, for messages
    context: np.ndarray | None = None  # [T, 5] annotated COMPASS states (part c)
    video: dict[str, np.ndarray] | None = None  # part -> [T, D]


@dataclass
class FoldModel:
    """One fold's recognizer (eval mode) with its meta, and its context recognizer for ``ci``."""

    fold: str
    path: Path
    module: Any
    meta: dict[str, Any]
    context: Any = None  # the fold's context LightningModule (feature part ci)
    context_meta: dict[str, Any] | None = None


@dataclass
class Run:
    """What a finished run's ``results.json`` says about it."""

    path: Path
    header: dict[str, Any]

    @property
    def config(self) -> dict[str, Any]:
        return self.header["config"]

    @property
    def folds(self) -> list[str]:
        return [str(f) for f in self.header.get("folds", [])]

    @property
    def parts(self) -> list[str]:
        return [str(p) for p in self.config["features"]["parts"] if p != GESTURE_PART]

    @property
    def classes(self) -> list[int]:
        return [int(c) for c in self.config["data"]["classes"]]

    @property
    def model(self) -> str:
        return model_name(self.config, self.header.get("model"))

    @property
    def causality(self) -> str | None:
        return causality(self.config, self.header.get("causality"), self.model)

    @property
    def surgical_task(self) -> str:
        return str(self.config["data"].get("surgical_task") or "Suturing")


def finished_run(path: str | Path) -> Run:
    """The run at ``path``; ConfigError (one line) when it is missing, unfinished or not a
    recognition run of a LightningModule."""
    path = Path(path)
    if not path.is_dir():
        raise ConfigError(f"--run {path}: no such run folder")
    folder = RunFolder(path)
    if not os.path.lexists(folder.results):
        raise ConfigError(
            f"--run {path}: no results.json (an unfinished run? rerun its training command, "
            "finished folds are kept)"
        )
    header = folder.read_results()  # regular file, caps, typed (fold names checked)
    if not header["config"].get("features") or not header.get("folds"):
        raise DataError(folder.results, "not a surgact results file (no features or folds)")
    run = Run(path, header)
    task = (run.config.get("task") or {}).get("name")
    if task != "recognition":
        raise ConfigError(f"--run {path}: a {task!r} run; only recognition runs are applied")
    target = (run.config.get("model") or {}).get("_target_")
    if target not in TASK_MODULES["recognition"]:
        raise ConfigError(
            f"--run {path}: model {run.model} (model._target_={target!r}) is no recognition "
            "LightningModule of surgact: it keeps no Lightning checkpoint to apply (use a run of "
            "model=recognition or recognition_offline)"
        )
    return run


def fold_models(run: Run, folds: list[str] | None = None) -> list[FoldModel]:
    """The chosen folds' models (default: every finished fold), loaded and checked."""
    chosen = run.folds if folds is None else folds
    missing = [f for f in chosen if f not in run.folds]
    if missing:
        raise ConfigError(
            f"--fold {','.join(missing)}: not a finished fold of {run.path} "
            f"(finished: {','.join(run.folds)})"
        )
    models = []
    for fold in chosen:
        folder = RunFolder(run.path)
        path = folder.inside(folder.best_checkpoint(fold), "checkpoint")
        if not path.is_file():
            raise ConfigError(f"{path}: no checkpoint (fold {fold} of this run did not finish?)")
        expect = {
            "features": list(run.config["features"]["parts"]),
            "classes": run.classes,
            "held_out": fold,
        }
        module = load_recognition_checkpoint(path, expect)
        meta = dict(module.hparams["meta"])
        model = FoldModel(fold, path, module, meta)
        if INFERRED_CONTEXT_PART in run.parts:
            model.context, model.context_meta = _context_model(run, fold, meta)
        models.append(model)
    return models


def _context_model(run: Run, fold: str, meta: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
    """The fold's context recognizer (feature part ci): the checkpoint the fold recorded, else
    the run's own ``context/<parts>/folds/fold_<U>``."""
    recorded = Path(str(meta.get("context_checkpoint") or ""))
    inside = (
        recorded.resolve() == run.path.resolve() or run.path.resolve() in recorded.resolve().parents
    )
    candidates = [recorded] if meta.get("context_checkpoint") and inside else []
    context = run.path / "context"
    nested = sorted(p for p in context.iterdir() if p.is_dir()) if context.is_dir() else []
    candidates += [RunFolder(p).best_checkpoint(fold) for p in nested]
    path = next((p for p in candidates if p.is_file()), None)
    if path is None:
        raise ConfigError(
            f"--run {run.path}: fold {fold} uses inferred context (ci) but its context model is "
            f"gone (looked at {[str(c) for c in candidates] or 'context/*/folds'})"
        )
    module = load_context_checkpoint(path)
    ctx_meta = dict(module.hparams.get("meta") or {})
    if ctx_meta.get("task") != "context" or ctx_meta.get("held_out") != fold:
        raise ConfigError(f"{path}: not the context model of fold {fold}; refusing to use it")
    return module, ctx_meta


def check_applicable(run: Run, recording: Recording) -> None:
    """ConfigError when the run needs inputs the recording does not have."""
    if CONTEXT_PART in run.parts and recording.context is None:
        raise ConfigError(
            f"{recording.source}: run {run.path.name} uses the annotated COMPASS context "
            f"(features {run.config['features']['name']}), which a kinematics file does not "
            "have; apply a run with inferred context (features with ci) or without context"
        )
    video = [
        p
        for p in run.parts
        if p not in KINEMATIC_PARTS and p not in (CONTEXT_PART, INFERRED_CONTEXT_PART)
    ]
    if video and not all(p in (recording.video or {}) for p in video):
        raise ConfigError(
            f"{recording.source}: run {run.path.name} needs video features {video}; only "
            "kinematic (and inferred-context) runs are applied to kinematics files"
        )


def _kinematic_block(recording: Recording, part: str) -> np.ndarray:
    return recording.kinematics[:, list(KINEMATIC_PARTS[part])].astype(np.float32)


def _inferred_context(model: FoldModel, recording: Recording, task: str) -> np.ndarray:
    """One-hot COMPASS states ``[T, width]`` recognized by the fold's context model."""
    from surgact.data.datamodule import PreparedTrial
    from surgact.experiment.tasks.context import trial_states

    meta = model.context_meta or {}
    blocks = [_block(model, recording, p, task) for p in meta["features"]]
    features = np.concatenate(blocks, axis=1)
    mean, scale = np.asarray(meta["scaler_mean"]), np.asarray(meta["scaler_scale"])
    window = int(meta["window"])
    _refuse_short(recording, window)
    normalized = ((features - mean) / scale).astype(np.float32)
    labels = np.zeros(len(normalized), dtype=np.int64)
    trial = PreparedTrial(recording.name, "", normalized, labels, recording.source)
    states = trial_states(model.context, [trial], window)[recording.name]
    return context_one_hot(states, context_classes([task]))


def _block(model: FoldModel, recording: Recording, part: str, task: str) -> np.ndarray:
    if part in KINEMATIC_PARTS:
        return _kinematic_block(recording, part)
    if part == CONTEXT_PART:
        assert recording.context is not None
        return recording.context.astype(np.float32)
    if part == INFERRED_CONTEXT_PART:
        return _inferred_context(model, recording, task)
    return np.asarray((recording.video or {})[part], dtype=np.float32)


def _refuse_short(recording: Recording, window: int) -> None:
    if len(recording.kinematics) < window:
        raise DataError(
            recording.source,
            f"{len(recording.kinematics)} frames, fewer than one {window}-frame window",
        )


@torch.inference_mode()
def frame_probabilities(model: FoldModel, recording: Recording, task: str) -> np.ndarray:
    """Class probabilities ``[T, C]`` of every frame of ``recording`` by one fold's model."""
    parts = [str(p) for p in model.meta["features"] if p != GESTURE_PART]
    features = np.concatenate([_block(model, recording, p, task) for p in parts], axis=1)
    mean = np.asarray(model.meta["scaler_mean"])
    scale = np.asarray(model.meta["scaler_scale"])
    if features.shape[1] != len(mean):
        raise DataError(
            recording.source,
            f"{features.shape[1]} feature columns, the model "
            f"of fold {model.fold} reads {len(mean)}",
        )
    x = ((features - mean) / scale).astype(np.float32)
    module = model.module
    if not isinstance(module, RecognitionModule):  # a sequence model: the whole recording
        return torch.softmax(module(torch.from_numpy(x)[None])[0], dim=-1).numpy()
    window = int(model.meta.get("window", 30))
    _refuse_short(recording, window)
    starts = windows.eval_starts(len(x), window)
    logits = module(torch.from_numpy(windows.cut(x, starts, window)))
    probs = torch.softmax(logits, dim=-1)
    if probs.ndim == 2:  # window scoring: one label per window, repeated over its frames
        probs = probs[:, None, :].expand(-1, window, -1)
    return windows.stitch(probs.numpy(), starts, len(x))


def ensemble_probabilities(models: list[FoldModel], recording: Recording, task: str) -> np.ndarray:
    """The mean of the fold models' class probabilities ``[T, C]``."""
    return np.mean([frame_probabilities(m, recording, task) for m in models], axis=0)
