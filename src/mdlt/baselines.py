"""The three baselines every model is scored against (SPEC §6), from the training pieces only.

mean_pose          the circular mean of every training frame, per joint, held still
random_dance       a stretch of a randomly chosen training dance, as long as the track (seeded)
nearest_neighbour  retrieval on audio: each window of `nn_window` frames of the music takes the poses
                   under the training window (any start, any training track) whose normalised
                   audio features are nearest (summed squared distance over the window's frames);
                   the poses jump where windows meet, which costs it on the kinetic and feasibility metrics
"""

from __future__ import annotations

import numpy as np

BASELINES = ("mean_pose", "random_dance", "nearest_neighbour")


def mean_pose(train_angles: list[np.ndarray]) -> np.ndarray:
    """Circular mean per joint (J,) over every training frame (a wrapped angle has no plain mean)."""
    frames = np.concatenate(train_angles)
    return np.arctan2(np.sin(frames).mean(0), np.cos(frames).mean(0))


def random_dance(train_angles: list[np.ndarray], lengths: list[int], rng: np.random.Generator) -> list[np.ndarray]:
    """For each length n, a stretch of n frames of a randomly chosen training dance: a training track
    at least n frames long, from a random start (a real, unbroken dance); only when none is that long,
    a random track from its start, tiled (which jumps back at each repeat)."""
    out = []
    for n in lengths:
        long_enough = [q for q in train_angles if len(q) >= n]
        if long_enough:
            q = long_enough[rng.integers(len(long_enough))]
            start = int(rng.integers(len(q) - n + 1))
            out.append(q[start : start + n])
        else:
            q = train_angles[rng.integers(len(train_angles))]
            out.append(np.resize(q, (n, q.shape[1])))
    return out


def nearest_neighbour(
    train_features: list[np.ndarray], train_angles: list[np.ndarray], features: list[np.ndarray], window: int
) -> list[np.ndarray]:
    """Poses retrieved by audio: each consecutive `window` of a piece's normalised features takes the
    poses under the nearest training window of the same length (summed squared feature distance)."""
    out = []
    for query in features:
        # frame-to-frame squared distances to each training track, computed once per piece
        dists = [
            np.maximum((query**2).sum(1)[:, None] + (tf**2).sum(1)[None, :] - 2 * query @ tf.T, 0.0)
            for tf in train_features
        ]
        pieces = []
        for start in range(0, len(query), window):
            n = min(window, len(query) - start)
            best_cost, best = np.inf, None
            for d, angles in zip(dists, train_angles):
                starts = d.shape[1] - n + 1
                if starts < 1:
                    continue
                cost = np.zeros(starts)
                for k in range(n):  # sum along the diagonals: window frame k against training frame j + k
                    cost += d[start + k, k : k + starts]
                j = int(np.argmin(cost))
                if cost[j] < best_cost:
                    best_cost, best = cost[j], angles[j : j + n]
            if best is None:
                raise ValueError(f"nearest_neighbour: no training track has {n} frames")
            pieces.append(best)
        out.append(np.concatenate(pieces))
    return out
