"""Ring-buffer form of the causal multi-stage TCN recognizer (``model=recognition_stream``).

The streaming contract's state of a causal convolution is the last ``(k - 1) * dilation``
frames of its input, so each step concatenates that state with the new frames and slices the
next state off: with dilations up to 512 that copies about 1 MB per call, whatever the window,
which dominates a one-frame step (``lookahead=0``). This form computes the same outputs with
the past kept in numpy ring buffers that are never copied:

- a layer whose every past tap lies before the current window (``dilation >= W``: all layers
  at ``W = 1``) is "far": its past taps for the window are gathered from its ring (one
  ``np.take`` for all far layers) and enter the graph as one input, ``[far, W, (k-1) C]``,
  whose contribution is one batched MatMul for all far layers; the graph returns the layers'
  new inputs, which are written into the rings (slot ``frame mod (k-1) d``);
- the "near" layers (``dilation < W``, only with the 1 s window) keep the contract's
  concatenated state (at most ``(k-1) * W`` frames);
- each frame works on rows ``[W, C]`` (every 1x1 convolution is one Gemm), and the residual
  layers' biases are folded forward (the rings hold the inputs minus the constant sum of the
  biases before them), so a far layer is two Gemms;
- a network with several output blocks (``model=context_stream``: one per COMPASS variable)
  feeds each later stage the softmax of each block, as
  :class:`~surgact.models.stream_network.StreamRecognizer` does, with the blocks padded to
  one width inside the graph (one Softmax for all; ``step`` returns the padded logits, from
  which the context graph takes every block's argmax at once).

:class:`RingRunner` runs it over fixed buffers like :class:`~surgact.runtime.state.StateRunner`
(which it extends: the near states ping-pong) and rebuilds the contract's state on demand
(``contract_state``: the tail window runs the contract's graph from it).
``tests/unit/test_stream_tcn.py`` checks it against the contract's graph.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from surgact.runtime.state import StateRunner

MAX_INDEX_TABLE = 4_000_000  # entries of the precomputed ring index tables
PAD_LOGIT = -1e30  # the logit of a padding column of the padded output blocks (probability 0)


def _stages(net: nn.Module) -> list[nn.Module] | None:
    stages = getattr(net, "stages", None)
    if stages is None or not hasattr(net, "inputs"):
        return None
    if getattr(net, "origin", None) is not None:  # relative_positions: its state is not a ring
        return None
    for stage in stages:
        if not all(hasattr(stage, a) for a in ("inp", "layers", "out")):
            return None  # e.g. a GRU stage
        for layer in stage.layers:
            conv = getattr(layer, "conv", None)
            if conv is None or not hasattr(layer, "mix") or conv.groups != 1:
                return None
    return list(stages)


class TCNRingForm(nn.Module):
    """``(x [1, W, F], past [far, W, (k-1) C], *near_state) -> (logits, classes, new_inputs
    [far * W, C], *next_near_state)`` of a causal multi-stage TCN recognizer (module doc)."""

    @staticmethod
    def supports(net: nn.Module) -> bool:
        """Whether ``net`` is a causal multi-stage TCN this form knows (else: the contract
        graph)."""
        stages = _stages(net)
        if not stages:
            return False
        convs = [layer.conv for s in stages for layer in s.layers]
        return len({(c.in_channels, c.out_channels, c.kernel_size[0]) for c in convs}) == 1

    def __init__(self, net: nn.Module, window: int) -> None:
        super().__init__()
        self.W = W = int(window)
        self.inputs = net.inputs
        blocks = [int(b) for b in getattr(net, "blocks", ())]
        self.blocks = blocks if len(blocks) > 1 else None  # several outputs: a softmax each
        self.width = max(blocks, default=0)  # of each block in the padded logits (_pad_blocks)
        self.lookahead = int(getattr(net, "lookahead", 0))
        stages = _stages(net)
        assert stages is not None
        conv0 = stages[0].layers[0].conv
        self.C, self.k = conv0.out_channels, conv0.kernel_size[0]
        self.plan: list[list[bool]] = []  # per stage, per layer: far?
        near, far_w, far_b, self.contexts, self.far_bias_sum = [], [], [], [], []
        self.stage_in, self.stage_out, self.cur, self.mix, self.near_layers = [], [], [], [], []
        for stage in stages:
            flags = [layer.conv.dilation[0] >= W for layer in stage.layers]
            if any(flags[i] and not flags[i + 1] for i in range(len(flags) - 1)):
                raise ValueError("far layers must come after the near ones (growing dilation)")
            self.plan.append(flags)
            self.stage_in.append(_linear(stage.inp))
            total = torch.zeros(self.C)  # the folded mix biases of the stage's far layers
            for layer, is_far in zip(stage.layers, flags, strict=True):
                if not is_far:
                    self.near_layers.append(layer)
                    near.append(layer.conv.context)
                    continue
                w = layer.conv.weight.detach()  # [C, C, k]; tap j sees frame t - (k-1-j) d
                far_w.append(w[:, :, :-1].permute(2, 1, 0).reshape(-1, self.C))  # [(k-1)C, C]
                far_b.append(layer.conv.bias.detach() + total @ w.sum(2).T)
                self.cur.append(w[:, :, -1].T.contiguous())
                self.mix.append(layer.mix.weight.detach()[:, :, 0].T.contiguous())
                self.contexts.append(layer.conv.context)
                self.far_bias_sum.append(total.clone())
                total = total + layer.mix.bias.detach()
            weight, bias = _linear(stage.out)
            self.stage_out.append((weight, bias + total @ weight))
        self.near_context = near
        self.n_far = len(far_w)
        self.register_buffer("far_weight", torch.stack(far_w) if far_w else torch.zeros(0))
        self.register_buffer(
            "far_bias", torch.stack(far_b).unsqueeze(1) if far_b else torch.zeros(0)
        )
        self.near_layers = nn.ModuleList(self.near_layers)
        refiner = getattr(net, "refiner", None)
        self.refine = None
        if refiner is not None and self.lookahead:
            convs = [m for m in refiner.net if isinstance(m, nn.Conv1d)]
            (w1, b1), (w2, b2) = _linear(convs[0]), _linear(convs[1])
            b1 = b1 + total.repeat(3) @ w1  # the refiner reads the last stage's true inputs
            self.refine = (w1, b1, w2, b2)
        if self.blocks is not None:
            self._pad_blocks()
        self.last_bias = total
        self.state_names = ["far_past", *(f"near{i}" for i in range(len(near)))]
        self.input_names = ("x", *self.state_names)
        self.output_names = (
            "logits",
            "classes",
            "far_inputs",
            *(f"next_near{i}" for i in range(len(near))),
        )
        self.window = W

    def initial_state(self) -> tuple[torch.Tensor, ...]:
        """The near layers' states (the far past is a gathered input, not a carried state)."""
        return tuple(torch.zeros(1, self.C, c) for c in self.near_context)

    def forward(self, x: torch.Tensor, past: torch.Tensor, *near: torch.Tensor):
        logits, new, next_near = self.step(x, past, *near)
        if self.blocks is not None:
            logits = logits.index_select(1, self.slots)
        logits = logits.unsqueeze(0)
        return (logits, logits.argmax(-1), new, *next_near)

    def step(
        self, x: torch.Tensor, past: torch.Tensor, *near: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
        """``(logits [W, C] (padded blocks: [W, V * width]), far_inputs, next_near)``."""
        h, logits, new, next_near = self.backbone(x, past, *near)
        return (logits if self.refine is None else self.refined(h)), new, next_near

    def backbone(
        self, x: torch.Tensor, past: torch.Tensor, *near: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, list[torch.Tensor]]:
        """The causal stages: ``(h [W, C]`` (the last stage's features, minus ``last_bias``),
        its logits, far_inputs, next_near)``; every frame's row depends on it and the past only."""
        rows = self.inputs(x)[0]  # [W, F']
        far_out: list[torch.Tensor] = []
        next_near: list[torch.Tensor] = []
        taps: Sequence[torch.Tensor] = ()
        if self.n_far:
            contrib = torch.baddbmm(self.far_bias, past, self.far_weight)  # [far, W, C]
            taps = contrib.reshape(-1, self.C).split(self.W)
        f = n = 0
        logits = h = rows
        for s, flags in enumerate(self.plan):
            w_in, b_in = self.stage_in[s]
            h = (rows if s == 0 else self._probabilities(logits)) @ w_in + b_in
            if not all(flags):
                hc = h.T.unsqueeze(0)
                for _ in range(flags.count(False)):
                    hc, state = self.near_layers[n].step(hc, near[n])
                    next_near.append(state)
                    n += 1
                h = hc[0].T
            for _ in range(flags.count(True)):
                far_out.append(h)
                z = torch.relu(h @ self.cur[f] + taps[f])
                h = h + z @ self.mix[f]
                f += 1
            logits = h @ self.stage_out[s][0] + self.stage_out[s][1]
        new = torch.cat(far_out, 0) if far_out else rows[:0, :0]
        return h, logits, new, next_near

    def refined(self, h: torch.Tensor) -> torch.Tensor:
        """The lookahead refiner's logits of one window of ``backbone`` features ``[L, C]``
        (any ``L`` up to the lookahead; padded blocks as :meth:`step`)."""
        assert self.refine is not None
        w1, b1, w2, b2 = self.refine
        length = h.shape[0]
        window = torch.cat(
            [h, h[-1:].expand(length, -1), h.mean(0, keepdim=True).expand(length, -1)], dim=1
        )
        return torch.relu(window @ w1 + b1) @ w2 + b2

    def _probabilities(self, logits: torch.Tensor) -> torch.Tensor:
        """A later stage's input: the softmax of each output block of rows ``[W, C]``."""
        if self.blocks is None:
            return F.softmax(logits, dim=1)
        padded = logits.reshape(logits.shape[0], len(self.blocks), self.width)
        return F.softmax(padded, dim=2).reshape(logits.shape)

    def _pad_blocks(self) -> None:
        """Lay several output blocks out at a common ``width`` (``[W, V, width]``): one Softmax
        (a later stage's input) or ArgMax (the states) for all blocks instead of one per block.
        A padding column's logit is ``PAD_LOGIT`` (its probability 0: the softmax and argmax of
        each block are unchanged) and feeds a later stage through zero weights."""
        slots = [j * self.width + c for j, k in enumerate(self.blocks) for c in range(k)]
        self.register_buffer("slots", torch.tensor(slots), persistent=False)
        size = len(self.blocks) * self.width

        def columns(weight: torch.Tensor, bias: torch.Tensor) -> tuple[torch.Tensor, ...]:
            w = weight.new_zeros(weight.shape[0], size)
            w[:, slots] = weight
            b = bias.new_full((size,), PAD_LOGIT)
            b[slots] = bias
            return w, b

        self.stage_out = [columns(*wb) for wb in self.stage_out]
        for s in range(1, len(self.stage_in)):  # later stages read the padded probabilities
            w, b = self.stage_in[s]
            rows = w.new_zeros(size, w.shape[1])
            rows[slots] = w
            self.stage_in[s] = (rows, b)
        if self.refine is not None:
            w1, b1, w2, b2 = self.refine
            self.refine = (w1, b1, *columns(w2, b2))


def _linear(conv: nn.Conv1d) -> tuple[torch.Tensor, torch.Tensor]:
    """A 1x1 convolution as ``(weight [in, out], bias [out])``: ``rows @ weight + bias``."""
    weight = conv.weight.detach()[:, :, 0].T.contiguous()
    bias = conv.bias.detach().clone() if conv.bias is not None else torch.zeros(weight.shape[1])
    return weight, bias


class RingRunner(StateRunner):
    """:class:`StateRunner` of a :class:`TCNRingForm` (or a fused pipeline around one, as its
    ``recognition``; ``far_past`` is the last input before the state): gathers the far past
    from the rings before each call and writes the layers' new inputs into them after."""

    def __init__(self, graph: nn.Module, backend: str, inputs: Sequence[np.ndarray]) -> None:
        self.form = form = getattr(graph, "recognition", graph)
        W, C, k = form.W, form.C, form.k
        lens = np.asarray(form.contexts, dtype=np.int64)
        base = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
        self.ring = np.zeros((int(lens.sum()), C), dtype=np.float32)
        self._fill = (
            np.concatenate(
                [
                    np.broadcast_to(b.numpy(), (int(c), C))
                    for b, c in zip(form.far_bias_sum, lens, strict=True)
                ]
            )
            * -1
        )
        self.past = np.zeros((form.n_far, W, (k - 1) * C), dtype=np.float32)
        dil = lens // (k - 1)
        offsets = (k - 1 - np.arange(k - 1))[None, :] * dil[:, None]  # [far, k-1]
        rel_read = np.arange(W)[None, :, None] - offsets[:, None, :]  # [far, W, k-1]
        period = int(np.lcm.reduce(lens)) if len(lens) else 1
        phases = period // int(np.gcd(period, W))
        if phases * rel_read.size > MAX_INDEX_TABLE:
            raise ValueError(f"ring index tables of {phases} phases are too large")
        t = (np.arange(phases) * W)[:, None, None, None]
        self._read = (base[:, None, None] + (t + rel_read) % lens[:, None, None]).reshape(
            phases, -1
        )
        t = t[..., 0]
        self._write = (base[:, None] + (t + np.arange(W)[None, :]) % lens[:, None]).reshape(
            phases, -1
        )
        self._phase = 0
        super().__init__(graph, backend, (*inputs, self.past))
        self.reset()

    def reset(self) -> None:
        super().reset()
        np.copyto(self.ring, self._fill)
        self._phase = 0
        self._gather()

    def _gather(self) -> None:
        flat = self.past.reshape(-1, self.form.C)
        # mode="clip": the indices are in range by construction, and "raise" buffers ``out``
        np.take(self.ring, self._read[self._phase], axis=0, out=flat, mode="clip")

    def __call__(self) -> tuple[np.ndarray, ...]:
        outputs = super().__call__()
        self.ring[self._write[self._phase]] = outputs[-1]
        self._phase = (self._phase + 1) % len(self._read)
        self._gather()
        return outputs[:-1]

    def contract_state(self) -> tuple[torch.Tensor, ...]:
        """The carried state in the contract's form (each causal convolution's last inputs)."""
        form, out = self.form, []
        near = iter(self.state)
        far = 0
        base = np.concatenate([[0], np.cumsum(form.contexts)]).astype(np.int64)
        t = self._phase * form.W
        for flags in form.plan:
            for is_far in flags:
                if not is_far:
                    out.append(torch.from_numpy(next(near).copy()))
                    continue
                c = form.contexts[far]
                slots = base[far] + (t - c + np.arange(c)) % c
                rows = self.ring[slots] + form.far_bias_sum[far].numpy()
                out.append(torch.from_numpy(np.ascontiguousarray(rows.T[None])))
                far += 1
        return tuple(out)
