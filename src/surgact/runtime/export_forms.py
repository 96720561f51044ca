"""Batch-1 export forms of the inference graphs: the streaming path's ONNX models.

At batch 1 every ONNX Runtime node is small, so how many there are matters beside the
arithmetic (each costs ~0.3-0.5 us of dispatch, docs/PERFORMANCE.md). These forms compute what
:class:`~surgact.runtime.graphs.RecognitionGraph` and
:class:`~surgact.runtime.graphs.PredictionGraph` compute in fewer nodes. They work on token rows
``[T, E]`` from input to output (no batch axis to add and drop around every linear layer) with
the batch-1 layer forms of :mod:`surgact.runtime.export_layers`, and fold into the weights
what can be computed once:

- the sinusoidal positions of the observed tokens go into the biases of the input and raw
  projections, which become one Gemm together with the state projection's feature part;
- the state projection's gesture part is a table lookup (embedding table @ its weights);
- the decoder layers' cross-attention keys and values of the memory are one Gemm;
- both heads are one Gemm, the target de-normalization is folded into the trajectory head,
  and the persistence skip is a lookup of the head's bias by the last observed gesture.
- the online error detector's one-hot gesture input and input bias are one table lookup, and its
  GRU runs sequence-first (:class:`ErrorForm`).

:func:`export_form` returns a copy of a graph with every supported graph replaced (others keep
the layer forms of :func:`~surgact.runtime.export_layers.compact`).
``tests/unit/test_export.py`` checks the forms against the eager graphs.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from surgact.runtime.export_layers import (
    DecoderLayerForm,
    EncoderLayerForm,
    compact,
    supported_layer,
)
from surgact.runtime.graphs import ErrorGraph, PredictionGraph, RecognitionGraph


def _frozen(t: torch.Tensor) -> torch.Tensor:
    return t.detach().clone().float()


def _one(batch: int) -> None:
    if batch != 1:
        raise ValueError(f"the batch-1 export form got a batch of {batch}")


def _conv2d(layers: nn.Sequential) -> nn.Sequential | None:
    """The TCN's Conv1d / ReLU / MaxPool1d stack as the same layers in 2-D on ``[B, C, 1, T]``
    (1 x k kernels), for ONNX Runtime's blocked-channel (NCHWc) convolutions, which it only
    uses for 2-D convolutions; None if the stack holds anything else."""
    converted: list[nn.Module] = []
    for m in layers:
        if isinstance(m, nn.Conv1d) and m.groups == 1 and m.padding_mode == "zeros":
            conv = nn.Conv2d(
                m.in_channels,
                m.out_channels,
                (1, m.kernel_size[0]),
                stride=(1, m.stride[0]),
                padding=(0, m.padding[0]),
                dilation=(1, m.dilation[0]),
                bias=m.bias is not None,
            )
            conv.weight = nn.Parameter(m.weight.detach().unsqueeze(2).clone())
            if m.bias is not None:
                conv.bias = nn.Parameter(m.bias.detach().clone())
            converted.append(conv)
        elif isinstance(m, nn.MaxPool1d) and m.dilation == 1 and not m.ceil_mode:
            pool = [v if isinstance(v, int) else v[0] for v in (m.kernel_size, m.stride, m.padding)]
            converted.append(nn.MaxPool2d((1, pool[0]), (1, pool[1]), (0, pool[2])))
        elif isinstance(m, nn.ReLU):
            converted.append(nn.ReLU())
        elif not isinstance(m, nn.Dropout):  # dropout: identity in eval mode
            return None
    return nn.Sequential(*converted)


class RecognitionForm(nn.Module):
    """Batch-1 form of a :class:`RecognitionGraph` (TCN, encoder rows, head; same I/O)."""

    input_names, output_names = RecognitionGraph.input_names, RecognitionGraph.output_names

    def __init__(self, graph: RecognitionGraph, conv2d: bool = True) -> None:
        super().__init__()
        net = graph.net
        self.window, self.window_scoring = graph.window, graph.window_scoring
        self.conv2d = conv2d  # False: the TCN as it is (to time what the 2-D kernels buy)
        self.tcn = _conv2d(net.tcn.layers) if conv2d else net.tcn.layers
        self.register_buffer("positions", _frozen(net.positions.table[: graph.window]))
        self.layers = nn.ModuleList(EncoderLayerForm(layer, True) for layer in net.encoder.layers)
        self.norm, self.head = net.encoder.norm, net.head

    @staticmethod
    def supports(graph: nn.Module) -> bool:
        """A frame-rate TCN (strides 1) of known layers, and supported encoder layers."""
        if not isinstance(graph, RecognitionGraph) or _conv2d(graph.net.tcn.layers) is None:
            return False
        steps = [m for m in graph.net.tcn.layers if isinstance(m, (nn.Conv1d, nn.MaxPool1d))]
        strides = [m.stride if isinstance(m.stride, int) else m.stride[0] for m in steps]
        return all(s == 1 for s in strides) and all(map(supported_layer, graph.net.encoder.layers))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        _one(x.shape[0])
        h = x.transpose(1, 2)  # [1, D, W]
        h = self.tcn(h.unsqueeze(2) if self.conv2d else h)  # [1, E, (1,) W]
        rows = h.reshape(h.shape[1], h.shape[-1]).t() + self.positions
        for layer in self.layers:
            rows = layer(rows, 1)
        rows = rows if self.norm is None else self.norm(rows)
        if self.window_scoring:  # one label per window, repeated on every frame
            logits = self.head(rows.amax(0, keepdim=True)).unsqueeze(1).expand(1, x.shape[1], -1)
        else:
            logits = torch.addmm(self.head.bias, rows, self.head.weight.t()).unsqueeze(0)
        return logits, logits.argmax(-1)


class PredictionForm(nn.Module):
    """Batch-1 form of a :class:`PredictionGraph` (same inputs, outputs and arithmetic)."""

    input_names, output_names = PredictionGraph.input_names, PredictionGraph.output_names

    def __init__(self, graph: PredictionGraph) -> None:
        super().__init__()
        net = graph.net
        self.obs, self.pred, self.offset = graph.obs, int(net.pred), graph.offset
        self.use_gestures = graph.use_gestures
        self.n_classes = graph.n_classes
        self.dim = e = int(net.input_proj.out_features)
        d = int(net.input_proj.in_features)
        layers = list(net.decoder.layers)
        self.heads = int(layers[0].multihead_attn.num_heads)
        table = net.positions.table
        pos_obs, pos_future = table[: self.obs], table[self.obs : self.obs + self.pred]
        state_w = net.state_proj.weight
        std, mean = graph.target_std, graph.target_mean
        traj = net.trajectory_head
        self.persist = net.persistence is not None
        with torch.no_grad():
            constants = {
                # input, raw and state (feature part) projections of the observed features
                "front_w": torch.cat([net.input_proj.weight, net.raw_proj.weight, state_w[:, :d]]),
                "front_b": torch.cat(
                    [
                        net.input_proj.bias + pos_obs,
                        net.raw_proj.bias + pos_obs,
                        torch.zeros(self.obs, e),
                    ],
                    dim=1,
                ),
                "future": net.queries + pos_future + net.state_proj.bias,
                "head_w": torch.cat([net.gesture_head.weight, traj.weight * std[:, None]]),
                "head_b": torch.cat([net.gesture_head.bias, traj.bias * std + mean]),
                "memory_w": torch.cat([la.multihead_attn.in_proj_weight[e:] for la in layers]),
                "memory_b": torch.cat([la.multihead_attn.in_proj_bias[e:] for la in layers]),
            }
            if self.persist:  # head bias + w * one_hot(gesture): one row per gesture
                skip = torch.eye(self.n_classes) * net.persistence
                constants["head_b"] = constants["head_b"] + F.pad(skip, (0, len(std)))
            if self.use_gestures:
                constants["emb"] = net.gesture_emb.weight
                constants["state_table"] = net.gesture_emb.weight @ state_w[:, d:].t()
        for name, value in constants.items():
            self.register_buffer(name, _frozen(value))
        self.encoder = nn.ModuleList(EncoderLayerForm(layer, True) for layer in net.encoder.layers)
        self.decoder = nn.ModuleList(DecoderLayerForm(layer, True) for layer in layers)
        self.encoder_norm, self.decoder_norm = net.encoder.norm, net.decoder.norm

    @staticmethod
    def supports(graph: nn.Module) -> bool:
        if not isinstance(graph, PredictionGraph):
            return False
        layers = [*graph.net.encoder.layers, *graph.net.decoder.layers]
        return all(map(supported_layer, layers))

    def _memory_heads(self, memory: torch.Tensor) -> list[torch.Tensor]:
        """Keys and values of the memory for every decoder layer: one Gemm, one Split."""
        columns = torch.addmm(self.memory_b.unsqueeze(1), self.memory_w, memory.t())
        heads = columns.reshape(2 * len(self.decoder) * self.heads, -1, memory.shape[0])
        return list(heads.split(self.heads, dim=0))

    def forward(
        self, x_obs: torch.Tensor, g_obs: torch.Tensor, pos_last: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        _one(x_obs.shape[0])
        rows = x_obs.reshape(self.obs, -1)
        front = torch.addmm(self.front_b, rows, self.front_w.t())
        source, observed, state = front.split(self.dim, dim=1)
        state, head_b = state[-1], self.head_b
        if self.use_gestures:
            gestures = g_obs.reshape(self.obs)
            last = gestures[-1]
            observed = observed + F.embedding(gestures, self.emb)
            state = state + self.state_table[last]
            head_b = head_b[last] if self.persist else head_b
        tokens = torch.cat([observed, self.future + state])
        for layer in self.encoder:
            source = layer(source, 1)
        memory = source if self.encoder_norm is None else self.encoder_norm(source)
        memory_heads = self._memory_heads(memory)
        last_layer = len(self.decoder) - 1
        for i, layer in enumerate(self.decoder):
            keys, values = memory_heads[2 * i], memory_heads[2 * i + 1]
            tokens = layer.single(tokens, keys, values, self.pred if i == last_layer else 0)
        h = tokens if self.decoder_norm is None else self.decoder_norm(tokens)
        out = torch.addmm(head_b, h, self.head_w.t()).unsqueeze(0)  # [1, pred, C + 6]
        logits, positions = out.split([self.n_classes, out.shape[2] - self.n_classes], dim=2)
        if self.offset:
            positions = positions + pos_last.unsqueeze(1)
        return logits, logits.argmax(-1), positions


class ErrorForm(nn.Module):
    """Batch-1 form of an :class:`~surgact.runtime.graphs.ErrorGraph` (the online error
    detector's step; same inputs, outputs and arithmetic) on frame rows ``[S, ...]``: the
    one-hot gesture input and the input layer's bias are one lookup of a table (its last row,
    which index -1 reads, for a gesture without a head), the GRU runs sequence-first (at batch
    1 a reshape, not a transpose), and the head's row of a frame without a head is head 0's,
    as the graph's clamped index picks it."""

    input_names, output_names = ("x", "gesture", "elapsed", "h"), ("prob", "next_h")

    def __init__(self, graph: nn.Module) -> None:
        super().__init__()
        net = graph.net
        linear, gru = net.inp[0], net.gru
        d, g = linear.in_features - net.n_gestures - 1, int(net.n_gestures)
        w, b = _frozen(linear.weight), _frozen(linear.bias)
        self.register_buffer("x_w", w[:, :d].t().contiguous())  # [D, H]
        table = torch.cat([w[:, d : d + g].t() + b, b[None]])  # [G + 1, H]: row G for none
        self.register_buffer("table", table.contiguous())
        self.register_buffer("elapsed_w", w[:, d + g].contiguous())  # [H]
        self.gru = nn.GRU(gru.input_size, gru.hidden_size, gru.num_layers, batch_first=False)
        self.gru.load_state_dict(gru.state_dict())
        self.gru.eval()
        self.register_buffer("head_w", _frozen(net.head.weight).t().contiguous())  # [H, G]
        self.register_buffer("head_b", _frozen(net.head.bias))

    @staticmethod
    def supports(graph: nn.Module) -> bool:
        """An ErrorGraph whose net is the online error network of known layers."""
        if not isinstance(graph, ErrorGraph):
            return False
        net = graph.net
        inp = list(getattr(net, "inp", []))
        return (
            len(inp) >= 2
            and isinstance(inp[0], nn.Linear)
            and isinstance(inp[1], nn.ReLU)
            and all(isinstance(m, nn.Dropout) for m in inp[2:])  # identity in eval mode
            and isinstance(getattr(net, "gru", None), nn.GRU)
            and net.gru.batch_first
            and not net.gru.bidirectional
            and net.gru.bias
            and isinstance(getattr(net, "head", None), nn.Linear)
        )

    def forward(
        self, x: torch.Tensor, gesture: torch.Tensor, elapsed: torch.Tensor, h: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        _one(x.shape[0])
        steps = x.shape[1]
        g = gesture.reshape(steps)
        z = torch.addmm(self.table[g], x.reshape(steps, -1), self.x_w)
        z = torch.relu(z + torch.log1p(elapsed.reshape(steps, 1)) * self.elapsed_w)
        out, next_h = self.gru(z.unsqueeze(1), h)  # [S, 1, H]
        logits = torch.addmm(self.head_b, out.reshape(steps, -1), self.head_w)  # [S, G]
        picked = logits.gather(1, g.clamp(min=0).unsqueeze(1))  # [S, 1]
        return torch.sigmoid(picked).reshape(1, steps), next_h


def _form(module: nn.Module, conv2d: bool) -> nn.Module | None:
    if RecognitionForm.supports(module):
        return RecognitionForm(module, conv2d).eval()
    if PredictionForm.supports(module):
        return PredictionForm(module).eval()
    if ErrorForm.supports(module):
        return ErrorForm(module).eval()
    return None


def export_form(graph: nn.Module, single: bool = False, conv2d: bool = True) -> nn.Module:
    """A copy of ``graph`` (eval mode) in export form: with ``single`` (batch 1 only), every
    supported inference graph in it (or ``graph`` itself) replaced by its batch-1 form; the
    transformer stacks left over in the layer forms of
    :func:`surgact.runtime.export_layers.compact`.
    ``conv2d=False`` keeps the recognition TCN's 1-D convolutions (for the benchmark ladder).
    """
    graph = copy.deepcopy(graph).eval()
    if single:
        whole = _form(graph, conv2d)
        if whole is not None:
            return whole
        for owner in list(graph.modules()):
            for name, child in list(owner.named_children()):
                form = _form(child, conv2d)
                if form is not None:
                    setattr(owner, name, form)
    return compact(graph, single=single)
