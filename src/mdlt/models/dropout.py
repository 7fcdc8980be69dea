"""Dropout whose CPU masks cost a tenth of nn.Dropout's: torch's CPU `bernoulli_` draws one float per
element and took a quarter of MDLT-T's training step (bench/train.py). Here a mask element is a
16-bit lane of a 64-bit integer from torch's own generator (four elements per draw: the generator
costs per draw, not per bit), so seeds and saved RNG states behave as before; the drop probability
is rounded to a multiple of 1/65536 (0.1 -> 0.100006). On other devices: F.dropout.

`Dropout.after_relu` is dropout(relu(x)) for MDLT-T's feed-forward layers: on CPU in training one numba
pass forward and one backward over the (N·T, 2048) hidden units, which keeps only its output for the
backward (an output above zero is a unit that was positive and kept), where torch's ReLU, the mask's
compare, its conversion, scaling and product, and their backward make eight passes and keep a mask.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mdlt.models.scan import kernel_threads  # importing scan also sets numba's threading layer


class Dropout(nn.Module):
    """Zero each element with probability p in training, scale the rest by 1 / (1 - p); no parameters."""

    def __init__(self, p: float) -> None:
        super().__init__()
        if not 0.0 <= p < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {p!r}")
        self.p = p
        self._dropped = round(p * 65536)  # integers below -32768 + this are dropped
        self._kept_from = self._dropped - 32768  # the smallest int16 draw that keeps its element
        self._scale = 65536 / (65536 - self._dropped)

    def _draws(self, x: torch.Tensor) -> torch.Tensor:
        """One int16 per element of x, uniform, from torch's generator: dropped below _kept_from."""
        n = x.numel()
        draws = torch.empty((n + 3) // 4, dtype=torch.int64).random_(-(2**63), 2**63 - 1)  # 4 lanes per draw
        return draws.view(torch.int16)[:n].view(x.shape)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self._dropped == 0:
            return x
        if x.device.type != "cpu":
            return F.dropout(x, self.p, training=True)
        keep = (self._draws(x) >= self._kept_from).to(x.dtype).mul_(self._scale)
        return x * keep

    def after_relu(self, x: torch.Tensor) -> torch.Tensor:
        """self(relu(x)) for a fresh x (rows, columns), such as a layer's output: it may be overwritten."""
        if not self.training or self._dropped == 0 or x.device.type != "cpu" or x.dtype != torch.float32:
            return self(F.relu(x, inplace=True))
        return _ReLUDropout.apply(x, self._draws(x), self._kept_from, self._scale)

    def extra_repr(self) -> str:
        return f"p={self.p}"


def use_fast_dropout(module: nn.Module) -> nn.Module:
    """Replace every nn.Dropout inside `module` (torch's Transformer layers included) by `Dropout`."""
    for parent in module.modules():
        for name, child in parent.named_children():
            if isinstance(child, nn.Dropout):
                setattr(parent, name, Dropout(child.p))
    return module


@numba.njit(parallel=True, fastmath=True, cache=True)
def _relu_dropout_cpu(x, draws, threshold, scale, out):  # pragma: no cover - compiled
    """out = x * scale where x > 0 and draws >= threshold, else 0; (rows, columns) float32, draws int16."""
    for i in numba.prange(x.shape[0]):
        for j in range(x.shape[1]):
            v = x[i, j]
            out[i, j] = v * scale if v > 0 and draws[i, j] >= threshold else np.float32(0.0)


@numba.njit(parallel=True, fastmath=True, cache=True)
def _relu_dropout_backward_cpu(out, grad, scale, grad_x):  # pragma: no cover - compiled
    """grad_x = grad * scale where the output is above zero (a positive unit that was kept), else 0."""
    for i in numba.prange(out.shape[0]):
        for j in range(out.shape[1]):
            grad_x[i, j] = grad[i, j] * scale if out[i, j] > 0 else np.float32(0.0)


class _ReLUDropout(torch.autograd.Function):
    """dropout(relu(x)) on CPU float32 (rows, columns), saving only its output."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, draws: torch.Tensor, threshold: int, scale: float) -> torch.Tensor:
        x = x.detach().contiguous()
        out = torch.empty_like(x)
        numba.set_num_threads(kernel_threads())
        _relu_dropout_cpu(x.numpy(), draws.contiguous().numpy(), np.int16(threshold), np.float32(scale), out.numpy())
        ctx.scale = scale
        ctx.save_for_backward(out)
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        (out,) = ctx.saved_tensors
        grad_x = torch.empty_like(out)
        numba.set_num_threads(kernel_threads())
        _relu_dropout_backward_cpu(out.numpy(), grad.contiguous().numpy(), np.float32(ctx.scale), grad_x.numpy())
        return grad_x, None, None, None
