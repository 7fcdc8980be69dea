"""Evaluation metrics (SPEC §6). All angles in radians; trajectories are (T, 4) arrays of q1..q4."""

from __future__ import annotations

import warnings

import numpy as np
from scipy import linalg

from mdlt.robot.ur3 import dh_forward


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-π, π)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def aje(predicted: np.ndarray, true: np.ndarray) -> float:
    """Average joint error (the paper's AJE): RMS of the wrapped angle differences over frames and joints."""
    predicted, true = np.asarray(predicted, dtype=np.float64), np.asarray(true, dtype=np.float64)
    if predicted.shape != true.shape or predicted.ndim != 2:
        raise ValueError(f"aje: shapes must match and be (T, J), got {predicted.shape} and {true.shape}")
    return float(np.sqrt(np.mean(wrap_angle(predicted - true) ** 2)))


def frechet_distance(mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray) -> float:
    """Fréchet distance between two Gaussians; rank-deficient covariances are handled (real part of sqrtm)."""
    mu1, mu2 = np.atleast_1d(mu1).astype(np.float64), np.atleast_1d(mu2).astype(np.float64)
    sigma1, sigma2 = np.atleast_2d(sigma1).astype(np.float64), np.atleast_2d(sigma2).astype(np.float64)
    with warnings.catch_warnings():  # a singular product is expected (a still pose, few clips)
        warnings.simplefilter("ignore", linalg.LinAlgWarning)
        covmean = linalg.sqrtm(sigma1 @ sigma2)
        if not np.isfinite(covmean).all():  # regularise slightly, as the FID reference does
            offset = np.eye(len(sigma1)) * 1e-6
            covmean = linalg.sqrtm((sigma1 + offset) @ (sigma2 + offset))
    distance = np.sum((mu1 - mu2) ** 2) + np.trace(sigma1) + np.trace(sigma2) - 2.0 * np.trace(np.real(covmean))
    return float(max(distance, 0.0))


def fid_paper(predicted: np.ndarray, true: np.ndarray) -> float:
    """The paper's FID of one piece: Fréchet distance of Gaussians fitted to its (T, 4) pose frames, rad²."""
    predicted, true = np.asarray(predicted, dtype=np.float64), np.asarray(true, dtype=np.float64)
    if predicted.ndim != 2 or predicted.shape[1] != true.shape[1] or len(predicted) < 2 or len(true) < 2:
        raise ValueError(f"fid_paper: need (T, J) arrays with T >= 2, got {predicted.shape} and {true.shape}")
    return frechet_distance(
        predicted.mean(0), np.cov(predicted, rowvar=False), true.mean(0), np.cov(true, rowvar=False)
    )


# --- Dance quality: kinetic features, FID_k and Div_k, beat alignment -------------------------


def _checked_trajectory(q: np.ndarray, what: str = "trajectory", min_frames: int = 2) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or len(q) < min_frames or not np.isfinite(q).all():
        raise ValueError(f"{what}: expected finite (T >= {min_frames}, J) angles, got shape {q.shape}")
    return q


def derivatives(q: np.ndarray, fps: float, order: int) -> np.ndarray:
    """The `order`-th time derivative (T - order, J) of angles (T, J) by finite differences.

    The first difference is wrapped to [-π, π), so a step across ±π is a small move, not a turn.
    """
    if fps <= 0 or order < 1:
        raise ValueError(f"derivatives: need fps > 0 and order >= 1, got {fps} and {order}")
    q = _checked_trajectory(q, min_frames=order + 1)
    d = wrap_angle(np.diff(q, axis=0)) * fps
    for _ in range(order - 1):
        d = np.diff(d, axis=0) * fps
    return d


def end_effector_positions(q: np.ndarray, wrists: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """UR3 flange positions (T, 3), metres, of arm angles q1..q4 (T, 4), by DH forward kinematics."""
    q = _checked_trajectory(q, min_frames=1)
    full = np.hstack([q, np.broadcast_to(np.asarray(wrists, np.float64), (len(q), 2))])
    return dh_forward(full)[:, 5, :3, 3]


def kinetic_features(q: np.ndarray, fps: float, wrists: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Clip-level kinetic features of the arm (2J + 1,): per joint the mean squared angular velocity
    (rad²/s²) and mean squared angular acceleration (rad²/s⁴), then the mean end-effector speed (m/s)."""
    q = _checked_trajectory(q, "kinetic_features", min_frames=3)
    velocity, acceleration = derivatives(q, fps, 1), derivatives(q, fps, 2)
    speed = np.linalg.norm(np.diff(end_effector_positions(q, wrists), axis=0), axis=1) * fps
    return np.concatenate([np.mean(velocity**2, axis=0), np.mean(acceleration**2, axis=0), [speed.mean()]])


def clip_features(
    trajectories: list[np.ndarray], fps: float, clip_frames: int, wrists: tuple[float, float] = (0.0, 0.0)
) -> np.ndarray:
    """Kinetic features (n_clips, 2J + 1) of consecutive, non-overlapping clips of `clip_frames`
    frames cut from each trajectory (a shorter remainder is dropped; a trajectory shorter than one clip
    is one clip if it has at least 3 frames)."""
    if clip_frames < 3:
        raise ValueError(f"clip_features: clips need at least 3 frames, got {clip_frames}")
    features = []
    for q in trajectories:
        n_clips = max(1, len(q) // clip_frames)
        for k in range(n_clips):
            clip = q[k * clip_frames : (k + 1) * clip_frames]
            if len(clip) >= 3:
                features.append(kinetic_features(clip, fps, wrists))
    if not features:
        raise ValueError("clip_features: no trajectory has 3 frames or more")
    return np.stack(features)


def _zscore(features: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Features standardised by the reference's per-column mean and std (a constant column: std 1)."""
    std = reference.std(axis=0)
    return (features - reference.mean(axis=0)) / np.where(std > 1e-12, std, 1.0)


def fid_k(generated: np.ndarray, reference: np.ndarray) -> float:
    """FID_k: Fréchet distance of Gaussians fitted to clip features (n, F), both z-scored by the
    reference clips' statistics. Needs at least 2 clips on each side (the covariance may be rank-deficient).

    `reference` is meant to be the clip features of the fold's TRAINING dances, as Bailando and FACT
    take their statistics from the training motions, not the few test clips.
    """
    generated, reference = np.atleast_2d(generated), np.atleast_2d(reference)
    if len(generated) < 2 or len(reference) < 2 or generated.shape[1] != reference.shape[1]:
        raise ValueError(
            f"fid_k: need (n >= 2, F) clip features on both sides, got {generated.shape} and {reference.shape}"
        )
    g, r = _zscore(generated, reference), _zscore(reference, reference)
    return frechet_distance(g.mean(0), np.cov(g, rowvar=False), r.mean(0), np.cov(r, rowvar=False))


def div_k(features: np.ndarray, reference: np.ndarray) -> float:
    """Div_k: mean Euclidean distance between all pairs of clips (n, F), z-scored by the reference
    clips' statistics (so the generated and the true diversity are on one scale).

    `reference` is meant to be the clip features of the fold's TRAINING dances (Bailando/FACT:
    statistics from the training motions), not the few test clips.
    """
    z = _zscore(np.atleast_2d(features), np.atleast_2d(reference))
    if len(z) < 2:
        raise ValueError(f"div_k: need at least 2 clips, got {len(z)}")
    distances = np.sqrt(np.maximum(((z[:, None, :] - z[None, :, :]) ** 2).sum(-1), 0.0))
    return float(distances[np.triu_indices(len(z), 1)].mean())


def arm_speed(q: np.ndarray, sigma: float = 5.0) -> np.ndarray:
    """(T - 1,) mean angular speed in rad per frame: the wrapped frame-to-frame change averaged over
    joints (sampled between frames t and t+1), Gaussian-smoothed over σ frames (0: raw)."""
    from scipy.ndimage import gaussian_filter1d

    q = _checked_trajectory(q, "arm_speed", min_frames=2)
    speed = np.abs(wrap_angle(np.diff(q, axis=0))).mean(axis=1)
    return gaussian_filter1d(speed, sigma, mode="nearest") if sigma > 0 else speed


def motion_beats(q: np.ndarray, sigma: float = 5.0) -> np.ndarray:
    """Frame indices of motion beats: local minima of `arm_speed(q, sigma)`, attributed to frame t+1;
    a flat minimum counts once, at its middle."""
    from scipy.signal import find_peaks

    minima, _ = find_peaks(-arm_speed(q, sigma))  # unlike a strict comparison, finds flat minima (a symmetric turn)
    return minima + 1


def _mean_gaussian_to_nearest(points: np.ndarray, targets: np.ndarray, sigma: float) -> float:
    """Mean over `points` of exp(-d² / (2σ²)), d the distance to the nearest of `targets` (both non-empty)."""
    targets = np.sort(targets)
    right = np.clip(np.searchsorted(targets, points), 0, len(targets) - 1)
    left = np.clip(right - 1, 0, len(targets) - 1)
    d = np.minimum(np.abs(points - targets[left]), np.abs(points - targets[right]))
    return float(np.mean(np.exp(-(d**2) / (2 * sigma**2))))


def beat_alignment(music_beats: np.ndarray, motion_beat_frames: np.ndarray, sigma: float = 3.0) -> float:
    """BAS, reported as bas_music: Bailando (Siyao et al. 2022, its metrics code,
    lisiyao21/Bailando `utils/beat_align_score.py`): mean over MUSIC beats (frame indices) of
    exp(-d² / (2σ²)), d the distance in frames to the nearest motion beat. The motion beats it is
    given are those of `motion_beats(q, sigma=5)` (Gaussian-smoothed mean angular speed minima).
    0 when there are no motion beats; NaN when there are no music beats (undefined)."""
    music = np.asarray(music_beats, dtype=np.float64).ravel()
    motion = np.asarray(motion_beat_frames, dtype=np.float64).ravel()
    if len(music) == 0:
        return float("nan")
    if len(motion) == 0:
        return 0.0
    return _mean_gaussian_to_nearest(music, motion, sigma)


def motion_beats_aistpp(q: np.ndarray, order: int = 10) -> np.ndarray:
    """Motion beats as the AIST++/FACT code finds them (`motion_peak_onehot`, google-research/mint
    `tools/calculate_beat_scores.py`), returned as frame indices.

    The velocity envelope is, per frame, the sum over joints of the velocity magnitude, with
    velocity[0] = 0 and velocity[t] = q[t] - q[t-1] (for joint angles: the wrapped difference's
    absolute value per joint); the beats are `scipy.signal.argrelextrema(envelope, np.less,
    order=order)`: strict minima over `order` frames either side (10 for 60 fps). Frames within
    `order` of the start never qualify (envelope[0] = 0), nor does a flat minimum of equal values.
    """
    from scipy.signal import argrelextrema

    if order < 1:
        raise ValueError(f"motion_beats_aistpp: order must be >= 1, got {order}")
    q = _checked_trajectory(q, "motion_beats_aistpp", min_frames=2)
    envelope = np.zeros(len(q))
    envelope[1:] = np.abs(wrap_angle(np.diff(q, axis=0))).sum(axis=1)
    return argrelextrema(envelope, np.less, order=order)[0]


def bas_motion(music_beats: np.ndarray, motion_beat_frames: np.ndarray, sigma: float = 3.0) -> float:
    """BAS as the AIST++/FACT code computes it (`alignment_score`, google-research/mint
    `tools/calculate_beat_scores.py`): mean over MOTION beats of exp(-d² / (2σ²)), d the distance in
    frames to the nearest music beat. 0.0 when there are no motion beats (checked first, as that
    code does); NaN when there are no music beats (that code fails there)."""
    music = np.asarray(music_beats, dtype=np.float64).ravel()
    motion = np.asarray(motion_beat_frames, dtype=np.float64).ravel()
    if len(motion) == 0:
        return 0.0
    if len(music) == 0:
        return float("nan")
    return _mean_gaussian_to_nearest(motion, music, sigma)


def beat_lock(music_beats: np.ndarray, motion_beat_frames: np.ndarray, n_frames: int, sigma: float = 3.0) -> float:
    """Beat lock (SPEC §6): `beat_alignment` (music-beat convention) minus its mean with the music
    beats shifted by ¼, ½ and ¾ of their median interval, so about 0 for motion that ignores where
    this music's beats are. Shifted beats outside [0, n_frames) are dropped (a shift left with none
    is left out of the mean). NaN with fewer than 2 music beats."""
    music = np.sort(np.asarray(music_beats, dtype=np.float64).ravel())
    if len(music) < 2:
        return float("nan")
    interval = float(np.median(np.diff(music)))
    base = beat_alignment(music, motion_beat_frames, sigma)
    shifted = []
    for fraction in (0.25, 0.5, 0.75):
        beats = music + fraction * interval
        beats = beats[(beats >= 0) & (beats < n_frames)]
        if len(beats):
            shifted.append(beat_alignment(beats, motion_beat_frames, sigma))
    if not shifted:
        return float("nan")
    return float(base - np.mean(shifted))


def circular_spread(q: np.ndarray) -> np.ndarray:
    """Each joint's spread (J,) over the frames of q (T, J), radians: the RMS of its wrapped distance
    from the joint's circular mean (as `mdlt.deploy.dance_spread` computes it)."""
    q = _checked_trajectory(q, "circular_spread", min_frames=1)
    centre = np.arctan2(np.sin(q).mean(0), np.cos(q).mean(0))
    return np.sqrt(np.mean(wrap_angle(q - centre) ** 2, axis=0))


def motion_range(q: np.ndarray, true: np.ndarray) -> float:
    """Per joint, the `circular_spread` of the generated angles q (T, J) over that of the true dance
    (T', J), averaged over joints; a true joint with spread <= 1e-12 is left out (NaN if all are)."""
    q = _checked_trajectory(q, "motion_range", min_frames=1)
    true = _checked_trajectory(true, "motion_range", min_frames=1)
    if q.shape[1] != true.shape[1]:
        raise ValueError(f"motion_range: joint counts differ, got {q.shape} and {true.shape}")
    generated_spread, true_spread = circular_spread(q), circular_spread(true)
    moving = true_spread > 1e-12
    if not moving.any():
        return float("nan")
    return float(np.mean(generated_spread[moving] / true_spread[moving]))


# --- Feasibility on the UR3 -------------------------------------------------------------------


def feasibility(
    q: np.ndarray, fps: float, velocity_limits: np.ndarray, acceleration_limits: np.ndarray
) -> dict[str, float]:
    """How performable arm angles (T, J) are at `fps` under per-joint limits (rad/s, rad/s²; the first
    J used): the share of velocity samples (T-1) with any joint over its velocity limit, the share of
    acceleration samples (T-2) over the acceleration limit, and the mean absolute jerk (rad/s³)."""
    q = _checked_trajectory(q, "feasibility", min_frames=4)
    joints = q.shape[1]
    v_lim = np.asarray(velocity_limits, np.float64)[:joints]
    a_lim = np.asarray(acceleration_limits, np.float64)[:joints]
    velocity, acceleration, jerk = (derivatives(q, fps, k) for k in (1, 2, 3))
    return {
        "over_velocity": float(np.mean((np.abs(velocity) > v_lim).any(axis=1))),
        "over_acceleration": float(np.mean((np.abs(acceleration) > a_lim).any(axis=1))),
        "jerk": float(np.mean(np.abs(jerk))),
    }


def tracking_error(q: np.ndarray, fps: float, robot) -> float:
    """RMS error (rad) between arm angles (T, J<=6) and the joint positions the simulated UR3 (`Ur3`)
    reaches when they are played through its position actuators.

    The angles are unwrapped in time first: a real controller turns on through ±π, it does not
    swing back a whole turn. The error is wrapped, so a target beyond a joint's range (which the
    actuator cannot reach) costs at most π, however many turns the unwrapping added.
    """
    q = _checked_trajectory(q, "tracking_error", min_frames=2)
    target = np.unwrap(q, axis=0)
    tracked = robot.play(target, fps)[:, : q.shape[1]]
    return float(np.sqrt(np.mean(wrap_angle(tracked - target) ** 2)))
