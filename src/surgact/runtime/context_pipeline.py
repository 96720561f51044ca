"""The live pipeline without an oracle: kinematics (+ video) -> context -> gestures -> forecast.

For a run whose features hold the inferred context ``ci`` (``features=k14_ci``, ``k14_g_ci``, ...),
:class:`ContextStreamingPipeline` takes frames of the context recognizer's inputs only (the run's
parts without ``ci``, in order: what a live system has), and per completed 1 s window makes one
``push`` call run the fold's context recognizer on the window (:class:`ContextGraph`: normalized
window -> states and their one-hot), write the one-hot into the ``ci`` columns of the window's
frames, and run the gesture recognizer (+ forecast) of the wrapped :class:`StreamingPipeline` on
them. That is the offline evaluation's order: ``ci`` of a window's frames comes from that window
(tumbling windows, stitched), and ``ci`` columns are never normalized (scaler mean 0, scale 1).
``flush`` runs the context recognizer on the window ending at the last frame, labels the frames
after the last full window with it (as the offline tail window), then the gesture tail window.

A streaming context recognizer (``task.context.model=context_stream``) runs as
:class:`StatefulContextGraph`: its state (the causal past) is carried from window to window
(``reset`` for a new trial), and ``flush`` labels the frames after the last full window with one
shorter step, as the offline evaluation does. A causal TCN (the default) steps through its ring
form (:mod:`surgact.runtime.tcn_ring`, as the gesture recognizer: the past of the long-dilation
layers in numpy rings, not concatenated and sliced per call); the tail step runs the contract
graph from the state the rings rebuild.

A bounded-future context recognizer (``task.context.model=context_offline``, its
``model.net.future`` below its ``frame_step``: a :class:`~surgact.runtime.bounded_stream.
BoundedFutureStep` of delay 0) runs once per frame block from its rings
(:class:`~surgact.runtime.bounded_stream.BlockRunner`): the push that completes a block labels
its frames' states, writes their one-hot into the ``ci`` columns and pushes the block's frames
into the gesture pipeline, so the gesture recognizer (any: a window model, a stateful one, a
bounded-future one whose frame step is a multiple of the context's) sees each frame's context
as the whole-trial evaluation computed it, at no added lag beyond the block. ``flush`` labels
the partial last block (padded with its last frame, as the whole-trial forward), pushes it, and
flushes the gesture pipeline.

With a window or stateful context recognizer, the gesture recognizer is a window model or a
stateful one with the 1 s window
(``model=recognition_stream``: one fused ring-form call per window after the context's), not
one with ``lookahead=0`` (its frames need their context before the window ends). The ``ci``
part must follow only kinematic parts or be the last part (every ``*_ci*`` group of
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
from surgact.runtime import tcn_ring
from surgact.runtime.backends import bind
from surgact.runtime.bounded_stream import BlockRunner, BoundedFutureStep
from surgact.runtime.frame_stepper import FrameGraph, FrameStepper
from surgact.runtime.pipeline import StreamingPipeline, WindowResult
from surgact.runtime.state import StateRunner

CONTEXT_MODES = ("frames", "ring", "contract")  # how a streaming context recognizer steps


class ContextGraph(nn.Module):
    """Normalized window ``[B, W, D]`` -> ``(states [B, W, V], one_hot [B, W, sum(n_states)])``."""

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


class StatefulContextGraph(ContextGraph):
    """A streaming context recognizer's step: ``(x [1, W, D], *state) -> (states, one_hot,
    *new_state)`` (``net``: its ``streaming_graph()``)."""

    def __init__(self, net: nn.Module, n_states: Sequence[int], window: int = 30) -> None:
        super().__init__(net, n_states, window)
        names = list(net.state_names())
        self.input_names = ("x_ctx", *names)
        self.output_names = ("states", "one_hot", *(f"next_{n}" for n in names))

    def initial_state(self) -> tuple[torch.Tensor, ...]:
        return self.net.initial_state()

    def forward(self, x: torch.Tensor, *state: torch.Tensor) -> tuple[torch.Tensor, ...]:
        logits, *new_state = self.net(x, *state)
        return (*self.states(logits), *new_state)


class RingContextGraph(ContextGraph):
    """A streaming context recognizer's step through the TCN ring form
    (:class:`~surgact.runtime.tcn_ring.TCNRingForm`, as ``recognition`` for
    :class:`~surgact.runtime.tcn_ring.RingRunner`): ``(x [1, W, D], far_past, *near) ->
    (states, one_hot, far_inputs, *next_near)``: the states of :class:`StatefulContextGraph`."""

    def __init__(self, form: tcn_ring.TCNRingForm, n_states: Sequence[int]) -> None:
        super().__init__(form, n_states, form.window)
        if form.blocks != self.n_states:
            raise ConfigError(f"ring form of blocks {form.blocks} for states {self.n_states}")
        self.recognition = form
        self.input_names = ("x_ctx", *form.state_names)
        self.output_names = ("states", "one_hot", *form.output_names[2:])
        self.register_buffer("codes", torch.arange(form.width), persistent=False)

    def initial_state(self) -> tuple[torch.Tensor, ...]:
        return self.net.initial_state()

    def forward(self, x: torch.Tensor, *state: torch.Tensor) -> tuple[torch.Tensor, ...]:
        padded, new, next_near = self.net.step(x, *state)  # [W, V * width]: blocks side by side
        return (*self.padded_states(padded), new, *next_near)

    def padded_states(self, padded: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Padded logits ``[L, V * width]`` -> ``(states [1, L, V], one_hot [1, L, 19])``."""
        states = padded.reshape(1, padded.shape[0], len(self.n_states), -1).argmax(-1)
        hot = (states.unsqueeze(-1) == self.codes).float().flatten(2)  # [1, L, V * width]
        return states, hot.index_select(2, self.net.slots)


class FrameContextGraph(FrameGraph):
    """The causal stages of a streaming context recognizer over one frame, in the ring form at
    ``W = 1`` (every layer's past taps lie before the frame): ``(x_ctx [1, 1, D], far_past) ->
    (h [1, C], far_inputs)``; :class:`WindowContextGraph` labels a window of these features."""

    def __init__(self, form: tcn_ring.TCNRingForm) -> None:
        super().__init__(form, input_name="x_ctx")


class WindowContextGraph(RingContextGraph):
    """The lookahead refiner over a window of :class:`FrameContextGraph` features: ``h [1, L, C]
    -> (states [1, L, V], one_hot [1, L, 19])``, any ``L`` up to the window."""

    input_names = ("h_window",)
    output_names = ("states", "one_hot")

    def __init__(self, form: tcn_ring.TCNRingForm, n_states: Sequence[int]) -> None:
        super().__init__(form, n_states)
        self.input_names, self.output_names = WindowContextGraph.input_names, ("states", "one_hot")

    def forward(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:  # type: ignore[override]
        return self.padded_states(self.net.refined(h[0]))


def ring_runner(
    context: StatefulContextGraph, backend: str, inputs: Sequence[np.ndarray]
) -> StateRunner:
    """The runner of a streaming context recognizer's step: the ring form when the network is
    a TCN it knows (:meth:`~surgact.runtime.tcn_ring.TCNRingForm.supports`), else the contract
    graph."""
    net = getattr(context.net, "net", context.net)  # the StreamRecognizer of its StreamingGraph
    if tcn_ring.TCNRingForm.supports(net):
        form = tcn_ring.TCNRingForm(net, context.window).eval()
        if form.n_far:
            graph = RingContextGraph(form, context.n_states).eval()
            return tcn_ring.RingRunner(graph, backend, inputs)
    return StateRunner(context, backend, inputs)


def frame_forms(
    context: StatefulContextGraph,
) -> tuple[FrameContextGraph, WindowContextGraph] | None:
    """A streaming context recognizer split for ``mode="frames"``: its causal stages for one
    frame and its lookahead refiner for a window (None: no TCN with a refiner the ring form
    knows)."""
    net = getattr(context.net, "net", context.net)
    if not tcn_ring.TCNRingForm.supports(net) or not getattr(net, "lookahead", 0):
        return None
    form = tcn_ring.TCNRingForm(net, 1).eval()
    return FrameContextGraph(form).eval(), WindowContextGraph(form, context.n_states).eval()


def load_context(path: str | Path) -> tuple[ContextGraph | BoundedFutureStep, dict[str, Any]]:
    """The context graph (eval mode) and meta of a context checkpoint: a
    :class:`~surgact.runtime.bounded_stream.BoundedFutureStep` for a bounded-future one
    (``model=context_offline``)."""
    from surgact.experiment.checkpoints import load_context_checkpoint
    from surgact.models.context_offline import OfflineContextModule

    module = load_context_checkpoint(path)
    meta = dict(module.hparams.get("meta") or {})
    if meta.get("task") != "context":
        raise ConfigError(f"checkpoint {path}: a {meta.get('task')!r} checkpoint, not context")
    window = int(meta.get("window", 30))
    if isinstance(module, OfflineContextModule):
        if module.net.future is None:
            raise ConfigError(
                f"checkpoint {path}: a whole-trial context recognizer (model.net.future=null) "
                "cannot stream; train model=context_offline with a finite model.net.future"
            )
        return BoundedFutureStep(module.net).eval(), meta
    if hasattr(module.net, "streaming_graph"):  # model=context_stream: the state is carried
        stateful = StatefulContextGraph(module.net.streaming_graph(), module.n_states, window)
        return stateful.eval(), meta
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
    completed window (``WindowResult.context``: ``[W, 5]`` state class indices)."""

    def __init__(
        self,
        context: ContextGraph | BoundedFutureStep,
        ctx_meta: Mapping[str, Any],
        inner: StreamingPipeline,
        backend: str = "eager",
        mode: str = "frames",
    ) -> None:
        """``mode`` of a streaming context recognizer: ``frames``: its causal stages run each
        frame as it arrives (the ring form at ``W = 1``), its lookahead refiner the completed
        window; ``ring``: one ring-form call per window; ``contract``: one contract-graph call
        per window (the same states; ``ring`` and ``contract`` to time what each form buys)."""
        if mode not in CONTEXT_MODES:
            raise ConfigError(f"mode={mode!r}: choose one of {CONTEXT_MODES}")
        self.bounded = isinstance(context, BoundedFutureStep)
        if self.bounded:
            check_bounded_context(context, inner)
        elif inner.step != inner.window or isinstance(inner._run, FrameStepper):
            raise ConfigError(
                "inferred-context streaming labels whole windows: a gesture "
                "recognizer with lookahead=0, or stepped frame by frame "
                "(StreamingPipeline frames=True), needs each frame's context first"
            )
        self.inner, self.ctx_meta, self.context = inner, dict(ctx_meta), context
        self.window = W = inner.window
        self.a, self.b = ci_columns(inner.parts, inner.in_dim)
        inputs = [p for p in inner.parts if p != INFERRED_CONTEXT_PART]
        problems = []
        if [str(p) for p in ctx_meta["features"]] != inputs:
            problems.append(f"context features {list(ctx_meta['features'])} vs run {inputs}")
        fold, run_fold = ctx_meta.get("test_user"), inner.rec_meta.get("test_user")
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
        self._raw = np.zeros((2 * W, D), dtype=np.float32)  # ring of two windows, as inner's
        self._full = np.zeros(inner.in_dim, dtype=np.float32)
        self._x = np.zeros((1, W, D), dtype=np.float32)
        self.stateful = isinstance(context, StatefulContextGraph)
        self._state: StateRunner | None = None  # the carried state (a frame's, or a window's)
        self._h: np.ndarray | None = None  # mode "frames": the window's causal features
        staged = frame_forms(context) if self.stateful and mode == "frames" else None
        if self.bounded:
            assert isinstance(context, BoundedFutureStep)
            self._blocks = BlockRunner(context, backend, D)
            fs = context.frame_step
            self._block_rows = np.zeros((fs, inner.in_dim), dtype=np.float32)  # with their ci
            self._block_pos = np.zeros((fs, 6), dtype=np.float32)
            self._given_pos = False
            # each frame's states, by frame as the gesture pipeline's ring (its lag included)
            self._states = np.zeros((len(inner._raw), len(context.blocks)), dtype=np.int64)
            self._hot_index = np.cumsum([0, *context.blocks[:-1]])  # each block's first column
            self._n_frames = 0  # frames pushed (the gesture pipeline's lag behind by a block)
        elif staged is not None:
            self._frame_x = np.zeros((1, 1, D), dtype=np.float32)
            self._state = tcn_ring.RingRunner(staged[0], backend, (self._frame_x,))
            self._h = np.zeros((1, W, staged[0].recognition.C), dtype=np.float32)
            self._window_graph = staged[1]
            self._run = bind(staged[1], backend, (self._h,))
        elif self.stateful:
            runner = StateRunner if mode == "contract" else ring_runner
            self._state = self._run = runner(context, backend, (self._x,))
        else:
            self._run = bind(context, backend, (self._x,))
        self.checkpoints = dict(inner.checkpoints)

    @classmethod
    def from_run(
        cls,
        run_dir: str | Path,
        fold: str,
        backend: str = "eager",
        threads: int | None = 1,
        mode: str = "frames",
    ) -> ContextStreamingPipeline:
        """Fold ``fold`` of a ``ci`` recognition or prediction run, with its context model (the
        ``context_checkpoint`` its checkpoints name); ``mode`` as in the constructor."""
        inner = StreamingPipeline.from_run(run_dir, fold, backend, threads)
        if isinstance(inner._run, FrameStepper):  # its frames need their context first
            checkpoints, inner = (
                inner.checkpoints,
                StreamingPipeline(
                    inner.recognition,
                    inner.rec_meta,
                    inner.prediction,
                    inner.pred_meta or None,
                    backend,
                    threads,
                    frames=False,
                ),
            )
            inner.checkpoints = checkpoints
        path = inner.pred_meta.get("context_checkpoint") or inner.rec_meta.get("context_checkpoint")
        if not path:
            raise ConfigError(f"{run_dir}: fold {fold} checkpoints name no context_checkpoint")
        context, meta = load_context(path)
        pipe = cls(context, meta, inner, backend, mode)
        pipe.checkpoints["context"] = Path(path)
        return pipe

    def reset(self) -> None:
        self.inner.reset()
        if self._state is not None:
            self._state.reset()
        if self.bounded:
            self._blocks.reset()
            self._n_frames = 0

    def _context(self, window: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = self._x[0]
        np.subtract(window, self._mean, out=x)  # as StandardScaler.transform: in place
        np.divide(x, self._scale, out=x)
        states, hot = self._run()
        return states[0], hot[0]

    @torch.inference_mode()
    def _tail_step(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The stateful recognizer on the last ``left < W`` frames (once per trial: eager)."""
        assert self._state is not None
        x = torch.from_numpy(((frames - self._mean) / self._scale).astype(np.float32))[None]
        contract = getattr(self._state, "contract_state", None)
        state = contract() if contract else [torch.from_numpy(s) for s in self._state.state]
        states, hot, *_ = self.context(x, *state)
        return states[0].numpy(), hot[0].numpy()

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
        if self._h is not None:  # mode "frames": this frame through the causal stages now
            x1 = self._frame_x[0, 0]
            np.subtract(frame, self._mean, out=x1)
            np.divide(x1, self._scale, out=x1)
            self._h[0, k] = self._state()[0][0]
        if k == W - 1:  # the window is complete: its context first, into the ci columns
            if self._h is not None:
                states, hot = (out[0] for out in self._run())
            else:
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
        from the context window ending at the last frame."""
        if self.bounded:
            return self._flush_bounded()
        W, inner = self.window, self.inner
        left = inner.n_frames % W
        carried = self._state is not None and inner.stateful  # no earlier window needed
        if left == 0 or (inner.n_frames < W and not carried):
            return None
        started = time.perf_counter()
        current = (inner.n_windows % 2) * W
        if self._h is not None:  # the refiner over the frames after the last full window
            with torch.inference_mode():
                out = self._window_graph(torch.from_numpy(self._h[:, :left].copy()))
            states, hot = (o[0].numpy() for o in out)
        elif self._state is not None:  # one shorter step from the carried state (offline's tail)
            states, hot = self._tail_step(self._raw[current : current + left])
        else:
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
