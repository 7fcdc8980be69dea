"""MDLT-T: the encoder-decoder Transformer that translates audio features into UR3 joint angles (SPEC §5).

The encoder reads a window of K audio frames, the decoder the poses of the same frames shifted right by
one (the zero start pose at frame 0 of a piece), and the output at window position j is the pose of
that frame. Both streams get a learned embedding of the ABSOLUTE frame index, computed by
`window_positions` the same way in training and in generation (the published code used 0-based
indices in training and 1-based ones in inference; SPEC §10).

By default every output is causal in the audio as well as in the poses (`causal_encoder` and
`causal_cross_attention`, beyond the paper's key-padding masks): generation predicts frame t from the
music up to frame t, and a training window's output j must see no more, or it learns to lean on the
music of frames after j that generation never has. With the paper's bidirectional encoder and full
cross-attention (both switches off), 19 of every 20 training outputs can hear the next beat coming.

Pieces longer than the positional vocabulary: a window whose last real frame would fall at or beyond
`max_positions` is shifted down as a whole so that its last real frame gets the last position
(`max_positions - 1`). Positions inside a window therefore stay consecutive and distinct, and a
generation past the vocabulary keeps seeing the end of the vocabulary instead of crashing.

Which windows generate frame t (`generation_windows`): `sliding`, the paper's, runs the last K frames
for every frame, so each frame comes from a window one frame later than the previous one's. The output
depends on where its window begins, while one window's consecutive outputs are smooth (measured on the
embedded set: 68 % of generated frames over the UR3's acceleration limit, 2 % within single windows
with the true poses fed in). `crossfade` starts a window every h = K // 2 frames and blends the two
windows that hold frame t, the newer one fading in over its first h frames: weights (r + 1) / h and
the rest, r = t mod h. Both windows are at most 2h <= K frames long, positions every training window
trains (the model is causal), and the blend changes by 1/h per frame, so there is no jump.

Generation is an inference setting (`generation`, an attribute, not part of the config or the
checkpoint): one trained model generates either way. It steps one frame at a time (`step`). A
crossfade window only grows at its end, and when the model is causal its earlier frames' keys and
values in every attention layer never change: each window keeps them and runs only the new frame
through the layers, instead of its whole length again, and the two open windows do so together, as a
batch of two (`bench/generate.py`). Offline, when the whole piece's audio is given to `initial_state`,
the encoder does not step at all: a window's audio is known when the window opens, so its 2h frames
are encoded at once and their keys and values written to the decoder's cross-attention caches, and
each frame runs the decoder alone (the same numbers, to float rounding: causal attention). Live, the
audio arrives in chunks (`hear`): a window is encoded from the frames known when it opens, and again
when a frame beyond them arrives (a window open across a chunk's end). A sliding window loses its
first frame every frame, and a non-causal model's earlier outputs change as its window grows, so those
windows are re-run.

The blocks are the project's own, in `mdlt.models.attention` (pre-norm, torch's parameter names; an
optional key/value cache, so the cached generation step runs the very blocks training runs).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from mdlt.models.attention import DecoderBlock, EncoderBlock, KeyValues, SlotCache, Stack
from mdlt.models.dropout import use_fast_dropout
from mdlt.models.embedding import AudioEmbedding, PoseHead, check_gains, check_sizes

TransformerState = dict[str, Any]  # a generation's state (`initial_state`, `step`)


@dataclass(frozen=True)
class TransformerConfig:
    d_model: int = 128  # width of the embeddings and of every layer
    encoder_layers: int = 6  # encoder blocks (audio)
    decoder_layers: int = 6  # decoder blocks (previous poses, cross-attending to the audio)
    heads: int = 8  # attention heads; must divide d_model
    feedforward: int = 2048  # hidden units of each block's feed-forward layer
    dropout: float = 0.1  # on the embeddings and inside every block
    context: int = 20  # K: frames per window, in training and in generation
    max_positions: int = 8001  # positional vocabulary: longest piece in frames + 1 (the paper: up to 8000)
    position_init_std: float = 0.02  # std of the initial positional embedding (the paper: nn.Embedding's 1.0)
    causal_encoder: bool = True  # encoder self-attention causal (the paper: bidirectional, False)
    causal_cross_attention: bool = True  # decoder frame j attends to audio frames <= j (the paper: all, False)
    frame_gain: float = 4.0  # audio embedding input gains about 0.5, the middle of the normalised range:
    tempogram_gain: float = 0.25  # the frame features' and the tempogram's (the paper: 1, 1; models/embedding.py)
    audio_dim: int = 438  # audio features per frame (SPEC §3)
    tempogram_dim: int = 384  # the tempogram: the last columns of the audio features (SPEC §3)
    pose_dim: int = 4  # joint angles q1..q4 per frame

    def __post_init__(self) -> None:
        check_sizes(
            "model.transformer",
            self,
            (
                "d_model",
                "encoder_layers",
                "decoder_layers",
                "heads",
                "feedforward",
                "context",
                "max_positions",
                "audio_dim",
                "pose_dim",
            ),
        )
        check_gains("model.transformer", self.audio_dim, self.tempogram_dim, self.frame_gain, self.tempogram_gain)
        if self.d_model % self.heads:
            raise ValueError(f"model.transformer: heads ({self.heads}) must divide d_model ({self.d_model})")
        if not 1 <= self.context <= self.max_positions:
            raise ValueError(
                f"model.transformer: context must be in 1..max_positions ({self.max_positions}), got {self.context}"
            )
        if not isinstance(self.position_init_std, (int, float)) or not self.position_init_std > 0:
            raise ValueError(f"model.transformer: position_init_std must be positive, got {self.position_init_std!r}")
        for key in ("causal_encoder", "causal_cross_attention"):
            if not isinstance(getattr(self, key), bool):
                raise ValueError(f"model.transformer: {key} must be true or false, got {getattr(self, key)!r}")

    @property
    def causal(self) -> bool:
        """Every output sees the audio up to its own frame only (both switches on)."""
        return self.causal_encoder and self.causal_cross_attention


GENERATIONS = ("crossfade", "sliding")


def check_generation(generation: str, context: int, where: str = "generation") -> str:
    """`generation` if MDLT-T can run it with this context; ValueError naming `where` otherwise."""
    if generation not in GENERATIONS:
        raise ValueError(f"{where} must be one of {', '.join(GENERATIONS)}, got {generation!r}")
    if generation == "crossfade" and context < 2:
        raise ValueError(f"{where}: crossfade generation needs a context of at least 2 frames")
    return generation


def window_positions(start: torch.Tensor, valid: torch.Tensor, max_positions: int) -> torch.Tensor:
    """Absolute frame index of each window element, (B, T) long, always inside the vocabulary.

    start: (B,) the piece frame of each window's first element; valid: (B, T) True at real frames
    (right padding). Windows running past the vocabulary are shifted down (module docstring).
    """
    t = valid.shape[1]
    overflow = (start + valid.sum(dim=1) - max_positions).clamp(min=0)  # (B,)
    positions = (start - overflow)[:, None] + torch.arange(t, device=start.device)  # (B, T)
    return positions.clamp(0, max_positions - 1)  # padded tail elements (masked anyway)


# ----------------------------------------------------------------------------------------------
# Blocks


class MDLTTransformer(nn.Module):
    """MDLT-T: (audio, previous poses, valid mask, window start) -> poses in radians."""

    def __init__(self, config: TransformerConfig = TransformerConfig(), generation: str = "sliding") -> None:
        super().__init__()
        self.config = config
        self.generation = check_generation(generation, config.context)  # an inference setting (module docstring)
        d = config.d_model
        self.audio_embed = AudioEmbedding(
            config.audio_dim, d, config.tempogram_dim, config.frame_gain, config.tempogram_gain
        )
        self.pose_embed = nn.Linear(config.pose_dim, d)
        self.position_embed = nn.Embedding(config.max_positions, d)
        # By default small positions (GPT-2's 0.02), not nn.Embedding's N(0, 1): unit-size random vectors
        # would drown the audio and pose embeddings until training has learned to ignore most of 8 001 of them.
        nn.init.normal_(self.position_embed.weight, std=config.position_init_std)
        self.dropout = nn.Dropout(config.dropout)
        # Pre-norm blocks (as the published code), a final LayerNorm on each side: stable to train.
        self.encoder = Stack(
            EncoderBlock(d, config.heads, config.feedforward, config.dropout), config.encoder_layers, d
        )
        self.decoder = Stack(
            DecoderBlock(d, config.heads, config.feedforward, config.dropout), config.decoder_layers, d
        )
        self.head = PoseHead(d, config.pose_dim)  # float32 under autocast too (models/embedding.py)
        use_fast_dropout(self)  # models/dropout.py

    @property
    def context(self) -> int:
        return self.config.context

    def generation_windows(self, t: int) -> list[tuple[int, float]]:
        """(first frame, weight) of the windows whose outputs at frame t, weighted, give frame t's pose."""
        k = self.config.context
        if self.generation == "sliding" or t < k // 2:
            return [(max(0, t - k + 1), 1.0)]
        hop = k // 2
        newest = t - t % hop
        weight = (t % hop + 1) / hop
        return [(newest, weight), (newest - hop, 1.0 - weight)] if weight < 1 else [(newest, 1.0)]

    def initial_state(
        self, batch: int, device: torch.device | str = "cpu", audio: torch.Tensor | None = None
    ) -> TransformerState:
        """The generation state before a piece's first frame (no frames, no open windows).

        audio: the pieces' whole audio (B, T, 438), when generating offline: crossfade windows are then
        encoded whole as they open (module docstring); `step` still takes each frame's audio. Live, `hear`
        gives the audio as it becomes known instead.
        """
        c = self.config
        cache = []
        if self._cached:  # one (keys, values) pair per attention layer
            shape = (batch, 2, 2 * (c.context // 2), c.heads, c.d_model // c.heads)
            cache = [
                (torch.zeros(shape, device=device), torch.zeros(shape, device=device))
                for _ in range(len(self.encoder.layers) + 2 * len(self.decoder.layers))
            ]
        return {
            "t": 0,
            "audio": torch.zeros(batch, 0, c.audio_dim, device=device),
            "prev": torch.zeros(batch, 0, c.pose_dim, device=device),
            "cache": cache,
            "ahead": audio if self._cached else None,
            "ahead_from": 0,  # the piece frame of ahead[:, 0]
            "encoded": [(-1, 0), (-1, 0)],
        }  # per cache slot: (window start, frames encoded)

    def hear(self, state: TransformerState, audio: torch.Tensor) -> TransformerState:
        """The state once the audio (B, k, 438) of the next k frames is known too (live: a chunk).

        Crossfade windows of a causal model are then encoded from the audio known so far when they open,
        and again when a frame beyond that arrives (a window open across a chunk's end), so `step` runs
        the decoder alone, as offline; the frames are the same to float rounding (causal attention).
        Audio before the older open window's start is dropped: memory stays bounded.
        """
        if not self._cached:
            return state
        t, h = state["t"], self.config.context // 2
        if state["ahead"] is None and t > 0:
            raise ValueError("hear: give the audio from the piece's first frame on (or none at all)")
        ahead = state["ahead"] if state["ahead"] is not None else audio[:, :0]
        keep = max(0, t - t % h - h)  # the older open window's first frame
        ahead = torch.cat([ahead[:, keep - state["ahead_from"] :], audio], dim=1)  # (B, frames from keep, 438)
        return {**state, "ahead": ahead, "ahead_from": keep}

    @property
    def _cached(self) -> bool:
        """Whether generation extends windows from cached keys and values (crossfade, causal model)."""
        return self.generation == "crossfade" and self.config.causal

    def _encode(
        self, x: torch.Tensor, mask: torch.Tensor | None, caches: Iterator[SlotCache] | None = None
    ) -> torch.Tensor:
        """The encoder over embedded audio x (N, T, d) -> memory (N, T, d); `caches`, one per layer, when stepping."""
        for block in self.encoder.layers:
            x = block(x, mask, None if caches is None else next(caches))
        return self.encoder.norm(x)

    @torch.no_grad()
    def step(
        self, audio: torch.Tensor, prev_pose: torch.Tensor, state: TransformerState
    ) -> tuple[torch.Tensor, TransformerState]:
        """One frame in generation (eval mode): audio (B, 438), prev_pose (B, 4) -> pose (B, 4), next state.

        The pose is the weighted output at frame t of the windows of `generation_windows(t)`. Crossfade
        windows of a causal model are extended by one frame from their cached keys and values
        (`_extend_windows`, which updates the state's cache in place); a sliding window, a non-causal
        model's window, or a window that would run past the positional vocabulary (its positions then
        shift), is re-run from the last K frames.
        """
        t, k = state["t"], self.config.context
        recent_audio = torch.cat([state["audio"], audio[:, None]], dim=1)[:, -k:]  # (B, <=K, 438)
        recent_prev = torch.cat([state["prev"], prev_pose[:, None]], dim=1)[:, -k:]  # (B, <=K, 4)
        windows = self.generation_windows(t)
        if self._cached and windows[0][0] + k <= self.config.max_positions:
            pose = self._extend_windows(audio, prev_pose, windows, state)
        else:
            pose = 0
            for lo, weight in windows:
                n = t - lo + 1
                valid = torch.ones(audio.shape[0], n, dtype=torch.bool, device=audio.device)
                start = torch.full((audio.shape[0],), lo, dtype=torch.long, device=audio.device)
                pose = pose + weight * self(recent_audio[:, -n:], recent_prev[:, -n:], valid, start)[:, -1]
        return pose, {**state, "t": t + 1, "audio": recent_audio, "prev": recent_prev}

    def _open_window(self, audio: torch.Tensor, lo: int, slots: list[int], cache: list[KeyValues]) -> int:
        """Encode the window from frame lo, its known audio (B, n <= 2h, 438), at once; write its keys
        and values into the decoder's cross-attention caches at `slots`; give n."""
        n = audio.shape[1]
        x = self.audio_embed(audio) + self.position_embed.weight[lo : lo + n]
        memory = self._encode(x, torch.ones(n, n, dtype=torch.bool, device=audio.device).tril())  # (B, n, d)
        for block, (keys, values) in zip(self.decoder.layers, cache[len(self.encoder.layers) + 1 :: 2]):
            key, value = block.multihead_attn._heads(memory, slice(self.config.d_model, None), 2)  # (B, H, n, d/H)
            for slot in slots:
                keys[:, slot, :n], values[:, slot, :n] = key.transpose(1, 2), value.transpose(1, 2)
        return n

    def _encode_known(
        self,
        ahead: torch.Tensor,
        ahead_from: int,
        starts: list[int],
        index: list[int],
        encoded: list[tuple[int, int]],
        cache: list[KeyValues],
    ) -> None:
        """(Re-)encode each slot's window (from frame starts[s]) whose encoding does not reach index[s],
        from the audio `ahead` (B, T, 438) of frames ahead_from on; `encoded` is updated in place."""
        h = self.config.context // 2
        for lo in sorted(set(starts)):  # at frame 0 both slots hold window 0: encoded once
            slots = [s for s in (0, 1) if starts[s] == lo and (encoded[s][0] != lo or encoded[s][1] <= index[s])]
            if slots:
                n = self._open_window(ahead[:, lo - ahead_from : lo - ahead_from + 2 * h], lo, slots, cache)
                if n <= max(index[s] for s in slots):
                    raise ValueError(
                        f"generation: frame {lo + max(index[s] for s in slots)}'s audio is not "
                        "known yet (`hear` it first)"
                    )
                for s in slots:
                    encoded[s] = (lo, n)

    def _extend_windows(
        self, audio: torch.Tensor, prev_pose: torch.Tensor, windows: list[tuple[int, float]], state: TransformerState
    ) -> torch.Tensor:
        """Frame t's pose (B, 4): both open crossfade windows extended by frame t in one batched pass.

        The window starting at frame j·h (h = K // 2) lives in slot j % 2 of every layer's cache and
        holds at most 2h frames; before frame h, slot 1 repeats window 0 (weight 0). Frame t enters
        each window at index t - (window start): the newest window's is t mod h, the older one's h
        more. Keys beyond a window's frames are stale (from its slot's previous window) and masked.
        With the audio ahead (the piece's offline, what is known live), a window is encoded at once
        when it opens, again if frame t lies beyond what was known then (`_open_window`), and only
        the decoder steps.
        """
        t, cache, ahead = state["t"], state["cache"], state["ahead"]
        h, device, batch = self.config.context // 2, audio.device, audio.shape[0]
        index, weights, starts = [t % h] * 2, [0.0, 0.0], [t - t % h] * 2  # per slot
        if t >= h:
            older = 1 - (t // h) % 2
            index[older] += h
            starts[older] -= h
        if ahead is not None:
            self._encode_known(ahead, state["ahead_from"], starts, index, state["encoded"], cache)
        for lo, weight in windows:
            weights[(lo // h) % 2] += weight
        index, weights = torch.tensor(index, device=device), torch.tensor(weights, device=device)  # (2,) each
        mask = (torch.arange(2 * h, device=device) <= index[:, None])[:, None, None]  # (2, 1, 1, 2h)
        mask = mask.repeat(batch, 1, 1, 1)  # (B·2, 1, 1, 2h)
        caches = iter([SlotCache(keys, values, index) for keys, values in cache])

        def both_windows(x: torch.Tensor) -> torch.Tensor:
            return x[:, None].expand(-1, 2, -1).reshape(batch * 2, 1, -1)  # (B·2, 1, d)

        place = self.position_embed.weight[t]  # (d,)
        if ahead is None:
            memory = self._encode(both_windows(self.audio_embed(audio) + place), mask, caches)  # (B·2, 1, d)
        else:
            memory = None  # all in the caches
            for _ in self.encoder.layers:
                next(caches)
        y = both_windows(self.pose_embed(prev_pose) + place)
        for block in self.decoder.layers:
            y = block(y, memory, mask, mask, next(caches), next(caches))
        out = torch.tanh(self.head(self.decoder.norm(y))) * math.pi  # (B·2, 1, 4)
        return (out.view(batch, 2, -1) * weights[:, None]).sum(1)  # (B, 4)

    def forward(
        self, audio: torch.Tensor, prev_poses: torch.Tensor, valid: torch.Tensor, start: torch.Tensor
    ) -> torch.Tensor:
        """Poses (B, T, 4) in radians of a batch of windows.

        audio (B, T, 438) normalised features; prev_poses (B, T, 4) the true (training) or generated
        poses shifted right by one, zero at a piece's frame 0; valid (B, T) bool, True at real frames,
        padding on the right only; start (B,) long, the piece frame of element 0 of each window.
        """
        return self.conditioned(audio, valid, start)(prev_poses)

    def conditioned(
        self, audio: torch.Tensor, valid: torch.Tensor, start: torch.Tensor
    ) -> Callable[[torch.Tensor], torch.Tensor]:
        """`forward` as a function of prev_poses alone, the encoder run once (training's rollout passes)."""
        t = audio.shape[1]
        positions = self.position_embed(window_positions(start, valid, self.config.max_positions))  # (B, T, d)
        src = self.dropout(self.audio_embed(audio) + positions)  # (B, T, d)
        keys = valid[:, None, None, :]  # (B, 1, 1, T) True = may attend
        causal = keys & torch.ones(t, t, dtype=torch.bool, device=audio.device).tril()  # (B, 1, T, T)
        # Causal in the audio too, by default (module docstring): frame j sees the music up to frame j only.
        c = self.config
        memory = self._encode(src, causal if c.causal_encoder else keys)  # (B, T, d)

        def decode(prev_poses: torch.Tensor) -> torch.Tensor:
            y = self.dropout(self.pose_embed(prev_poses) + positions)  # (B, T, d)
            for block in self.decoder.layers:
                y = block(y, memory, causal, causal if c.causal_cross_attention else keys)
            return torch.tanh(self.head(self.decoder.norm(y))) * math.pi  # (B, T, 4)

        return decode
