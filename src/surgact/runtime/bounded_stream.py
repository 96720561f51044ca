"""Streaming form of a bounded-future offline recognizer (``model.net.future`` set).

The network runs once per frame block (``frame_step`` frames, one model frame). A dilated layer
with future ``f`` outputs the frame ``f`` behind its newest input, so layer ``l``'s input at
step ``n`` is its frame ``t = n - D_l`` (``D_l``: the futures of the layers before it, over
every stage) and block ``n`` in gives block ``n - delay`` out (``delay``: the network's
model-frame budget). Its kernel's taps are the frames ``t - (k - 1 - j) * dilation`` of its
input and its residual the frame ``t - f``: every tap but the newest lies in the past.

The ring form: the past of every layer is one flat numpy ring per stream (:class:`BlockRing`,
``[sum of spans, M * C]``: slot ``base_l + t mod span_l`` holds layer ``l``'s input of frame
``t``), never copied. Before a step
the ring gathers every layer's past taps into one buffer (one ``np.take``); the graph
(:class:`BoundedFutureStep`) turns them into each layer's tap contribution with one batched
MatMul for all layers, so a layer in the graph is two Gemms and a Relu (the residual layers'
biases are folded forward: the ring holds each layer's input minus the constant sum of the
biases before it), and returns every layer's new input, which the ring writes into its slot.

Zero padding: the whole-trial forward pads every layer's input with zeros outside the trial's
frames ``0 .. end - 1``. The ring starts as the padding (each layer's folded zero) and the
inputs of frames outside the trial are written as padding (:meth:`BlockRing.write`: only in
the first ``D_max`` steps and the ``delay`` end-flush steps), so the taps read from the ring
need no mask. In the graph, a frame before the start only reaches outputs of frames before the
start (discarded); a frame past the end only matters where a layer with ``f > 0`` reads its
newest input past the end while its output frame ``t - f`` is still in the trial (the
end flush): those few layers (5 of 40 at the recipe's ``future=30``) multiply it by ``keep``
(1 while the trial runs). Fed a trial's blocks in order (the last one padded with its last
frame), then ``delay`` more blocks with the end set, the step gives the whole-trial forward's
output of every block (``tests/unit/test_bounded_stream.py``: eager, ``torch.export``, ONNX).

A seed ensemble's ``M`` members run as one graph: their channels side by side (``M * C`` wide
rows, block-diagonal weights), one pass for all; the output is the log of their mean
probability, as :meth:`~surgact.models.recognition_offline.OfflineEnsemble.predict`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from surgact.errors import ConfigError
from surgact.experiment.checkpoints import read_checkpoint
from surgact.models.recognition_offline import OfflineEnsemble, OfflineRecognizer, block_softmax
from surgact.runtime.backends import bind

NOT_ENDED = 2**40  # ``end`` while the trial is still running


def _block_diagonal(blocks: Sequence[torch.Tensor]) -> torch.Tensor:
    return torch.block_diag(*blocks).contiguous()


class BoundedFutureStep(nn.Module):
    """``(x [1, frame_step, F], past [L, 1, (k-1) M C][, res [R, M C], keep [R, 1]]) ->
    (log_probs [1, frame_step, C], classes [1, frame_step], inputs [L, M C])``: block ``n``
    in, block ``n - delay`` out (module doc). ``past``: every layer's past conv taps, ``res``
    the residual taps of the ``R`` layers with a future, ``keep`` whether their newest input is
    in the trial; ``inputs``: every layer's input of this step (folded), for the ring.
    :class:`BlockRing` fills the inputs and writes ``inputs`` back. A network of several output
    blocks (one per context state variable) gives each block's log-probabilities side by side
    and ``classes [1, frame_step, V]``, one per block."""

    def __init__(self, net: OfflineEnsemble | OfflineRecognizer) -> None:
        super().__init__()
        members = list(net.members) if isinstance(net, OfflineEnsemble) else [net]
        if any(m.futures is None for m in members):
            raise ConfigError(
                "a whole-trial offline recognizer (model.net.future=null) cannot stream: "
                "train with a finite model.net.future"
            )
        members = [m.eval() for m in members]
        first = members[0]
        self.inputs = first.inputs  # no weights: the same columns for every member
        self.frame_step = int(first.frame_step)
        self.n_members = len(members)
        conv0 = first.stages[0].layers[0].conv
        self.C, self.k = conv0.out_channels, conv0.kernel_size[0]
        self.n_classes = first.stages[-1].out.out_channels
        self.blocks = list(first.blocks)  # one per variable of a multi-block network
        # the layers in order over the stages: (dilation, span, future, D_l)
        self.layers: list[tuple[int, int, int, int]] = []
        delay = 0
        for stage, futures in zip(first.stages, first.futures, strict=True):
            for layer, f in zip(stage.layers, futures, strict=True):
                d = layer.conv.dilation[0]
                self.layers.append((d, (self.k - 1) * d, int(f), delay))
                delay += int(f)
        self.delay = delay  # model frames
        self.future_frames = delay * self.frame_step  # 30 Hz frames past the block's end
        self.stage_sizes = [len(s.layers) for s in first.stages]
        self.with_future = [i for i, (_, _, f, _) in enumerate(self.layers) if f > 0]
        self._build(members)
        self.input_names = ("x", "past", *(("res", "keep") if self.with_future else ()))
        self.output_names = ("log_probs", "classes", "inputs")

    def _build(self, members: list[OfflineRecognizer]) -> None:
        """Block-diagonal weights of the members, biases folded (module doc)."""
        M, C, k = self.n_members, self.C, self.k
        W = M * C
        tap_w, tap_b, cur, mix, fold = [], [], [], [], []
        self.stage_in: list[tuple[torch.Tensor, torch.Tensor]] = []
        self.stage_out: list[tuple[torch.Tensor, torch.Tensor]] = []
        for s in range(len(self.stage_sizes)):
            stages = [m.stages[s] for m in members]
            self.stage_in.append(
                (
                    _block_diagonal([st.inp.weight.detach()[:, :, 0].T for st in stages])
                    if s
                    else torch.cat([st.inp.weight.detach()[:, :, 0].T for st in stages], 1),
                    torch.cat([st.inp.bias.detach() for st in stages]),
                )
            )
            total = torch.zeros(W)  # the sum of the mix biases before the layer (its fold)
            for i in range(self.stage_sizes[s]):
                layers = [st.layers[i] for st in stages]
                weights = [layer.conv.weight.detach() for layer in layers]  # [C, C, k] each
                # tap j (frame t - (k-1-j) d): rows j * W + m * C of member m
                rows = torch.zeros(k - 1, W, W)
                for m, w in enumerate(weights):
                    for j in range(k - 1):
                        rows[j, m * C : (m + 1) * C, m * C : (m + 1) * C] = w[:, :, j].T
                whole = _block_diagonal([w.sum(2).T for w in weights])
                bias = torch.cat([layer.conv.bias.detach() for layer in layers]) + total @ whole
                current = _block_diagonal([w[:, :, -1].T for w in weights])
                if self.layers[len(fold)][2] > 0:  # the newest tap unfolded (keep multiplies)
                    bias = bias - total @ current
                tap_w.append(rows.reshape((k - 1) * W, W))
                tap_b.append(bias)
                cur.append(current)
                mix.append(
                    _block_diagonal([layer.mix.weight.detach()[:, :, 0].T for layer in layers])
                )
                fold.append(total.clone())
                total = total + torch.cat([layer.mix.bias.detach() for layer in layers])
            weight = _block_diagonal([st.out.weight.detach()[:, :, 0].T for st in stages])
            bias = torch.cat([st.out.bias.detach() for st in stages])
            self.stage_out.append((weight, bias + total @ weight))
        self.register_buffer("tap_weight", torch.stack(tap_w))  # [L, (k-1) W, W]
        self.register_buffer("tap_bias", torch.stack(tap_b).unsqueeze(1))  # [L, 1, W]
        self.cur, self.mix = cur, mix
        # each layer's folded zero (the ring's padding) and the fold of the layers with a future
        self.register_buffer("padding", -torch.stack(fold), persistent=False)  # [L, W]
        # (None where nothing is folded: a stage's first layer)
        self.future_fold = [fold[i][None] if fold[i].any() else None for i in self.with_future]

    def forward(self, x: torch.Tensor, past: torch.Tensor, *rest: torch.Tensor):
        taps = self.tap_sums(past).reshape(len(self.layers), -1).split(1)  # [1, W] each
        res = rest[0].split(1) if rest else ()
        keep = rest[1].split(1) if len(rest) > 1 else None
        log_probs, classes, inputs = self.from_taps(x, taps, res, keep)
        frames = (-1, self.frame_step, *classes.shape[1:])  # the block's frames share them
        block = log_probs.unsqueeze(1).expand(-1, self.frame_step, -1)
        return block, classes.unsqueeze(1).expand(frames), torch.cat(inputs)

    def tap_sums(self, past: torch.Tensor) -> torch.Tensor:
        """Every layer's past conv taps ``[L, 1, (k-1) M C]`` -> their contribution (bias
        included) ``[L, 1, M C]``: the part of a step that needs no frame of its block."""
        return torch.baddbmm(self.tap_bias, past, self.tap_weight)

    def from_taps(
        self,
        x: torch.Tensor,
        taps: Sequence[torch.Tensor],
        res: Sequence[torch.Tensor] = (),
        keep: Sequence[torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
        """The step from the block and every layer's row of :meth:`tap_sums` (``[1, M C]``
        each; ``forward`` less the tap sums): the model frame's log-probabilities ``[1, C]``
        and classes ``[1]`` (``[1, V]``: one per block), which every frame of the block
        shares (``forward`` repeats them), and every layer's input (``[1, M C]`` each, not
        concatenated). ``res``: the residual taps of the layers with a future, one row each;
        ``keep``: their masks (``[1, 1]`` each), or None while the trial runs (all 1: no
        mask, the same outputs)."""
        M, K = self.n_members, self.n_classes
        rows = self.inputs(x.mean(dim=1))  # [1, F']
        new: list[torch.Tensor] = []
        logits = rows
        i = r = 0
        for s, size in enumerate(self.stage_sizes):
            w_in, b_in = self.stage_in[s]
            if s == 0:
                h = torch.addmm(b_in, rows, w_in)
            elif M == 1 and len(self.blocks) == 1:  # no reshape for one member, one block
                h = torch.addmm(b_in, F.softmax(logits, dim=1), w_in)
            else:  # each member's softmax of each of its blocks
                p = block_softmax(logits.reshape(M, K), self.blocks, 1).reshape(1, M * K)
                h = torch.addmm(b_in, p, w_in)
            for _ in range(size):
                new.append(h)
                if self.layers[i][2] > 0:  # residual from the ring, newest tap masked
                    folded = self.future_fold[r]
                    newest = h if folded is None else h + folded
                    if keep is not None:
                        newest = newest * keep[r]
                    z = torch.addmm(taps[i], newest, self.cur[i]).relu()
                    h = torch.addmm(res[r], z, self.mix[i])
                    r += 1
                else:
                    z = torch.addmm(taps[i], h, self.cur[i]).relu()
                    h = torch.addmm(h, z, self.mix[i])
                i += 1
            w_out, b_out = self.stage_out[s]
            logits = torch.addmm(b_out, h, w_out)  # [1, M K]
        if M == 1 and len(self.blocks) == 1:
            log_probs = F.log_softmax(logits, dim=1)
        elif len(self.blocks) == 1:
            log_probs = F.log_softmax(logits.reshape(M, K), dim=1)
        else:
            log_probs = torch.cat(
                [F.log_softmax(b, dim=1) for b in logits.reshape(M, K).split(self.blocks, 1)], 1
            )
        if M > 1:
            log_probs = torch.logsumexp(log_probs, dim=0, keepdim=True) - float(np.log(M))
        if len(self.blocks) == 1:
            return log_probs, log_probs.argmax(-1), new
        classes = torch.stack([b.argmax(-1) for b in log_probs.split(self.blocks, -1)], dim=-1)
        return log_probs, classes, new

    def example_inputs(self, in_dim: int, seed: int = 0) -> list[np.ndarray]:
        """One call's inputs: a random block at the trial's start (``n`` = 0), the padding."""
        x = np.random.default_rng(seed).standard_normal((1, self.frame_step, in_dim))
        ring = BlockRing(self, in_dim)
        ring.x[...] = x
        ring.gather(0, NOT_ENDED)
        return [a.copy() for a in ring.feeds]


class BlockRing:
    """The numpy side of a :class:`BoundedFutureStep` stream: the flat ring of every layer's
    past inputs and the fixed buffers the graph reads (``x``, filled by the caller, and the
    gathered taps: :attr:`feeds`). Per step: :meth:`gather` (block ``n``; ``end``: the trial's
    block count, :data:`NOT_ENDED` while it runs), the graph, :meth:`write` its ``inputs``."""

    def __init__(self, step: BoundedFutureStep, in_dim: int) -> None:
        k, W = step.k, step.n_members * step.C
        d, span, f, D = (np.asarray(c, dtype=np.int64) for c in zip(*step.layers, strict=True))
        self.base = np.concatenate([[0], np.cumsum(span)[:-1]]).astype(np.int64)
        self.span, self.offsets = span, D
        self.max_offset = int(D.max())
        self.padding = step.padding.numpy()
        self.ring = np.repeat(self.padding, span, axis=0)  # [sum of spans, W]
        self._fill = self.ring.copy()
        # the taps, in the order of the gathered rows: every layer's k-1 conv taps (frames
        # t - (k-1-j) d), then the residual taps (frame t - f) of the layers with a future
        j = np.arange(k - 1)
        futures = np.asarray(step.with_future, dtype=np.int64)
        back = np.concatenate(
            [(D[:, None] + (k - 1 - j)[None] * d[:, None]).ravel(), D[futures] + f[futures]]
        )
        layer = np.concatenate([np.repeat(np.arange(len(D)), k - 1), futures])
        self._back, self._len, self._base = back, span[layer], self.base[layer]
        self._future_offsets = D[futures]
        self._read = np.zeros(len(back), dtype=np.int64)
        self._slots = np.zeros(len(D), dtype=np.int64)
        self.x = np.zeros((1, step.frame_step, in_dim), dtype=np.float32)
        self.gathered = np.zeros((len(back), W), dtype=np.float32)
        n_conv = len(D) * (k - 1)
        self.past = self.gathered[:n_conv].reshape(len(D), 1, (k - 1) * W)
        self.keep = np.ones((len(futures), 1), dtype=np.float32)
        self.feeds: tuple[np.ndarray, ...] = (self.x, self.past)
        if len(futures):
            self.feeds += (self.gathered[n_conv:], self.keep)

    def reset(self) -> None:
        np.copyto(self.ring, self._fill)

    def gather(self, n: int, end: int) -> None:
        np.subtract(n, self._back, out=self._read)
        np.remainder(self._read, self._len, out=self._read)
        self._read += self._base
        # mode="clip": in range by construction ("raise" buffers ``out``)
        np.take(self.ring, self._read, axis=0, out=self.gathered, mode="clip")
        if n >= end:  # the end flush: newest inputs past the end enter as zeros
            np.less(n - self._future_offsets, end, out=self.keep[:, 0], casting="unsafe")
        elif self.keep.size and not self.keep[0, 0]:
            self.keep[...] = 1.0

    def write(self, n: int, end: int, inputs: np.ndarray) -> None:
        """Write the step's ``inputs`` ``[L, W]`` (frame ``n - D_l`` of layer ``l``), frames
        outside the trial as padding."""
        np.subtract(n, self.offsets, out=self._slots)
        if n < self.max_offset or n >= end:
            outside = (self._slots < 0) | (self._slots >= end)
            inputs = np.where(outside[:, None], self.padding, inputs)
        np.remainder(self._slots, self.span, out=self._slots)
        self._slots += self.base
        self.ring[self._slots] = inputs


def stream_trial(
    step: BoundedFutureStep, features: np.ndarray | torch.Tensor, run: Callable | None = None
) -> torch.Tensor:
    """Log-probabilities ``[T, C]`` of a trial ``[T, F]`` streamed block by block through
    ``step`` (or ``run(*inputs)``, one of its exports, torch tensors in), then ``delay`` blocks
    more to flush the tail: what the whole-trial forward gives."""
    x = torch.as_tensor(np.asarray(features, dtype=np.float32))
    length, fs = x.shape[0], step.frame_step
    extra = -length % fs
    if extra:  # the last block padded with its last frame, as the whole-trial forward
        x = torch.cat([x, x[-1:].expand(extra, -1)])
    blocks = x.reshape(-1, fs, x.shape[1]).numpy()
    ring = BlockRing(step, x.shape[1])
    call = run or step
    out = []
    with torch.inference_mode():
        for n in range(len(blocks) + step.delay):
            end = NOT_ENDED if n < len(blocks) else len(blocks)
            ring.x[0] = blocks[min(n, len(blocks) - 1)]  # the flush blocks are not read
            ring.gather(n, end)
            log_probs, _, inputs = call(*(torch.from_numpy(a.copy()) for a in ring.feeds))
            ring.write(n, end, np.asarray(inputs))
            if n >= step.delay:
                out.append(torch.as_tensor(np.asarray(log_probs))[0])
    return torch.cat(out)[:length]


class TapSums(nn.Module):
    """:meth:`BoundedFutureStep.tap_sums` as a graph: ``past`` -> ``tap_sums``."""

    input_names, output_names = ("past",), ("tap_sums",)

    def __init__(self, step: BoundedFutureStep) -> None:
        super().__init__()
        self.step = step

    def forward(self, past: torch.Tensor) -> tuple[torch.Tensor]:
        return (self.step.tap_sums(past),)  # a tuple, as every graph's outputs


class StepFromTaps(nn.Module):
    """:meth:`BoundedFutureStep.from_taps` as a graph over one row per tensor: ``x``, every
    layer's tap sums (``tap_0`` ..), the residual taps of the layers with a future (``res_0``
    ..) and, ``masked``, their masks (``keep_0`` ..); out the log-probabilities, the classes
    and every layer's input (``inputs_0`` ..). ``masked=False``: without the masks (while the
    trial runs, where they are all 1: fewer nodes, the same outputs). The log-probabilities
    and classes are the model frame's (:meth:`BoundedFutureStep.from_taps`), not repeated over
    the block's frames.

    Why one tensor a row: :class:`BlockRunner` binds each to its row of one buffer (the tap
    sums ``[L, 1, M C]``, the gathered residual taps, the ring's next write ``[L, M C]``), so
    the graph needs no ``Split`` of its inputs nor ``Concat`` of its outputs: at 40 layers
    those two nodes of 40 tensors took about a quarter of ONNX Runtime's step
    (docs/PERFORMANCE.md)."""

    def __init__(self, step: BoundedFutureStep, masked: bool = True) -> None:
        super().__init__()
        self.step = step
        L, R = len(step.layers), len(step.with_future)
        self.n_taps, self.n_res = L, R
        self.masked = masked and R > 0
        self.input_names = (
            "x",
            *(f"tap_{i}" for i in range(L)),
            *(f"res_{r}" for r in range(R)),
            *(f"keep_{r}" for r in range(R if self.masked else 0)),
        )
        self.output_names = ("log_probs", "classes", *(f"inputs_{i}" for i in range(L)))

    def forward(self, x: torch.Tensor, *rows: torch.Tensor):
        L, R = self.n_taps, self.n_res
        keep = rows[L + R :] if self.masked else None
        log_probs, classes, inputs = self.step.from_taps(x, rows[:L], rows[L : L + R], keep)
        return log_probs, classes, *inputs


class BlockRunner:
    """A :class:`BoundedFutureStep` over fixed buffers, for the streaming pipeline: the caller
    fills :attr:`x` (``[1, frame_step, F]``, normalized) with a block and calls the runner,
    which returns the classes ``[frame_step]`` of the block ``delay`` blocks earlier (None while
    fewer than ``delay + 1`` blocks came in; a read-only view of the runner's buffer, which the
    next call overwrites); :meth:`finish` ends the trial and returns the classes of the blocks
    still owed. The graphs read the :class:`BlockRing`'s buffers in place
    and write into the runner's (:func:`~surgact.runtime.backends.bind`: every backend, ONNX
    through I/O binding): each row of a stacked buffer is its own graph input or output
    (:class:`StepFromTaps`).

    The work of a step that needs none of the block's frames (writing the last step's inputs
    into the ring, gathering the next step's taps, and their contribution,
    :meth:`BoundedFutureStep.tap_sums`: a graph of its own) is :meth:`prepare`, which the
    pipeline calls on a push that completes no block, so the push that does runs the rest of
    the step only (:meth:`BoundedFutureStep.from_taps`, the same arithmetic: the same outputs);
    a call finds it done, or does it first. While the trial runs that rest has no end mask
    (``keep`` is all 1 then); the end flush's steps run it with the mask."""

    def __init__(self, step: BoundedFutureStep, backend: str, in_dim: int) -> None:
        self.step = step
        self.ring = ring = BlockRing(step, in_dim)
        self.x = ring.x
        L, R = len(step.layers), len(step.with_future)
        self.tap_sums = np.zeros(tuple(step.tap_bias.shape), np.float32)  # [L, 1, M C]
        self._sum = bind(TapSums(step), backend, (ring.past,), outputs=(self.tap_sums,))
        res = ring.gathered[len(ring.gathered) - R :]  # the residual taps, gathered last
        rows = (
            self.x,
            *(self.tap_sums[i] for i in range(L)),
            *(res[r : r + 1] for r in range(R)),
        )
        keep = tuple(ring.keep[r : r + 1] for r in range(R))
        self.inputs = np.zeros((L, step.n_members * step.C), np.float32)  # the ring's next write
        graph = StepFromTaps(step, masked=False)
        with torch.inference_mode():  # the shapes of the block's outputs
            log_probs, classes = graph(*(torch.from_numpy(a) for a in rows))[:2]
        outputs = (
            np.zeros(tuple(log_probs.shape), np.float32),
            np.zeros(tuple(classes.shape), np.int64),
            *(self.inputs[i : i + 1] for i in range(L)),
        )
        # the block's classes ``[frame_step(, V)]``: the model frame's, repeated (a view)
        self._classes = np.broadcast_to(outputs[1], (step.frame_step, *outputs[1].shape[1:]))
        self._run = self._flush = bind(graph, backend, rows, outputs=outputs)
        if R:  # the end flush: the mask (``keep``) of the newest inputs
            self._flush = bind(StepFromTaps(step), backend, rows + keep, outputs=outputs)
        self.reset()

    def reset(self) -> None:
        self.ring.reset()
        self.blocks = 0
        self.end = NOT_ENDED
        self._pending: tuple[int, int] | None = None  # a step whose inputs are unwritten
        self._gathered: tuple[int, int] | None = None  # the (n, end) the taps are gathered for

    def prepare(self, n: int | None = None) -> None:
        """Write the last step's inputs into the ring and gather the taps of step ``n`` (by
        default the next block's); nothing when that is done."""
        if self._pending is not None:
            self.ring.write(*self._pending, self.inputs)
            self._pending = None
        key = (self.blocks if n is None else n, self.end)
        if self._gathered != key:
            self.ring.gather(*key)
            self._sum()  # into self.tap_sums
            self._gathered = key

    def _step(self, n: int) -> np.ndarray:
        self.prepare(n)
        run = self._run if n < self.end else self._flush  # keep is all 1 before the end
        run()  # the classes go to self._classes' buffer, the inputs to self.inputs
        self._pending, self._gathered = (n, self.end), None
        return self._classes

    def __call__(self) -> np.ndarray | None:
        classes = self._step(self.blocks)
        self.blocks += 1
        return classes if self.blocks > self.step.delay else None

    def finish(self) -> list[np.ndarray]:
        """The classes of the last ``delay`` blocks (fewer when fewer came in) of a trial that
        ended after :attr:`blocks` blocks: ``delay`` more steps with the end set, whose
        blocks are not read."""
        self.end = ended = self.blocks
        out = []
        for n in range(ended, ended + self.step.delay):
            classes = self._step(n).copy()
            if n >= self.step.delay:  # a trial shorter than the delay owes fewer blocks
                out.append(classes)
        return out


def checkpoint_future(path: str | Path) -> int | None:
    """``model.net.future`` of a ``model=recognition_offline`` checkpoint (None: the whole trial,
    or another model)."""
    net = read_checkpoint(path)["hyper_parameters"].get("net") or {}
    if not str(net.get("_target_", "")).startswith("surgact.models.recognition_offline."):
        return None
    return None if net.get("future") is None else int(net["future"])
