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
    return frechet_distance(predicted.mean(0), np.cov(predicted, rowvar=False),
                            true.mean(0), np.cov(true, rowvar=False))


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


def clip_features(trajectories: list[np.ndarray], fps: float, clip_frames: int,
                  wrists: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Kinetic features (n_clips, 2J + 1) of consecutive, non-overlapping clips of `clip_frames`
    frames cut from each trajectory (a shorter remainder is dropped; a trajectory shorter than one clip
    is one clip if it has at least 3 frames)."""
    if clip_frames < 3:
        raise ValueError(f"clip_features: clips need at least 3 frames, got {clip_frames}")
    features = []
    for q in trajectories:
        n_clips = max(1, len(q) // clip_frames)
        for k in range(n_clips):
            clip = q[k * clip_frames:(k + 1) * clip_frames]
            if len(clip) >= 3:
                features.append(kinetic_features(clip, fps, wrists))
    if not features:
        raise ValueError("clip_features: no trajectory has 3 frames or more")
    return np.stack(features)


def _zscore(features: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Features standardised by the reference's per-column mean and std (a constant column: std 1)."""
    std = reference.std(axis=0)
    return (features - reference.mean(axis=0)) / np.where(std > 1e-12, std, 1.0)


def fid_k(generated: np.ndarray, true: np.ndarray) -> float:
    """FID_k: Fréchet distance of Gaussians fitted to clip features (n, F), both z-scored by the true
    clips' statistics. Needs at least 2 clips on each side (the covariance may be rank-deficient)."""
    generated, true = np.atleast_2d(generated), np.atleast_2d(true)
    if len(generated) < 2 or len(true) < 2 or generated.shape[1] != true.shape[1]:
        raise ValueError(f"fid_k: need (n >= 2, F) clip features on both sides, got {generated.shape} and {true.shape}")
    g, t = _zscore(generated, true), _zscore(true, true)
    return frechet_distance(g.mean(0), np.cov(g, rowvar=False), t.mean(0), np.cov(t, rowvar=False))


def div_k(features: np.ndarray, true: np.ndarray) -> float:
    """Div_k: mean Euclidean distance between all pairs of clips (n, F), z-scored by the true clips'
    statistics (so the generated and the true diversity are on one scale)."""
    z = _zscore(np.atleast_2d(features), np.atleast_2d(true))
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


def beat_alignment(music_beats: np.ndarray, motion_beat_frames: np.ndarray, sigma: float = 3.0) -> float:
    """BAS: mean over music beats (frame indices) of exp(-d² / (2σ²)), d the distance in frames to the
    nearest motion beat. 0 when there are no motion beats; NaN when there are no music beats (undefined)."""
    music = np.asarray(music_beats, dtype=np.float64).ravel()
    motion = np.sort(np.asarray(motion_beat_frames, dtype=np.float64).ravel())
    if len(music) == 0:
        return float("nan")
    if len(motion) == 0:
        return 0.0
    right = np.clip(np.searchsorted(motion, music), 0, len(motion) - 1)
    left = np.clip(right - 1, 0, len(motion) - 1)
    d = np.minimum(np.abs(music - motion[left]), np.abs(music - motion[right]))
    return float(np.mean(np.exp(-(d**2) / (2 * sigma**2))))


# --- Feasibility on the UR3 -------------------------------------------------------------------


def feasibility(q: np.ndarray, fps: float, velocity_limits: np.ndarray, acceleration_limits: np.ndarray) -> dict[str, float]:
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
