"""The safety filter: never over the UR3 limits (checked with the documented finite differences),
unchanged when already inside, close to the motion when it has to change it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mdlt.robot import RobotConfig
from mdlt.robot.safety import Limits, limit_trajectory

LIMITS = Limits.from_robot(RobotConfig(), joints=4)
DT = 1 / 60


def _over_limits(q: np.ndarray, start: np.ndarray, limits: Limits, dt: float) -> dict[str, float]:
    """By hand, the documented meaning: z = [s, s, q, q_last], |z| <= P, |Δz|/dt <= V, |Δ²z|/dt² <= A."""
    z = np.vstack([start, start, q, q[-1]])
    return {
        "position": np.abs(z).max(axis=0) / limits.position,
        "velocity": np.abs(np.diff(z, axis=0)).max(axis=0) / dt / limits.velocity,
        "acceleration": np.abs(np.diff(z, n=2, axis=0)).max(axis=0) / dt**2 / limits.acceleration,
    }


violent = st.builds(
    lambda seed, n, scale, kind: _violent(seed, n, scale, kind),
    st.integers(0, 2**31),
    st.integers(1, 400),
    st.floats(0.01, 50.0),
    st.sampled_from(["noise", "steps", "walk", "sine"]),
)


def _violent(seed: int, n: int, scale: float, kind: str) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if kind == "noise":
        return rng.uniform(-scale, scale, (n, 4))
    if kind == "steps":
        return np.repeat(rng.uniform(-scale, scale, (n // 20 + 1, 4)), 20, axis=0)[:n]
    if kind == "walk":
        return np.cumsum(rng.normal(0, scale / 10, (n, 4)), axis=0)
    t = np.arange(n)[:, None] * DT
    return scale * np.sin(2 * np.pi * rng.uniform(0.1, 20, 4) * t + rng.uniform(0, 6, 4))


@settings(max_examples=150, deadline=None)
@given(q=violent, fps=st.sampled_from([30.0, 60.0, 120.0]))
def test_output_never_exceeds_any_limit(q: np.ndarray, fps: float) -> None:
    out, report = limit_trajectory(q, 1 / fps, LIMITS)  # offline: from rest at its own first frame
    for name, ratio in _over_limits(out, out[0], LIMITS, 1 / fps).items():
        assert (ratio <= 1.0).all(), (name, ratio)
    assert report.frames == len(q) and 0 <= report.frames_changed <= len(q)
    assert report.max_deviation == pytest.approx(np.abs(out - q).max())


@settings(max_examples=60, deadline=None)
@given(q=violent, start_seed=st.integers(0, 1000))
def test_causal_pass_holds_the_limits_from_any_start_pose(q: np.ndarray, start_seed: int) -> None:
    start = np.random.default_rng(start_seed).uniform(-0.99, 0.99, 4) * LIMITS.position
    out, _ = limit_trajectory(q, DT, LIMITS, start=start)
    assert all((r <= 1.0).all() for r in _over_limits(out, start, LIMITS, DT).values())
    # Causal: frame k of the output depends on frames <= k of the input only.
    k = len(q) // 2
    changed = q.copy()
    changed[k + 1 :] += 1.0
    np.testing.assert_array_equal(limit_trajectory(changed, DT, LIMITS, start=start)[0][: k + 1], out[: k + 1])


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(2, 600), amplitude=st.floats(0.0, 0.95))
def test_trajectory_inside_the_limits_is_returned_unchanged(seed: int, n: int, amplitude: float) -> None:
    # Smooth motion from rest to rest: a sum of slow sines under a raised-cosine envelope, scaled to
    # `amplitude` of whichever limit it would reach first.
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    envelope = np.sin(np.pi * np.arange(n) / max(n - 1, 1))[:, None] ** 4
    motion = envelope * np.sin(2 * np.pi * rng.uniform(0.1, 2, (1, 4)) * t[:, None] + rng.uniform(0, 6, 4))
    motion += rng.uniform(-1, 1, 4) * 0.5
    ratios = _over_limits(motion, motion[0], LIMITS, DT)
    q = motion * amplitude / max(r.max() for r in ratios.values())
    assert max(r.max() for r in _over_limits(q, q[0], LIMITS, DT).values()) <= 0.95 + 1e-9
    out, report = limit_trajectory(q, DT, LIMITS)
    np.testing.assert_array_equal(out, q)
    assert report.frames_changed == 0 and report.max_deviation == 0.0


def test_a_jump_is_smoothed_symmetrically_without_overshoot_and_reported() -> None:
    q = np.zeros((240, 4))
    q[120:] = [2.0, -1.0, 0.5, 1.5]
    out, report = limit_trajectory(q, DT, LIMITS)
    np.testing.assert_array_equal(out[:60], 0.0)  # at rest well before the jump ...
    np.testing.assert_array_equal(out[-60:], q[-60:])  # ... and well after it, on the target
    assert (np.abs(out) <= np.abs(q[-1]) + 1e-12).all() and (out * np.sign(q[-1]) >= -1e-12).all()
    # Forward and backward passes meet half way: the move straddles the jump with half the deviation
    # of the causal pass. Shoulder pan: 2 rad at 180°/s and 1150°/s² takes ~0.8 s, ~48 frames, after
    # the jump in one pass and before it in the other.
    assert 80 <= report.frames_changed <= 110
    assert report.max_deviation == pytest.approx(1.0, abs=0.05)
    causal, causal_report = limit_trajectory(q, DT, LIMITS, start=np.zeros(4))
    assert causal_report.max_deviation == pytest.approx(2.0, abs=0.05)
    assert 40 <= causal_report.frames_changed <= 55
    assert (np.abs(causal) <= np.abs(q[-1]) + 1e-12).all()  # no overshoot either
    assert "changed" in report.summary()


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="NaN"):
        limit_trajectory(np.full((5, 4), np.nan), DT, LIMITS)
    with pytest.raises(ValueError, match="expected a trajectory"):
        limit_trajectory(np.zeros((5, 3)), DT, LIMITS)
    with pytest.raises(ValueError, match="start pose"):
        limit_trajectory(np.zeros((5, 4)), DT, LIMITS, start=np.full(4, 10.0))
    with pytest.raises(ValueError, match="limit_fraction"):
        Limits.from_robot(RobotConfig(), fraction=1.5)
