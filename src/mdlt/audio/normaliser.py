"""The per-column min–max normaliser of the features, fitted on a fold's training pieces only."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mdlt.data.schema import FEATURE_COLUMNS
from mdlt.fileio import atomic_path

__all__ = ["Normaliser"]


@dataclass(frozen=True, eq=False)
class Normaliser:
    """Per-column min–max scaling to [0.1, 0.9], fitted on the training pieces only.

    `transform` maps each column's fitted minimum to `target[0]` and maximum to `target[1]`
    linearly. It does NOT clip: new music (or a validation piece) may leave the fitted range, and
    its values then fall outside the target range in proportion. A column that was constant in the
    fitted frames (within float32 rounding, see `constant`) carries no information; it maps to the
    middle of the target range (0.5) whatever its value, with no division by zero.
    """

    low: np.ndarray  # (C,) float64 per-column minimum of the fitted frames
    high: np.ndarray  # (C,) float64 per-column maximum
    target: tuple[float, float] = (0.1, 0.9)

    def __post_init__(self) -> None:
        low, high = np.asarray(self.low, np.float64), np.asarray(self.high, np.float64)
        if low.ndim != 1 or low.shape != high.shape or not low.size:
            raise ValueError(f"Normaliser: low and high must be equal-length vectors, got {low.shape} and {high.shape}")
        if not (np.isfinite(low).all() and np.isfinite(high).all() and (high >= low).all()):
            raise ValueError("Normaliser: low and high must be finite with high >= low")
        t_low, t_high = self.target
        if not t_low < t_high:
            raise ValueError(f"Normaliser: target must be (low, high) with low < high, got {self.target}")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        object.__setattr__(self, "target", (float(t_low), float(t_high)))

    @property
    def constant(self) -> np.ndarray:
        """Columns whose fitted values differ by no more than float32 rounding (4 ulp) at their
        magnitude, taken as at least 1, the scale of the features (the tempogram's lag 0 is 1).

        So a column of rounding noise around 0 counts as constant too, e.g. the tempogram's last lag,
        exactly 0 but for FFT rounding (~1e-16): stretched to [0.1, 0.9] it would be pure noise.
        """
        magnitude = np.maximum(1.0, np.maximum(np.abs(self.low), np.abs(self.high)))
        return self.high - self.low <= 4 * np.finfo(np.float32).eps * magnitude

    @classmethod
    def fit(cls, frames: np.ndarray, target: tuple[float, float] = (0.1, 0.9)) -> Normaliser:
        """Fit on (N, C) frames: the training pieces' rows, never validation ones."""
        frames = _check_frames(frames)
        return cls(frames.min(axis=0).astype(np.float64), frames.max(axis=0).astype(np.float64), target)

    @classmethod
    def fit_tracks(
        cls,
        table: pd.DataFrame,
        tracks: Sequence[str],
        columns: Sequence[str] = FEATURE_COLUMNS,
        target: tuple[float, float] = (0.1, 0.9),
    ) -> Normaliser:
        """Fit on the rows of `tracks` only (e.g. a fold's training pieces) of a features table."""
        if not tracks:
            raise ValueError("Normaliser: no tracks to fit on")
        missing = sorted(set(tracks) - set(table["track"].unique()))
        if missing:
            raise ValueError(f"Normaliser: tracks {missing} are not in the table")
        rows = table["track"].isin(list(tracks)).to_numpy()
        return cls.fit(table.loc[rows, list(columns)].to_numpy(), target)

    def transform(self, frames: np.ndarray) -> np.ndarray:
        """(N, C) frames scaled column by column, float32 (computed in float64, in blocks)."""
        frames = _check_frames(frames, len(self.low))
        t_low, t_high = self.target
        constant = self.constant
        span = np.where(constant, 1.0, self.high - self.low)
        width = np.where(constant, 0.0, t_high - t_low)
        offset = np.where(constant, (t_low + t_high) / 2, t_low)
        out = np.empty(frames.shape, np.float32)
        for start in range(0, len(frames), 8192):  # bounds the float64 temporaries
            block = frames[start : start + 8192].astype(np.float64)
            out[start : start + 8192] = (block - self.low) / span * width + offset
        return out

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (floats round-trip exactly)."""
        return {
            "kind": "mdlt.Normaliser",
            "version": 1,
            "target": list(self.target),
            "low": self.low.tolist(),
            "high": self.high.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Normaliser:
        if not isinstance(data, dict) or data.get("kind") != "mdlt.Normaliser":
            raise ValueError("not a saved mdlt.Normaliser (missing kind: mdlt.Normaliser)")
        missing = [k for k in ("target", "low", "high") if k not in data]
        if missing:
            raise ValueError(f"saved Normaliser lacks {missing}")
        return cls(np.asarray(data["low"], np.float64), np.asarray(data["high"], np.float64), tuple(data["target"]))

    def save(self, path: str | Path) -> Path:
        """Write as JSON, atomically."""
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(self.to_dict()) + "\n")
        return Path(path)

    @classmethod
    def load(cls, path: str | Path) -> Normaliser:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such normaliser file")
        try:
            return cls.from_dict(json.loads(path.read_text()))
        except (ValueError, TypeError, RecursionError) as err:  # json.JSONDecodeError is a ValueError
            raise ValueError(f"{path}: {err}") from err


def _check_frames(frames: np.ndarray, n_columns: int | None = None) -> np.ndarray:
    frames = np.asarray(frames)
    if frames.ndim != 2 or not len(frames):
        raise ValueError(f"Normaliser: expected (frames, columns) with at least one frame, got shape {frames.shape}")
    if n_columns is not None and frames.shape[1] != n_columns:
        raise ValueError(f"Normaliser: fitted on {n_columns} columns, got {frames.shape[1]}")
    if not np.isfinite(frames).all():
        raise ValueError("Normaliser: frames contain NaN or infinite values")
    return frames
