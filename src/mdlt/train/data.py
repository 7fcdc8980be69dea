"""Training data: a fold's pieces back to back (`TrackSet`) and the windows drawn from them (SPEC §5)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from mdlt.audio import Normaliser
from mdlt.data.schema import ANGLE_COLUMNS, read_table
from mdlt.folds import fold_sets
from mdlt.metrics import wrap_angle


@dataclass
class TrackSet:
    """Pieces back to back, for one-gather window sampling. F = total frames, P = pieces."""

    names: list[str]
    audio: torch.Tensor  # (F, 438) normalised features
    poses: torch.Tensor  # (F, 4) targets, wrapped to [-π, π)
    prev: torch.Tensor  # (F, 4) the previous frame's pose within the piece, zero at its frame 0
    offsets: torch.Tensor  # (P,) long, row of each piece's frame 0
    lengths: torch.Tensor  # (P,) long, frames per piece

    @classmethod
    def from_table(
        cls, table: pd.DataFrame, tracks: list[str], normaliser: Normaliser, columns: tuple[str, ...]
    ) -> TrackSet:
        """The rows of `tracks` (in that order, frames sorted) of a pairs table, normalised."""
        pieces = [table[table["track"] == name].sort_values("frame") for name in tracks]
        audio = normaliser.transform(np.concatenate([p[list(columns)].to_numpy() for p in pieces]))
        poses = wrap_angle(np.concatenate([p[list(ANGLE_COLUMNS)].to_numpy() for p in pieces])).astype(np.float32)
        lengths = torch.tensor([len(p) for p in pieces])
        offsets = torch.cumsum(lengths, 0) - lengths
        prev = np.zeros_like(poses)
        prev[1:] = poses[:-1]
        prev[offsets.numpy()] = 0.0  # the zero start pose at every piece's frame 0
        return cls(
            list(tracks), torch.from_numpy(audio), torch.from_numpy(poses), torch.from_numpy(prev), offsets, lengths
        )

    def piece(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Features (T, 438) and target poses (T, 4) of piece i."""
        rows = slice(int(self.offsets[i]), int(self.offsets[i] + self.lengths[i]))
        return self.audio[rows].numpy(), self.poses[rows].numpy()


@dataclass
class Windows:
    """A batch of training windows; B windows of K frames."""

    audio: torch.Tensor  # (B, K, 438), zero where padded
    prev: torch.Tensor  # (B, K, 4) pose input, zero where padded
    target: torch.Tensor  # (B, K, 4), zero where padded
    valid: torch.Tensor  # (B, K) bool, True at real frames (a prefix of each row)
    start: torch.Tensor  # (B,) long, absolute frame of element 0

    def to(self, device: torch.device) -> Windows:
        return Windows(*(getattr(self, f.name).to(device) for f in dataclasses.fields(self)))


def draw_window_ends(
    lengths: torch.Tensor, batch: int, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Random pieces (uniform over pieces) and an end frame uniform in [0, T-1] of each: (B,), (B,)."""
    piece = torch.randint(len(lengths), (batch,), generator=generator)
    end = (torch.rand(batch, generator=generator, dtype=torch.float64) * lengths[piece]).long()
    return piece, torch.minimum(end, lengths[piece] - 1)


def gather_windows(tracks: TrackSet, piece: torch.Tensor, end: torch.Tensor, context: int) -> Windows:
    """The windows [max(0, end-K+1), end] of the given pieces, right-padded to K = context."""
    start = (end - context + 1).clamp(min=0)  # (B,)
    valid = torch.arange(context)[None, :] < (end - start + 1)[:, None]  # (B, K)
    rows = tracks.offsets[piece, None] + start[:, None] + torch.arange(context)  # (B, K)
    rows = torch.where(valid, rows, 0)
    mask = valid[..., None]

    def take(values: torch.Tensor) -> torch.Tensor:
        return values[rows] * mask

    return Windows(take(tracks.audio), take(tracks.prev), take(tracks.poses), valid, start)


def sample_windows(tracks: TrackSet, batch: int, context: int, generator: torch.Generator) -> Windows:
    """One training batch (SPEC §5 sampler): random pieces and end frames, gathered at once."""
    return gather_windows(tracks, *draw_window_ends(tracks.lengths, batch, generator), context)


def drop_tempogram(batch: Windows, columns: torch.Tensor, share: float, generator: torch.Generator) -> None:
    """Replace the tempogram (`columns`, (438,) bool) of a random `share` of the windows by the middle
    of the normalised range, 0.5, in place (module docstring)."""
    dropped = torch.rand(len(batch.audio), generator=generator) < share  # (B,)
    batch.audio[dropped[:, None, None] & columns & batch.valid[..., None]] = 0.5


def load_fold(pairs_path: str | Path, folds_path: str | Path, fold: int) -> tuple[pd.DataFrame, dict]:
    """The pairs table and fold number `fold` of the folds file, with its tracks checked against the table."""
    chosen = fold_sets(folds_path, fold)
    table = read_table(pairs_path, "pairs")
    missing = sorted(set(chosen["train"] + chosen["select"] + chosen["test"]) - set(table["track"].unique()))
    if missing:
        raise ValueError(
            f"{folds_path}: fold {chosen['name']} names track(s) {missing} that {pairs_path} does not hold"
        )
    return table, chosen
