"""The safety filter: joint trajectories kept inside the UR3's position, velocity and acceleration limits.

What the limits mean (the finite differences every check uses, `limit_excess`): a trajectory q (N, J)
sampled every dt seconds is played from REST at a start pose s and HELD at its last pose afterwards,
so it is checked as the extended sequence

    z = [s, s, q_0, q_1, ..., q_{N-1}, q_{N-1}]
    |z_k| <= P                                  position, every element
    |z_k - z_{k-1}| / dt <= V                   velocity, every backward difference
    |z_k - 2 z_{k-1} + z_{k-2}| / dt**2 <= A    acceleration, every second difference

per joint. The start pose s is where the robot stands before the trajectory: the output's own first
frame by default (the URScript's safe move goes there), or a given pose. The two frames of rest at
either end mean the first frame starts from standstill and the robot can stop at the end without an
impossible deceleration.

The causal pass (`_filter_joint`) runs once forward over the frames, per joint (the limits are a
box, so the joints are independent). At each frame it picks the step u = z_k - z_{k-1} closest to the one that
follows the generated motion, inside the interval of steps that

* keep |u| <= V dt and |u - u_prev| <= A dt**2;
* still allow braking to rest, at the full deceleration A dt**2 per step, before the position limit
  (the braking distance of a step u is D(u) = sum_j max(|u| - j A dt**2, 0)); and
* still allow reaching rest by the last frame (|u| <= A dt**2 × frames left).

Braking from a state that satisfies these is itself always admissible, so the interval is never
empty and the guarantees hold at every frame, for any input however violent. Inside that interval
the filter takes the generated pose itself whenever it is on, or one step from, the generated path
(so a trajectory already inside the limits comes back unchanged, bit for bit); otherwise the step is
the generated motion's own step (clipped to the velocity limit) plus the braking-envelope step
towards the generated pose, so that a gap is closed without overshooting it. The filter is causal
(no lookahead): motion far beyond the limits is followed with some lag.

Offline (`limit_trajectory` without a start pose), the output is the mean of that pass run forward
in time and run backward in time (on the reversed frames, from rest at the last one). The limits are
symmetric in time and convex in the trajectory (bounds on linear functions of z), so the reversed
backward result and the mean satisfy them too; the mean does not lag: a move the model makes too
fast is spread evenly before and after it (on the synthetic set's retargeted dances: 2.4° RMS
deviation against 3.4° for the causal pass alone). Both passes return a trajectory inside the limits
unchanged, so the mean does too. The filter works with the limits shrunk by a relative 1e-7 so that
float rounding can never put the output over the true limits, and checks the output against the true
limits before it returns it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

ROUNDING_GUARD = 1e-7  # relative shrink of the limits inside the filter: absorbs float rounding only


@dataclass(frozen=True)
class Limits:
    """Per-joint limits (J,): position ± rad, velocity rad/s, acceleration rad/s²."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray

    def __post_init__(self) -> None:
        arrays = [np.asarray(getattr(self, n), np.float64).ravel() for n in ("position", "velocity", "acceleration")]
        if len({a.shape for a in arrays}) != 1 or not all(np.isfinite(a).all() and (a > 0).all() for a in arrays):
            raise ValueError("safety limits must be equal-length vectors of positive finite numbers")
        for name, array in zip(("position", "velocity", "acceleration"), arrays):
            object.__setattr__(self, name, array)

    @classmethod
    def from_robot(cls, config, joints: int = 6, fraction: float = 1.0) -> Limits:
        """The first `joints` limits of a `RobotConfig` (params.yaml `robot:`), scaled by `fraction`."""
        if not 0 < fraction <= 1:
            raise ValueError(f"deploy.limit_fraction must be in (0, 1], got {fraction}")
        return cls(
            config.position_limits[:joints] * fraction,
            config.velocity_limits[:joints] * fraction,
            config.acceleration_limits[:joints] * fraction,
        )

    def scaled(self, factor: float) -> Limits:
        return Limits(self.position * factor, self.velocity * factor, self.acceleration * factor)

    def per_frame(self, fps: float) -> tuple[np.ndarray, np.ndarray]:
        """The largest step and the largest change of step per frame (J,): velocity / fps, acceleration / fps²."""
        return self.velocity / fps, self.acceleration / fps**2


@dataclass(frozen=True)
class SafetyReport:
    """How much the filter changed a trajectory (deviations in radians, per joint and overall)."""

    frames: int
    frames_changed: int
    max_deviation: float  # rad, largest |filtered - generated| over frames and joints
    mean_deviation: float  # rad, mean |filtered - generated| over the changed frames (all joints)
    max_deviation_per_joint: tuple[float, ...]

    def summary(self) -> str:
        if not self.frames_changed:
            return f"safety filter: all {self.frames} frames within the UR3 limits, none changed"
        return (
            f"safety filter: changed {self.frames_changed} of {self.frames} frames "
            f"({100 * self.frames_changed / self.frames:.1f} %), deviation max "
            f"{math.degrees(self.max_deviation):.2f}°, mean {math.degrees(self.mean_deviation):.2f}° "
            "over changed frames"
        )


def extended(q: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The sequence the limits are checked on: [s, s, q_0 .. q_{N-1}, q_{N-1}] (see the module docstring)."""
    q = np.asarray(q, np.float64)
    start = np.asarray(start, np.float64).reshape(1, -1)
    return np.concatenate([start, start, q, q[-1:]])


def limit_excess(q: np.ndarray, dt: float, limits: Limits, start: np.ndarray | None = None) -> dict[str, float]:
    """Largest value / limit ratio of position, velocity and acceleration (<= 1 means within limits).

    `start` defaults to q_0 (the robot already stands on the first pose).
    """
    q = np.asarray(q, np.float64)
    z = extended(q, q[0] if start is None else start)
    velocity = np.diff(z, axis=0) / dt
    acceleration = np.diff(z, n=2, axis=0) / dt**2
    return {
        "position": float((np.abs(z) / limits.position).max()),
        "velocity": float((np.abs(velocity) / limits.velocity).max()),
        "acceleration": float((np.abs(acceleration) / limits.acceleration).max()),
    }


def _max_step_within(distance: float, brake: float) -> float:
    """The largest step u >= 0 with u + D(u) <= distance, D the braking distance at `brake` per step.

    u + D(u) is piecewise linear and increasing: (n+1) u - brake n(n+1)/2 for u in [n brake, (n+1) brake].
    """
    if distance <= 0:
        return 0.0
    n = math.floor((math.sqrt(1.0 + 8.0 * distance / brake) - 1.0) / 2.0)
    while brake * (n + 1) * (n + 2) / 2 <= distance:  # float-proof the square root's n
        n += 1
    while n > 0 and brake * n * (n + 1) / 2 > distance:
        n -= 1
    return min((distance + brake * n * (n + 1) / 2) / (n + 1), (n + 1) * brake)


def _filter_joint(x: np.ndarray, start: float, p: float, v: float, a: float) -> np.ndarray:
    """One joint: x (N,) in rad, limits already per step (v = V dt, a = A dt²). See the module docstring."""
    n = len(x)
    y = np.empty(n)
    prev, step = start, 0.0  # at rest on the start pose
    on_track = True  # the previous output frame equals the generated one
    for k in range(n):
        lo = max(-v, step - a, -a * (n - k), -_max_step_within(prev + p, a))
        hi = min(v, step + a, a * (n - k), _max_step_within(p - prev, a))
        target = float(x[k])
        follow = min(max(float(x[k] - x[k - 1]), -v), v) if k else 0.0  # the generated motion's own step
        gap = target - prev - follow
        lands = on_track or abs(gap) <= a  # can step onto the generated pose, at its own velocity
        u = target - prev if lands else follow + math.copysign(_max_step_within(abs(gap), a), gap)
        if lands and lo <= u <= hi:
            y[k] = target  # exactly, so that an admissible trajectory comes back bit for bit
        elif lo > hi:  # only float rounding can get here; braking is always admissible
            y[k] = prev + (max(step - a, 0.0) if step > 0 else min(step + a, 0.0))
        else:
            y[k] = prev + min(max(u, lo), hi)
        on_track = y[k] == target
        step, prev = y[k] - prev, y[k]
    return y


def _forward(q: np.ndarray, start: np.ndarray, inner: Limits, dt: float) -> np.ndarray:
    """The causal pass over every joint, from rest at `start` (limits already shrunk)."""
    out = np.empty_like(q)
    for j in range(q.shape[1]):
        out[:, j] = _filter_joint(
            q[:, j],
            float(start[j]),
            float(inner.position[j]),
            float(inner.velocity[j] * dt),
            float(inner.acceleration[j] * dt**2),
        )
    return out


def limit_trajectory(
    q: np.ndarray, dt: float, limits: Limits, start: np.ndarray | None = None
) -> tuple[np.ndarray, SafetyReport]:
    """The trajectory q (N, J) kept inside `limits`, and a report of what changed.

    Without `start` (offline, the default): the mean of the causal pass forward in time and the same
    pass backward in time, from rest at the output's own first frame (where the robot is moved before
    playing). With `start`, the pose (J,) the robot rests at before the first frame: the causal
    forward pass only. ValueError for NaN or badly shaped input or a start pose outside
    the limits.
    """
    q = np.asarray(q, np.float64)
    if q.ndim != 2 or q.shape[1] != len(limits.position) or not len(q):
        raise ValueError(f"safety filter: expected a trajectory (N>0, {len(limits.position)}), got {q.shape}")
    if not np.isfinite(q).all():
        raise ValueError("safety filter: the trajectory contains NaN or infinite values")
    if not dt > 0:
        raise ValueError(f"safety filter: the frame period must be positive, got {dt}")
    inner = limits.scaled(1.0 - ROUNDING_GUARD)
    if start is None:
        ahead = _forward(q, np.clip(q[0], -inner.position, inner.position), inner, dt)
        behind = _forward(q[::-1], np.clip(q[-1], -inner.position, inner.position), inner, dt)[::-1]
        out = (ahead + behind) / 2  # both within the (convex) limits, so is their mean
        start = out[0]
    else:
        start = np.asarray(start, np.float64)
        if start.shape != (q.shape[1],) or (np.abs(start) > inner.position).any():
            raise ValueError(
                f"safety filter: the start pose {start} must be {q.shape[1]} values within the position limits"
            )
        out = _forward(q, start, inner, dt)
    excess = limit_excess(out, dt, limits, start)
    if max(excess.values()) > 1.0:  # a bug, never a result to export
        raise RuntimeError(f"safety filter: output exceeds the limits {excess}")
    deviation = np.abs(out - q)
    changed = (out != q).any(axis=1)
    report = SafetyReport(
        frames=len(q),
        frames_changed=int(changed.sum()),
        max_deviation=float(deviation.max()),
        mean_deviation=float(deviation[changed].mean()) if changed.any() else 0.0,
        max_deviation_per_joint=tuple(float(d) for d in deviation.max(axis=0)),
    )
    return out, report
