"""The online error detector (``model=errors_online``) as a streaming stage.

:class:`ErrorGraph` is one step of the trained causal GRU (:class:`OnlineErrorNet`) with its
state explicit: ``(x [1, S, D], gesture [1, S], elapsed [1, S], h) -> (prob [1, S], next_h)``
(``x`` normalized with the error model's own scaler; ``gesture`` the error head of each frame's
gesture, -1 for a gesture without one; ``elapsed`` seconds since that gesture began). Feeding a
trial's frames in steps from ``initial_state()`` gives the offline per-frame probabilities.

:class:`ErrorStage` is what :class:`surgact.runtime.pipeline.StreamingPipeline` runs on each
step of frames whose gestures are out: a completed window (a window recognizer), or each
frame block of a bounded-future recognizer as soon as its labels come out. The step's raw frames
and recognized gesture ids in, P(the current gesture is erroneous) at each of its frames out;
the graph reads fixed input and state buffers of the step's size (a
:class:`~surgact.runtime.state.StateRunner`), filled in place. The time since the
gesture began is counted from the recognized gestures, across steps, as the training counted
it from the transcript's.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from surgact.data.trial import FPS
from surgact.errors import ConfigError
from surgact.runtime.graphs import ErrorGraph
from surgact.runtime.state import StateRunner, initial_state


def load_error_model(path: str | Path) -> tuple[ErrorGraph, dict[str, Any]]:
    """The error graph (eval mode) and meta of a ``model=errors_online`` fold checkpoint."""
    from surgact.experiment.checkpoints import load_module
    from surgact.models.error_detection import OnlineErrorModule
    from surgact.runtime.run_folder import checkpoint_meta

    meta = checkpoint_meta(path)
    module_name = str(meta.get("module", ""))
    if meta.get("task") != "errors" or not module_name.endswith("OnlineErrorModule"):
        raise ConfigError(
            f"checkpoint {path}: not an online error detector (task {meta.get('task')!r}, "
            f"{module_name or 'no module'}); use a model=errors_online run"
        )
    module = load_module(OnlineErrorModule, path)
    return ErrorGraph(module.net).eval(), meta


def gesture_heads(meta: Mapping[str, Any], max_id: int = 64) -> np.ndarray:
    """Lookup ``[max_id]``: gesture id (k of Gk) -> the error model's head index, -1 for none."""
    table = np.full(max_id, -1, np.int64)
    for i, g in enumerate(meta["gestures"]):
        table[int(g)] = i
    return table


class ErrorStage:
    """The error detector over a stream's steps of ``frames`` frames (a window, or a bounded
    recognizer's block): raw frames and recognized gesture ids of each step in, P(current
    gesture erroneous) per frame out (the state carried)."""

    def __init__(
        self,
        graph: ErrorGraph,
        meta: Mapping[str, Any],
        parts: Sequence[str],
        frames: int,
        backend: str = "eager",
    ) -> None:
        own = [str(p) for p in meta["features"]]
        if own != list(parts):
            raise ConfigError(
                f"error model features {own} vs the stream's {list(parts)}: train the error "
                "detector on the recognizer's features"
            )
        self.graph, self.meta = graph, dict(meta)
        self.mean = np.asarray(meta["scaler_mean"], np.float32)
        self.scale = np.asarray(meta["scaler_scale"], np.float32)
        self.heads = gesture_heads(meta)
        self.frames = int(frames)  # frames per call: the static shape of the graph's inputs
        d = len(self.mean)
        self._x = np.zeros((1, self.frames, d), np.float32)
        self._g = np.zeros((1, self.frames), np.int64)
        self._e = np.zeros((1, self.frames), np.float32)
        self._runner = StateRunner(graph, backend, (self._x, self._g, self._e))
        self._ramp = np.arange(self.frames, dtype=np.int64)  # a step's frame offsets
        self._counts = np.zeros(self.frames, np.int64)
        self.reset()

    def reset(self) -> None:
        """A new recording: initial state, no gesture running."""
        self._runner.reset()
        self._last_id = -1  # gesture id of the last frame seen
        self._run = 0  # frames of that gesture before the next frame

    def _fill(self, ids: np.ndarray | int, g: np.ndarray, e: np.ndarray) -> None:
        """The gesture heads ``g`` and the seconds since each gesture began ``e`` of a step's
        frames (gesture ids ``ids``, or one id for all of a full step's frames: the same values
        in fewer numpy calls), the run of the last gesture carried across steps."""
        if isinstance(ids, int):
            head = int(self.heads[ids])
            g.fill(head)
            start = self._run if ids == self._last_id else 0
            if head < 0:  # as the training: no time outside a gesture with a head
                e.fill(0.0)
            else:  # (start + j) / FPS, as frames_in_gesture counts them
                np.add(self._ramp, start, out=self._counts)
                np.multiply(self._counts, 1.0 / FPS, out=e, casting="unsafe")
            self._last_id, self._run = ids, start + self.frames
            return
        np.take(self.heads, ids, out=g)
        frames = frames_in_gesture(ids, self._last_id, self._run)
        np.multiply(frames, 1.0 / FPS, out=e, casting="unsafe")
        e[g < 0] = 0.0  # as the training: no time outside a gesture with a head
        self._last_id, self._run = int(ids[-1]), frames[-1] + 1

    def set_frames(self, raw: np.ndarray) -> None:
        """Normalize the next step's raw frames ``[frames, D]`` into the graph's input (they
        can come in before the step's gestures: :meth:`labeled` then runs the rest)."""
        self._normalize(raw, self._x[0])

    def _normalize(self, raw: np.ndarray, x: np.ndarray) -> None:
        np.subtract(raw, self.mean, out=x)
        np.divide(x, self.scale, out=x)

    def labeled(self, ids: np.ndarray | int) -> np.ndarray:
        """``[frames]`` probabilities of the step whose frames :meth:`set_frames` gave, its
        gesture ids ``[frames]`` (or one id: every frame's) in; the array is reused by the
        next call."""
        self._fill(ids, self._g[0], self._e[0])
        return self._runner()[0][0]

    def probabilities(self, raw: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """``[frames]`` probabilities of one step (raw frames ``[frames, D]``, gesture ids
        ``[frames]``); the array is reused by the next call."""
        self.set_frames(raw)
        return self.labeled(ids)

    def tail_probabilities(self, raw: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """Probabilities of a window stream's tail (the fewer than ``frames`` frames after the
        last window), from the carried state (eager: the static graph takes full steps)."""
        n = len(ids)
        x = np.zeros((1, n, len(self.mean)), np.float32)
        g, e = np.zeros((1, n), np.int64), np.zeros((1, n), np.float32)
        self._normalize(raw, x[0])
        self._fill(ids, g[0], e[0])
        state = tuple(torch.from_numpy(s.copy()) for s in self._runner.state)
        with torch.inference_mode():
            prob = self.graph(*map(torch.from_numpy, (x, g, e)), *state)[0]
        return prob[0].numpy().copy()


def frames_in_gesture(ids: np.ndarray, last_id: int = -1, run: int = 0) -> list[int]:
    """Frames since each frame's gesture began (0 on its first frame), from the last change
    of gesture id in ``ids`` or, before any, continuing a run of ``run`` frames of ``last_id``
    (the previous step's). A loop over a list: a stream's step is a few frames (a block: ~1 us,
    where a dozen numpy calls took ~7 us)."""
    counts, count, current = [], run, last_id
    for gid in ids.tolist():
        if gid != current:
            count, current = 0, gid
        counts.append(count)
        count += 1
    return counts


def recording_probabilities(
    graph: ErrorGraph, meta: Mapping[str, Any], raw: np.ndarray, ids: np.ndarray
) -> np.ndarray:
    """P(current gesture erroneous) ``[T]`` of a whole recording (raw frames ``[T, D]``, gesture
    ids ``[T]``) in one causal pass: what the stream gives step by step."""
    mean = np.asarray(meta["scaler_mean"], np.float32)
    scale = np.asarray(meta["scaler_scale"], np.float32)
    ids = np.asarray(ids, np.int64)
    x = ((np.asarray(raw, np.float32) - mean) / scale).astype(np.float32)[None]
    g = gesture_heads(meta)[ids][None]
    e = (np.asarray(frames_in_gesture(ids), np.int64) / FPS).astype(np.float32)[None]
    e[g < 0] = 0.0
    with torch.inference_mode():
        prob = graph(
            *map(torch.from_numpy, (x, g, e)), *map(torch.from_numpy, initial_state(graph))
        )[0]
    return prob[0].numpy().copy()


def alarm_threshold_of(checkpoint: str | Path, fold: str) -> float | None:
    """The alarm threshold fold ``fold`` of an errors run chose on its training users (the
    ``thresholds.alarm`` of the fold record beside ``checkpoint``), None without one."""
    from surgact.experiment.run_folder import RunFolder

    folds = RunFolder.of_folds(Path(checkpoint).parents[2])
    if not folds.fold_record(fold).is_file():
        return None
    alarm = (folds.read_fold(fold).get("thresholds") or {}).get("alarm")
    return None if alarm is None else float(alarm)


def error_models(run_dir: str | Path, folds: Sequence[str]) -> list[tuple[ErrorGraph, dict]]:
    """The error detectors of ``folds`` of a ``model=errors_online`` run (one line when a fold
    has none)."""
    from surgact.runtime.run_folder import fold_checkpoint

    out = []
    for fold in folds:
        path = fold_checkpoint(run_dir, fold)
        if not path.is_file():
            raise ConfigError(
                f"--errors-run {run_dir}: no checkpoint of fold {fold} ({path}); the errors run "
                "needs the folds the recognizer uses"
            )
        out.append(load_error_model(path))
    return out


def kinematic_frames(meta: Mapping[str, Any], kinematics: np.ndarray, source: str) -> np.ndarray:
    """The error detector's raw frame features ``[T, D]`` from a recording's 76 kinematic
    columns (kinematic feature parts only)."""
    from surgact.data.features import KINEMATIC_PARTS

    parts = [str(p) for p in meta["features"]]
    other = [p for p in parts if p not in KINEMATIC_PARTS]
    if other:
        raise ConfigError(
            f"{source}: the error detector reads {other}, which a kinematics file does not have"
        )
    return np.concatenate([kinematics[:, list(KINEMATIC_PARTS[p])] for p in parts], axis=1).astype(
        np.float32
    )
