"""Autoregressive generation of joint angles from audio features, batched over pieces (SPEC §5).

Frame t of a piece is predicted from the audio up to frame t and the poses generated before it (the
zero pose before frame 0), then fed back. All pieces of a batch start together at frame 0, so the
windows of every piece still running have the same length and need no padding; pieces are sorted by
length and the batch shrinks to those still running.

Both models advance a generation state by one frame (`model.step`), so the cost per frame does not
depend on t:
* MDLT-T blends the outputs at frame t of the windows [s, t] of `model.generation_windows(t)`
  (`sliding`, the paper's: the last K frames, re-run every frame; `crossfade`: two windows, each
  extended by one frame from its cached keys and values; see mdlt.models.transformer), each with the
  same absolute positions a training window from frame s gets.
* MDLT-M advances its recurrent state.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from mdlt.audio.recipe import FeatureConfig, with_weak_edge_beats
from mdlt.baselines import mean_pose
from mdlt.metrics import wrap_angle
from mdlt.models import MDLTMamba, MDLTTransformer, resolve_device
from mdlt.models.transformer import check_generation
from mdlt.robot.safety import Limits


@contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """Run the block with `threads` torch CPU threads (0: leave as is), then restore the number.

    Generation runs many tiny frame-by-frame steps, which more threads make slower, not faster.
    """
    before = torch.get_num_threads()
    if threads > 0:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def first_rows(state: Any, n: int) -> Any:
    """A generation state cut to its first n pieces (every tensor in it sliced on dim 0)."""
    if isinstance(state, torch.Tensor):
        return state[:n]
    if isinstance(state, dict):
        return {key: first_rows(value, n) for key, value in state.items()}
    if isinstance(state, (list, tuple)):
        return type(state)(first_rows(value, n) for value in state)
    return state


def _checked(arrays: Sequence[np.ndarray], width: int, what: str) -> list[np.ndarray]:
    """The arrays as numpy, each (T > 0, width) and finite; ValueError names the offending one."""
    arrays = [np.asarray(a) for a in arrays]
    for i, array in enumerate(arrays):
        if array.ndim != 2 or array.shape[1] != width or len(array) == 0:
            raise ValueError(f"{what}[{i}]: expected shape (T>0, {width}), got {array.shape}")
        if not np.isfinite(array).all():
            raise ValueError(f"{what}[{i}]: contains NaN or infinite values")
    return arrays


def _padded(arrays: list[np.ndarray], order: np.ndarray, device: torch.device) -> torch.Tensor:
    """(B, T_max, width) float32 tensor of the arrays in `order`, zero-padded on the right."""
    out = np.zeros((len(arrays), max(len(a) for a in arrays), arrays[0].shape[1]), dtype=np.float32)
    for row, i in enumerate(order):
        out[row, : len(arrays[i])] = arrays[i]
    return torch.from_numpy(out).to(device)


def variant_of(model: nn.Module) -> str:
    """The variant name (`transformer` or `mamba`) of a built model."""
    for name, model_cls in (("transformer", MDLTTransformer), ("mamba", MDLTMamba)):
        if isinstance(model, model_cls):
            return name
    raise ValueError(f"{type(model).__name__} is not an MDLT variant")


def set_generation(model: nn.Module, generation: str | None) -> None:
    """Set MDLT-T's generation mode (`crossfade` or `sliding`; None leaves it); MDLT-M has one mode."""
    if generation is not None and isinstance(model, MDLTTransformer):
        model.generation = check_generation(generation, model.config.context)


@contextmanager
def generation_mode(model: nn.Module, generation: str | None) -> Iterator[None]:
    """Run the block with MDLT-T generating as `generation` (None: as it is), then put its mode back."""
    was = getattr(model, "generation", None)
    set_generation(model, generation)
    try:
        yield
    finally:
        set_generation(model, was)


@dataclass(frozen=True)
class SmoothingConfig:
    """σ (s) of `smooth` per model variant (params.yaml `evaluate.smoothing_s`, `dance.smoothing_s`; one
    number there sets both). The variants' motion differs, so each σ is chosen on selection pieces apart
    (docs/pipeline.md); 0 = off (the paper)."""

    transformer: float = 0.1  # MDLT-T
    mamba: float = 0.083      # MDLT-M

    def __post_init__(self) -> None:
        for variant in ("transformer", "mamba"):
            value = getattr(self, variant)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < float("inf"):
                raise ValueError(f"{variant} must be a finite number >= 0, got {value!r}")

    @classmethod
    def of_setting(cls, value: float | SmoothingConfig) -> SmoothingConfig:
        """The setting as params.yaml may give it: one number for both variants, or one per variant."""
        if isinstance(value, SmoothingConfig):
            return value
        try:
            return cls(value, value)
        except ValueError:
            raise ValueError(f"smoothing_s must be a finite number >= 0, got {value!r}") from None

    def of(self, variant: str) -> float:
        """σ (s) for `variant` (transformer or mamba)."""
        return getattr(self, variant)


def smooth(poses: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Joint angles (T, 4) after a zero-phase Gaussian of σ = `sigma_frames` along time (0: unchanged).

    An offline inference setting (`evaluate.smoothing_s`, `dance.smoothing_s`): it needs the frames on
    both sides, is applied after generation and is not fed back to the model. Angles are unwrapped first
    and wrapped back to (-π, π], so a joint crossing ±π is not smeared across the circle.
    """
    if sigma_frames < 0:
        raise ValueError(f"smoothing must be >= 0 frames, got {sigma_frames}")
    if sigma_frames == 0 or len(poses) < 2:
        return poses
    from scipy.ndimage import gaussian_filter1d

    smoothed = gaussian_filter1d(np.unwrap(np.asarray(poses, np.float64), axis=0), sigma_frames, axis=0, mode="nearest")
    return np.angle(np.exp(1j * smoothed)).astype(poses.dtype)


def beats_to_ease(onset: np.ndarray, beats: np.ndarray, recipe: FeatureConfig, strength: float,
                  weak_edge_beats: bool) -> np.ndarray:
    """The frames `ease_into_beats` eases into: the features' `beat` column's (`beats`), with the weak beats
    of a quiet intro and ending found from their `onset` column (`mdlt.audio.with_weak_edge_beats` with the
    features' `recipe`) when the easing is on (`strength` > 0) and `weak_edge_beats` asks for them."""
    if not (strength and weak_edge_beats):
        return beats  # the untrimmed beat tracker runs only where its beats are eased into
    return with_weak_edge_beats(onset, beats, recipe)


def ease_into_beats(poses: np.ndarray, beats: np.ndarray, strength: float,
                    dynamics: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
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
    as it is. An offline inference setting (`evaluate.beat_easing`, `dance.beat_easing`): it needs the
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
    return (np.any(np.abs(np.diff(resting, axis=0)) > max_step, axis=1),
            np.any(np.abs(np.diff(resting, 2, axis=0)) > max_change, axis=1))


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
    """`widen_slow_moves`' settings (params.yaml `evaluate.widening`, `dance.widening`)."""

    floor: float = 0.8      # the arm's spread is widened to at least this share of the training dances'; 0 = off
    seconds: float = 1.0    # σ (s) of the Gaussian that takes the slow moves (the arm's centre) from the motion
    max_gain: float = 16.0  # the slow moves are scaled by at most this factor

    def __post_init__(self) -> None:
        if not (0 <= self.floor < float("inf") and 0 < self.seconds < float("inf") and 1 <= self.max_gain < float("inf")):
            raise ValueError(f"widening needs floor >= 0, seconds > 0 and max_gain >= 1 (finite), got {self}")


def dance_spread(dances: Sequence[np.ndarray]) -> np.ndarray:
    """Each joint's spread (J,) over every frame of `dances` (each (T, J), radians): the root mean
    square of its wrapped distance from the joint's circular mean (`mdlt.baselines.mean_pose`)."""
    frames = np.concatenate([np.asarray(d, np.float64) for d in dances])
    return np.sqrt(np.mean(wrap_angle(frames - mean_pose([frames])) ** 2, axis=0))


def widen_slow_moves(poses: np.ndarray, spread: np.ndarray, config: WideningConfig, fps: float,
                     dynamics: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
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
    from scipy.ndimage import gaussian_filter1d

    sigma = config.seconds * fps
    unwrapped = np.unwrap(np.asarray(poses, np.float64), axis=0)
    slow = gaussian_filter1d(unwrapped, sigma, axis=0, mode="nearest")
    ramp = max(1, min(n // 2, round(2 * sigma)))
    fade = np.ones(n)
    fade[:ramp] = np.sin(0.5 * np.pi * np.arange(ramp) / ramp) ** 2
    fade[n - ramp:] = np.minimum(fade[n - ramp:], fade[:ramp][::-1])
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
    """`generate`'s `dynamics` for `fraction` of the q1..q4 velocity and acceleration limits of `robot`
    (a RobotConfig) at `fps`; None for 0 (off, the paper's)."""
    return Limits.from_robot(robot, joints=4, fraction=fraction).per_frame(fps) if fraction else None


def within_dynamics(pose: torch.Tensor, last: torch.Tensor, last_step: torch.Tensor, max_step: torch.Tensor,
                    max_change: torch.Tensor) -> torch.Tensor:
    """The pose (B, J) nearest `pose` that the arm reaches from `last` (B, J), which it reached by the
    step `last_step`, within a step of `max_step` (J,) and a change of step of `max_change` (J,) per
    joint: the velocity and acceleration limits times dt and dt²."""
    step = torch.minimum(torch.maximum(pose - last, last_step - max_change), last_step + max_change)
    return last + torch.minimum(torch.maximum(step, -max_step), max_step)


@torch.no_grad()
def generate(model: nn.Module, features: Sequence[np.ndarray], device: str | torch.device = "auto",
             teacher_poses: Sequence[np.ndarray] | None = None, progress: bool = True,
             generation: str | None = None, dynamics: tuple[np.ndarray, np.ndarray] | None = None) -> list[np.ndarray]:
    """Joint angles (T_i, 4) in radians for each piece's normalised audio features (T_i, 438).

    teacher_poses: if given, the true poses (T_i, 4) are fed back instead of the model's own outputs
    (teacher forcing: the outputs then equal a training-time forward of the same frames).
    generation: MDLT-T's mode for this call (None: the model's own `generation`).
    dynamics: (largest step, largest change of step) per joint (J,), the velocity and acceleration
    limits times dt and dt²: each generated frame after the first is moved to the nearest pose within
    them from rest (`within_dynamics`), and that pose is what is fed back (None: the model's poses).
    The model runs in eval mode on `device` (`auto` = cuda if available) and is put back as it was.
    """
    if len(features) == 0:
        return []
    if not isinstance(model, (MDLTTransformer, MDLTMamba)):
        raise ValueError(f"generate: expected an MDLT model, got {type(model).__name__}")
    device = resolve_device(device)
    config = model.config
    features = _checked(features, config.audio_dim, "features")
    lengths = np.array([len(f) for f in features])
    order = np.argsort(-lengths, kind="stable")       # longest first: running pieces are a prefix
    audio = _padded(features, order, device)          # (B, T_max, 438)
    teacher = None
    if teacher_poses is not None:
        teacher_poses = _checked(teacher_poses, config.pose_dim, "teacher_poses")
        if [len(p) for p in teacher_poses] != lengths.tolist():
            raise ValueError("generate: teacher_poses must match features in number and lengths")
        teacher = _padded(teacher_poses, order, device)  # (B, T_max, 4)
    batch, t_max = audio.shape[:2]
    running = (lengths[order][None, :] > np.arange(t_max)[:, None]).sum(axis=1)  # (T_max,) pieces at frame t
    prev = torch.zeros(batch, t_max, config.pose_dim, device=device)  # pose fed in at frame t
    if teacher is not None:
        prev[:, 1:] = teacher[:, :-1]
    poses = torch.zeros_like(prev)

    was_training = model.training
    model.to(device).eval()
    try:
        with generation_mode(model, generation):
            state = model.initial_state(batch, device, audio)  # offline: the whole audio, for what can use it
            if dynamics is not None:
                max_step, max_change = (torch.as_tensor(np.asarray(d), dtype=poses.dtype, device=device)
                                        for d in dynamics)
                steps = torch.zeros(batch, config.pose_dim, device=device)  # the last frame's step (from rest)
            for t in tqdm(range(t_max), desc=f"generating {batch} piece(s)", unit="frame",
                          disable=not progress, leave=False):
                n = int(running[t])
                pose, state = model.step(audio[:n, t], prev[:n, t], first_rows(state, n))  # (n, 4)
                if dynamics is not None and t > 0:
                    pose = within_dynamics(pose, poses[:n, t - 1], steps[:n], max_step, max_change)
                    steps[:n] = pose - poses[:n, t - 1]
                poses[:n, t] = pose
                if teacher is None and t + 1 < t_max:
                    prev[:n, t + 1] = pose
    finally:
        model.train(was_training)

    out = poses.cpu().numpy()
    result: list[np.ndarray] = [np.empty(0)] * batch
    for row, i in enumerate(order):
        result[i] = out[row, : lengths[i]].copy()
    return result
