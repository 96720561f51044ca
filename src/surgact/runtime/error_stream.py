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
gesture's first frame to its first push and on frames of a gesture without a head. A fold run
with ``model.trailing_window`` reads the summary of the last frames fed instead, whatever
gesture they were recognized as (:func:`~surgact.data.error_segments.trailing_inputs`, the
fold runner's builder), beside the frames since the recognized gesture began.
:func:`error_stage_model` finds either kind in an errors run's fold.
"""

from __future__ import annotations

import contextlib
import os
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from surgact.data.trial import FPS
from surgact.errors import ConfigError
from surgact.runtime.graphs import ErrorGraph
from surgact.runtime.state import StateRunner, initial_state

# float32's unit roundoff, float64's
U32, U64 = 2.0**-24, 2.0**-53
# From this many frames of a gesture on, a push bounds the standard deviation from running
# float64 sums instead of reading every frame (HGBErrorStage; below it, reading them is as
# cheap or cheaper: the window push was level at 480-960 frames, fold B's classifier, load 7)
RUNNING_STD_FROM = 512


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
    the classifier is called at the window pushes inside the step.

    A push costs 0.02-0.04 ms (the fold's 200 trees, a 300-frame gesture), not the 1.3 ms of
    ``frames_summary`` and ``predict_proba`` (docs/PERFORMANCE.md), for the same values bit for
    bit: the gesture's sum, minimum, maximum and last frame are kept as its frames come in (the
    sum row after row in float32, the order in which numpy's ``mean`` over the frame axis adds
    them), so a push computes the mean, the standard deviation (as ``np.std``: the squared
    deviations from the mean, summed over the frames) and the duration into a reused row; the
    row goes through the classifier's trees flattened (:func:`surgact.runtime.hgb_forest.
    flat_forest`). From :data:`RUNNING_STD_FROM` frames of a gesture on, the standard deviation
    is not read from every frame: float64 sums of the frames and of their squares (the frames
    since the last push added) bound ``np.std``'s float32 value, and where no split of the
    trees cuts between the bounds the trees exit as they would with it (:meth:`_bounded_std`;
    else the frames are read), so a long gesture's push costs a 512-frame one's and gives the
    same value. A classifier whose trees cannot be flattened (another scikit-learn layout,
    :attr:`forest_note` says why) and a row holding a NaN are asked ``predict_proba``, with the
    standard deviation read from the frames."""

    graph = None  # no graph to export: the classifier runs in numpy / scikit-learn

    def __init__(
        self,
        classifier: Any,
        meta: Mapping[str, Any],
        parts: Sequence[str],
        frames: int,
        threads: int | None = None,
    ) -> None:
        """``threads``: OpenMP threads of the classifier's own calls (``predict_proba``: the
        check of the flattened trees, a row it does not take), set around each call and put
        back after it (the caller's limit is left as it was)."""
        own = [str(p) for p in meta["features"]]
        if own != [str(p) for p in parts]:
            raise ConfigError(
                f"error model features {own} vs the stream's {list(parts)}: train the error "
                "detector on the recognizer's features"
            )
        self.classifier, self.meta = classifier, dict(meta)
        self.threads = int(threads) if threads else None
        self.window = int(meta["online_window"])
        # model.trailing_window: the last this many frames fed (any gesture) at each push
        self.trailing = int(meta.get("trailing_window") or 0)
        self.frames = int(frames)  # frames per call of the stream (a window, or a block)
        # float32, as StandardScaler.transform casts them for float32 frames (the offline
        # traces' normalization; float64 ones round differently and flip a split now and then)
        self.mean = np.asarray(meta["scaler_mean"], np.float64).astype(np.float32)
        self.scale = np.asarray(meta["scaler_scale"], np.float64).astype(np.float32)
        self.heads = gesture_heads(meta)
        self.n_heads = len(meta["gestures"])
        d = len(self.mean)
        self._x = np.zeros((self.frames, d), np.float32)
        self._out = np.zeros(self.frames, np.float64)  # as the offline traces (ties at the
        # alarm threshold, one float64 step above a probability, stay ties)
        self._gesture = np.zeros((max(self.window, 64), d), np.float32)  # its frames so far
        self._work = np.zeros_like(self._gesture)  # their deviations from the mean at a push
        self._scratch = np.zeros((self.frames + 1, d), np.float32)  # the running sum's rows
        self._sum = np.zeros(d, np.float32)
        self._sum_at_push = d < 2
        # the gesture's float64 sum and sum of squares over its first _m frames, the bounds of
        # np.std's float32 value from them, rounded outward ([2, D]: below, above)
        self._sums = np.zeros((2, d), np.float64)
        self._new_sums = np.zeros((2, d), np.float64)
        self._bounds = np.zeros((2, d), np.float64)
        self._bounds32 = np.zeros((2, d), np.float32)
        self._coef = np.zeros((2, 1), np.float64)
        self._factor = np.zeros((2, 1), np.float64)
        self._outward = np.array([[-np.inf], [np.inf]], np.float32)
        self._spread = np.zeros(d, np.float64)
        self._frames64 = np.zeros((self.window, d), np.float64)
        # the classifier's row: frames_summary's [mean, std, min, max, first, last, duration]
        # then the head's one-hot (summary_inputs); min, max, first and last kept in place
        self._row = np.zeros(6 * d + 1 + self.n_heads, np.float32)
        self._stats = self._row[: 6 * d].reshape(6, d)
        self._step_raw = np.zeros((self.frames, d), np.float32)
        self._step_x = np.zeros((self.frames, d), np.float32)  # set_frames' frames, normalized
        self._ahead_out = np.zeros(self.frames, np.float64)  # a step run ahead: its values
        self._trail = np.zeros((self.trailing, d), np.float32)  # the last frames, oldest first
        self._controller: Any = None
        with self._limits():
            self.forest, self.forest_note = cached_forest(classifier)
        if self.forest is not None:  # the splits reading a standard deviation, and their cuts
            split = np.flatnonzero((self.forest.feature >= d) & (self.forest.feature < 2 * d))
            # in the bounds' flat [2 * D]: below, then above
            feature = self.forest.feature[split] - d
            self._std_feature = np.concatenate([feature, feature + d])
            self._std_cut = np.tile(self.forest.threshold32[split], 2)
            self._std_at_cut = np.zeros(2 * len(split), np.float32)
            self._std_fails = np.zeros(2 * len(split), bool)
        self.reset()

    def _limits(self) -> Any:
        """The OpenMP limit around one of the classifier's calls (none without ``threads``):
        a threadpoolctl controller made once (making one scans the loaded libraries, ~8 ms),
        its limit set and put back per call (~0.01 ms)."""
        if not self.threads:
            return contextlib.nullcontext()
        if self._controller is None:
            from threadpoolctl import ThreadpoolController

            self._controller = ThreadpoolController()
        return self._controller.limit(limits=self.threads, user_api="openmp")

    def summary_probability(self, head: int) -> float:
        """:meth:`gesture_probability` the plain way, under the caller's OpenMP limit: the
        gesture's kept frames through ``frames_summary``, ``summary_inputs`` and
        ``predict_proba`` (a push before the running statistics and the flattened trees; the
        bench times both, and they agree bit for bit)."""
        from surgact.data.error_segments import frames_summary, summary_inputs

        x = frames_summary(self._gesture[: self._n])[None]
        return float(self.classifier.predict_proba(summary_inputs(x, [head], self.n_heads))[0, 1])

    def reset(self) -> None:
        """A new recording: no frame seen, no gesture running."""
        self._seen = 0  # stream frames seen
        self._id, self._n, self._p = -1, 0, 0.0  # current gesture, its frames kept, its value
        self._m = 0  # its frames in the running sums
        self._trailed = 0  # frames in the trailing window (model.trailing_window)
        self._ahead: tuple | None = None  # a step run before its label came (set_frames)

    def gesture_probability(self, head: int) -> float:
        """P(erroneous) of the current gesture (head ``head``) from its frames so far: one
        push's work (the summary's mean, standard deviation and duration, then the trees)."""
        n, row, stats = self._n, self._row, self._stats
        mean = stats[0]
        count = np.intp(n)  # np.mean / np.std divide by the count as an intp
        if self._sum_at_push:  # one column: numpy sums it pairwise, not row after row
            np.add.reduce(self._gesture[:n], axis=0, out=self._sum)
        np.true_divide(self._sum, count, out=mean, casting="unsafe")
        d = len(mean)
        row[6 * d] = n / FPS
        row[6 * d + 1 :] = 0.0
        row[6 * d + 1 + head] = 1.0
        bounded = self.forest is not None and n >= RUNNING_STD_FROM and self._bounded_std(n)
        if not bounded:
            self._exact_std(n)
        if self.forest is not None:
            p = self.forest.probability(row)
            if p is not None:
                return p
            if bounded:
                self._exact_std(n)
        with self._limits():
            return float(self.classifier.predict_proba(row[None])[0, 1])

    def _exact_std(self, n: int) -> None:
        """The summary's standard deviation as ``np.std`` computes it (float32: the squared
        deviations from the mean, summed over the gesture's ``n`` frames)."""
        std = self._stats[1]
        deviations = self._work[:n]
        np.subtract(self._gesture[:n], self._stats[0], out=deviations)
        np.square(deviations, out=deviations)
        np.add.reduce(deviations, axis=0, out=std)
        np.true_divide(std, np.intp(n), out=std, casting="unsafe")
        np.sqrt(std, out=std)

    def _bounded_std(self, n: int) -> bool:
        """Whether the trees split every standard deviation of the gesture's ``n`` frames as
        they split ``np.std``'s float32 value, known without reading the frames: the float64
        sums of the frames and of their squares (the frames since the last push added) bound
        that value, float32's rounding errors included (each step of ``np.std`` rounds once, a
        sum of n terms by at most (n - 1) units, Higham's gamma_n); where no split's cut lies
        within the bounds, the lower one goes into the row (the trees exit as with
        ``np.std``'s) and True; else False (the caller computes it)."""
        sums, new = self._sums, self._new_sums
        if self._m == 0:
            sums.fill(0.0)
        k = n - self._m
        if k > len(self._frames64):
            self._frames64 = np.zeros((k, len(sums[0])), np.float64)
        frames = self._frames64[:k]  # the frames since, in float64 (their squares exact)
        np.copyto(frames, self._gesture[self._m : n])
        np.add.reduce(frames, axis=0, out=new[0])
        np.square(frames, out=frames)
        np.add.reduce(frames, axis=0, out=new[1])
        np.add(sums, new, out=sums)
        self._m = n
        total, squares = sums
        spread = self._spread  # the sum of squared deviations from the mean, in float64
        np.multiply(total, total, out=spread)
        np.multiply(spread, 1.0 / n, out=spread)
        np.subtract(squares, spread, out=spread)
        gamma = (n + 8) * U32 / (1.0 - (n + 8) * U32)
        slack = 8 * (n + 8) * U64  # float64's errors in the spread, times the squares' sum
        # the float32 mean's error e: e * e <= gamma**2 * squares / n; np.std's float32 value
        # lies in sqrt([spread, spread + n e^2] / n) times (1 -+ gamma) (1 -+ u)**2
        self._coef[0, 0], self._coef[1, 0] = -slack, slack + gamma * gamma
        self._factor[0, 0] = (1.0 - gamma) * (1.0 - U32) ** 2 / n
        self._factor[1, 0] = (1.0 + gamma) * (1.0 + U32) ** 2 / n
        bounds, bounds32 = self._bounds, self._bounds32
        np.multiply(self._coef, squares, out=bounds)
        np.add(bounds, spread, out=bounds)
        np.multiply(bounds, self._factor, out=bounds)
        np.maximum(bounds, 0.0, out=bounds)
        np.sqrt(bounds, out=bounds)
        np.copyto(bounds32, bounds, casting="unsafe")
        np.nextafter(bounds32, self._outward, out=bounds32)  # rounded outward
        at, fails, half = self._std_at_cut, self._std_fails, len(self._std_cut) // 2
        np.take(bounds32.reshape(-1), self._std_feature, out=at)
        np.greater(at, self._std_cut, out=fails)
        if np.not_equal(fails[:half], fails[half:]).any():  # a cut within the bounds
            return False
        np.copyto(self._stats[1], bounds32[0])
        return True

    def _keep(self, x: np.ndarray) -> None:
        """Add frames ``x [k, D]`` (k >= 1) to the current gesture's: the buffer, the running
        sum (row after row), minimum, maximum and last frame."""
        n, k = self._n, len(x)
        if n + k > len(self._gesture):  # a long gesture: the buffers double
            grown = np.zeros((max(2 * len(self._gesture), n + k), x.shape[1]), np.float32)
            grown[:n] = self._gesture[:n]
            self._gesture, self._work = grown, np.zeros_like(grown)
        self._gesture[n : n + k] = x
        self._n = n + k
        stats, total = self._stats, self._sum
        np.copyto(stats[5], x[-1])
        if n == 0:  # the first frame: its own sum, minimum, maximum; and the first frame
            for i in (2, 3, 4):
                np.copyto(stats[i], x[0])
            np.copyto(total, x[0])
            x, k = x[1:], k - 1
            if not k:
                return
        if k + 1 > len(self._scratch):
            self._scratch = np.zeros((k + 1, x.shape[1]), np.float32)
        rows = self._scratch[: k + 1]
        rows[0] = total
        rows[1:] = x
        np.add.accumulate(rows, axis=0, out=rows)  # ((sum + x0) + x1) + ...
        np.copyto(total, rows[k])
        np.minimum(stats[2], np.minimum.reduce(x, axis=0), out=stats[2])
        np.maximum(stats[3], np.maximum.reduce(x, axis=0), out=stats[3])

    def _add_trailing(self, x: np.ndarray) -> None:
        """Frames ``x [k, D]`` into the trailing window (the last ``trailing`` frames fed)."""
        k, w = len(x), self.trailing
        if k >= w:
            self._trail[:] = x[k - w :]
        else:
            self._trail[: w - k] = self._trail[k:].copy()
            self._trail[w - k :] = x
        self._trailed = min(self._trailed + k, w)

    def trailing_probability(self, head: int) -> float:
        """P(erroneous) at a push with ``model.trailing_window``: :func:`~surgact.data.
        error_segments.trailing_inputs` of the trailing window and the current gesture's frames
        so far through the classifier."""
        from surgact.data.error_segments import trailing_inputs

        window = self._trail[self.trailing - self._trailed :]
        row = trailing_inputs([window], [self._n], [head], self.n_heads)[0]
        if self.forest is not None:
            p = self.forest.probability(row)
            if p is not None:
                return p
        with self._limits():
            return float(self.classifier.predict_proba(row[None])[0, 1])

    def _keep_trailing(self, x: np.ndarray) -> None:
        """:meth:`_keep` with ``model.trailing_window``: the frames enter the trailing window;
        the current gesture's are counted, not kept."""
        self._add_trailing(x)
        self._n += len(x)

    def _run(self, x: np.ndarray, out: np.ndarray, gid: int) -> None:
        """Frames ``x [k, D]`` of one gesture id ``gid`` (normalized), their probabilities into
        ``out [k]``: kept, the classifier called at each window push among them. With
        ``model.trailing_window`` every frame enters the trailing window (a gesture without a
        head too) and a push reads it (:meth:`trailing_probability`)."""
        if gid != self._id:
            self._id, self._n, self._p, self._m = gid, 0, 0.0, 0
        head = int(self.heads[gid]) if gid >= 0 else -1
        k = len(x)
        if head < 0:  # no head: no frame kept, the value stays 0
            if self.trailing:
                self._add_trailing(x)
            out.fill(self._p)
            self._seen += k
            return
        if self.trailing:
            keep, probability = self._keep_trailing, self.trailing_probability
        else:
            keep, probability = self._keep, self.gesture_probability
        done = 0
        push = (-(self._seen + 1)) % self.window  # the first frame ending a window
        while push < k:
            keep(x[done : push + 1])
            out[done:push] = self._p
            self._p = probability(head)
            out[push] = self._p
            done, push = push + 1, push + self.window
        if done < k:
            keep(x[done:])
            out[done:] = self._p
        self._seen += k

    def probabilities(self, raw: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """``[n]`` probabilities of one step's ``n`` frames (raw ``[n, D]``, gesture ids
        ``[n]``); the array is reused by the next call of the stream's step length."""
        self._undo_ahead()
        n = len(ids)
        x = self._x[:n] if n <= self.frames else np.zeros((n, len(self.mean)), np.float32)
        out = self._out[:n] if n <= self.frames else np.zeros(n, np.float64)
        np.subtract(raw, self.mean, out=x)  # as StandardScaler.transform: in float32
        np.divide(x, self.scale, out=x)
        start, listed = 0, ids.tolist()
        for i in range(1, n + 1):  # each run of one gesture id
            if i == n or listed[i] != listed[start]:
                self._run(x[start:i], out[start:i], listed[start])
                start = i
        return out

    def set_frames(self, raw: np.ndarray) -> None:
        """Keep the next step's raw frames ``[frames, D]`` (they can come in before the
        step's gestures: :meth:`labeled` then runs the step). Beside a bounded recognizer they
        come a push or more before their label: a step holding a window push is then run
        ahead, as if its frames continued the current gesture (the usual case: a gesture is
        seconds long), its statistics kept to be undone; :meth:`labeled` gives that result
        when the label is the current gesture's, and otherwise undoes it and runs the step
        (so the push that returns the window pays the classifier only when a gesture began in
        its last block)."""
        self._undo_ahead()
        np.copyto(self._step_raw, raw)
        x = self._step_x
        np.subtract(raw, self.mean, out=x)  # as StandardScaler.transform: in float32
        np.divide(x, self.scale, out=x)
        if (
            self._n
            and not self.trailing
            and self.heads[self._id] >= 0
            and (-(self._seen + 1)) % self.window < self.frames
        ):
            stats = self._stats
            kept = (
                (self._n, self._p, self._seen, self._m),
                (self._sum.copy(), stats[[2, 3, 5]].copy(), self._sums.copy()),
            )
            self._run(x, self._ahead_out, self._id)
            self._ahead = (self._id, self._seen, kept)

    def _undo_ahead(self) -> None:
        """Undo a step run ahead (:meth:`set_frames`): the gesture's statistics as before it."""
        if self._ahead is None:
            return
        (self._n, self._p, self._seen, self._m), (total, stats, sums) = self._ahead[2]
        np.copyto(self._sum, total)
        self._stats[[2, 3, 5]] = stats
        np.copyto(self._sums, sums)
        self._ahead = None

    def labeled(self, ids: np.ndarray | int) -> np.ndarray:
        """:meth:`probabilities` of the step :meth:`set_frames` gave, its gesture ids
        ``[frames]`` (or one id: every frame's) in."""
        if isinstance(ids, int):
            if self._ahead is not None:
                gid, seen, _ = self._ahead
                self._ahead = None if gid == ids and seen == self._seen else self._ahead
                if self._ahead is None:  # run ahead with this label: its result
                    return self._ahead_out
                self._undo_ahead()
            self._run(self._step_x, self._out, ids)
            return self._out
        return self.probabilities(self._step_raw, ids)

    def tail_probabilities(self, raw: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """A window stream's tail (the frames after the last window): as any step."""
        return self.probabilities(raw, ids).copy()

    def recording(self, raw: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """What the stream gives for a whole recording, in one pass (a fresh stage's)."""
        return recording_probabilities(self.classifier, self.meta, raw, ids)


_FORESTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def cached_forest(classifier: Any) -> tuple[Any, str | None]:
    """:func:`~surgact.runtime.hgb_forest.flat_forest` of a classifier, built once per fitted
    classifier (a stage per recording reuses it; a refit classifier gets its own)."""
    from surgact.runtime.hgb_forest import flat_forest

    fitted = getattr(classifier, "_predictors", None)
    try:
        known = _FORESTS.get(classifier)
    except TypeError:  # not weakly referable: built every time
        return flat_forest(classifier)
    if known is not None and known[0] is fitted:
        return known[1]
    built = flat_forest(classifier)
    _FORESTS[classifier] = (fitted, built)
    return built


def error_stage_model(run_dir: str | Path, fold: str) -> tuple[Any, dict[str, Any], Path]:
    """The error detector of fold ``fold`` of an errors run: an online error graph
    (``model=errors_online``) or a fitted classifier (``model=errors_hgb`` online), its meta
    and the file it came from; one line naming the file when the fold has neither."""
    from surgact.experiment.hgb_store import hgb_paths, load_hgb
    from surgact.runtime.run_folder import fold_checkpoint

    model_path, meta_path = hgb_paths(run_dir, fold)
    if os.path.lexists(meta_path) or os.path.lexists(model_path):  # a FIFO is refused there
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
