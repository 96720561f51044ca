"""Streaming form of a bounded-future offline recognizer (``model.net.future`` set).

:class:`BoundedFutureStep` runs the network once per frame block (``frame_step`` frames, one
model frame): it takes the block's frames and the state, and returns the log-probabilities of
the block ``delay`` model frames earlier (``delay`` = the network's model-frame budget) with the
next state. The state of a dilated layer is a ring of the last ``(kernel_size - 1) * dilation``
frames of its input; a layer with future ``f`` outputs the frame ``f`` behind its newest input,
so layer ``l``'s input at step ``n`` is its frame ``n - D_l`` (``D_l``: the futures of the layers
before it, over every stage). Frames before the trial's start or past its end (``end``, the
trial's model frames; a large number while it runs) enter each layer as zeros, which is the
whole-trial forward's zero padding: fed a trial's blocks in order (the last one padded with its
last frame), then ``delay`` more blocks, the step gives the whole-trial forward's output of every
block (``tests/unit/test_bounded_stream.py`` checks it, eager, ``torch.export`` and ONNX).

A seed ensemble's members each keep their own rings; the output is the log of their mean
probability, as :meth:`~surgact.models.recognition_offline.OfflineEnsemble.predict`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from surgact.errors import ConfigError
from surgact.experiment.checkpoints import read_checkpoint
from surgact.models.recognition_offline import OfflineEnsemble, OfflineRecognizer
from surgact.runtime.state import StateRunner

NOT_ENDED = 2**40  # ``end`` while the trial is still running


class _MemberStep(nn.Module):
    """One member's step: the block's model frame in, its stages' layers over their rings
    (``n``, ``end``: ``[1]``, broadcast over the channels)."""

    def __init__(self, member: OfflineRecognizer) -> None:
        super().__init__()
        if member.futures is None:
            raise ConfigError(
                "a whole-trial offline recognizer (model.net.future=null) cannot stream: "
                "train with a finite model.net.future"
            )
        self.member = member
        self.layers: list[tuple[int, int, int, int]] = []  # (stage, layer, span, future)
        self.offsets: list[int] = []  # D_l: the delay of each layer's input
        delay = 0
        for s, (stage, futures) in enumerate(zip(member.stages, member.futures, strict=True)):
            for i, (layer, f) in enumerate(zip(stage.layers, futures, strict=True)):
                span = (layer.conv.kernel_size[0] - 1) * layer.conv.dilation[0]
                self.layers.append((s, i, span, f))
                self.offsets.append(delay)
                delay += f
        self.delay = delay

    def initial_state(self) -> list[torch.Tensor]:
        channels = self.member.stages[0].layers[0].conv.in_channels
        return [torch.zeros(1, channels, span) for _, _, span, _ in self.layers]

    def forward(
        self, x: torch.Tensor, n: torch.Tensor, end: torch.Tensor, rings: list[torch.Tensor]
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """``x [1, frame_step, F]`` (block ``n``) -> logits ``[1, C]`` of block ``n - delay``."""
        member = self.member
        h = member.inputs(x.mean(dim=1, keepdim=True)).transpose(1, 2)  # [1, F', 1]
        new_rings: list[torch.Tensor] = []
        k = 0
        logits = h
        for s, stage in enumerate(member.stages):
            h = stage.inp(h if s == 0 else F.softmax(logits, dim=1))
            for layer in stage.layers:
                _, _, span, f = self.layers[k]
                t = n - self.offsets[k]  # the frame of h
                h = h * ((t >= 0) & (t < end)).to(h.dtype)  # the whole-trial zero padding
                window = torch.cat([rings[k], h], dim=2)  # frames t - span .. t
                new_rings.append(window[:, :, 1:])
                conv = F.conv1d(
                    window, layer.conv.weight, layer.conv.bias, dilation=layer.conv.dilation
                )
                h = window[:, :, span - f : span - f + 1] + layer.mix(F.relu(conv))
                k += 1
            logits = stage.out(h)
        return logits[:, :, 0], new_rings


class BoundedFutureStep(nn.Module):
    """``(x [1, frame_step, F], n [1], end [1], *rings) -> (log_probs [1, frame_step, C],
    classes [1, frame_step], *next_rings)``: block ``n`` in, block ``n - delay`` out (module
    doc). ``n`` and ``end`` are int64 ``[1]``: the block's index and the trial's block count
    (:data:`NOT_ENDED` while it runs)."""

    def __init__(self, net: OfflineEnsemble | OfflineRecognizer) -> None:
        super().__init__()
        members = list(net.members) if isinstance(net, OfflineEnsemble) else [net]
        self.steps = nn.ModuleList(_MemberStep(m.eval()) for m in members)
        self.frame_step = int(members[0].frame_step)
        self.delay = self.steps[0].delay  # model frames
        self.future_frames = self.delay * self.frame_step  # 30 Hz frames past the block's end
        self.sizes = [len(s.layers) for s in self.steps]
        self.state_names = [f"ring_{m}_{i}" for m, n in enumerate(self.sizes) for i in range(n)]
        self.input_names = ("x", "n", "end", *self.state_names)
        self.output_names = ("log_probs", "classes", *(f"next_{s}" for s in self.state_names))
        self.dynamic_axes: dict[str, dict[int, str]] = {}  # static: one block a call

    def initial_state(self) -> tuple[torch.Tensor, ...]:
        return tuple(r for s in self.steps for r in s.initial_state())

    def example_inputs(self, in_dim: int, seed: int = 0) -> list[np.ndarray]:
        """One call's inputs (a random block, ``n`` = 0, the trial running, the initial state)."""
        x = np.random.default_rng(seed).standard_normal((1, self.frame_step, in_dim))
        n, end = np.array([0], dtype=np.int64), np.array([NOT_ENDED], dtype=np.int64)
        return [x.astype(np.float32), n, end, *(r.numpy() for r in self.initial_state())]

    def forward(
        self, x: torch.Tensor, n: torch.Tensor, end: torch.Tensor, *rings: torch.Tensor
    ) -> tuple[torch.Tensor, ...]:
        log_probs, next_rings, start = [], [], 0
        for step, size in zip(self.steps, self.sizes, strict=True):
            logits, new = step(x, n, end, list(rings[start : start + size]))
            log_probs.append(F.log_softmax(logits, dim=-1))
            next_rings.extend(new)
            start += size
        mean = torch.logsumexp(torch.stack(log_probs), dim=0) - float(np.log(len(log_probs)))
        block = mean.unsqueeze(1).expand(-1, self.frame_step, -1)
        return (block, block.argmax(-1), *next_rings)


def stream_trial(step: nn.Module, features: np.ndarray | torch.Tensor, run=None) -> torch.Tensor:
    """Log-probabilities ``[T, C]`` of a trial ``[T, F]`` streamed block by block through
    ``step`` (a :class:`BoundedFutureStep`, or ``run(*inputs)`` of one of its exports), then
    ``delay`` blocks more to flush the tail: what the whole-trial forward gives."""
    x = torch.as_tensor(np.asarray(features, dtype=np.float32))
    length, fs = x.shape[0], step.frame_step
    extra = -length % fs
    if extra:  # the last block padded with its last frame, as the whole-trial forward
        x = torch.cat([x, x[-1:].expand(extra, -1)])
    blocks = x.reshape(-1, fs, x.shape[1])
    running, ended = torch.tensor([NOT_ENDED]), torch.tensor([len(blocks)])
    call = run or step
    state, out = step.initial_state(), []
    with torch.inference_mode():
        for n in range(len(blocks) + step.delay):
            block = blocks[min(n, len(blocks) - 1)][None]  # the flush blocks are masked out
            end = running if n < len(blocks) else ended
            log_probs, _, *state = call(block, torch.tensor([n]), end, *state)
            if n >= step.delay:
                out.append(log_probs[0])
    return torch.cat(out)[:length]


class BlockRunner:
    """A :class:`BoundedFutureStep` over fixed buffers, for the streaming pipeline: the caller
    fills :attr:`x` (``[1, frame_step, F]``, normalized) with a block and calls the runner,
    which returns the classes ``[frame_step]`` of the block ``delay`` blocks earlier (None while
    fewer than ``delay + 1`` blocks came in); :meth:`finish` ends the trial and returns the
    classes of the blocks still owed. The rings live in a
    :class:`~surgact.runtime.state.StateRunner` (every backend; ONNX through I/O binding)."""

    def __init__(self, step: BoundedFutureStep, backend: str, in_dim: int) -> None:
        self.step = step
        self.x = np.zeros((1, step.frame_step, in_dim), dtype=np.float32)
        self.n = np.zeros(1, dtype=np.int64)
        self.end = np.full(1, NOT_ENDED, dtype=np.int64)
        self.runner = StateRunner(step, backend, (self.x, self.n, self.end))
        self.reset()

    def reset(self) -> None:
        self.runner.reset()
        self.blocks = 0
        self.end[0] = NOT_ENDED

    def __call__(self) -> np.ndarray | None:
        self.n[0] = self.blocks
        classes = self.runner()[1]
        self.blocks += 1
        return classes[0] if self.blocks > self.step.delay else None

    def finish(self) -> list[np.ndarray]:
        """The classes of the last ``delay`` blocks (fewer when fewer came in) of a trial that
        ended after :attr:`blocks` blocks: ``delay`` more calls with the end set, whose inputs
        are masked out."""
        self.end[0] = ended = self.blocks
        out = []
        for n in range(ended, ended + self.step.delay):
            self.n[0] = n
            classes = self.runner()[1][0].copy()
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
