"""The motion form every data-set reader returns, so later stages do not care where it came from."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_SMPL_JOINTS = 24


@dataclass(frozen=True)
class Motion:
    """An SMPL pose sequence.

    poses:      (N, 24, 3) float32, axis-angle rotation of each SMPL joint relative to its parent
                (joint 0 is the global orientation).
    trans:      (N, 3) float32, pelvis translation in metres, y up.
    fps:        frame rate of the sequence.
    timestamps: (N,) int64 microseconds of each frame when the data set records them, else None.
    """

    name: str
    poses: np.ndarray
    trans: np.ndarray
    fps: float
    timestamps: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.poses)
        if self.poses.shape != (n, N_SMPL_JOINTS, 3):
            raise ValueError(f"{self.name}: poses must be (N, 24, 3), got {self.poses.shape}")
        if self.trans.shape != (n, 3):
            raise ValueError(f"{self.name}: trans must be ({n}, 3), got {self.trans.shape}")
        if self.timestamps is not None and self.timestamps.shape != (n,):
            raise ValueError(f"{self.name}: {len(self.timestamps)} timestamps for {n} motion frames")
        if self.fps <= 0:
            raise ValueError(f"{self.name}: fps must be positive, got {self.fps}")

    @property
    def n_frames(self) -> int:
        return len(self.poses)

    def frame_times(self) -> np.ndarray:
        """Seconds of each frame: the recorded timestamps when present, else frame / fps."""
        if self.timestamps is not None:
            return self.timestamps.astype(np.float64) * 1e-6
        return np.arange(self.n_frames, dtype=np.float64) / self.fps
