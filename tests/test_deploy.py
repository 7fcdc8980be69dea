"""The deployment chain (mdlt.deploy): its steps, their order, and that one chain serves every caller."""

from __future__ import annotations

import numpy as np
import pytest

from mdlt.deploy import DeployConfig, LiveChain, WideningConfig, dance_spread, deploy
from mdlt.deploy.steps import ease_into_beats, frames_beyond, project_dynamics, smooth, widen_slow_moves
from mdlt.robot import RobotConfig
from mdlt.robot.safety import Limits, limit_excess


def test_smoothing_is_zero_phase_and_keeps_angles_on_the_circle() -> None:
    t = np.arange(600)
    bump = np.exp(-0.5 * ((t - 300) / 20.0) ** 2)
    noisy = np.stack([bump, bump, bump, bump], axis=1) + np.random.default_rng(0).normal(0, 0.05, (600, 4))
    out = smooth(noisy, 5.0)
    assert abs(int(np.argmax(out[:, 0])) - 300) <= 3  # no delay
    assert np.abs(np.diff(out, 3, axis=0)).mean() < 0.05 * np.abs(np.diff(noisy, 3, axis=0)).mean()
    # A joint turning through ±π stays near ±π rather than being averaged towards 0.
    through_pi = np.angle(np.exp(1j * np.linspace(3.0, 3.3, 100)))[:, None].repeat(4, axis=1)
    assert np.abs(np.abs(smooth(through_pi, 5.0)) - np.pi).max() < 0.2
    assert smooth(noisy, 0.0) is noisy
    with pytest.raises(ValueError, match="smoothing"):
        smooth(noisy, -1.0)


def test_beat_easing_slows_the_arm_into_every_beat_and_keeps_the_beats_poses() -> None:
    from mdlt import metrics

    t = np.arange(600.0)
    # A steady sweep (no speed minima of its own) and a slow swing; beats every 36 frames (100 bpm).
    sweep = np.angle(np.exp(1j * (0.01 * t + 0.5)))  # through +π at frame 264, on the circle
    poses = np.stack([sweep, 0.4 * np.sin(t / 70), 0.2 * np.cos(t / 45), np.full_like(t, 0.3)], axis=1)
    beats = np.arange(20, 600, 36)
    assert metrics.beat_alignment(beats, metrics.motion_beats(poses, 5.0), 3.0) < 0.1  # one minimum on a beat by chance
    for strength in (0.5, 1.0):
        eased = ease_into_beats(poses, beats, strength)
        np.testing.assert_allclose(eased[beats], poses[beats], atol=1e-9)  # the same pose on every beat
        np.testing.assert_allclose(eased[: beats[0] + 1], poses[: beats[0] + 1])  # before the first beat: as made
        speed = np.abs(np.diff(np.unwrap(eased[:, 0])))
        on_beat = speed[beats[1:-1]]  # the step after each beat
        assert on_beat.max() < (1 - strength) * 0.01 + 0.0006  # (1 - α) of the sweep's 0.01
        assert speed.max() < (1 + strength) * 0.01 + 1e-4
        assert metrics.beat_alignment(beats, metrics.motion_beats(eased, 5.0), 3.0) > 0.85
    # The sweep crosses ±π: easing keeps it on the circle, with no step back through 0.
    assert np.abs(np.diff(np.unwrap(ease_into_beats(poses, beats, 1.0)[:, 0]))).max() < 0.021
    # Within limits: the strength is halved until the easing adds no frame beyond them.
    step = np.abs(np.diff(np.unwrap(poses, axis=0), axis=0)).max(axis=0)  # the sweep's own largest step
    for room, alpha in ((1.05, 0.0), (1.3, 0.25), (1.6, 0.5)):  # peak speed (1 + α)·0.01
        capped = ease_into_beats(poses, beats, 1.0, (room * step, np.ones(4)))  # (no bound on the change)
        expected = poses if alpha == 0 else ease_into_beats(poses, beats, alpha)
        np.testing.assert_allclose(capped, expected)
    assert ease_into_beats(poses, beats, 0.0) is poses and ease_into_beats(poses, beats[:1], 1.0) is poses
    with pytest.raises(ValueError, match="beat easing"):
        ease_into_beats(poses, beats, 1.5)


def test_beat_easing_eases_less_only_around_a_fast_passage() -> None:
    t = np.arange(900.0)
    # A sweep at 0.01 rad per frame, at 0.015 for frames 400-500 (a smooth ramp in and out).
    ramp = 1 / (1 + np.exp(-(t - 400) / 8)) - 1 / (1 + np.exp(-(t - 500) / 8))
    angle = np.cumsum(0.01 + 0.005 * ramp)
    poses = np.stack([angle, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t)], axis=1)
    beats = np.arange(20, 900, 36)
    limits = (np.full(4, 0.02), np.ones(4))  # room for α 0.9 at 0.01 (peak 0.019), not at 0.015
    eased = np.unwrap(ease_into_beats(poses, beats, 0.9, limits), axis=0)  # (returned on the circle)
    assert frames_beyond(eased, limits) == 0
    np.testing.assert_allclose(eased[beats], poses[beats], atol=1e-9)  # every beat keeps its pose
    speed = np.abs(np.diff(eased[:, 0]))
    far, near = beats[(beats < 300) | (beats > 600)][1:-1], beats[(beats > 420) & (beats < 480)]
    assert speed[far].max() < 0.1 * 0.01 + 3e-4  # far from the passage the arm all but stops on the beat
    assert speed[near].min() > 0.5 * 0.015  # in it, the easing is halved (to 0.225 here)
    # As one strength for the whole piece would have had to be: 0.225 everywhere.
    whole = np.unwrap(ease_into_beats(poses, beats, 0.225, limits), axis=0)
    assert np.abs(np.diff(whole[:, 0]))[far].min() > 0.7 * 0.01


def test_projection_keeps_every_frame_reachable_and_leaves_a_feasible_trajectory_alone() -> None:
    # One step: inside the limits a pose is kept as it is; beyond them it is the nearest reachable one.
    dynamics = (np.array([0.05, 0.05]), np.array([0.002, 0.002]))
    np.testing.assert_allclose(
        project_dynamics(np.array([[0.0, 0.0], [1.0, -1.0]]), dynamics), [[0, 0], [0.002, -0.002]]
    )
    fps = 60.0
    limits = Limits.from_robot(RobotConfig(), joints=4, fraction=0.8)
    rough = np.cumsum(np.random.default_rng(0).normal(0, 0.05, (300, 4)), axis=0)
    kept = project_dynamics(rough, limits.per_frame(fps))

    def steps(q: np.ndarray, order: int) -> np.ndarray:  # from rest at the first frame
        z = np.unwrap(np.concatenate([q[:1], q]), axis=0)
        return np.abs(np.diff(z, n=order, axis=0)) * fps**order

    assert (steps(rough, 2) > limits.acceleration).any()
    assert (steps(kept, 1) <= limits.velocity * (1 + 1e-9)).all()
    assert (steps(kept, 2) <= limits.acceleration * (1 + 1e-9)).all()
    gentle = 0.3 * np.sin(np.linspace(0, 2 * np.pi, 600))[:, None].repeat(4, axis=1)
    gentle -= gentle[0]  # starts at rest
    np.testing.assert_allclose(project_dynamics(gentle, limits.per_frame(fps)), gentle, atol=1e-12)
    assert project_dynamics(rough, None) is rough


def _slow_and_beats(fps: float = 60.0, seconds: float = 20.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A small move of the arm's centre (period 10 s) and a swing on 120-bpm beats, joints in proportion 1:2:0.5:0.5."""
    t = np.arange(int(fps * seconds)) / fps
    slow = 0.05 * np.sin(2 * np.pi * t / 10)[:, None] * np.array([1.0, 2.0, 0.5, 0.5])
    beats = 0.05 * np.sin(2 * np.pi * 2 * t)[:, None] * np.ones(4)
    return slow + beats + 0.3, slow, beats


def test_widening_scales_the_slow_moves_to_the_floor_and_keeps_the_beats() -> None:
    poses, slow, beats = _slow_and_beats()
    spread = np.array([0.4, 0.5, 0.1, 0.2])
    widened = widen_slow_moves(poses, spread, WideningConfig(0.8, 1.0, 100.0), 60.0)
    assert np.linalg.norm(widened.std(axis=0)) == pytest.approx(0.8 * np.linalg.norm(spread), rel=1e-9)
    added = widened - poses
    # What is added is the slow move, in the joints' proportions; the swing on the beats is as it was.
    for j in range(4):
        assert np.corrcoef(added[:, j], slow[:, j])[0, 1] > 0.99  # (the Gaussian's edges: not quite 1)

    def at_two_hertz(q: np.ndarray) -> np.ndarray:  # each joint's amplitude on the beats' frequency
        return np.abs(np.fft.rfft(np.hanning(len(q))[:, None] * (q - q.mean(axis=0)), axis=0))[40]  # 40 / 20 s

    assert (at_two_hertz(added) < 1e-3 * at_two_hertz(poses)).all()
    np.testing.assert_allclose(added.std(axis=0) / added.std(axis=0)[0], [1.0, 2.0, 0.5, 0.5], rtol=0.02)
    # The gain is capped: at most 4 times the slow move, so less spread than the floor asks here.
    capped = widen_slow_moves(poses, spread, WideningConfig(0.8, 1.0, 4.0), 60.0)
    assert np.linalg.norm(poses.std(axis=0)) < np.linalg.norm(capped.std(axis=0)) < 0.8 * np.linalg.norm(spread)
    moving = np.abs(added[:, 1]) > 1e-3
    ratio = (capped - poses)[moving, 1] / added[moving, 1]  # the same slow move, scaled by less
    assert np.abs(np.diff(ratio)).max() < 1e-9 and 0 < ratio[0] < 1
    # The arm starts and ends where it did, at rest: the widening fades in and out.
    np.testing.assert_allclose(widened[[0, -1]], poses[[0, -1]], atol=1e-12)
    np.testing.assert_allclose(np.diff(widened[:3], axis=0), np.diff(poses[:3], axis=0), atol=1e-4)
    # A motion wide enough, floor 0, or a piece of one frame: unchanged.
    for config, angles in (
        (WideningConfig(0.8), 10 * poses),
        (WideningConfig(0.0), poses),
        (WideningConfig(0.8), poses[:1]),
    ):
        assert widen_slow_moves(angles, spread, config, 60.0) is angles
    with pytest.raises(ValueError, match="widening"):
        WideningConfig(floor=-0.1)
    with pytest.raises(ValueError, match="widening"):
        WideningConfig(max_gain=0.5)


def test_widening_adds_no_frame_beyond_the_arms_limits_and_keeps_angles_on_the_circle() -> None:
    poses, slow, _ = _slow_and_beats()
    spread, config = np.array([0.4, 0.5, 0.1, 0.2]), WideningConfig(0.8, 1.0, 100.0)
    free = widen_slow_moves(poses, spread, config, 60.0)
    step, free_step = (np.abs(np.diff(q, axis=0)).max(axis=0) for q in (poses, free))
    # Room for part of the gain: the excess is halved until no frame passes the largest step.
    room = (step + 0.5 * (free_step - step), np.ones(4))
    held = widen_slow_moves(poses, spread, config, 60.0, room)
    assert frames_beyond(free, room) > 0 and frames_beyond(held, room) == 0
    assert np.linalg.norm(poses.std(axis=0)) < np.linalg.norm(held.std(axis=0)) < np.linalg.norm(free.std(axis=0))
    # No room for an eighth of it: left as it was.
    assert widen_slow_moves(poses, spread, config, 60.0, (step + 0.01 * (free_step - step), np.ones(4))) is poses
    # A joint turning through ±π is widened as if it did not: the same motion, wrapped.
    turned = poses + np.array([np.pi - 0.3, 0, 0, 0])
    wrapped = widen_slow_moves(np.angle(np.exp(1j * turned)), spread, config, 60.0)
    assert np.abs(wrapped).max() <= np.pi
    np.testing.assert_allclose(np.angle(np.exp(1j * (wrapped - free - [np.pi - 0.3, 0, 0, 0]))), 0, atol=1e-9)


def test_dance_spread_is_taken_on_the_circle() -> None:
    poses, _, _ = _slow_and_beats()
    turned = np.angle(np.exp(1j * (poses + np.pi - 0.3)))  # every joint crosses ±π
    np.testing.assert_allclose(dance_spread([turned[:600], turned[600:]]), poses.std(axis=0), rtol=1e-6)


def _dance(seconds: float = 12.0, fps: float = 60.0) -> np.ndarray:
    """A rough dance: a swing on 120-bpm beats with noise, some frames too fast for the arm."""
    t = np.arange(int(seconds * fps)) / fps
    rng = np.random.default_rng(1)
    return 0.6 * np.sin(2 * np.pi * 2 * t)[:, None] * np.array([1.0, 0.8, 0.5, 0.3]) + rng.normal(0, 0.08, (len(t), 4))


def test_the_chain_runs_its_steps_in_order_says_what_each_changed_and_ends_inside_the_limits() -> None:
    fps, robot = 60.0, RobotConfig()
    poses = _dance()
    beats = np.arange(0, len(poses), 30)
    spread = np.array([0.8, 0.7, 0.5, 0.4])
    done = deploy(poses, fps, robot, DeployConfig(), beats, spread)
    assert list(done.changed) == ["project", "smooth", "widen", "ease", "filter"]
    assert done.changed["project"] > 0.1 and done.changed["smooth"] > 0.5  # the rough dance needed both
    limits = Limits.from_robot(robot, joints=4)
    assert max(limit_excess(done.poses, 1 / fps, limits).values()) <= 1.0
    # Without beats or a spread, easing and widening do not run; every step off leaves the filter alone.
    assert list(deploy(poses, fps, robot).changed) == ["project", "smooth", "filter"]
    off = DeployConfig(dynamics_fraction=0.0, smoothing_s=0.0, widening=WideningConfig(0.0), beat_easing=0.0)
    alone = deploy(poses, fps, robot, off, beats, spread)
    assert alone.changed["project"] == alone.changed["smooth"] == alone.changed["widen"] == alone.changed["ease"] == 0
    # The order is the chain's: project, then smooth, then the filter.
    by_hand = smooth(project_dynamics(poses, Limits.from_robot(robot, joints=4, fraction=0.8).per_frame(fps)), 6.0)
    from mdlt.robot.safety import limit_trajectory

    np.testing.assert_array_equal(deploy(poses, fps, robot).poses, limit_trajectory(by_hand, 1 / fps, limits)[0])
    with pytest.raises(ValueError, match="deploy"):
        DeployConfig(limit_fraction=0.0)


def test_the_live_chain_gives_the_offline_projection_and_smoothing_frame_by_frame() -> None:
    fps, robot = 60.0, RobotConfig()
    poses = np.angle(np.exp(1j * (_dance() + np.array([np.pi - 0.2, 0, 0, 0]))))  # q1 turns through ±π
    live = LiveChain(fps, robot)
    given = [frame for pose in poses for frame in live.push(pose)]
    assert len(given) == len(poses) - live.delay_frames  # each frame waits for the Gaussian's reach
    given.extend(live.flush())
    config = DeployConfig()
    offline = smooth(
        project_dynamics(poses, Limits.from_robot(robot, joints=4, fraction=0.8).per_frame(fps)),
        config.smoothing_s * fps,
    )
    np.testing.assert_allclose(np.angle(np.exp(1j * (np.stack(given) - offline))), 0, atol=1e-9)
    finished = live.finish(np.stack(given))
    assert list(finished.changed) == ["project", "smooth", "filter"] and finished.changed["smooth"] > 0.5


def test_no_module_but_the_chain_composes_the_steps() -> None:
    """The chain's step functions are called from mdlt/deploy/chain.py and nowhere else in the project."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    steps = {
        "smooth",
        "project_dynamics",
        "project_step",
        "widen_slow_moves",
        "ease_into_beats",
        "limit_trajectory",
        "StreamingSmoother",
    }
    callers = set()
    for folder in ("src", "stages", "bench", "experiments"):
        for path in (root / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Call):
                    name = getattr(node.func, "id", None) or getattr(node.func, "attr", None)
                    if name in steps:
                        callers.add(path.relative_to(root).as_posix())
    # steps.py: StreamingSmoother runs `smooth` on its window; safety.py defines the filter.
    assert callers <= {"src/mdlt/deploy/chain.py", "src/mdlt/deploy/steps.py"}, callers
