"""Waypoint decoder: torch's post-norm TransformerDecoder, restructured so that a set of goals shares one
image.

Parameters have exactly the names and shapes of ``nn.TransformerDecoder(nn.TransformerDecoderLayer(...,
batch_first=True))`` (``layers.{i}.self_attn.in_proj_weight``, ``multihead_attn``, ``linear1``, ``norm1``
...), and the outputs are the same, so the released LiMo weights load unchanged. What differs is the data
layout: queries are (B, G, T, D), G goals per frame. Self-attention runs per goal over its T queries;
cross-attention folds the G goals into one query sequence of length G*T against the frame's memory, whose
key/value projections are computed once per frame and layer (``project_memory``) instead of once per goal.
Cross-attention treats every query row independently, so folding changes nothing numerically.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


class MultiheadAttentionWeights(nn.Module):
    """The parameters of ``nn.MultiheadAttention`` (packed q/k/v input projection + output projection)
    with the projection and attention steps exposed separately."""

    def __init__(self, dim: int, num_heads: int, dropout: float):
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"attention width {dim} is not divisible by {num_heads} heads")
        self.num_heads = num_heads
        self.dropout = dropout
        self.in_proj_weight = nn.Parameter(torch.empty(3 * dim, dim))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * dim))
        self.out_proj = nn.Linear(dim, dim)
        # Same initialisation as nn.MultiheadAttention.
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.out_proj.bias)

    def _split_heads(self, x: torch.Tensor) -> torch.Tensor:
        # (..., L, D) -> (..., heads, L, D/heads)
        return x.unflatten(-1, (self.num_heads, -1)).transpose(-3, -2)

    def project_query(self, x: torch.Tensor) -> torch.Tensor:
        w, b = self.in_proj_weight.chunk(3)[0], self.in_proj_bias.chunk(3)[0]
        return self._split_heads(F.linear(x, w, b))

    def project_key_value(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        _, w_k, w_v = self.in_proj_weight.chunk(3)
        _, b_k, b_v = self.in_proj_bias.chunk(3)
        return self._split_heads(F.linear(x, w_k, b_k)), self._split_heads(F.linear(x, w_v, b_v))

    def attend(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        dropout = self.dropout if self.training else 0.0
        out = F.scaled_dot_product_attention(q, k, v, dropout_p=dropout)
        return self.out_proj(out.transpose(-3, -2).flatten(-2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Self-attention of x (..., L, D)."""
        return self.attend(self.project_query(x), *self.project_key_value(x))


class WaypointDecoderLayer(nn.Module):
    """One post-norm decoder layer (ReLU feed-forward), parameter-compatible with nn.TransformerDecoderLayer."""

    def __init__(self, dim: int, num_heads: int, dim_feedforward: int, dropout: float):
        super().__init__()
        self.self_attn = MultiheadAttentionWeights(dim, num_heads, dropout)
        self.multihead_attn = MultiheadAttentionWeights(dim, num_heads, dropout)
        self.linear1 = nn.Linear(dim, dim_feedforward)
        self.linear2 = nn.Linear(dim_feedforward, dim)
        # torch's TransformerDecoderLayer default eps.
        self.norm1 = nn.LayerNorm(dim, eps=1e-5)
        self.norm2 = nn.LayerNorm(dim, eps=1e-5)
        self.norm3 = nn.LayerNorm(dim, eps=1e-5)
        self.dropout = nn.Dropout(dropout)
        self.dropout1 = nn.Dropout(dropout)
        self.dropout2 = nn.Dropout(dropout)
        self.dropout3 = nn.Dropout(dropout)

    def project_memory(self, memory: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Cross-attention keys and values of the memory (B, N, D) -> two (B, heads, N, D/heads)."""
        return self.multihead_attn.project_key_value(memory)

    def forward(self, queries: torch.Tensor, memory_kv: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        batch, goals, steps, dim = queries.shape
        x = queries.reshape(batch * goals, steps, dim)  # self-attention within each goal's queries
        x = self.norm1(x + self.dropout1(self.self_attn(x)))
        x = x.reshape(batch, goals * steps, dim)  # cross-attention: all goals of a frame share its memory
        cross = self.multihead_attn.attend(self.multihead_attn.project_query(x), *memory_kv)
        x = self.norm2(x + self.dropout2(cross))
        x = self.norm3(x + self.dropout3(self.linear2(self.dropout(F.relu(self.linear1(x))))))
        return x.reshape(batch, goals, steps, dim)


class WaypointDecoder(nn.Module):
    """A stack of WaypointDecoderLayer; ``layers`` is named like nn.TransformerDecoder's."""

    def __init__(self, num_layers: int, dim: int, num_heads: int, dim_feedforward: int, dropout: float):
        super().__init__()
        self.layers = nn.ModuleList(
            WaypointDecoderLayer(dim, num_heads, dim_feedforward, dropout) for _ in range(num_layers)
        )

    def project_memory(self, memory: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Per-layer cross-attention keys/values of the memory (B, N, D): compute once per frame."""
        return [layer.project_memory(memory) for layer in self.layers]

    def forward(
        self, queries: torch.Tensor, memory_kv: list[tuple[torch.Tensor, torch.Tensor]]
    ) -> torch.Tensor:
        """queries (B, G, T, D) decoded against the projected memory of their frame -> (B, G, T, D)."""
        for layer, kv in zip(self.layers, memory_kv, strict=True):
            queries = layer(queries, kv)
        return queries
