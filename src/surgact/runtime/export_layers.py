"""Export-only forms of the transformer layers: the same weights and arithmetic as
``nn.TransformerEncoderLayer`` / ``nn.TransformerDecoderLayer`` (post-norm, ReLU, no masks, as
surgact builds them), written so that the ONNX graph stays small.

Why: at batch 1 most of a window's ONNX Runtime time is per-node cost, not arithmetic.
``nn.MultiheadAttention`` traces into a sequence-first layout (a transpose in and out of every
attention) with per-head reshapes and squeezes the optimizer cannot remove, and every linear
layer on ``[B, T, E]`` becomes Reshape-Gemm-Reshape. Here the stacks work on token rows
``[B*T, E]`` (each linear layer is one Gemm) and split the heads with one Reshape, Transpose and
Split; at batch 1 (the streaming path) the projections are computed transposed instead, which
lands the heads in place with no Transpose until they are merged. The decoder form also skips
work nobody reads: the prediction heads use the last ``pred`` tokens only, so the last decoder
layer computes those (attending over all tokens).

:func:`compact` returns a copy of a graph with every such stack replaced; a layer configured
otherwise (pre-norm, another activation) is left as it is. ``tests/unit/test_export.py`` checks the
exported outputs against the eager model.
"""

from __future__ import annotations

import copy
import math

import torch
import torch.nn.functional as F
from torch import nn


class _Attention(nn.Module):
    """Multi-head attention with ``nn.MultiheadAttention``'s parameters, on token rows: inputs
    and output are ``[B * T, E]`` (2-D, so every projection is one plain ``Gemm``).

    ``single`` (batch 1 only): the projections compute ``W @ rows^T``, whose rows are already
    head-major (``[heads, E/heads, T]`` after a free reshape); the score and value products
    read them transposed and leave the heads merged as ``[E, T]`` columns, which the output
    projection reads transposed: no Transpose node at all.
    """

    def __init__(self, mha: nn.MultiheadAttention, single: bool = False) -> None:
        super().__init__()
        self.single = single
        self.heads = mha.num_heads
        self.dim = mha.embed_dim
        self.scale = 1.0 / math.sqrt(self.dim // self.heads)
        self.in_weight, self.in_bias = mha.in_proj_weight, mha.in_proj_bias
        self.out = mha.out_proj

    def _heads(self, rows: torch.Tensor, batch: int, n: int) -> list[torch.Tensor]:
        """``[B*T, n*E]`` -> ``n`` tensors ``[B, heads, T, E/heads]`` (one Reshape, one
        Transpose and one Split in the graph)."""
        shape = (batch, rows.shape[0] // batch, n * self.heads, self.dim // self.heads)
        heads = rows.reshape(shape).transpose(1, 2)
        return list(heads.split(self.heads, dim=1)) if n > 1 else [heads]

    def columns(self, rows: torch.Tensor, part: slice, n: int) -> list[torch.Tensor]:
        """Rows ``[T, E]`` -> ``n`` tensors ``[heads, E/heads, T]`` (a Gemm, a Split)."""
        weight, bias = self.in_weight[part], self.in_bias[part]
        columns = torch.addmm(bias.unsqueeze(1), weight, rows.t())  # [n*E, T]
        heads = columns.reshape(n * self.heads, self.dim // self.heads, rows.shape[0])
        return list(heads.split(self.heads, dim=0)) if n > 1 else [heads]

    def attend(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Batch-1 attention of head-major columns ``[heads, E/heads, T|S]`` -> rows ``[T, E]``."""
        weights = torch.softmax((q.transpose(1, 2) * self.scale) @ k, dim=-1)  # [heads, T, S]
        merged = (v @ weights.transpose(1, 2)).reshape(self.dim, q.shape[2])  # [E, T]
        return torch.addmm(self.out.bias, merged.t(), self.out.weight.t())

    def _single(self, query: torch.Tensor, source: torch.Tensor) -> torch.Tensor:
        e = self.dim
        if query is source:
            q, k, v = self.columns(query, slice(None), 3)
        else:
            (q,) = self.columns(query, slice(0, e), 1)
            k, v = self.columns(source, slice(e, None), 2)
        return self.attend(q, k, v)

    def forward(self, query: torch.Tensor, source: torch.Tensor, batch: int) -> torch.Tensor:
        if self.single:
            if batch != 1:
                raise ValueError("single-sequence attention got a batch of several")
            return self._single(query, source)
        e = self.dim
        if query is source:
            q, k, v = self._heads(F.linear(query, self.in_weight, self.in_bias), batch, 3)
        else:
            (q,) = self._heads(F.linear(query, self.in_weight[:e], self.in_bias[:e]), batch, 1)
            k, v = self._heads(F.linear(source, self.in_weight[e:], self.in_bias[e:]), batch, 2)
        weights = torch.softmax((q * self.scale) @ k.transpose(-1, -2), dim=-1)
        return self.out((weights @ v).transpose(1, 2).reshape(query.shape[0], e))


def supported_layer(layer: nn.Module) -> bool:
    attn = layer.self_attn
    return (
        not layer.norm_first
        and layer.activation is F.relu
        and attn.batch_first
        and attn._qkv_same_embed_dim
        and attn.in_proj_bias is not None
    )


class EncoderLayerForm(nn.Module):
    def __init__(self, layer: nn.TransformerEncoderLayer, single: bool) -> None:
        super().__init__()
        self.attn = _Attention(layer.self_attn, single)
        self.norm1, self.norm2 = layer.norm1, layer.norm2
        self.linear1, self.linear2 = layer.linear1, layer.linear2

    def forward(self, rows: torch.Tensor, batch: int) -> torch.Tensor:
        rows = self.norm1(rows + self.attn(rows, rows, batch))
        return self.norm2(rows + self.linear2(F.relu(self.linear1(rows))))


class DecoderLayerForm(nn.Module):
    def __init__(self, layer: nn.TransformerDecoderLayer, single: bool) -> None:
        super().__init__()
        self.self_attn = _Attention(layer.self_attn, single)
        self.cross_attn = _Attention(layer.multihead_attn, single)
        self.norm1, self.norm2, self.norm3 = layer.norm1, layer.norm2, layer.norm3
        self.linear1, self.linear2 = layer.linear1, layer.linear2

    def forward(
        self, rows: torch.Tensor, memory: torch.Tensor, batch: int, keep: int = 0
    ) -> torch.Tensor:
        """Token rows ``[B*T, E]`` -> ``[B*T, E]``; ``keep`` > 0: rows of the last ``keep``
        tokens of each sequence only (``[B*keep, E]``; they attend to all)."""
        query = rows
        if keep:
            e = rows.shape[1]
            query = rows.reshape(batch, -1, e)[:, -keep:].reshape(batch * keep, e)
        h = self.norm1(query + self.self_attn(query, rows, batch))  # query is rows: one qkv
        h = self.norm2(h + self.cross_attn(h, memory, batch))
        return self.norm3(h + self.linear2(F.relu(self.linear1(h))))

    def single(
        self, rows: torch.Tensor, memory_k: torch.Tensor, memory_v: torch.Tensor, keep: int = 0
    ) -> torch.Tensor:
        """Batch-1 form on rows ``[T, E]``, given the memory's keys and values (head-major
        columns, computed once for all layers); ``keep`` > 0: the last ``keep`` rows only."""
        q, k, v = self.self_attn.columns(rows, slice(None), 3)
        query = rows
        if keep:  # all rows' keys and values, the kept rows' queries
            query, q = rows[-keep:], q[:, :, -keep:]
        h = self.norm1(query + self.self_attn.attend(q, k, v))
        (q,) = self.cross_attn.columns(h, slice(0, self.cross_attn.dim), 1)
        h = self.norm2(h + self.cross_attn.attend(q, memory_k, memory_v))
        return self.norm3(h + self.linear2(F.relu(self.linear1(h))))


class CompactEncoder(nn.Module):
    """Drop-in for ``nn.TransformerEncoder`` (called as ``encoder(x)``)."""

    def __init__(self, encoder: nn.TransformerEncoder, single: bool = False) -> None:
        super().__init__()
        self.layers = nn.ModuleList(EncoderLayerForm(layer, single) for layer in encoder.layers)
        self.norm = encoder.norm

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, t, e = x.shape
        rows = x.reshape(b * t, e)
        for layer in self.layers:
            rows = layer(rows, b)
        rows = rows if self.norm is None else self.norm(rows)
        return rows.reshape(b, t, e)


class CompactDecoder(nn.Module):
    """Drop-in for ``nn.TransformerDecoder`` (``decoder(x, memory)``); with ``keep`` > 0 the
    output holds the last ``keep`` tokens only."""

    def __init__(self, decoder: nn.TransformerDecoder, keep: int = 0, single: bool = False) -> None:
        super().__init__()
        self.layers = nn.ModuleList(DecoderLayerForm(layer, single) for layer in decoder.layers)
        self.norm = decoder.norm
        self.keep = int(keep)

    def forward(self, x: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        b, _, e = x.shape
        rows, memory_rows = x.reshape(-1, e), memory.reshape(-1, e)
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            rows = layer(rows, memory_rows, b, self.keep if i == last else 0)
        rows = rows if self.norm is None else self.norm(rows)
        return rows.reshape(b, -1, e)


def compact(graph: nn.Module, single: bool = False) -> nn.Module:
    """A copy of ``graph`` (eval mode) with its transformer stacks in export form.

    A decoder whose owner has a ``pred`` attribute (the prediction network, whose heads read
    its last ``pred`` tokens) computes only those in its last layer. ``single``: the batch-1
    attention form (the copy then accepts batch 1 only).
    """
    graph = copy.deepcopy(graph).eval()
    for owner in list(graph.modules()):
        for name, child in list(owner.named_children()):
            stack = isinstance(child, (nn.TransformerEncoder, nn.TransformerDecoder))
            if not stack or not all(map(supported_layer, child.layers)):
                continue
            if isinstance(child, nn.TransformerEncoder):
                setattr(owner, name, CompactEncoder(child, single))
            else:
                keep = getattr(owner, "pred", 0)
                setattr(owner, name, CompactDecoder(child, keep, single))
    return graph.eval()
