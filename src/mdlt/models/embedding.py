"""The layers both variants share at their ends: the audio embedding and the float32 pose head.

The audio embedding is `Linear(438 -> d)` of the normalised features, with each
feature group first scaled about the middle of the normalised range [0.1, 0.9] by its gain.

Why gains: the 384 tempogram columns carry about 15 times the input variance of the 54 frame features
(MFCCs, deltas, chroma, onset, beat) on the embedded set, and Adam moves every weight by about the
learning rate per step whatever its input's size. In a short training (250 steps at lr 1e-4) the
embedding therefore learns what the tempogram says long before what the frame features say, and the
tempogram is a fingerprint of the training pieces: a held-out piece at a new tempo gets one outside
the fitted range (docs/pipeline.md). Raising the frame features' gain and lowering the tempogram's
turns that around. Gains of 1 are the paper's plain `Linear`; the parameters (and checkpoints) are
the same either way, the gains come from the config.

`PoseHead` is the output layer in float32 also under bfloat16 autocast (`train.precision`):
bfloat16's 8-bit mantissa rounds an angle of 2 rad to 0.008 rad, as much as the arm moves in a frame,
which would blur the poses the velocity loss compares frame to frame.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class AudioEmbedding(nn.Linear):
    """Linear(audio_dim -> d) of `0.5 + gain * (audio - 0.5)`; gain per column: the frame features'
    or, for the last `tempogram_dim` columns, the tempogram's."""

    def __init__(
        self, audio_dim: int, d_model: int, tempogram_dim: int, frame_gain: float, tempogram_gain: float
    ) -> None:
        super().__init__(audio_dim, d_model)
        gain = torch.full((audio_dim,), float(frame_gain))
        gain[audio_dim - tempogram_dim :] = tempogram_gain
        self.register_buffer("gain", gain, persistent=False)  # from the config, not a weight

    def forward(self, audio: torch.Tensor) -> torch.Tensor:
        """(..., audio_dim) normalised features -> (..., d)."""
        return super().forward(0.5 + self.gain * (audio - 0.5))


class PoseHead(nn.Linear):
    """Linear(d -> pose_dim), computed in float32 even under autocast (module docstring)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast(x.device.type, enabled=False):
            return F.linear(x.float(), self.weight, self.bias)


def check_sizes(section: str, config: object, names: tuple[str, ...]) -> None:
    """ValueError naming the key unless each named field of `config` is a positive integer and its
    `dropout` is in [0, 1) (a negative width would otherwise end in a tensor-shape traceback)."""
    for name in names:
        value = getattr(config, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"params.yaml: {section}.{name} must be a positive integer, got {value!r}")
    dropout = config.dropout
    if isinstance(dropout, bool) or not isinstance(dropout, (int, float)) or not 0 <= dropout < 1:
        raise ValueError(f"params.yaml: {section}.dropout must be in [0, 1), got {dropout!r}")


def check_gains(section: str, audio_dim: int, tempogram_dim: int, frame_gain: float, tempogram_gain: float) -> None:
    """ValueError naming `section` unless both gains are positive and the tempogram fits the features."""
    for name, value in (("frame_gain", frame_gain), ("tempogram_gain", tempogram_gain)):
        if not isinstance(value, (int, float)) or not value > 0:
            raise ValueError(f"params.yaml: {section}.{name} must be a positive number, got {value!r}")
    if not 0 <= tempogram_dim <= audio_dim:
        raise ValueError(f"params.yaml: {section}.tempogram_dim must be in 0..{audio_dim}, got {tempogram_dim}")
