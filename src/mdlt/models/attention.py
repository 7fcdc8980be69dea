"""MDLT-T's blocks: attention with an optional key/value cache, the encoder and decoder blocks, a stack.

The project's own pre-norm blocks (ReLU feed-forward, as torch's `nn.TransformerEncoderLayer(norm_first=True)`
and the published code), with torch's parameter names and initialisation, so checkpoints of the earlier
torch-layer model load unchanged. `Attention` takes an optional cache (`SlotCache`), so the cached
generation step of `mdlt.models.transformer` runs the very blocks training runs.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

KeyValues = tuple[torch.Tensor, torch.Tensor]  # a layer's cached keys and values


@dataclass
class SlotCache:
    """One attention layer's keys and values of the open crossfade windows, as generation keeps them.

    keys, values: (B, slots, L, H, d/H); index: (slots,) the position in each slot's window where the
    frame of this step goes. `update` writes the frame's keys and values there and gives attention all
    L of them (those beyond a window's frames are stale and masked by the caller).
    """

    keys: torch.Tensor
    values: torch.Tensor
    index: torch.Tensor

    def update(self, key: torch.Tensor | None, value: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """key, value (B·slots, H, 1, d/H) -> all keys and values (B·slots, H, L, d/H); None: the cache
        already holds this frame's (a window encoded whole, `MDLTTransformer._open_window`)."""
        b, slots, _, heads, dh = self.keys.shape
        if key is not None:
            at = torch.arange(slots, device=key.device)
            self.keys[:, at, self.index] = key.reshape(b, slots, heads, dh)
            self.values[:, at, self.index] = value.reshape(b, slots, heads, dh)
        return self.keys.flatten(0, 1).transpose(1, 2), self.values.flatten(0, 1).transpose(1, 2)


class Attention(nn.Module):
    """Multi-head attention with nn.MultiheadAttention's parameters (in_proj_weight (3d, d), in_proj_bias,
    out_proj) and initialisation; dropout on the attention weights in training, as torch's."""

    def __init__(self, d: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.heads, self.dropout = heads, dropout
        self.in_proj_weight = nn.Parameter(torch.empty(3 * d, d))
        self.in_proj_bias = nn.Parameter(torch.empty(3 * d))
        self.out_proj = nn.Linear(d, d)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.in_proj_bias)
        nn.init.zeros_(self.out_proj.bias)

    def _heads(self, x: torch.Tensor, rows: slice, parts: int) -> tuple[torch.Tensor, ...]:
        """(N, T, d) -> `parts` of queries, keys, values (N, H, T, d/H), from in_proj's `rows`, in one product."""
        d = x.shape[-1]
        out = F.linear(x, self.in_proj_weight[rows], self.in_proj_bias[rows])  # (N, T, parts·d)
        return out.unflatten(-1, (parts, self.heads, d // self.heads)).permute(2, 0, 3, 1, 4).unbind(0)

    def forward(
        self,
        query: torch.Tensor,
        source: torch.Tensor | None,
        mask: torch.Tensor | None,
        cache: SlotCache | None = None,
    ) -> torch.Tensor:
        """query (N, T, d) attends over source (N, S, d) -> (N, T, d); mask broadcastable to (N, H, T, S),
        True where a query may attend. With `cache`, the source's keys and values join the cached ones;
        source None: the cache holds them all."""
        d = query.shape[-1]
        if query is source:  # self-attention
            q, key, value = self._heads(source, slice(None), 3)
        elif source is None:
            (q,), key, value = self._heads(query, slice(0, d), 1), None, None
        else:
            (q,), (key, value) = self._heads(query, slice(0, d), 1), self._heads(source, slice(d, None), 2)
        if cache is not None:
            key, value = cache.update(key, value)
        out = F.scaled_dot_product_attention(
            q, key, value, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0
        )  # (N, H, T, d/H)
        return self.out_proj(out.transpose(1, 2).flatten(2))


def feedforward(block: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """A block's position-wise ReLU layer (torch's names: linear1, dropout, linear2)."""
    # On rows (N·T, d): linear1's output is then a tensor of its own, not a view, so an in-place ReLU
    # saves that output's memory without autograd copying it back into a base in the backward pass.
    hidden = block.dropout.after_relu(block.linear1(x.flatten(0, -2)))  # (N·T, hidden)
    return block.linear2(hidden).view(x.shape)


class EncoderBlock(nn.Module):
    """Pre-norm self-attention and feed-forward, each added back after dropout."""

    def __init__(self, d: int, heads: int, hidden: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = Attention(d, heads, dropout)
        self.linear1, self.dropout, self.linear2 = nn.Linear(d, hidden), nn.Dropout(dropout), nn.Linear(hidden, d)
        self.norm1, self.norm2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.dropout1, self.dropout2 = nn.Dropout(dropout), nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None, cache: SlotCache | None = None) -> torch.Tensor:
        h = self.norm1(x)
        x = x + self.dropout1(self.self_attn(h, h, mask, cache))
        return x + self.dropout2(feedforward(self, self.norm2(x)))


class DecoderBlock(nn.Module):
    """Pre-norm self-attention over the poses, attention to the encoded audio, feed-forward."""

    def __init__(self, d: int, heads: int, hidden: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = Attention(d, heads, dropout)
        self.multihead_attn = Attention(d, heads, dropout)
        self.linear1, self.dropout, self.linear2 = nn.Linear(d, hidden), nn.Dropout(dropout), nn.Linear(hidden, d)
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.dropout1, self.dropout2, self.dropout3 = nn.Dropout(dropout), nn.Dropout(dropout), nn.Dropout(dropout)

    def forward(
        self,
        y: torch.Tensor,
        memory: torch.Tensor | None,
        self_mask: torch.Tensor | None,
        memory_mask: torch.Tensor | None,
        self_cache: SlotCache | None = None,
        memory_cache: SlotCache | None = None,
    ) -> torch.Tensor:
        h = self.norm1(y)
        y = y + self.dropout1(self.self_attn(h, h, self_mask, self_cache))
        y = y + self.dropout2(self.multihead_attn(self.norm2(y), memory, memory_mask, memory_cache))
        return y + self.dropout3(feedforward(self, self.norm3(y)))


class Stack(nn.Module):
    """`count` copies of one block (all starting from the same weights, as torch's nn.TransformerEncoder
    and the published code), then a LayerNorm."""

    def __init__(self, block: nn.Module, count: int, d: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList(copy.deepcopy(block) for _ in range(count))
        self.norm = nn.LayerNorm(d)


# ----------------------------------------------------------------------------------------------
# The model


# Generation state (`step`): the frame index t, the last K input frames, and (crossfade) per attention
# layer the keys and values of the two open windows, (B, 2 slots, 2h frames, heads, d / heads) each.
