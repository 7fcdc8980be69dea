"""What a training step optimises: the start pose, the rollout of the pose input, the window loss."""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from mdlt.train.data import Windows


def start_at_pose(model: nn.Module, pose: np.ndarray) -> None:
    """Make `model`'s output layer start at `pose` (4,) rad: output weights / 10, bias atanh(pose / π)."""
    bias = torch.atanh(torch.as_tensor(pose, dtype=torch.float32).clamp(-3.0, 3.0) / math.pi)
    with torch.no_grad():
        model.head.weight.mul_(0.1)
        model.head.bias.copy_(bias.to(model.head.bias.device))


def precision(device: torch.device, name: str) -> contextlib.AbstractContextManager:
    """The model's forward passes at `name` (TrainConfig.precision): bfloat16 runs torch.autocast, which
    computes matrix products in bfloat16 from float32 weights; float32 changes nothing."""
    if name == "float32":
        return contextlib.nullcontext()
    return torch.autocast(device.type, dtype=getattr(torch, name))


def rollout_inputs(model: nn.Module, batch: Windows, passes: int, dropout: bool = False) -> torch.Tensor:
    """The pose input (B, K, 4) after `passes - 1` parallel rollout passes (module docstring); 1 = batch.prev.
    The passes run without dropout, as generation does, unless `dropout`; the model's mode is kept."""
    prev = batch.prev
    if passes == 1:
        return prev
    training = model.training
    model.train(dropout and training)
    try:
        with torch.no_grad():
            run = model.conditioned(batch.audio, batch.valid, batch.start)  # MDLT-T: the encoder once for all passes
            for _ in range(passes - 1):
                own = run(prev)  # (B, K, 4)
                prev = torch.cat([prev[:, :1], own[:, :-1]], dim=1) * batch.valid[..., None]
    finally:
        model.train(training)
    return prev


def window_spread(angles: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Each window's standard deviation over its real frames, per joint: (B, K, J) -> (B, J)."""
    mask = valid[..., None].to(angles.dtype)  # (B, K, 1)
    frames = mask.sum(1).clamp(min=1)  # (B, 1)
    mean = (angles * mask).sum(1) / frames  # (B, J)
    variance = ((angles - mean[:, None]).square() * mask).sum(1) / frames
    return (variance + 1e-8).sqrt()  # + 1e-8: a finite gradient where a window stands still


@dataclass(frozen=True)
class BatchTotals:
    """What the window loss divides by, counted over a whole batch. A data-parallel rank scores its
    share of the batch against the whole batch's totals: the ranks' losses then sum to the batch's."""

    frames: torch.Tensor  # real frames
    pairs: torch.Tensor  # pairs of consecutive real frames (at least 1)
    windows: int  # windows

    @classmethod
    def of(cls, valid: torch.Tensor) -> BatchTotals:
        """The totals of the windows `valid` (B, K) marks."""
        return cls(valid.sum(), (valid[:, 1:] & valid[:, :-1]).sum().clamp(min=1), len(valid))


def window_loss(
    predicted: torch.Tensor,
    target: torch.Tensor,
    valid: torch.Tensor,
    velocity_weight: float = 0.0,
    swing_weight: float = 0.0,
    totals: BatchTotals | None = None,
) -> torch.Tensor:
    """Mean squared error over the real frames and the 4 joints (targets already wrapped; see module),
    plus `velocity_weight` times that of the frame-to-frame changes over pairs of real frames,
    plus `swing_weight` times the squared error of each window's per-joint spread (`window_spread`).
    The means are over `totals` (default: these windows'; a data-parallel share passes its batch's)."""
    totals = totals or BatchTotals.of(valid)
    joints = predicted.shape[-1]
    loss = ((predicted - target).square().sum(-1) * valid).sum() / (totals.frames * joints)
    true_change = torch.remainder(target.diff(dim=1) + math.pi, 2 * math.pi) - math.pi  # across ±π too
    if velocity_weight:
        pairs = valid[:, 1:] & valid[:, :-1]  # (B, K-1)
        error = ((predicted.diff(dim=1) - true_change).square().sum(-1) * pairs).sum()
        loss = loss + velocity_weight * error / (totals.pairs * joints)
    if swing_weight:
        unwrapped = torch.cat([target[:, :1], target[:, :1] + true_change.cumsum(dim=1)], dim=1)  # (B, K, J)
        error = (window_spread(predicted, valid) - window_spread(unwrapped, valid)).square()  # (B, J)
        whole = totals.windows == len(valid)
        loss = loss + swing_weight * (error.mean() if whole else error.sum() / (totals.windows * joints))
    return loss
