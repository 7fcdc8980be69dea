"""Dropout whose CPU masks cost a tenth of nn.Dropout's: torch's CPU `bernoulli_` draws one float per
element and took a quarter of MDLT-T's training step (bench/train.py). Here a mask element is a
16-bit lane of a 64-bit integer from torch's own generator (four elements per draw: the generator
costs per draw, not per bit), so seeds and saved RNG states behave as before; the drop probability
is rounded to a multiple of 1/65536 (0.1 -> 0.100006). On other devices: F.dropout.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class Dropout(nn.Module):
    """Zero each element with probability p in training, scale the rest by 1 / (1 - p); no parameters."""

    def __init__(self, p: float) -> None:
        super().__init__()
        if not 0.0 <= p < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {p!r}")
        self.p = p
        self._dropped = round(p * 65536)                  # integers below -32768 + this are dropped
        self._scale = 65536 / (65536 - self._dropped)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self._dropped == 0:
            return x
        if x.device.type != "cpu":
            return F.dropout(x, self.p, training=True)
        n = x.numel()
        draws = torch.empty((n + 3) // 4, dtype=torch.int64).random_(-2**63, 2**63 - 1)  # 4 lanes per draw
        draws = draws.view(torch.int16)[:n].view(x.shape)
        keep = (draws >= self._dropped - 32768).to(x.dtype).mul_(self._scale)
        return x * keep

    def extra_repr(self) -> str:
        return f"p={self.p}"


def use_fast_dropout(module: nn.Module) -> nn.Module:
    """Replace every nn.Dropout inside `module` (torch's Transformer layers included) by `Dropout`."""
    for parent in module.modules():
        for name, child in parent.named_children():
            if isinstance(child, nn.Dropout):
                setattr(parent, name, Dropout(child.p))
    return module
