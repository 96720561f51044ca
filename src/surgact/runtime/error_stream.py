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

:class:`HGBErrorStage` is the same stage for a ``model=errors_hgb`` online fold: the fold's
fitted scikit-learn classifier (no graph: it runs in numpy / scikit-learn, outside
``torch.export`` and ONNX), applied as the offline run applied it
(:func:`surgact.experiment.tasks.errors.hgb_push_traces`): at every stream frame ending a
window of ``online_window`` frames, the summary (:func:`~surgact.data.error_segments.
frames_summary`) of the current recognized gesture's frames so far (a run of one gesture id;
a new id restarts it) through the classifier; the value held until the next push, 0 from a
gesture's first frame to its first push and on frames of a gesture without a head.
:func:`error_stage_model` finds either kind in an errors run's fold.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from surgact.data.error_segments import frames_summary, summary_inputs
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

    def recording(self, raw: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """What the stream gives for a whole recording, in one pass (the state untouched)."""
        return recording_probabilities(self.graph, self.meta, raw, ids)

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


class HGBErrorStage:
    """An errors_hgb online fold as the stream's error stage: raw frames and recognized gesture
    ids of each step in (any number of frames), P(current gesture erroneous) per frame out;
    the classifier is called at the window pushes inside the step."""

    graph = None  # no graph to export: the classifier runs in scikit-learn

    def __init__(
        self,
        classifier: Any,
        meta: Mapping[str, Any],
        parts: Sequence[str],
        frames: int,
        threads: int | None = None,
    ) -> None:
        """``threads``: OpenMP threads of the classifier, set for the process (as the pipeline
        sets torch's; one call per push predicts one row, where threads only add overhead)."""
        if threads:
            from threadpoolctl import threadpool_limits

            threadpool_limits(limits=int(threads), user_api="openmp")
        own = [str(p) for p in meta["features"]]
        if own != [str(p) for p in parts]:
            raise ConfigError(
                f"error model features {own} vs the stream's {list(parts)}: train the error "
                "detector on the recognizer's features"
            )
        self.classifier, self.meta = classifier, dict(meta)
        self.window = int(meta["online_window"])
        self.frames = int(frames)  # frames per call of the stream (a window, or a block)
        self.mean = np.asarray(meta["scaler_mean"], np.float64)
        self.scale = np.asarray(meta["scaler_scale"], np.float64)
        self.heads = gesture_heads(meta)
        self.n_heads = len(meta["gestures"])
        self._x = np.zeros((self.frames, len(self.mean)), np.float32)
        self._out = np.zeros(self.frames, np.float64)  # as the offline traces (ties at the
        # alarm threshold, one float64 step above a probability, stay ties)
        self._gesture = np.zeros((max(self.window, 64), len(self.mean)), np.float32)
        self._step_raw = np.zeros((self.frames, len(self.mean)), np.float32)
        self.reset()

    def reset(self) -> None:
        """A new recording: no frame seen, no gesture running."""
        self._seen = 0  # stream frames seen
        self._id, self._n, self._p = -1, 0, 0.0  # current gesture, its frames kept, its value

    def gesture_probability(self, head: int) -> float:
        """P(erroneous) of the current gesture (head ``head``) from its frames so far: one
        push's work (the summary, then the classifier)."""
        x = frames_summary(self._gesture[: self._n])[None]
        return float(self.classifier.predict_proba(summary_inputs(x, [head], self.n_heads))[0, 1])

    def probabilities(self, raw: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """``[n]`` probabilities of one step's ``n`` frames (raw ``[n, D]``, gesture ids
        ``[n]``); the array is reused by the next call of the stream's step length."""
        n = len(ids)
        x = self._x[:n] if n <= self.frames else np.zeros((n, len(self.mean)), np.float32)
        out = self._out[:n] if n <= self.frames else np.zeros(n, np.float64)
        np.subtract(raw, self.mean, out=x)  # as StandardScaler.transform of float32 frames
        np.divide(x, self.scale, out=x)
        for i, gid in enumerate(ids.tolist()):
            if gid != self._id:
                self._id, self._n, self._p = gid, 0, 0.0
            head = int(self.heads[gid]) if gid >= 0 else -1
            if head >= 0:
                if self._n == len(self._gesture):  # a long gesture: the buffer doubles
                    self._gesture = np.concatenate([self._gesture, np.zeros_like(self._gesture)])
                self._gesture[self._n] = x[i]
                self._n += 1
                if (self._seen + 1) % self.window == 0:
                    self._p = self.gesture_probability(head)
            self._seen += 1
            out[i] = self._p
        return out

    def set_frames(self, raw: np.ndarray) -> None:
        """Keep the next step's raw frames ``[frames, D]`` (they can come in before the
        step's gestures: :meth:`labeled` then runs the step)."""
        np.copyto(self._step_raw, raw)

    def labeled(self, ids: np.ndarray | int) -> np.ndarray:
        """:meth:`probabilities` of the step :meth:`set_frames` gave, its gesture ids
        ``[frames]`` (or one id: every frame's) in."""
        if isinstance(ids, int):
            ids = np.full(self.frames, ids, np.int64)
        return self.probabilities(self._step_raw, ids)

    def tail_probabilities(self, raw: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """A window stream's tail (the frames after the last window): as any step."""
        return self.probabilities(raw, ids).copy()

    def recording(self, raw: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """What the stream gives for a whole recording, in one pass (a fresh stage's)."""
        return recording_probabilities(self.classifier, self.meta, raw, ids)


def error_stage_model(run_dir: str | Path, fold: str) -> tuple[Any, dict[str, Any], Path]:
    """The error detector of fold ``fold`` of an errors run: an online error graph
    (``model=errors_online``) or a fitted classifier (``model=errors_hgb`` online), its meta
    and the file it came from; one line naming the file when the fold has neither."""
    from surgact.experiment.hgb_store import hgb_paths, load_hgb
    from surgact.runtime.run_folder import fold_checkpoint

    model_path, meta_path = hgb_paths(run_dir, fold)
    if meta_path.is_file() or model_path.is_file():
        classifier, meta = load_hgb(run_dir, fold)
        return classifier, meta, model_path
    path = fold_checkpoint(run_dir, fold)
    if not path.is_file():
        raise ConfigError(
            f"--errors-run {run_dir}: fold {fold} has no error detector (neither {path} nor "
            f"{model_path}); use a model=errors_online or errors_hgb online run with that fold"
        )
    graph, meta = load_error_model(path)
    return graph, meta, path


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
    graph: ErrorGraph | Any, meta: Mapping[str, Any], raw: np.ndarray, ids: np.ndarray
) -> np.ndarray:
    """P(current gesture erroneous) ``[T]`` of a whole recording (raw frames ``[T, D]``, gesture
    ids ``[T]``) in one causal pass: what the stream gives step by step (``graph``: an online
    error graph, or an errors_hgb fold's classifier)."""
    if not isinstance(graph, ErrorGraph):  # a fresh stage over the recording as one step
        stage = HGBErrorStage(graph, meta, meta["features"], len(ids))
        return stage.probabilities(np.asarray(raw, np.float32), np.asarray(ids, np.int64)).copy()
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
    ``thresholds.alarm`` of the fold record of the ``fold_<fold>`` folder ``checkpoint`` is
    in: its best.ckpt, or its errors_hgb model), None without one."""
    from surgact.experiment.run_folder import RunFolder

    fold_dir = next(p for p in Path(checkpoint).parents if p.name == f"fold_{fold}")
    folds = RunFolder.of_folds(fold_dir.parent)
    if not folds.fold_record(fold).is_file():
        return None
    alarm = (folds.read_fold(fold).get("thresholds") or {}).get("alarm")
    return None if alarm is None else float(alarm)


def error_models(run_dir: str | Path, folds: Sequence[str]) -> list[tuple[Any, dict]]:
    """The error detectors of ``folds`` of a ``model=errors_online`` or errors_hgb online run
    (:func:`error_stage_model`; one line when a fold has none)."""
    return [error_stage_model(run_dir, fold)[:2] for fold in folds]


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
