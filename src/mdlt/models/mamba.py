"""MDLT-M: a stack of Mamba blocks that translates audio features into UR3 joint angles (SPEC §5).

Each frame's input is the SUM of an audio embedding and an embedding of the previous pose (the true
pose shifted right by one in training, the model's own output in generation; zero at a piece's frame 0),
so the model is conditioned on past poses as the paper's figure shows (the published code ignored them).

`MambaMixer` has exactly the parameters of `mamba_ssm.Mamba` (in_proj, conv1d, x_proj, dt_proj, A_log,
D, out_proj, same shapes and initialisation), so one checkpoint loads with and without mamba_ssm. The
selective scan runs as models/scan.py chooses: mamba_ssm's kernel on CUDA, numba kernels on CPU.
`step` is the recurrent single-frame mode used by generation: a convolution state and an SSM state per
block, so the cost per frame does not grow with the length of the piece.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from mdlt.models.dropout import Dropout
from mdlt.models.embedding import AudioEmbedding, PoseHead, check_gains, check_sizes
from mdlt.models.scan import conv_silu, gated_scan, selective_scan


@dataclass(frozen=True)
class MambaConfig:
    d_model: int = 128  # width of the embeddings and of the residual stream
    layers: int = 6  # Mamba blocks
    d_state: int = 16  # SSM state size per channel (N)
    d_conv: int = 4  # causal depthwise convolution width
    expand: int = 2  # inner width = expand * d_model
    dropout: float = 0.1  # on each block's output before the residual add
    context: int = 120  # K: frames per training window (generation runs the whole piece)
    frame_gain: float = 4.0  # audio embedding input gains about 0.5, the middle of the normalised range:
    tempogram_gain: float = 0.25  # the frame features' and the tempogram's (the paper: 1, 1; models/embedding.py)
    audio_dim: int = 438  # audio features per frame (SPEC §3)
    tempogram_dim: int = 384  # the tempogram: the last columns of the audio features (SPEC §3)
    pose_dim: int = 4  # joint angles q1..q4 per frame

    def __post_init__(self) -> None:
        check_sizes(
            "model.mamba",
            self,
            ("d_model", "layers", "d_state", "d_conv", "expand", "context", "audio_dim", "pose_dim"),
        )
        check_gains("model.mamba", self.audio_dim, self.tempogram_dim, self.frame_gain, self.tempogram_gain)

    @property
    def d_inner(self) -> int:
        return self.expand * self.d_model

    @property
    def dt_rank(self) -> int:  # mamba_ssm's "auto"
        return math.ceil(self.d_model / 16)


# One block's recurrent state: (conv (B, d_inner, d_conv), ssm (B, d_inner, d_state)).
BlockState = tuple[torch.Tensor, torch.Tensor]


class MambaMixer(nn.Module):
    """The selective SSM of Mamba (Gu & Dao 2023), parameter for parameter as `mamba_ssm.Mamba`."""

    def __init__(self, config: MambaConfig, dt_min: float = 1e-3, dt_max: float = 0.1) -> None:
        super().__init__()
        d, di, n, r = config.d_model, config.d_inner, config.d_state, config.dt_rank
        self.d_state, self.dt_rank = n, r
        self.in_proj = nn.Linear(d, 2 * di, bias=False)
        self.conv1d = nn.Conv1d(di, di, config.d_conv, groups=di, padding=config.d_conv - 1)
        self.x_proj = nn.Linear(di, r + 2 * n, bias=False)
        self.dt_proj = nn.Linear(r, di)
        self.A_log = nn.Parameter(torch.log(torch.arange(1, n + 1, dtype=torch.float32)).repeat(di, 1))  # (di, N)
        self.D = nn.Parameter(torch.ones(di))
        self.out_proj = nn.Linear(di, d, bias=False)
        # mamba_ssm's initialisation: softplus(dt bias) log-uniform in [dt_min, dt_max].
        nn.init.uniform_(self.dt_proj.weight, -(r**-0.5), r**-0.5)
        dt = torch.exp(torch.rand(di) * (math.log(dt_max) - math.log(dt_min)) + math.log(dt_min)).clamp(min=1e-4)
        with torch.no_grad():
            self.dt_proj.bias.copy_(dt + torch.log(-torch.expm1(-dt)))

    def _ssm_inputs(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Raw dt (without bias), B, C from the convolved input x (..., di)."""
        dt, b, c = self.x_proj(x).split([self.dt_rank, self.d_state, self.d_state], dim=-1)
        return dt @ self.dt_proj.weight.T, b, c  # (..., di), (..., N), (..., N)

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        """(B, T, d) -> (B, T, d), causal in T."""
        if not torch.is_grad_enabled() and u.device.type == "cpu" and self.D.dtype == torch.float32:
            return self._forward_cpu_no_grad(u)
        t = u.shape[1]
        x, z = self.in_proj(u).chunk(2, dim=-1)  # (B, T, di) each
        x = F.silu(self.conv1d(x.transpose(1, 2))[..., :t].transpose(1, 2))  # (B, T, di)
        dt, b, c = self._ssm_inputs(x)
        dt = F.softplus(dt + self.dt_proj.bias)  # (B, T, di)
        y = selective_scan(x, dt, -torch.exp(self.A_log), b, c) + self.D * x  # (B, T, di)
        return self.out_proj(y * F.silu(z))

    def _forward_cpu_no_grad(self, u: torch.Tensor) -> torch.Tensor:
        """`forward` without autograd (training's rollout passes): the same sums, the elementwise work
        between its three matrix products in two numba kernels (models/scan.py); equal to rounding."""
        xz = self.in_proj(u)  # (B, T, 2 di)
        x = conv_silu(xz, self.conv1d.weight, self.conv1d.bias)  # (B, T, di)
        y = gated_scan(
            x, xz, self.x_proj(x), self.dt_proj.weight, self.dt_proj.bias, -torch.exp(self.A_log), self.D
        )  # (B, T, di)
        return self.out_proj(y)

    def step(self, u: torch.Tensor, state: BlockState) -> tuple[torch.Tensor, BlockState]:
        """One frame: u (B, d) -> (B, d), with the state after the previous frame."""
        conv_state, ssm_state = state
        x, z = self.in_proj(u).chunk(2, dim=-1)  # (B, di) each
        conv_state = torch.cat([conv_state[:, :, 1:], x.unsqueeze(-1)], dim=-1)  # (B, di, d_conv)
        x = F.silu((conv_state * self.conv1d.weight[:, 0]).sum(-1) + self.conv1d.bias)  # (B, di)
        dt, b, c = self._ssm_inputs(x)
        dt = F.softplus(dt + self.dt_proj.bias)  # (B, di)
        A = -torch.exp(self.A_log)
        ssm_state = torch.exp(dt.unsqueeze(-1) * A) * ssm_state + (dt * x).unsqueeze(-1) * b.unsqueeze(1)
        y = torch.einsum("bdn,bn->bd", ssm_state, c) + self.D * x  # (B, di)
        return self.out_proj(y * F.silu(z)), (conv_state, ssm_state)


class MambaBlock(nn.Module):
    """Pre-norm residual block: h + dropout(mixer(RMSNorm(h)))."""

    def __init__(self, config: MambaConfig) -> None:
        super().__init__()
        self.norm = nn.RMSNorm(config.d_model, eps=1e-5)
        self.mixer = MambaMixer(config)
        self.dropout = Dropout(config.dropout)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + self.dropout(self.mixer(self.norm(h)))

    def step(self, h: torch.Tensor, state: BlockState) -> tuple[torch.Tensor, BlockState]:
        out, state = self.mixer.step(self.norm(h), state)
        return h + self.dropout(out), state


class MDLTMamba(nn.Module):
    """MDLT-M: (audio, previous poses) -> poses in radians; parallel `forward` or recurrent `step`."""

    def __init__(self, config: MambaConfig = MambaConfig()) -> None:
        super().__init__()
        self.config = config
        self.audio_embed = AudioEmbedding(
            config.audio_dim, config.d_model, config.tempogram_dim, config.frame_gain, config.tempogram_gain
        )
        self.pose_embed = nn.Linear(config.pose_dim, config.d_model)
        self.blocks = nn.ModuleList(MambaBlock(config) for _ in range(config.layers))
        self.norm = nn.RMSNorm(config.d_model, eps=1e-5)
        self.head = PoseHead(config.d_model, config.pose_dim)  # float32 under autocast too (models/embedding.py)

    @property
    def context(self) -> int:
        return self.config.context

    def _out(self, h: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.head(self.norm(h))) * math.pi

    def forward(
        self,
        audio: torch.Tensor,
        prev_poses: torch.Tensor,
        valid: torch.Tensor | None = None,
        start: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Poses (B, T, 4) in radians; audio (B, T, 438), prev_poses (B, T, 4) as for MDLT-T.

        `valid` and `start` are accepted for a common interface and not needed: the model is causal,
        so right padding cannot reach real frames, and it has no positional embedding.
        """
        return self.conditioned(audio)(prev_poses)

    def conditioned(
        self, audio: torch.Tensor, valid: torch.Tensor | None = None, start: torch.Tensor | None = None
    ) -> Callable[[torch.Tensor], torch.Tensor]:
        """`forward` as a function of prev_poses alone, the audio embedded once (as MDLT-T's)."""
        music = self.audio_embed(audio)  # (B, T, d)

        def run(prev_poses: torch.Tensor) -> torch.Tensor:
            h = music.float() + self.pose_embed(prev_poses)  # (B, T, d); float32 under autocast too
            for block in self.blocks:
                h = block(h)
            return self._out(h)

        return run

    def initial_state(
        self, batch: int, device: torch.device | str = "cpu", audio: torch.Tensor | None = None
    ) -> list[BlockState]:
        """The zero state before a piece's first frame, one (conv, ssm) pair per block. `audio`, the
        pieces' whole audio when generating offline, is accepted for a common interface and not needed."""
        c = self.config
        return [
            (
                torch.zeros(batch, c.d_inner, c.d_conv, device=device),
                torch.zeros(batch, c.d_inner, c.d_state, device=device),
            )
            for _ in self.blocks
        ]

    def hear(self, state: list[BlockState], audio: torch.Tensor) -> list[BlockState]:
        """The state once the next frames' audio is known (live): unchanged, a recurrence needs none ahead."""
        return state

    def step(
        self, audio: torch.Tensor, prev_pose: torch.Tensor, state: list[BlockState]
    ) -> tuple[torch.Tensor, list[BlockState]]:
        """One frame: audio (B, 438), prev_pose (B, 4) -> pose (B, 4) and the next state."""
        h = self.audio_embed(audio) + self.pose_embed(prev_pose)  # (B, d)
        new_state = []
        for block, block_state in zip(self.blocks, state):
            h, block_state = block.step(h, block_state)
            new_state.append(block_state)
        return self._out(h), new_state
