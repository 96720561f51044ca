"""The live pipeline without an oracle: kinematics (+ video) -> context -> gestures -> forecast.

For a run whose features hold the inferred context ``ci`` (``features=k14_ci``, ``k14_g_ci``, ...),
:class:`ContextStreamingPipeline` takes frames of the context recognizer's inputs only (the run's
parts without ``ci``, in order: what a live system has), labels their COMPASS states with the
fold's context recognizer, writes the states' one-hot into the ``ci`` columns and runs the
gesture recognizer (+ forecast) of the wrapped :class:`StreamingPipeline` on the frames. That is
the offline evaluation's order, and ``ci`` columns are never normalized (scaler mean 0, scale 1).

The real-time context recognizer (``task.context.model=context_offline``, the default: the
bounded-future offline network, its ``model.net.future`` below its ``frame_step``, a
:class:`~surgact.runtime.bounded_stream.BoundedFutureStep` of delay 0) runs once per frame block
from its rings (:class:`~surgact.runtime.bounded_stream.BlockRunner`): the push that completes a
block labels its frames' states, writes their one-hot into the ``ci`` columns and pushes the
block's frames into the gesture pipeline, so the gesture recognizer (the window model, or the
bounded-future one when its frame step is a multiple of the context's) sees each frame's context
as the whole-trial evaluation computed it, at no added lag beyond the block. ``flush`` labels
the partial last block (padded with its last frame, as the whole-trial forward), pushes it, and
flushes the gesture pipeline.

The 1 s window context recognizer (``task.context.model=context``, :class:`ContextGraph`:
normalized window -> states and their one-hot) runs once per completed window, its one-hot into
the window's frames before the gesture recognizer (a window model) runs on them: ``ci`` of a
window's frames comes from that window (tumbling windows, stitched). ``flush`` runs it on the
window ending at the last frame, labels the frames after the last full window with it (as the
offline tail window), then the gesture tail window.

The ``ci`` part must follow only kinematic parts or be the last part (every ``*_ci*`` group of
``conf/features``).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from surgact.data.compass import CONTEXT_WIDTH
from surgact.data.features import INFERRED_CONTEXT_PART, KINEMATIC_WIDTHS
from surgact.errors import ConfigError
from surgact.runtime.backends import bind
from surgact.runtime.bounded_stream import BlockRunner, BoundedFutureStep
from surgact.runtime.pipeline import StreamingPipeline, WindowResult


class ContextGraph(nn.Module):
    """The window context recognizer (``model=context``): normalized window ``[B, W, D]`` ->
    ``(states [B, W, V], one_hot [B, W, sum(n_states)])``."""

    input_names = ("x_ctx",)
    output_names = ("states", "one_hot")

    def __init__(self, net: nn.Module, n_states: Sequence[int], window: int = 30) -> None:
        super().__init__()
        self.net = net
        self.n_states = [int(k) for k in n_states]
        self.window = int(window)
        for j, k in enumerate(self.n_states):
            self.register_buffer(f"codes_{j}", torch.arange(k), persistent=False)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.states(self.net(x))

    def states(self, logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-variable logits ``[B, W, sum(n_states)]`` -> ``(states, one_hot)``."""
        blocks = torch.split(logits, self.n_states, dim=-1)
        states = [b.argmax(-1) for b in blocks]
        hot = [
            (s.unsqueeze(-1) == getattr(self, f"codes_{j}")).float() for j, s in enumerate(states)
        ]
        return torch.stack(states, dim=-1), torch.cat(hot, dim=-1)


def load_context(path: str | Path) -> tuple[ContextGraph | BoundedFutureStep, dict[str, Any]]:
    """The context graph (eval mode) and meta of a context checkpoint: a
    :class:`~surgact.runtime.bounded_stream.BoundedFutureStep` for the bounded-future one
    (``model=context_offline``), a :class:`ContextGraph` for the window model."""
    from surgact.experiment.checkpoints import load_context_checkpoint
    from surgact.models.context_offline import OfflineContextModule

    module = load_context_checkpoint(path)
    meta = dict(module.hparams.get("meta") or {})
    if meta.get("task") != "context":
        raise ConfigError(f"checkpoint {path}: a {meta.get('task')!r} checkpoint, not context")
    if isinstance(module, OfflineContextModule):
        if module.net.future is None:
            raise ConfigError(
                f"checkpoint {path}: a whole-trial context recognizer (model.net.future=null) "
                "cannot stream; train model=context_offline with a finite model.net.future"
            )
        return BoundedFutureStep(module.net).eval(), meta
    window = int(meta.get("window", 30))
    return ContextGraph(module.net, module.n_states, window).eval(), meta


def ci_columns(parts: Sequence[str], in_dim: int) -> tuple[int, int]:
    """``[a, b)``: where the ``ci`` one-hot sits in a run's feature vector of width ``in_dim``."""
    parts = [str(p) for p in parts]
    if INFERRED_CONTEXT_PART not in parts:
        raise ConfigError(f"features {parts} hold no inferred context (ci): stream them directly")
    index = parts.index(INFERRED_CONTEXT_PART)
    before = parts[:index]
    if all(p in KINEMATIC_WIDTHS for p in before):
        a = sum(KINEMATIC_WIDTHS[p] for p in before)
    elif index == len(parts) - 1:
        a = in_dim - CONTEXT_WIDTH
    else:
        raise ConfigError(f"features {parts}: ci must follow kinematic parts only, or come last")
    return a, a + CONTEXT_WIDTH


class ContextStreamingPipeline:
    """Push frames of the context recognizer's inputs; get gestures, forecast and context per
    window (``WindowResult.context``: the state class indices of its frames ``[W, 5]``)."""

    def __init__(
        self,
        context: ContextGraph | BoundedFutureStep,
        ctx_meta: Mapping[str, Any],
        inner: StreamingPipeline,
        backend: str = "eager",
    ) -> None:
        self.bounded = isinstance(context, BoundedFutureStep)
        if self.bounded:
            check_bounded_context(context, inner)
        elif inner.step != inner.window:
            raise ConfigError(
                "the window context recognizer labels whole windows: a gesture recognizer "
                "stepped by frame blocks needs each frame's context first "
                "(task.context.model=context_offline)"
            )
        self.inner, self.ctx_meta, self.context = inner, dict(ctx_meta), context
        self.window = W = inner.window
        self.a, self.b = ci_columns(inner.parts, inner.in_dim)
        inputs = [p for p in inner.parts if p != INFERRED_CONTEXT_PART]
        problems = []
        if [str(p) for p in ctx_meta["features"]] != inputs:
            problems.append(f"context features {list(ctx_meta['features'])} vs run {inputs}")
        fold, run_fold = ctx_meta.get("held_out"), inner.rec_meta.get("held_out")
        if fold != run_fold:
            problems.append(f"fold {fold} vs {run_fold}")
        if int(ctx_meta.get("window", W)) != W:
            problems.append(f"context window {ctx_meta.get('window')} vs {W}")
        if problems:
            raise ConfigError("context / recognition checkpoints differ: " + "; ".join(problems))
        self._mean = np.asarray(ctx_meta["scaler_mean"], dtype=np.float64)
        self._scale = np.asarray(ctx_meta["scaler_scale"], dtype=np.float64)
        self.in_dim = D = len(self._mean)
        if D != inner.in_dim - CONTEXT_WIDTH:
            raise ConfigError(f"context inputs {D} wide, run features {inner.in_dim} (ci 19)")
        if isinstance(context, BoundedFutureStep):
            self._blocks = BlockRunner(context, backend, D)
            fs = context.frame_step
            self._block_rows = np.zeros((fs, inner.in_dim), dtype=np.float32)  # with their ci
            self._block_pos = np.zeros((fs, 6), dtype=np.float32)
            self._given_pos = False
            # each frame's states, by frame as the gesture pipeline's ring (its lag included)
            self._states = np.zeros((len(inner._raw), len(context.blocks)), dtype=np.int64)
            self._hot_index = np.cumsum([0, *context.blocks[:-1]])  # each block's first column
            self._n_frames = 0  # frames pushed (the gesture pipeline's lag behind by a block)
        else:
            self._raw = np.zeros((2 * W, D), dtype=np.float32)  # ring of two windows, as inner's
            self._full = np.zeros(inner.in_dim, dtype=np.float32)
            self._x = np.zeros((1, W, D), dtype=np.float32)
            self._run = bind(context, backend, (self._x,))
        self.checkpoints = dict(inner.checkpoints)

    @classmethod
    def from_run(
        cls, run_dir: str | Path, fold: str, backend: str = "eager", threads: int | None = 1
    ) -> ContextStreamingPipeline:
        """Fold ``fold`` of a ``ci`` recognition or prediction run, with its context model (the
        ``context_checkpoint`` its checkpoints name)."""
        inner = StreamingPipeline.from_run(run_dir, fold, backend, threads)
        path = inner.pred_meta.get("context_checkpoint") or inner.rec_meta.get("context_checkpoint")
        if not path:
            raise ConfigError(f"{run_dir}: fold {fold} checkpoints name no context_checkpoint")
        context, meta = load_context(path)
        pipe = cls(context, meta, inner, backend)
        pipe.checkpoints["context"] = Path(path)
        return pipe

    def reset(self) -> None:
        self.inner.reset()
        if self.bounded:
            self._blocks.reset()
            self._n_frames = 0

    def _context(self, window: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = self._x[0]
        np.subtract(window, self._mean, out=x)  # as StandardScaler.transform: in place
        np.divide(x, self._scale, out=x)
        states, hot = self._run()
        return states[0], hot[0]

    def push(self, frame: np.ndarray, positions: np.ndarray | None = None) -> WindowResult | None:
        """Add one frame (the context inputs ``[D]``, raw; ``positions`` when the features hold no
        tool-tip positions); return the window's result when it completes."""
        started = time.perf_counter()
        if self.bounded:
            return self._push_bounded(frame, positions, started)
        W, inner = self.window, self.inner
        k = inner.n_frames % W
        base = (inner.n_windows % 2) * W
        self._raw[base + k] = frame
        full = self._full
        full[: self.a] = frame[: self.a]
        full[self.b :] = frame[self.a :]
        states = None
        if k == W - 1:  # the window is complete: its context first, into the ci columns
            states, hot = self._context(self._raw[base : base + W])
            inner._raw[base : base + W - 1, self.a : self.b] = hot[:-1]
            full[self.a : self.b] = hot[-1]
        item = full if positions is None else {"features": full, "positions": positions}
        result = inner.push(item)
        if result is not None:
            result.context = states.copy()
            result.ms = (time.perf_counter() - started) * 1e3
        return result

    def flush(self) -> WindowResult | None:
        """The offline tail window (see :meth:`StreamingPipeline.flush`), its frames' context
        from the context window ending at the last frame (a bounded-future context recognizer:
        from the partial last block)."""
        if self.bounded:
            return self._flush_bounded()
        W, inner = self.window, self.inner
        left = inner.n_frames % W
        if left == 0 or inner.n_frames < W:
            return None
        started = time.perf_counter()
        current = (inner.n_windows % 2) * W
        previous = W - current
        last = np.concatenate(
            [self._raw[previous + left : previous + W], self._raw[current : current + left]]
        )
        states, hot = self._context(last)
        states, hot = states[W - left :], hot[W - left :]
        inner._raw[current : current + left, self.a : self.b] = hot
        result = inner.flush()
        assert result is not None
        result.context = states.copy()
        result.ms = (time.perf_counter() - started) * 1e3
        return result

    # ----- a bounded-future context recognizer -------------------------------------------------
    def _push_bounded(
        self, frame: np.ndarray, positions: np.ndarray | None, started: float
    ) -> WindowResult | None:
        """Keep the frame in the block; when the block completes, its states, their one-hot
        into the ``ci`` columns, and the block's frames into the gesture pipeline."""
        runner = self._blocks
        fs = runner.step.frame_step
        r = self._n_frames % fs
        self._n_frames += 1
        np.copyto(runner.x[0, r], frame)  # raw: normalized once the block is complete
        row = self._block_rows[r]
        row[: self.a] = frame[: self.a]
        row[self.b :] = frame[self.a :]
        if positions is not None:
            self._block_pos[r] = positions
            self._given_pos = True
        if r < fs - 1:
            runner.prepare()  # the ring's work of the next step, before its block is in
            return None
        return self._run_block(fs, started)

    def _run_block(self, n: int, started: float) -> WindowResult | None:
        """The completed block (``runner.x``, raw; its first ``n`` frames real) through the
        context step, its one-hot into the ci columns, its ``n`` frames into the gesture
        pipeline; the window that completes among them (at most one)."""
        runner, inner = self._blocks, self.inner
        x = runner.x[0]
        np.subtract(x, self._mean, out=x)  # as StandardScaler.transform: in place
        np.divide(x, self._scale, out=x)
        states = runner()  # [fs, V]: delay 0, this block's
        assert states is not None
        hot = self._block_rows[:, self.a : self.b]
        hot[...] = 0.0
        np.put_along_axis(hot, states + self._hot_index, 1.0, axis=1)
        first = inner.n_frames
        rows = (first + np.arange(n)) % len(self._states)
        self._states[rows] = states[:n]
        result = None
        for i in range(n):
            item: Any = self._block_rows[i]
            if self._given_pos:
                item = {"features": item, "positions": self._block_pos[i]}
            out = inner.push(item)
            if out is not None:
                result = out
        if result is not None:
            self._finish(result, started)
        return result

    def _finish(self, result: WindowResult, started: float) -> None:
        frames = (result.start + np.arange(len(result.gestures))) % len(self._states)
        result.context = self._states[frames].copy()
        result.ms = (time.perf_counter() - started) * 1e3

    def _flush_bounded(self) -> WindowResult | None:
        """The partial last block (padded with its last frame, as the whole-trial forward)
        through the context step and into the gesture pipeline, then its flush."""
        started = time.perf_counter()
        runner = self._blocks
        fs = runner.step.frame_step
        left = self._n_frames % fs
        if left:
            x = runner.x[0]
            x[left:] = x[left - 1]
            self._block_rows[left:] = self._block_rows[left - 1]
            if self._run_block(left, started) is not None:  # excluded by check_bounded_context
                raise RuntimeError("a window completed inside the partial last block")
        runner.finish()
        result = self.inner.flush()
        if result is not None:
            self._finish(result, started)
        return result


def check_bounded_context(context: BoundedFutureStep, inner: StreamingPipeline) -> None:
    """Refuse what the live path cannot stream with a bounded-future context recognizer: one
    whose states come out later than their own block (a future of a frame block or more), a
    frame step that does not divide the window, or a bounded-future gesture recognizer whose
    frame step is not a multiple of the context's (a window could complete inside the partial
    last block)."""
    fs = context.frame_step
    if context.delay:
        raise ConfigError(
            f"context recognizer with model.net.future={context.future_frames}: the live path "
            f"needs each block's states at its end (a future below its frame step, {fs}); "
            "train model=context_offline with model.net.future=0"
        )
    if inner.window % fs or (inner.bounded and inner.step % fs):
        raise ConfigError(
            f"context frame step {fs}: it must divide the {inner.window}-frame window"
            + (f" and the gesture recognizer's frame step {inner.step}" if inner.bounded else "")
        )
