"""The one deployment chain: what runs between a model's output and the robot (SPEC §6 `deployed`, §7).

A trajectory, a model's or a baseline's, goes through these steps in this order, with the options of
params.yaml `deploy:` (`DeployConfig`):

    project   each frame moved to the nearest pose within `dynamics_fraction` of the UR3's velocity and
              acceleration limits from the frame before (causal)
    smooth    a zero-phase Gaussian of σ = `smoothing_s` (live: given out 4σ later)
    widen     the arm's slow moves scaled up to `widening.floor` of the training dances' spread (offline)
    ease      re-timed within each beat so the arm slows into the music's beats (offline)
    filter    the safety filter: inside `limit_fraction` of the `robot:` limits (always)

`widen` and `ease` put no frame beyond the filter's limits that was not there before. Every step says
the share of frames it changed. `deploy` runs the chain on a whole piece (`mdlt dance`, the evaluation's
`deployed` layer); `LiveChain` runs its causal part frame by frame (`mdlt dance --stream`) and the
filter at the end. No other module composes the steps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mdlt.audio.recipe import FeatureConfig
from mdlt.data.schema import beat_frames
from mdlt.deploy.steps import (
    StreamingSmoother,
    WideningConfig,
    arm_dynamics,
    beats_to_ease,
    ease_into_beats,
    project_dynamics,
    project_step,
    smooth,
    widen_slow_moves,
)
from mdlt.metrics import wrap_angle
from mdlt.robot.safety import Limits, SafetyReport, limit_trajectory

STEPS = ("project", "smooth", "widen", "ease", "filter")
CHANGED_RAD = 1e-6  # a frame counts as changed by a step where a joint moved by more than this


@dataclass(frozen=True)
class DeployConfig:
    """params.yaml `deploy:`; defaults match it. 0 (false) turns a step off; the filter is always on."""

    dynamics_fraction: float = 0.8  # project: within this fraction of the UR3's velocity and acceleration limits
    smoothing_s: float = 0.1  # smooth: σ (s) of the zero-phase Gaussian
    widening: WideningConfig = field(default_factory=WideningConfig)  # widen: floor, σ of the slow moves, gain cap
    beat_easing: float = 0.9  # ease: the arm's speed on a beat is (1 - this) times its own
    ease_weak_beats: bool = True  # ease also into the weak beats of a quiet intro and ending, which the beat
    # tracker trims from the features' `beat` (mdlt.audio.with_weak_edge_beats)
    limit_fraction: float = 1.0  # filter: keep within this fraction of the `robot:` limits (0.5 for a first run)

    def __post_init__(self) -> None:
        if (
            not 0 <= self.dynamics_fraction <= 1
            or not 0 <= self.smoothing_s < float("inf")
            or not 0 <= self.beat_easing <= 1
            or not 0 < self.limit_fraction <= 1
        ):
            raise ValueError(
                "params.yaml: deploy needs 0 <= dynamics_fraction <= 1, smoothing_s >= 0 (finite), "
                f"0 <= beat_easing <= 1 and 0 < limit_fraction <= 1; got {self}"
            )
        if not isinstance(self.ease_weak_beats, bool):
            raise ValueError(f"params.yaml: deploy.ease_weak_beats must be true or false, got {self.ease_weak_beats!r}")


@dataclass
class Deployed:
    """A trajectory after the chain, and what each step did."""

    poses: np.ndarray  # (T, J) the safe angles, rad
    changed: dict[str, float]  # step -> share of frames it changed (the steps that ran)
    safety: SafetyReport  # the filter's own account


def music_beats(onset: np.ndarray, beats: np.ndarray, recipe: FeatureConfig, config: DeployConfig) -> np.ndarray:
    """The frames `ease` slows into: the features' `beat` frames (`beats`), with the weak beats of a quiet
    intro and ending found from their `onset` column when the easing is on and `ease_weak_beats` asks."""
    return beats_to_ease(onset, beats, recipe, config.beat_easing, config.ease_weak_beats)


def _share(before: np.ndarray, after: np.ndarray) -> float:
    """Share of frames where some joint differs by more than CHANGED_RAD (on the circle)."""
    if not len(before):
        return 0.0
    moved = np.abs(wrap_angle(np.asarray(after, np.float64) - before))
    return float(np.mean(moved.max(axis=1) > CHANGED_RAD))


def _filter(poses: np.ndarray, fps: float, robot, config: DeployConfig) -> tuple[np.ndarray, SafetyReport]:
    limits = Limits.from_robot(robot, joints=poses.shape[1], fraction=config.limit_fraction)
    return limit_trajectory(poses, 1.0 / fps, limits)


def deploy(
    poses: np.ndarray,
    fps: float,
    robot,
    config: DeployConfig = DeployConfig(),
    beats: np.ndarray | None = None,
    spread: np.ndarray | None = None,
) -> Deployed:
    """The whole chain (module docstring) on one piece's angles (T, J) at `fps`, for `robot` (a
    RobotConfig). `beats`: the frames to ease into (`music_beats`; None: not eased); `spread`: the
    training dances' spread per joint (`mdlt.deploy.dance_spread`; None or empty: not widened)."""
    poses = np.asarray(poses, np.float64)
    if poses.ndim != 2 or not len(poses):
        raise ValueError(f"deploy: expected angles (T > 0, J), got shape {poses.shape}")
    limits = arm_dynamics(robot, config.limit_fraction, fps)  # widen and ease: no more work for the filter
    steps = {
        "project": lambda q: project_dynamics(q, arm_dynamics(robot, config.dynamics_fraction, fps)),
        "smooth": lambda q: smooth(q, config.smoothing_s * fps),
        "widen": (lambda q: widen_slow_moves(q, np.asarray(spread), config.widening, fps, limits))
        if spread is not None and len(spread)
        else None,
        "ease": (lambda q: ease_into_beats(q, beats, config.beat_easing, limits)) if beats is not None else None,
    }
    changed = {}
    for name, step in steps.items():
        if step is not None:
            after = step(poses)
            changed[name], poses = _share(poses, after), after
    safe, report = _filter(poses, fps, robot, config)
    changed["filter"] = report.frames_changed / max(report.frames, 1)
    return Deployed(safe, changed, report)


def deploy_piece(
    poses: np.ndarray, raw: np.ndarray, recipe: FeatureConfig, robot, config: DeployConfig, spread
) -> tuple[Deployed, np.ndarray | None]:
    """`deploy` of a piece's generated `poses`, eased into the beats of its raw features `raw` (T, F; the
    recipe's columns) and widened to `spread`; and the beats eased into (None: not eased). `mdlt dance`
    and the evaluation's `deployed` layer both run this, so the two are one computation."""
    columns = list(recipe.columns)
    beats = music_beats(raw[:, columns.index("onset")], beat_frames(raw[:, columns.index("beat")]), recipe, config)
    eased = beats if config.beat_easing else None
    return deploy(poses, recipe.fps, robot, config, eased, np.asarray(spread, np.float64)), eased


class LiveChain:
    """The chain's causal part frame by frame, for a stream: `push` each generated pose and get the frames
    that became final (projected, then smoothed once the frames their Gaussian reaches are in, unless
    `smoothing` is false), `flush` at the end of the music, then `finish` the whole stream with the filter.
    `widen` and `ease` need the whole piece and do not run live."""

    def __init__(self, fps: float, robot, config: DeployConfig = DeployConfig(), smoothing: bool = True) -> None:
        self.fps, self.robot, self.config = fps, robot, config
        self.dynamics = arm_dynamics(robot, config.dynamics_fraction, fps)
        self.smoother = StreamingSmoother(config.smoothing_s * fps if smoothing else 0.0)
        self.state = None  # the projection's, between frames
        self.raw: list[np.ndarray] = []  # the model's own poses, for the `changed` shares
        self.projected: list[np.ndarray] = []

    @property
    def delay_frames(self) -> int:
        """Frames a pose waits before it is final (the smoothing's reach)."""
        return self.smoother.reach

    def push(self, pose: np.ndarray) -> np.ndarray:
        """The final frames (k, J) after the generated `pose` (J,)."""
        pose = np.asarray(pose, np.float64)[None]
        projected = pose
        if self.dynamics is not None:
            projected, self.state = project_step(pose, self.dynamics, self.state)
        self.raw.append(pose[0])
        self.projected.append(projected[0])
        return self.smoother.push(projected)

    def flush(self) -> np.ndarray:
        """The frames (k, J) still held back by the smoothing, at the end of the music."""
        width = len(self.raw[-1]) if self.raw else 0
        return self.smoother.push(np.zeros((0, width)), final=True)

    def finish(self, poses: np.ndarray) -> Deployed:
        """The stream's final frames (T, J) through the filter, with each step's share of changed frames."""
        raw, projected = np.asarray(self.raw), np.asarray(self.projected)
        safe, report = _filter(np.asarray(poses, np.float64), self.fps, self.robot, self.config)
        changed = {
            "project": _share(raw, projected),
            "smooth": _share(projected, poses),
            "filter": report.frames_changed / max(report.frames, 1),
        }
        return Deployed(safe, changed, report)
