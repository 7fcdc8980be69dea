"""The deployment chain's steps (`mdlt.deploy.chain` composes them; nothing else should).

Each takes joint angles (T, J) in radians at the piece's fps and gives angles of the same shape. None
of them is the model: they are what the robot's side does to any trajectory, a model's or a baseline's.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from mdlt.audio.recipe import FeatureConfig, with_weak_edge_beats
from mdlt.baselines import mean_pose
from mdlt.metrics import wrap_angle
from mdlt.robot.safety import Limits


def smooth(poses: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Joint angles (T, 4) after a zero-phase Gaussian of σ = `sigma_frames` along time (0: unchanged).

    Offline it needs the frames on both sides (live: `StreamingSmoother`); it is not fed back to the
    model. Angles are unwrapped first
    and wrapped back to (-π, π], so a joint crossing ±π is not smeared across the circle.
    """
    if sigma_frames < 0:
        raise ValueError(f"smoothing must be >= 0 frames, got {sigma_frames}")
    if sigma_frames == 0 or len(poses) < 2:
        return poses
    smoothed = gaussian_filter1d(np.unwrap(np.asarray(poses, np.float64), axis=0), sigma_frames, axis=0, mode="nearest")
    return np.angle(np.exp(1j * smoothed)).astype(poses.dtype)


def beats_to_ease(
    onset: np.ndarray, beats: np.ndarray, recipe: FeatureConfig, strength: float, weak_edge_beats: bool
) -> np.ndarray:
    """The frames `ease_into_beats` eases into: the features' `beat` column's (`beats`), with the weak beats
    of a quiet intro and ending found from their `onset` column (`mdlt.audio.with_weak_edge_beats` with the
    features' `recipe`) when the easing is on (`strength` > 0) and `weak_edge_beats` asks for them."""
    if not (strength and weak_edge_beats):
        return beats  # the untrimmed beat tracker runs only where its beats are eased into
    return with_weak_edge_beats(onset, beats, recipe)


def ease_into_beats(
    poses: np.ndarray, beats: np.ndarray, strength: float, dynamics: tuple[np.ndarray, np.ndarray] | None = None
) -> np.ndarray:
    """Joint angles (T, J) re-timed within each interval between consecutive music beats (frame
    indices), so that the arm slows into every beat and speeds up between (0: unchanged).

    Frame t between beats b and b + L shows the pose of time τ = b + L·(x − a(x)·sin(2πx)/(2π)),
    x = (t − b)/L, where a(x) goes smoothly (a smoothstep) from the strength α_b of beat b to that of
    the next beat: every beat keeps its pose (the path and where the arm is on each beat do not change,
    only the timing inside the beat), the speed at beat b is (1 − α_b) times the motion's own, the
    speed between up to (1 + α) times, and τ's first two derivatives are continuous across every beat
    between the first and the last, so no step in acceleration is added there. Frames before the first
    and after the last beat are unchanged. Every beat starts at α = `strength`. With `dynamics`
    (largest step, largest change of step per joint: `arm_dynamics`), the two beats around each
    interval where the easing puts a frame beyond them that the angles did not have get their α
    halved, up to three times and then 0, beat by beat, so a fast passage eases less and the rest of
    the piece as much as asked; if the piece still has more frames beyond them than it had, it is left
    as it is. An offline inference setting (`deploy.beat_easing`): it needs the
    frames up to the next beat, and the beats of the whole piece (the features' `beat`).
    """
    if not 0 <= strength <= 1:
        raise ValueError(f"beat easing must be in [0, 1], got {strength}")
    n = len(poses)
    beats = np.unique(np.asarray(beats, dtype=np.int64))
    beats = beats[(beats >= 0) & (beats < n)]
    if strength == 0 or len(beats) < 2:
        return poses
    t = np.arange(n, dtype=np.float64)
    inside = (t > beats[0]) & (t < beats[-1])
    k = np.searchsorted(beats, t[inside], side="right") - 1  # the beat each inside frame follows
    start, length = beats[k], np.diff(beats)[k]
    x = (t[inside] - start) / length
    blend = x * x * (3 - 2 * x)  # from this beat's strength to the next's, flat at both ends
    unwrapped = np.unwrap(np.asarray(poses, np.float64), axis=0)  # a joint crossing ±π is not cut short

    def eased(alpha: np.ndarray) -> np.ndarray:
        a = alpha[k] + (alpha[k + 1] - alpha[k]) * blend
        tau = t.copy()
        tau[inside] = start + length * (x - a * np.sin(2 * np.pi * x) / (2 * np.pi))
        return np.stack([np.interp(tau, t, unwrapped[:, j]) for j in range(unwrapped.shape[1])], axis=1)

    alpha = np.full(len(beats), float(strength))
    had = beyond_mask(unwrapped, dynamics)
    out = eased(alpha)
    for _ in range(5):  # rounds of halving: a beat goes from `strength` to 0 in four
        added = np.flatnonzero(beyond_mask(out, dynamics) & ~had)
        if not len(added):
            break
        before = np.clip(np.searchsorted(beats, added, side="right") - 1, 0, len(beats) - 2)
        around = np.unique(np.concatenate([before, before + 1]))
        alpha[around] = np.where(alpha[around] > strength / 8 * (1 + 1e-9), alpha[around] / 2, 0.0)
        out = eased(alpha)
    if frames_beyond(out, dynamics) > frames_beyond(unwrapped, dynamics):
        return poses
    return np.angle(np.exp(1j * out)).astype(poses.dtype)


def _beyond(poses: np.ndarray, dynamics: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Which steps (T + 1,: into frame i, i = 0..T) and changes of step (T,: at frame i) of the
    unwrapped angles (T, J) are past `dynamics`, the arm at rest before the first frame and after the last."""
    max_step, max_change = (np.asarray(d, np.float64) * (1 + 1e-9) for d in dynamics)
    resting = np.concatenate([poses[:1], poses, poses[-1:]])
    return (
        np.any(np.abs(np.diff(resting, axis=0)) > max_step, axis=1),
        np.any(np.abs(np.diff(resting, 2, axis=0)) > max_change, axis=1),
    )


def beyond_mask(poses: np.ndarray, dynamics: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
    """(T,) whether each frame of the unwrapped angles (T, J) is reached or left by a step, or changes
    step, past `dynamics` (`arm_dynamics`); all False without."""
    if dynamics is None:
        return np.zeros(len(poses), dtype=bool)
    step, change = _beyond(poses, dynamics)
    return step[:-1] | step[1:] | change


def frames_beyond(poses: np.ndarray, dynamics: tuple[np.ndarray, np.ndarray] | None) -> int:
    """Frames of the unwrapped angles (T, J) past the largest step or change of step per joint of
    `dynamics` (`arm_dynamics`), the arm at rest before the first frame and after the last (as the
    safety filter plays it); 0 without."""
    if dynamics is None:
        return 0
    step, change = _beyond(poses, dynamics)
    return int(step.sum()) + int(change.sum())


@dataclass(frozen=True)
class WideningConfig:
    """`widen_slow_moves`' settings (params.yaml `deploy.widening`)."""

    floor: float = 0.8  # the arm's spread is widened to at least this share of the training dances'; 0 = off
    seconds: float = 1.0  # σ (s) of the Gaussian that takes the slow moves (the arm's centre) from the motion
    max_gain: float = 16.0  # the slow moves are scaled by at most this factor

    def __post_init__(self) -> None:
        if not (
            0 <= self.floor < float("inf") and 0 < self.seconds < float("inf") and 1 <= self.max_gain < float("inf")
        ):
            raise ValueError(f"widening needs floor >= 0, seconds > 0 and max_gain >= 1 (finite), got {self}")


def dance_spread(dances: Sequence[np.ndarray]) -> np.ndarray:
    """Each joint's spread (J,) over every frame of `dances` (each (T, J), radians): the root mean
    square of its wrapped distance from the joint's circular mean (`mdlt.baselines.mean_pose`)."""
    frames = np.concatenate([np.asarray(d, np.float64) for d in dances])
    return np.sqrt(np.mean(wrap_angle(frames - mean_pose([frames])) ** 2, axis=0))


def widen_slow_moves(
    poses: np.ndarray,
    spread: np.ndarray,
    config: WideningConfig,
    fps: float,
    dynamics: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Joint angles (T, J) with their slow moves scaled up until the arm's spread reaches `config.floor`
    of `spread` (the training dances', `dance_spread`); floor 0: unchanged.

    The slow moves are a zero-phase Gaussian of σ = `config.seconds` of the (unwrapped) angles less its
    mean: the drift of the arm's centre from section to section. What is left, the motion on the scale
    of beats, is kept as it is; so are the first and the last frame, the widening fading in and out
    over 2σ (the arm starts and ends where and as it did). The spread is all joints' together (the
    square root of the summed variances), so the joints keep their proportions. A model trained to the
    mean of the dances the music allows moves its centre less than any one of them: this gives back
    amplitude, not timing or direction. The gain is at least 1 (a motion wide enough stays as it is) and
    at most `config.max_gain`. With `dynamics` (`arm_dynamics`), the gain's excess over 1 is halved, up
    to three times, until the widening puts no more frames beyond them than the angles had; else the
    angles are left as they are. An offline inference setting: it needs the whole piece.
    """
    n = len(poses)
    if config.floor == 0 or n < 2:
        return poses
    sigma = config.seconds * fps
    unwrapped = np.unwrap(np.asarray(poses, np.float64), axis=0)
    slow = gaussian_filter1d(unwrapped, sigma, axis=0, mode="nearest")
    ramp = max(1, min(n // 2, round(2 * sigma)))
    fade = np.ones(n)
    fade[:ramp] = np.sin(0.5 * np.pi * np.arange(ramp) / ramp) ** 2
    fade[n - ramp :] = np.minimum(fade[n - ramp :], fade[:ramp][::-1])
    moves = (slow - slow.mean(axis=0)) * fade[:, None]
    # The spread² of poses + e·moves is V + 2e·C + e²·M (V, M: the summed variances of the poses and the
    # moves, C: their summed covariance); the excess gain e that meets the floor solves it.
    own, added = unwrapped - unwrapped.mean(axis=0), moves - moves.mean(axis=0)
    v, c, m = (float(np.sum(a * b)) / n for a, b in ((own, own), (own, added), (added, added)))
    target = (config.floor * np.linalg.norm(spread)) ** 2
    if m <= 1e-12 or v >= target:
        return poses
    excess = min((-c + np.sqrt(c**2 + m * (target - v))) / m, config.max_gain - 1)
    allowed = frames_beyond(unwrapped, dynamics)
    for e in excess / 2.0 ** np.arange(4):
        out = unwrapped + e * moves
        if frames_beyond(out, dynamics) <= allowed:
            return np.angle(np.exp(1j * out)).astype(poses.dtype)
    return poses


def arm_dynamics(robot, fraction: float, fps: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The largest step and change of step per frame (`project_dynamics`' `dynamics`) for `fraction` of
    the q1..q4 velocity and acceleration limits of `robot` (a RobotConfig) at `fps`; None for 0 (off)."""
    return Limits.from_robot(robot, joints=4, fraction=fraction).per_frame(fps) if fraction else None


def project_dynamics(
    poses: np.ndarray,
    dynamics: tuple[np.ndarray, np.ndarray] | None,
    state: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Joint angles (T, J) with each frame moved to the nearest pose the arm reaches from the previous
    output frame within `dynamics` (largest step, largest change of step per joint: `arm_dynamics`), from
    rest at the first frame; None: unchanged. Angles are unwrapped first, so a joint crossing ±π is a
    small step, and wrapped back. Causal (frame t sees frames up to t only): `project_step` runs it
    frame by frame with the same result."""
    if dynamics is None or not len(poses):
        return poses
    out, _ = project_step(np.asarray(poses, np.float64), dynamics, state)
    return out.astype(np.asarray(poses).dtype)


def project_step(
    poses: np.ndarray,
    dynamics: tuple[np.ndarray, np.ndarray],
    state: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """`project_dynamics` of the next frames (k, J), continuing from `state` (None: the start), and the
    state after them: the last input and output frames, unwrapped, and the step into the output's."""
    max_step, max_change = (np.asarray(d, np.float64) for d in dynamics)
    unwrapped = np.unwrap(np.asarray(poses, np.float64), axis=0)
    if state is None:
        last_in, last_out, step = unwrapped[0], unwrapped[0], np.zeros(unwrapped.shape[1])
    else:  # the frames unwrapped next to the last input, as np.unwrap of the whole piece would
        last_in, last_out, step = state
        unwrapped += np.round((last_in - unwrapped[0]) / (2 * np.pi)) * 2 * np.pi
        unwrapped = np.unwrap(np.concatenate([last_in[None], unwrapped]), axis=0)[1:]
    out = np.empty_like(unwrapped)
    for t in range(len(unwrapped)):
        if state is None and t == 0:
            out[0] = unwrapped[0]
            continue
        prev = out[t - 1] if t else last_out
        wanted = np.clip(unwrapped[t] - prev, step - max_change, step + max_change)
        step = np.clip(wanted, -max_step, max_step)
        out[t] = prev + step
    return np.angle(np.exp(1j * out)), (unwrapped[-1], out[-1], step)


class StreamingSmoother:
    """`smooth` frame by frame: frame i is final once frame i + r has been pushed, r the reach of its
    Gaussian (scipy's: int(4σ + 0.5) frames), and then equals the offline smoothing of the same poses
    (the edges as offline: the first frames see the start, the last ones are given out at the end)."""

    def __init__(self, sigma_frames: float) -> None:
        if sigma_frames < 0:
            raise ValueError(f"smoothing must be >= 0 frames, got {sigma_frames}")
        self.sigma = float(sigma_frames)
        self.reach = int(4.0 * self.sigma + 0.5) if self.sigma else 0
        self.buffer: np.ndarray | None = None  # the poses from frame `first` on, all the next frame's Gaussian needs
        self.first = 0
        self.emitted = 0  # frames given out so far

    def push(self, poses: np.ndarray, final: bool = False) -> np.ndarray:
        """The smoothed frames that became final with `poses` (k, J) newly pushed; at `final`, all the rest."""
        poses = np.asarray(poses, np.float64)
        self.buffer = poses if self.buffer is None else np.concatenate([self.buffer, poses])
        total = self.first + len(self.buffer)
        stop = total if final else max(self.emitted, total - self.reach)
        if stop == self.emitted:
            return self.buffer[:0]
        lo, hi = max(0, self.emitted - self.reach), min(total, stop + self.reach)  # what their Gaussians reach
        out = smooth(self.buffer[lo - self.first : hi - self.first], self.sigma)[self.emitted - lo : stop - lo]
        self.emitted = stop
        keep = max(0, stop - self.reach)  # memory stays bounded however long the stream
        self.buffer, self.first = self.buffer[keep - self.first :], keep
        return out
