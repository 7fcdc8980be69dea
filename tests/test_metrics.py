"""Metrics (SPEC §6): AJE, Fréchet distances, kinetic features, beat alignment, feasibility."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import linalg

from mdlt import metrics
from mdlt.robot import RobotConfig, Ur3, dh_forward


def test_aje_wraps_across_pi() -> None:
    eps = 0.01
    a = np.full((5, 4), np.pi - eps)
    b = np.full((5, 4), -np.pi + eps)
    assert metrics.aje(a, b) == pytest.approx(2 * eps, abs=1e-9)
    assert metrics.aje(a, a) == 0.0


def test_frechet_of_a_set_with_itself_is_zero() -> None:
    x = np.random.default_rng(0).normal(size=(500, 4))
    mu, sigma = x.mean(0), np.cov(x, rowvar=False)
    assert metrics.frechet_distance(mu, sigma, mu, sigma) == pytest.approx(0.0, abs=1e-8)
    assert metrics.fid_paper(x, x) == pytest.approx(0.0, abs=1e-8)


def test_frechet_matches_closed_form_for_gaussians() -> None:
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    s1, s2 = a @ a.T + np.eye(3), b @ b.T + 0.5 * np.eye(3)
    mu1, mu2 = np.array([0.0, 1.0, 2.0]), np.array([1.0, -1.0, 0.5])
    s1_half = linalg.sqrtm(s1).real
    expected = np.sum((mu1 - mu2) ** 2) + np.trace(s1 + s2) - 2 * np.trace(linalg.sqrtm(s1_half @ s2 @ s1_half).real)
    assert metrics.frechet_distance(mu1, s1, mu2, s2) == pytest.approx(expected, rel=1e-6)
    # Diagonal covariances: sum of (mu diff)² + (sqrt var1 - sqrt var2)²
    d1, d2 = np.diag([1.0, 4.0]), np.diag([9.0, 1.0])
    assert metrics.frechet_distance([0, 0], d1, [3, 0], d2) == pytest.approx(9 + (1 - 3) ** 2 + (2 - 1) ** 2)


def test_rank_deficient_covariances_do_not_crash() -> None:
    still = np.zeros((50, 4))  # a still pose: zero covariance
    moving = np.random.default_rng(2).normal(size=(50, 4))
    value = metrics.fid_paper(still, moving)
    assert np.isfinite(value)
    assert value == pytest.approx(np.trace(np.cov(moving, rowvar=False)) + np.sum(moving.mean(0) ** 2), rel=1e-6)
    # fewer clips than features: singular covariances on both sides
    few = np.random.default_rng(3).normal(size=(3, 9))
    assert np.isfinite(metrics.fid_k(few + 1.0, few))
    assert metrics.fid_k(few, few) == pytest.approx(0.0, abs=1e-6)


def test_fid_k_and_div_k_are_in_ground_truth_units() -> None:
    rng = np.random.default_rng(4)
    true = rng.normal(size=(400, 9)) * np.arange(1, 10)  # columns on very different scales
    same = rng.normal(size=(400, 9)) * np.arange(1, 10)
    shifted = same + 2.0 * np.arange(1, 10)  # 2 std in every column
    assert metrics.fid_k(same, true) < 0.3
    assert metrics.fid_k(shifted, true) == pytest.approx(9 * 4.0, rel=0.1)
    # z-scored true features: mean pairwise distance of two standard normal 9-d points ≈ sqrt(2·9)
    assert metrics.div_k(true, true) == pytest.approx(np.sqrt(18) * 0.97, rel=0.05)
    assert metrics.div_k(np.zeros((10, 9)), true) < metrics.div_k(true, true) / 100 + 1e-9


def test_kinetic_features_of_a_known_motion() -> None:
    fps, omega = 60.0, 2.0
    t = np.arange(600) / fps
    q = np.zeros((600, 4))
    q[:, 0] = 0.5 * np.sin(omega * t)  # shoulder pan only
    features = metrics.kinetic_features(q, fps)
    assert features.shape == (9,)
    # mean of (0.5 ω cos ωt)² over whole periods = (0.5 ω)² / 2
    assert features[0] == pytest.approx((0.5 * omega) ** 2 / 2, rel=0.02)
    assert features[4] == pytest.approx((0.5 * omega**2) ** 2 / 2, rel=0.02)
    assert np.allclose(features[[1, 2, 3, 5, 6, 7]], 0.0)
    # end-effector speed: the flange circles the base axis at its horizontal radius r: speed r |dq1/dt|
    flange = dh_forward(np.hstack([q[:1], np.zeros((1, 2))]))[0, 5, :3, 3]
    radius = np.hypot(flange[0], flange[1])
    expected = radius * np.mean(np.abs(0.5 * omega * np.cos(omega * t[:-1])))
    assert features[8] == pytest.approx(expected, rel=0.02)


def test_bas_is_one_on_coinciding_beats_and_gaussian_for_a_shift() -> None:
    beats = np.array([30, 90, 150, 210])
    assert metrics.beat_alignment(beats, beats) == pytest.approx(1.0)
    for k in (1, 2, 4, 7):
        assert metrics.beat_alignment(beats, beats + k) == pytest.approx(np.exp(-(k**2) / 18))
    assert metrics.beat_alignment(beats, []) == 0.0
    assert np.isnan(metrics.beat_alignment([], beats))


def test_motion_beats_are_the_speed_minima() -> None:
    # q = sin: speed |cos| is smallest at the turning points, t = (n + 1/2) π / ω
    fps, omega = 60.0, np.pi  # turning points every second, at 0.5 s, 1.5 s, …
    t = np.arange(int(5 * fps)) / fps
    q = np.tile(np.sin(omega * t)[:, None], (1, 4))
    found = metrics.motion_beats(q, sigma=5.0)
    expected = ((np.arange(5) + 0.5) * fps).astype(int)
    assert len(found) == len(expected)
    assert np.abs(found - expected).max() <= 1
    assert metrics.beat_alignment(expected, found) > 0.94


def test_feasibility_reports_the_share_over_the_velocity_limit() -> None:
    robot = RobotConfig()
    fps, n = 100.0, 1001  # 1000 velocity samples
    limit = robot.velocity_limits[1]
    velocity = np.full(n - 1, 0.5 * limit)
    velocity[200:450] = 2.0 * limit  # a quarter of the samples at twice the limit (joint 2)
    q = np.zeros((n, 4))
    q[1:, 1] = np.cumsum(velocity) / fps
    q = metrics.wrap_angle(q)  # the move passes ±π: wrapped differences must not count it as a jump
    result = metrics.feasibility(q, fps, robot.velocity_limits, robot.acceleration_limits)
    assert result["over_velocity"] == pytest.approx(0.25)
    # the velocity steps up and back down: 2 acceleration samples are over (out of 999)
    assert result["over_acceleration"] == pytest.approx(2 / 999)
    smooth = metrics.feasibility(np.zeros((50, 4)), fps, robot.velocity_limits, robot.acceleration_limits)
    assert smooth == {"over_velocity": 0.0, "over_acceleration": 0.0, "jerk": 0.0}


def test_tracking_error_small_for_a_slow_dance_large_for_a_violent_one() -> None:
    fps = 60.0
    t = np.arange(240) / fps
    slow = 0.3 * np.sin(2 * np.pi * 0.5 * t)[:, None] * np.ones(4)
    violent = np.where((np.arange(240) // 3) % 2 == 0, 1.0, -1.0)[:, None] * np.ones(4)  # 2 rad steps at 10 Hz
    with Ur3() as robot:
        slow_error = metrics.tracking_error(slow, fps, robot)
        violent_error = metrics.tracking_error(violent, fps, robot)
    assert slow_error < np.radians(2)
    assert violent_error > 10 * slow_error


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="aje"):
        metrics.aje(np.zeros((3, 4)), np.zeros((4, 4)))
    with pytest.raises(ValueError, match="finite"):
        metrics.kinetic_features(np.full((10, 4), np.nan), 60.0)
    with pytest.raises(ValueError, match="fid_k"):
        metrics.fid_k(np.zeros((1, 9)), np.zeros((5, 9)))


# --- AIST++ motion beats, bas_motion, beat_lock, motion_range --------------------------------


def _eased_stops(stops: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 4) angles that rest (zero speed) at each of `stops` and move between them on half-cosine eases."""
    t = np.arange(n, dtype=np.float64)
    edges = np.concatenate([[0.0], np.sort(stops), [n - 1.0]])
    x, position, sign = np.zeros(n), 0.0, 1.0
    for a, b in zip(edges[:-1], edges[1:]):
        segment = (t >= a) & (t < b)
        amplitude = sign * rng.uniform(0.2, 0.6)
        x[segment] = position + amplitude * (1 - np.cos(np.pi * (t[segment] - a) / (b - a))) / 2
        position, sign = position + amplitude, -sign
    x[-1] = position
    return np.tile(x[:, None], (1, 4))


def test_motion_beats_aistpp_finds_the_turning_points_of_a_swing() -> None:
    fps, n = 60.0, 600
    t = np.arange(n)
    phase = 0.3  # turning points between frames: a turn exactly on a frame is a tie, which np.less never counts
    q = np.tile(0.8 * np.sin(np.pi * (t - phase) / fps)[:, None], (1, 4))  # a turn every 60 frames
    turns = phase + fps / 2 + fps * np.arange(10)  # 30.3, 90.3, …
    found = metrics.motion_beats_aistpp(q)
    assert found.dtype.kind == "i"
    assert len(found) == len(turns)
    # envelope[t] = |q[t] - q[t-1]|, centred at t - ½: the minimum is the frame just after the turn
    assert np.array_equal(found, np.round(turns + 0.5).astype(int))
    # add a steady turn of joint 1 that passes ±π between frames 90 and 91 (a beat): wrapped, its
    # steps are a constant 0.05 and change no minimum; unwrapped, the jump would hide the beat at 91
    turning = q.copy()
    turning[:, 0] = metrics.wrap_angle(-np.pi + 0.05 * (t - 90.5))
    assert np.array_equal(metrics.motion_beats_aistpp(turning), found)


def test_motion_beats_aistpp_respects_its_order() -> None:
    from scipy.ndimage import gaussian_filter1d

    rng = np.random.default_rng(5)
    q = gaussian_filter1d(np.cumsum(rng.normal(size=(900, 4)), axis=0), 3.0, axis=0) * 0.05
    envelope = np.concatenate([[0.0], np.abs(np.diff(q, axis=0)).sum(axis=1)])
    for order in (2, 10, 25):
        found = metrics.motion_beats_aistpp(q, order)
        assert len(found) > 0
        assert np.all(np.diff(found) > order)  # strict minima over ±order cannot be closer
        for i in found:  # each is below every frame within ±order
            window = np.r_[max(i - order, 0) : i, i + 1 : min(i + order + 1, len(q))]
            assert np.all(envelope[i] < envelope[window])
    assert len(metrics.motion_beats_aistpp(q, 2)) > 2 * len(metrics.motion_beats_aistpp(q, 25))
    with pytest.raises(ValueError, match="motion_beats_aistpp"):
        metrics.motion_beats_aistpp(np.zeros(50))


def test_bas_motion_averages_over_motion_beats() -> None:
    music = np.arange(30, 600, 30)
    assert metrics.bas_motion(music, music) == pytest.approx(1.0)
    for k in (1, 3, 6):
        assert metrics.bas_motion(music, music[:5] + k) == pytest.approx(np.exp(-(k**2) / 18))
    assert metrics.bas_motion(music, music + 15) < 1e-5  # half-way between beats: far away
    assert metrics.bas_motion(music, []) == 0.0
    assert np.isnan(metrics.bas_motion([], music))
    # every music beat hit, plus as many extra motion beats half-way between: bas_music stays 1,
    # bas_motion counts the extras and halves
    extra = np.concatenate([music, music + 15])
    assert metrics.beat_alignment(music, extra) == pytest.approx(1.0)
    assert metrics.bas_motion(music, extra) == pytest.approx(0.5, abs=1e-5)
    # and the other way round: one motion beat on a beat, bas_motion 1, bas_music low
    assert metrics.bas_motion(music, [90]) == pytest.approx(1.0)
    assert metrics.beat_alignment(music, [90]) < 0.1


def test_beat_lock_of_beats_given_as_frames() -> None:
    def g(d: float) -> float:
        return float(np.exp(-(d**2) / 18))

    music = np.arange(0, 300, 30)  # 0 … 270, interval 30: shifts 7.5, 15, 22.5
    motion = np.concatenate([music, [292]])
    # n_frames 280 drops 285 (shift ½) and 292.5 (shift ¾), which the motion beat at 292 would favour
    expected = 1.0 - (2 * g(7.5) + g(15)) / 3
    assert metrics.beat_lock(music, motion, 280) == pytest.approx(expected)
    kept = 1.0 - (g(7.5) + (9 * g(15) + g(7)) / 10 + (9 * g(7.5) + g(0.5)) / 10) / 3  # nothing dropped
    assert metrics.beat_lock(music, motion, 400) == pytest.approx(kept)
    assert kept < expected - 0.02
    assert np.isnan(metrics.beat_lock([30], motion, 280))
    assert np.isnan(metrics.beat_lock([], motion, 280))


def test_beat_lock_high_for_stops_on_the_beat_near_zero_otherwise() -> None:
    n, interval = 1200, 30
    t = np.arange(n)
    music = np.arange(15, n, interval)
    # q = sin² swing that stops once per beat, at each music beat (between frames: no tie for np.less)
    swing = np.tile((0.6 * np.sin(np.pi * (t - music[0] + 0.3) / (2 * interval)) ** 2)[:, None], (1, 4))
    for beats in (metrics.motion_beats(swing, 5.0), metrics.motion_beats_aistpp(swing)):
        assert len(beats) > 30
        assert metrics.beat_lock(music, beats, n) > 0.5
    # constant-rate swings whose period has nothing to do with the beat
    for period in (37.3, 23.7, 41.1):
        q = np.tile(np.sin(2 * np.pi * t / period)[:, None], (1, 4))
        assert abs(metrics.beat_lock(music, metrics.motion_beats(q, 5.0), n)) < 0.15
    # stops at a random phase: drawn without regard to the beats (jittered intervals, random start)
    locks, raw = [], []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        stops = rng.uniform(0, interval) + np.cumsum(rng.uniform(0.6 * interval, 1.4 * interval, 60))
        q = _eased_stops(stops[stops < n - 10], n, rng)
        beats = metrics.motion_beats(q, 5.0)
        locks.append(metrics.beat_lock(music, beats, n))
        raw.append(metrics.beat_alignment(music, beats))
    assert abs(np.mean(locks)) < 0.15
    assert np.mean(raw) > 0.15  # plain BAS rewards such motion by chance; beat_lock does not
    # the same eases with a stop on every beat
    rng = np.random.default_rng(0)
    locked = _eased_stops(music + rng.uniform(-0.3, 0.3, len(music)), n, rng)
    assert metrics.beat_lock(music, metrics.motion_beats(locked, 5.0), n) > 0.5


def test_motion_range_is_the_ratio_of_circular_spreads() -> None:
    t = np.arange(600) / 60.0
    centre = np.array([0.5, -1.0, 3.0, -3.0])  # the last two near ±π: the spread must be circular
    amplitude = np.array([0.3, 0.6, 0.4, 0.2])
    true = metrics.wrap_angle(centre + amplitude * np.sin(2 * np.pi * t)[:, None])  # whole periods
    assert metrics.circular_spread(true) == pytest.approx(amplitude / np.sqrt(2), rel=1e-3)
    assert metrics.motion_range(true, true) == pytest.approx(1.0)
    half = metrics.wrap_angle(centre + 0.5 * metrics.wrap_angle(true - centre))
    assert metrics.motion_range(half, true) == pytest.approx(0.5)
    assert metrics.motion_range(np.tile(centre, (100, 1)), true) == pytest.approx(0.0, abs=1e-9)
    # a true joint held still is left out of the mean, however much the generated one moves there
    held = true.copy()
    held[:, 2] = centre[2]
    generated = half.copy()
    generated[:, 2] = true[:, 2]
    assert metrics.motion_range(generated, held) == pytest.approx(0.5)
    assert np.isnan(metrics.motion_range(true, np.tile(centre, (50, 1))))
    with pytest.raises(ValueError, match="motion_range"):
        metrics.motion_range(true, true[:, :3])
