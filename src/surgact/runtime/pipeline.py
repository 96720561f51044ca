"""Streaming inference: push synchronized 30 Hz frames, get a result per 1 s tumbling window.

    pipe = StreamingPipeline.from_run("outputs/...", "B", backend="onnx")
    for frame in frames:            # raw (unnormalized) frame features, frame_features order
        result = pipe.push(frame)   # None until a window of ``pipe.window`` frames completes
        if result is not None:
            result.gestures, result.future_gestures, result.future_positions, result.ms
    tail = pipe.flush()             # the recording ended: the offline evaluation's tail window

Window ``k`` holds frames ``kW .. kW+W-1`` of the stream. Recognition labels all its frames; the
prediction model (when the run has one) observes the window downsampled like the offline
evaluation (frames ``kW, kW+3, ...``, their recognized gestures and the tool-tip position of
the last observed step) and predicts the next second at 10 Hz. The fold's fitted normalizers
come from the checkpoints' meta and are applied in numpy exactly like the offline evaluation.

Buffers are preallocated: a frame is copied into a row of a 2-window ring, a completed window
is normalized into fixed input arrays and run through one bound graph (see
``surgact.runtime.backends.bind``); nothing is allocated per frame. ``flush`` runs the window
aligned to the last frame, which the offline evaluation adds when frames remain after the last full
window: a live stream cannot know that window until the recording stops.

A bounded-future offline recognizer (``model=recognition_offline`` with a finite
``model.net.future``: a :class:`~surgact.runtime.bounded_stream.BoundedFutureStep`) runs once
per frame block (``frame_step`` frames) from its rings
(:class:`~surgact.runtime.bounded_stream.BlockRunner`); a block's labels come out ``future``
frames after it, so window ``k`` is returned by the push of frame ``(k + 1) W - 1 + future``
(``lag``), its forecast from its own frames and labels; ``flush`` ends the trial and returns
the labels of every frame not yet returned (the whole-trial forward's labels, frame for frame).

With an online error detector (``errors=``: a ``model=errors_online`` fold,
:mod:`surgact.runtime.error_stream`) every window also gives ``error_probs``: P(the current
gesture is erroneous) at each of its frames, from the recognized gestures and the frames so far
(causal; the detector's state carried from step to step). It runs on frames as soon as their
labels are out: with a window recognizer over each completed window; with a bounded-future
recognizer over each block, when its labels come out (``lag`` frames after it, never a frame
past the newest pushed), into a ring beside the labels', from which the returned window (and
the tail) reads its frames' probabilities; ``flush`` gives the tail's. After every push,
:attr:`StreamingPipeline.newest_error` is the newest frame's probability that is out: an alarm
can fire each block (0.2 s at ``frame_step`` 6), not only each window. An errors_hgb online
fold (:class:`~surgact.runtime.error_stream.HGBErrorStage`) is the same stage, run on the same
steps: its classifier is called at each frame ending a window of its ``online_window`` frames.

``surgact stream --run DIR --fold B --trial Suturing_B001`` replays a recorded trial (see
``surgact.commands.stream``).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from surgact.data import jigsaws_format
from surgact.data.features import GESTURE_PART, KINEMATIC_PARTS, KINEMATIC_WIDTHS
from surgact.errors import ConfigError
from surgact.runtime.backends import bind, check_device, example_inputs
from surgact.runtime.bounded_stream import BlockRunner, BoundedFutureStep
from surgact.runtime.error_stream import ErrorStage, HGBErrorStage, error_stage_model
from surgact.runtime.frame_inputs import FrameInputs
from surgact.runtime.graphs import ErrorGraph, PipelineGraph, PredictionGraph, RecognitionGraph
from surgact.runtime.run_folder import (
    checkpoint_meta,
    fold_checkpoint,
    load_prediction,
    load_recognition,
    recognition_checkpoint_of,
)

# What a deployment runs for an errors_hgb online fold (said by describe() and export).
HGB_STAGE_NOTE = (
    "errors_hgb: the fold's fitted scikit-learn classifier (errors_hgb.skops), run in Python "
    "beside the graphs at each window push; not exportable to torch.export / ONNX"
)


@dataclass
class WindowResult:
    """The output of one completed window."""

    index: int  # window number k (the first window of the stream is 0)
    start: int  # stream index of its first frame
    gestures: np.ndarray  # [W] class indices, one per frame of the window
    gesture_ids: np.ndarray  # [W] gesture ids (k of Gk)
    ms: float  # time from the window's last push to the result, milliseconds
    future_gestures: np.ndarray | None = None  # [pred] class indices of the next second, 10 Hz
    future_positions: np.ndarray | None = None  # [pred, 6] tool-tip positions, metres
    tail: bool = False  # from flush(): ``gestures`` covers only the frames after the last window
    context: np.ndarray | None = None  # [W, 5] inferred COMPASS states (the live context path)
    error_probs: np.ndarray | None = None  # [W] P(current gesture erroneous) (error detector)

    @property
    def error_probability(self) -> float | None:
        """P(the current gesture is erroneous) at the window's last frame."""
        return None if self.error_probs is None else float(self.error_probs[-1])


class StreamingPipeline:
    """Recognition (+ optional prediction) of 1 s tumbling windows from a stream of frames."""

    def __init__(
        self,
        recognition: RecognitionGraph | BoundedFutureStep,
        rec_meta: Mapping[str, Any],
        prediction: PredictionGraph | None = None,
        pred_meta: Mapping[str, Any] | None = None,
        backend: str = "eager",
        threads: int | None = 1,
        device: str | None = None,
        errors: ErrorGraph | Any | None = None,
        err_meta: Mapping[str, Any] | None = None,
    ) -> None:
        """``device``: where the graphs run (None: the CPU, buffers read in place; ``cuda`` with
        ``backend=eager`` and window models; a bounded-future recognizer runs on the CPU).
        ``errors``, ``err_meta``: an online error detector (a ``model=errors_online`` graph, or
        an errors_hgb online fold's fitted classifier) and its meta (trained on the
        recognizer's features)."""
        self.device = check_device(device, backend)
        if self.device.type != "cpu" and isinstance(recognition, BoundedFutureStep):
            raise ConfigError(
                f"device={device}: the bounded-future recognizer streams on the CPU only"
            )
        if threads:
            torch.set_num_threads(int(threads))
        self.backend = backend
        self.rec_meta, self.pred_meta = dict(rec_meta), dict(pred_meta or {})
        self.parts = [str(p) for p in rec_meta["features"]]
        self.classes = np.asarray([int(c) for c in rec_meta["classes"]], dtype=np.int64)
        self.window = W = int(rec_meta["window"])
        self._rec_mean = np.asarray(rec_meta["scaler_mean"], dtype=np.float64)
        self._rec_scale = np.asarray(rec_meta["scaler_scale"], dtype=np.float64)
        self.in_dim = D = len(self._rec_mean)
        self._pos_index = self._position_columns()
        self.bounded = isinstance(recognition, BoundedFutureStep)
        # frames a window's labels wait after its last frame (a bounded future's)
        self.lag = recognition.future_frames if self.bounded else 0
        ring = W * (2 + -(-self.lag // W))  # rows of raw frames kept: two windows + the lag
        self._raw = np.zeros((ring, D), dtype=np.float32)
        self._pos = np.zeros((ring, 6), dtype=np.float32)
        self.step = W  # frames per recognition call
        if self.bounded:
            self.step = recognition.frame_step
            self._ring_labels = np.zeros(ring, dtype=np.int64)  # labels by frame, as _raw
            self._ring_probs = np.zeros(ring, dtype=np.float64)  # P(erroneous) by frame
        if W % self.step:
            raise ConfigError(f"recognition step of {self.step} frames in a {W}-frame window")
        self._x = np.zeros((1, self.step, D), dtype=np.float32)
        self._labels = np.zeros(W, dtype=np.int64)  # a window's labels, frame by frame
        self.recognition, self.prediction = recognition, prediction
        self.pipeline: PipelineGraph | None = None
        self._predict = None  # the prediction graph alone (a bounded-future recognizer's)
        self._inputs = FrameInputs(self.parts, D)  # frames given as dicts
        self.checkpoints: dict[str, Path] = {}
        if prediction is not None:
            self._check_prediction(self.pred_meta)
            self.downsample = int(self.pred_meta["downsample"])
            self.obs = int(self.pred_meta["obs"])
            self._pred_mean = np.asarray(self.pred_meta["scaler_mean"], dtype=np.float64)
            self._pred_scale = np.asarray(self.pred_meta["scaler_scale"], dtype=np.float64)
            self._x_obs = np.zeros((1, self.obs, D), dtype=np.float32)
            self._pos_last = np.zeros((1, 6), dtype=np.float32)
            if self.bounded:  # labels come block by block: the forecast graph alone
                self._run = BlockRunner(recognition, backend, D)
                self._g_obs = np.zeros((1, self.obs), dtype=np.int64)
                self._predict = bind(
                    prediction, backend, (self._x_obs, self._g_obs, self._pos_last)
                )
            else:
                self.pipeline = PipelineGraph(recognition, prediction, self.downsample).eval()
                self._run = bind(
                    self.pipeline, backend, (self._x, self._x_obs, self._pos_last), device
                )
        elif self.bounded:
            self._run = BlockRunner(recognition, backend, D)
        else:
            self._run = bind(recognition, backend, (self._x,), device)
        # one call per recognition step: a window, or a bounded block
        self.errors: ErrorStage | HGBErrorStage | None = None
        if isinstance(errors, ErrorGraph):
            self.errors = ErrorStage(errors, err_meta, self.parts, self.step, backend)
        elif errors is not None:
            self.errors = HGBErrorStage(errors, err_meta, self.parts, self.step, threads)
        self.reset()

    # ----- construction ---------------------------------------------------------------------
    @classmethod
    def from_checkpoints(
        cls,
        recognition: str | Path,
        prediction: str | Path | None = None,
        backend: str = "eager",
        threads: int | None = 1,
        device: str | None = None,
        errors: tuple[Any, Mapping[str, Any], Path] | None = None,
    ) -> StreamingPipeline:
        """``errors``: an error detector, its meta and its file
        (:func:`~surgact.runtime.error_stream.error_stage_model`)."""
        rec, rec_meta = load_recognition(recognition)
        pred, pred_meta = load_prediction(prediction) if prediction else (None, None)
        err, err_meta, err_path = errors if errors else (None, None, None)
        if err_meta is not None and err_meta.get("held_out") != rec_meta.get("held_out"):
            raise ConfigError(
                f"error detector of fold {err_meta.get('held_out')}, recognizer of fold "
                f"{rec_meta.get('held_out')}: pair the same fold"
            )
        pipe = cls(
            rec,
            rec_meta,
            pred,
            pred_meta,
            backend,
            threads,
            device=device,
            errors=err,
            err_meta=err_meta,
        )
        pipe.checkpoints = {"recognition": Path(recognition)}
        if prediction:
            pipe.checkpoints["prediction"] = Path(prediction)
        if err_path is not None:
            pipe.checkpoints["errors"] = Path(err_path)
        return pipe

    @classmethod
    def from_run(
        cls,
        run_dir: str | Path,
        fold: str,
        backend: str = "eager",
        threads: int | None = 1,
        prediction: bool = True,
        recognition_run: str | Path | None = None,
        device: str | None = None,
        errors_run: str | Path | None = None,
    ) -> StreamingPipeline:
        """Load fold ``fold`` of a recognition run, or of a prediction run together with its
        recognition checkpoint (``recognition_run`` overrides where that one is looked for).
        ``prediction=False`` streams recognition only; ``errors_run``: a ``model=errors_online``
        or errors_hgb online run whose fold ``fold`` detects errors beside."""
        run_dir = Path(run_dir)
        errors = None if errors_run is None else error_stage_model(errors_run, fold)
        path = fold_checkpoint(run_dir, fold)
        if not path.is_file():
            raise ConfigError(f"{path}: no checkpoint (did fold {fold} of this run finish?)")
        meta = checkpoint_meta(path)
        if meta.get("task") == "recognition":
            return cls.from_checkpoints(path, None, backend, threads, device, errors)
        if recognition_run is not None:
            rec_path = fold_checkpoint(recognition_run, fold)
        else:
            rec_path = recognition_checkpoint_of(run_dir, fold, meta)
        return cls.from_checkpoints(
            rec_path, path if prediction else None, backend, threads, device, errors
        )

    def _check_prediction(self, meta: Mapping[str, Any]) -> None:
        parts = [p for p in meta["features"] if p != GESTURE_PART]
        problems = []
        if parts != self.parts:
            problems.append(f"frame features {parts} vs recognition {self.parts}")
        if meta.get("held_out") != self.rec_meta.get("held_out"):
            problems.append(f"fold {meta.get('held_out')} vs {self.rec_meta.get('held_out')}")
        if [int(c) for c in meta["classes"]] != self.classes.tolist():
            problems.append("different classes")
        if problems:
            raise ConfigError("prediction / recognition checkpoints differ: " + "; ".join(problems))

    def _position_columns(self) -> np.ndarray | None:
        """Indices of the 6 tool-tip positions in the feature vector, if it holds them."""
        where: dict[int, int] = {}
        offset = 0
        for part in self.parts:
            if part in KINEMATIC_PARTS:
                for i, col in enumerate(KINEMATIC_PARTS[part]):
                    where.setdefault(col, offset + i)
                offset += len(KINEMATIC_PARTS[part])
            elif part in KINEMATIC_WIDTHS:
                offset += KINEMATIC_WIDTHS[part]
            else:
                break  # widths of later parts are unknown here; kinematic parts come first
        if all(c in where for c in jigsaws_format.TOOLTIP_POSITIONS):
            return np.asarray([where[c] for c in jigsaws_format.TOOLTIP_POSITIONS], dtype=np.int64)
        return None

    # ----- streaming ------------------------------------------------------------------------
    @property
    def has_prediction(self) -> bool:
        return self.prediction is not None

    def reset(self) -> None:
        """Forget every pushed frame (start of a new recording): a stateful recognizer goes
        back to its initial state."""
        self.n_frames = 0
        self.n_windows = 0
        # (stream index, P(erroneous)) of the newest frame whose probability is out
        self.newest_error: tuple[int, float] | None = None
        if isinstance(self._run, BlockRunner):
            self._run.reset()
        self._inputs.reset()
        if self.errors is not None:
            self.errors.reset()
        self._error_start = -1  # the first frame of the block the error stage's frames hold

    def push(self, frame: Mapping[str, np.ndarray] | np.ndarray) -> WindowResult | None:
        """Add one synchronized frame; return the window's result when it completes.

        ``frame`` is the raw feature vector ``[D]`` (the run's parts concatenated, in
        ``frame_features`` order, unnormalized), or a dict with ``features`` (that vector),
        ``kinematics`` (the 76 raw columns, from which every kinematic part is computed; an
        entry for each other part) or one entry per part (``k14``, ``c``, ``vspatial``, ...),
        plus ``positions`` (the 6 tool-tip positions, metres) when predicting from features that
        do not hold them and no ``kinematics``.
        """
        started = time.perf_counter()
        W = self.window
        row = self.n_frames % len(self._raw)  # the ring holds whole windows
        if isinstance(frame, np.ndarray):
            self._raw[row] = frame
            positions = None
        else:
            positions = self._inputs.fill(self._raw[row], frame)
        if self.prediction is not None:
            if positions is not None:
                self._pos[row] = positions
            elif self._pos_index is not None:
                np.take(self._raw[row], self._pos_index, out=self._pos[row])
            else:
                raise ConfigError("prediction needs the tool-tip 'positions' in every frame")
        if self.bounded:
            return self._block(row, started)
        self.n_frames += 1
        if self.n_frames % W:
            return None
        return self._window(row + 1 - W, started)

    def _block(self, row: int, started: float) -> WindowResult | None:
        """A bounded-future recognizer: run each completed block; return the window whose last
        block's labels came out (``lag`` frames after the window)."""
        self.n_frames += 1
        fs = self.step
        assert isinstance(self._run, BlockRunner)
        if self.n_frames % fs:
            self._run.prepare()  # the ring's work of the next step, before its block is in
            if self.errors is not None:  # the frames of the block whose labels come out next
                start = (self._run.blocks - self._run.step.delay) * fs
                if 0 <= start and start + fs <= self.n_frames:
                    self._error_frames(start)
            return None
        x = self._run.x[0]
        np.subtract(self._raw[row + 1 - fs : row + 1], self._rec_mean, out=x)
        np.divide(x, self._rec_scale, out=x)
        classes = self._run()
        if classes is None:
            return None
        end = (self._run.blocks - self._run.step.delay) * fs  # after the block that came out
        self._labeled(classes, end)
        if end % self.window:
            return None
        first = (end - self.window) % len(self._raw)
        np.copyto(self._labels, self._ring_labels[first : first + self.window])
        return self._window(first, started, end - self.window)

    def _labeled(self, classes: np.ndarray, end: int) -> None:
        """The labels of the block of frames ``end - frame_step .. end - 1`` came out: keep
        them, and run the error stage on the block's frames."""
        fs, ring = self.step, len(self._raw)
        base = (end - fs) % ring
        self._ring_labels[base : base + fs] = classes
        if self.errors is not None:  # a block's frames share one label (one model frame)
            self._error_frames(end - fs)
            probs = self.errors.labeled(int(self.classes[classes[0]]))
            self._ring_probs[base : base + fs] = probs
            last = min(end, self.n_frames) - 1  # the padded last block: its last real frame
            self.newest_error = (last, float(self._ring_probs[last % ring]))

    def _error_frames(self, start: int) -> None:
        """Give the error stage the frames of the block from stream frame ``start`` (all
        pushed), once: on a push that completes no block when they are in before their
        labels."""
        assert self.errors is not None
        if self._error_start != start:
            base = start % len(self._raw)
            self.errors.set_frames(self._raw[base : base + self.step])
            self._error_start = start

    def _window(self, base: int, started: float, start: int | None = None) -> WindowResult:
        """The window of rows ``base ..`` of the ring (frames ``start ..``: by default the
        last ``W`` pushed)."""
        raw = self._raw[base : base + self.window]
        if not self.bounded:
            x = self._x[0]
            np.subtract(raw, self._rec_mean, out=x)  # as StandardScaler.transform: in place
            np.divide(x, self._rec_scale, out=x)
        future_g = future_p = None
        if self.prediction is not None:
            xo = self._x_obs[0]
            np.subtract(raw[:: self.downsample], self._pred_mean, out=xo)
            np.divide(xo, self._pred_scale, out=xo)
            self._pos_last[0] = self._pos[base + (self.obs - 1) * self.downsample]
        if self._predict is not None:  # labels came block by block
            np.copyto(self._g_obs[0], self._labels[:: self.downsample])
            _, f_classes, positions = self._predict()
            future_g, future_p = f_classes[0].copy(), positions[0].copy()
            gestures = self._labels.copy()
        elif self.bounded:
            gestures = self._labels.copy()
        elif self.pipeline is not None:
            _, classes, _, f_classes, positions = self._run()
            future_g, future_p = f_classes[0].copy(), positions[0].copy()
            gestures = classes[0].copy()
        else:
            gestures = self._run()[1][0].copy()
        error_p = None
        if self.errors is not None and self.bounded:  # ran block by block
            error_p = self._ring_probs[base : base + self.window].copy()
        elif self.errors is not None:
            error_p = self.errors.probabilities(raw, self.classes[gestures]).copy()
            self.newest_error = (self.n_frames - 1, float(error_p[-1]))
        result = WindowResult(
            index=self.n_windows,
            start=self.n_frames - self.window if start is None else start,
            gestures=gestures,
            gesture_ids=self.classes[gestures],
            ms=(time.perf_counter() - started) * 1e3,
            future_gestures=future_g,
            future_positions=future_p,
            error_probs=error_p,
        )
        self.n_windows += 1
        return result

    def flush(self) -> WindowResult | None:
        """The window ending at the last pushed frame, when frames remain after the last full
        window (as the offline evaluation's tail window); ``gestures`` holds the labels of
        those remaining frames only. None when nothing remains or no full window was seen."""
        W, left = self.window, self.n_frames % self.window
        if self.bounded:
            return self._flush_bounded()
        if left == 0 or self.n_frames < W:
            return None
        started = time.perf_counter()
        current = (self.n_windows % 2) * W
        previous = W - current
        last = np.concatenate(
            [self._raw[previous + left : previous + W], self._raw[current : current + left]]
        )
        x = self._x[0]
        np.subtract(last, self._rec_mean, out=x)
        np.divide(x, self._rec_scale, out=x)
        graph = self.recognition if self.pipeline is None else self.pipeline.recognition
        with torch.inference_mode():
            _, classes = graph(torch.from_numpy(self._x).to(self.device))
        gestures = classes[0, W - left :].cpu().numpy().copy()
        error_p = None
        if self.errors is not None:
            tail = self._raw[current : current + left]
            error_p = self.errors.tail_probabilities(tail, self.classes[gestures])
            self.newest_error = (self.n_frames - 1, float(error_p[-1]))
        return self._tail_result(left, gestures, started, error_p)

    def _flush_bounded(self) -> WindowResult | None:
        """End the trial: the partial last block (padded with its last frame, as the
        whole-trial forward), then the blocks still owed; the labels of every frame after the
        last returned window (None when there is none). Call ``reset()`` before the next."""
        left = self.n_frames - self.n_windows * self.window
        if left == 0:
            return None
        started = time.perf_counter()
        assert isinstance(self._run, BlockRunner)
        fs, ring = self.step, len(self._raw)
        outputs = []
        partial = self.n_frames % fs
        if partial:  # padded in the ring (the rows after the last frame are free)
            block = self._raw[(self.n_frames - partial) % ring :][:fs]
            block[partial:] = block[partial - 1]
            x = self._run.x[0]
            np.subtract(block, self._rec_mean, out=x)
            np.divide(x, self._rec_scale, out=x)
            if (classes := self._run()) is not None:
                outputs.append(classes.copy())
        outputs += self._run.finish()
        first = self._run.blocks - len(outputs)  # the block of outputs[0]
        for i, classes in enumerate(outputs):
            self._labeled(classes, (first + i + 1) * fs)
        frames = np.arange(self.n_frames - left, self.n_frames) % ring
        error_p = None if self.errors is None else self._ring_probs[frames]
        return self._tail_result(left, self._ring_labels[frames].copy(), started, error_p)

    def _tail_result(
        self, left: int, gestures: np.ndarray, started: float, error_p: np.ndarray | None
    ) -> WindowResult:
        """The flushed tail window of the last ``left`` frames, timed from ``started``."""
        return WindowResult(
            index=self.n_windows,
            start=self.n_frames - left,
            gestures=gestures,
            gesture_ids=self.classes[gestures],
            ms=(time.perf_counter() - started) * 1e3,
            tail=True,
            error_probs=error_p,
        )

    # ----- for export and benchmarks --------------------------------------------------------
    def graphs(self) -> dict[str, torch.nn.Module]:
        """The inference graphs of this pipeline by name."""
        out: dict[str, torch.nn.Module] = {"recognition": self.recognition}
        if self.prediction is not None:
            out["prediction"] = self.prediction
        if self.pipeline is not None:
            out["pipeline"] = self.pipeline
        if isinstance(self.errors, ErrorStage):  # the errors_hgb stage has no graph
            out["errors"] = self.errors.graph
        return out

    def example_inputs(self, name: str, batch: int = 1) -> tuple[np.ndarray, ...]:
        """Random inputs of graph ``name`` (a bounded-future step's: one call's, batch 1)."""
        graph = self.graphs()[name]
        if isinstance(graph, BoundedFutureStep):
            return tuple(graph.example_inputs(self.in_dim))
        return example_inputs(graph, self.in_dim, batch)

    def describe(self) -> dict[str, Any]:
        """Features, classes, windows and normalizers: what a deployment needs besides graphs."""
        keys = ("features", "classes", "held_out", "window", "scaler_mean", "scaler_scale")
        info: dict[str, Any] = {"recognition": {k: self.rec_meta.get(k) for k in keys}}
        if self.pred_meta:
            keys_p = (*keys[:4], "downsample", "obs", "pred", "scaler_mean", "scaler_scale")
            info["prediction"] = {k: self.pred_meta.get(k) for k in keys_p}
            info["positions_from_features"] = self._pos_index is not None
        if self.bounded:
            info["recognition"]["bounded_future"] = {
                "frame_step": self.step,
                "future_frames": self.lag,
                "inputs": list(self.recognition.input_names),  # the ring's gathered taps
            }
        if self.errors is not None:
            keys_e = ("features", "held_out", "gestures", "scaler_mean", "scaler_scale")
            info["errors"] = {k: self.errors.meta.get(k) for k in keys_e}
            info["errors"]["frames"] = self.errors.frames  # per call: a window, or a block
            if isinstance(self.errors, HGBErrorStage):
                info["errors"]["stage"] = HGB_STAGE_NOTE
                info["errors"]["online_window"] = self.errors.window
                # model.trailing_window: the frames each push reads (None: the gesture so far)
                info["errors"]["trailing_window"] = self.errors.trailing or None
                info["errors"]["file"] = str(self.checkpoints.get("errors", ""))
        return info
