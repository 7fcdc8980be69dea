"""Autoregressive generation: consistency with training-time forwards, batching, causality, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from mdlt.generate import generate, smooth
from mdlt.models import MambaConfig, MDLTMamba, MDLTTransformer, TransformerConfig

K = 8
SMALL_T = TransformerConfig(d_model=32, encoder_layers=2, decoder_layers=2, heads=4, feedforward=64,
                            dropout=0.0, context=K, max_positions=64)
SMALL_M = MambaConfig(d_model=32, layers=2, dropout=0.0)


def _model(variant: str) -> torch.nn.Module:
    torch.manual_seed(0)
    return MDLTTransformer(SMALL_T).eval() if variant == "transformer" else MDLTMamba(SMALL_M).eval()


def _features(frames: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.1, 0.9, (frames, 438)).astype(np.float32)


def _poses(frames: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-2, 2, (frames, 4)).astype(np.float32)


def _training_window(audio: np.ndarray, poses: np.ndarray, t: int) -> tuple[torch.Tensor, ...]:
    """The training sample of the window ending at frame t, right-padded to K, built by hand."""
    lo = max(0, t - K + 1)
    prev = np.concatenate([np.zeros((1, 4), np.float32), poses[:-1]])
    window_audio, window_prev = np.zeros((K, 438), np.float32), np.zeros((K, 4), np.float32)
    window_audio[: t + 1 - lo], window_prev[: t + 1 - lo] = audio[lo:t + 1], prev[lo:t + 1]
    valid = torch.arange(K) < t + 1 - lo
    return (torch.from_numpy(window_audio)[None], torch.from_numpy(window_prev)[None], valid[None],
            torch.tensor([lo]), t - lo)


def test_transformer_teacher_forced_generation_equals_training_windows() -> None:
    model = _model("transformer")
    audio, poses = _features(30, 1), _poses(30, 2)
    generated = generate(model, [audio], device="cpu", teacher_poses=[poses], progress=False)[0]
    with torch.no_grad():
        expected = []
        for t in range(30):
            window_audio, window_prev, valid, start, last = _training_window(audio, poses, t)
            expected.append(model(window_audio, window_prev, valid, start)[0, last].numpy())
    np.testing.assert_allclose(generated, np.stack(expected), atol=1e-5)


def test_transformer_crossfade_windows_are_trained_positions_with_weights_summing_to_one() -> None:
    model = MDLTTransformer(SMALL_T, generation="crossfade")
    assert [model.generation_windows(t) for t in (0, 3, 4, 5, 7)] == [
        [(0, 1.0)], [(0, 1.0)], [(4, 0.25), (0, 0.75)], [(4, 0.5), (0, 0.5)], [(4, 1.0)]]  # K = 8: h = 4
    for t in range(40):
        windows = model.generation_windows(t)
        assert sum(w for _, w in windows) == pytest.approx(1.0)
        assert all(0 <= lo <= t and t - lo + 1 <= K for lo, _ in windows)


def test_transformer_crossfade_generation_blends_training_window_outputs() -> None:
    model = MDLTTransformer(SMALL_T, generation="crossfade").eval()
    audio, poses = _features(30, 1), _poses(30, 2)
    generated = generate(model, [audio], device="cpu", teacher_poses=[poses], progress=False)[0]
    prev = np.concatenate([np.zeros((1, 4), np.float32), poses[:-1]])
    h = K // 2
    with torch.no_grad():
        def output(lo: int, t: int) -> np.ndarray:
            """Frame t's output of the K-frame training window from frame lo (causal: t - lo < K)."""
            end = min(lo + K, 30)
            window = [torch.from_numpy(x[lo:end])[None] for x in (audio, prev)]
            return model(*window, torch.ones(1, end - lo, dtype=torch.bool), torch.tensor([lo]))[0, t - lo].numpy()
        expected = [output(0, t) if t < h else
                    (t % h + 1) / h * output(t - t % h, t) + (1 - (t % h + 1) / h) * output(t - t % h - h, t)
                    for t in range(30)]
    np.testing.assert_allclose(generated, np.stack(expected), atol=1e-5)


@pytest.mark.parametrize("generation, context", [("smooth", 4), ("crossfade", 1)])
def test_transformer_bad_generation_setting_is_refused(generation: str, context: int) -> None:
    with pytest.raises(ValueError, match="generation|crossfade"):
        MDLTTransformer(dataclasses.replace(SMALL_T, context=context), generation=generation)


def test_mamba_teacher_forced_generation_equals_parallel_forward() -> None:
    model = _model("mamba")
    audio, poses = _features(90, 3), _poses(90, 4)
    generated = generate(model, [audio], device="cpu", teacher_poses=[poses], progress=False)[0]
    prev = np.concatenate([np.zeros((1, 4), np.float32), poses[:-1]])
    with torch.no_grad():
        expected = model(torch.from_numpy(audio)[None], torch.from_numpy(prev)[None])[0].numpy()
    np.testing.assert_allclose(generated, expected, atol=1e-5)


@pytest.mark.parametrize("variant", ["transformer", "mamba"])
def test_generation_feeds_back_its_own_poses(variant: str) -> None:
    model = _model(variant)
    audio = _features(25, 5)
    free = generate(model, [audio], device="cpu", progress=False)[0]
    assert free.shape == (25, 4) and np.all(np.abs(free) <= np.pi)
    # Teacher-forcing with its own output reproduces it: each frame was fed the previous generated pose.
    np.testing.assert_allclose(generate(model, [audio], device="cpu", teacher_poses=[free], progress=False)[0],
                               free, atol=1e-5)
    assert np.abs(free[1:] - free[:-1]).max() > 1e-4   # not a constant output


@pytest.mark.parametrize("variant", ["transformer", "mamba"])
def test_batched_generation_over_different_lengths_equals_each_alone(variant: str) -> None:
    model = _model(variant)
    pieces = [_features(n, seed) for seed, n in enumerate([13, 40, 3, 27])]
    batched = generate(model, pieces, device="auto", progress=False)
    assert [len(p) for p in batched] == [13, 40, 3, 27]
    for piece, together in zip(pieces, batched):
        alone = generate(model, [piece], device="cpu", progress=False)[0]
        np.testing.assert_allclose(together, alone, rtol=1e-4, atol=1e-5)  # float32 sums in another order


@pytest.mark.parametrize("variant", ["transformer", "mamba"])
def test_generation_is_causal_in_the_audio(variant: str) -> None:
    model = _model(variant)
    audio = _features(30, 6)
    changed = audio.copy()
    changed[20:] = _features(10, 7)
    before, after = (generate(model, [a], device="cpu", progress=False)[0] for a in (audio, changed))
    np.testing.assert_allclose(after[:20], before[:20], atol=1e-6)
    assert np.abs(after[20:] - before[20:]).max() > 1e-4


def test_transformer_generates_past_its_positional_vocabulary() -> None:
    model = _model("transformer")                      # vocabulary of 64 frames
    generated = generate(model, [_features(100, 8)], device="cpu", progress=False)[0]
    assert generated.shape == (100, 4) and np.isfinite(generated).all()


def test_transformer_crossfade_steps_equal_forwards_of_their_windows_past_the_vocabulary() -> None:
    """The cached window steps (and the re-run windows near the vocabulary's end, whose positions
    shift) give exactly what a forward of each window [lo, t] gives, at every frame."""
    model = MDLTTransformer(SMALL_T, generation="crossfade").eval()  # vocabulary 64
    audio, poses = _features(100, 9), _poses(100, 10)
    generated = generate(model, [audio], device="cpu", teacher_poses=[poses], progress=False)[0]
    prev = np.concatenate([np.zeros((1, 4), np.float32), poses[:-1]])
    with torch.no_grad():
        expected = [sum(weight * model(torch.from_numpy(audio[lo:t + 1])[None], torch.from_numpy(prev[lo:t + 1])[None],
                                       torch.ones(1, t + 1 - lo, dtype=torch.bool), torch.tensor([lo]))[0, -1].numpy()
                        for lo, weight in model.generation_windows(t)) for t in range(100)]
    np.testing.assert_allclose(generated, np.stack(expected), atol=1e-5)


def test_offline_crossfade_encodes_each_window_once_and_steps_the_decoder_alone() -> None:
    """Offline (the piece's audio ahead), a window's frames are encoded together when it opens: the
    encoder runs once per h = K/2 frames instead of every frame, with the streaming path's result."""
    model = MDLTTransformer(SMALL_T, generation="crossfade").eval()
    audio = _features(30, 11)
    calls = {"encoder": 0, "decoder": 0}
    hooks = [model.encoder.layers[0].register_forward_hook(lambda *_: calls.__setitem__("encoder", calls["encoder"] + 1)),
             model.decoder.layers[0].register_forward_hook(lambda *_: calls.__setitem__("decoder", calls["decoder"] + 1))]
    offline = generate(model, [audio], device="cpu", progress=False)[0]
    assert calls == {"encoder": 30 // (K // 2) + 1, "decoder": 30}  # windows from frames 0, 4, ..., 28
    for hook in hooks:
        hook.remove()
    state, pose, streamed = model.initial_state(1), torch.zeros(1, 4), []
    for frame in torch.from_numpy(audio):
        pose, state = model.step(frame[None], pose, state)
        streamed.append(pose[0].numpy())
    np.testing.assert_allclose(offline, np.stack(streamed), atol=1e-5)


def test_bad_input_is_refused_with_a_clear_error() -> None:
    model = _model("mamba")
    with pytest.raises(ValueError, match=r"features\[1\]: expected shape \(T>0, 438\)"):
        generate(model, [_features(5, 0), np.zeros((5, 437), np.float32)], device="cpu", progress=False)
    bad = _features(5, 0)
    bad[2, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        generate(model, [bad], device="cpu", progress=False)
    with pytest.raises(ValueError, match="teacher_poses"):
        generate(model, [_features(5, 0)], device="cpu", teacher_poses=[_poses(4, 0)], progress=False)
    assert generate(model, [], device="cpu") == []


def test_smoothing_is_zero_phase_and_keeps_angles_on_the_circle() -> None:
    t = np.arange(600)
    bump = np.exp(-0.5 * ((t - 300) / 20.0) ** 2)
    noisy = np.stack([bump, bump, bump, bump], axis=1) + np.random.default_rng(0).normal(0, 0.05, (600, 4))
    out = smooth(noisy, 5.0)
    assert abs(int(np.argmax(out[:, 0])) - 300) <= 3                     # no delay
    assert np.abs(np.diff(out, 3, axis=0)).mean() < 0.05 * np.abs(np.diff(noisy, 3, axis=0)).mean()
    # A joint turning through ±π stays near ±π rather than being averaged towards 0.
    through_pi = np.angle(np.exp(1j * np.linspace(3.0, 3.3, 100)))[:, None].repeat(4, axis=1)
    assert np.abs(np.abs(smooth(through_pi, 5.0)) - np.pi).max() < 0.2
    assert smooth(noisy, 0.0) is noisy
    with pytest.raises(ValueError, match="smoothing"):
        smooth(noisy, -1.0)


def test_beat_easing_slows_the_arm_into_every_beat_and_keeps_the_beats_poses() -> None:
    from mdlt import metrics
    from mdlt.generate import ease_into_beats

    t = np.arange(600.0)
    # A steady sweep (no speed minima of its own) and a slow swing; beats every 36 frames (100 bpm).
    sweep = np.angle(np.exp(1j * (0.01 * t + 0.5)))  # through +π at frame 264, on the circle
    poses = np.stack([sweep, 0.4 * np.sin(t / 70), 0.2 * np.cos(t / 45), np.full_like(t, 0.3)], axis=1)
    beats = np.arange(20, 600, 36)
    assert metrics.beat_alignment(beats, metrics.motion_beats(poses, 5.0), 3.0) < 0.1  # one minimum on a beat by chance
    for strength in (0.5, 1.0):
        eased = ease_into_beats(poses, beats, strength)
        np.testing.assert_allclose(eased[beats], poses[beats], atol=1e-9)          # the same pose on every beat
        np.testing.assert_allclose(eased[:beats[0] + 1], poses[:beats[0] + 1])     # before the first beat: as made
        speed = np.abs(np.diff(np.unwrap(eased[:, 0])))
        on_beat = speed[beats[1:-1]]                                               # the step after each beat
        assert on_beat.max() < (1 - strength) * 0.01 + 0.0006                        # (1 - α) of the sweep's 0.01
        assert speed.max() < (1 + strength) * 0.01 + 1e-4
        assert metrics.beat_alignment(beats, metrics.motion_beats(eased, 5.0), 3.0) > 0.85
    # The sweep crosses ±π: easing keeps it on the circle, with no step back through 0.
    assert np.abs(np.diff(np.unwrap(ease_into_beats(poses, beats, 1.0)[:, 0]))).max() < 0.021
    # Within limits: the strength is halved until the easing adds no frame beyond them.
    step = np.abs(np.diff(np.unwrap(poses, axis=0), axis=0)).max(axis=0)            # the sweep's own largest step
    for room, alpha in ((1.05, 0.0), (1.3, 0.25), (1.6, 0.5)):                     # peak speed (1 + α)·0.01
        capped = ease_into_beats(poses, beats, 1.0, (room * step, np.ones(4)))    # (no bound on the change)
        expected = poses if alpha == 0 else ease_into_beats(poses, beats, alpha)
        np.testing.assert_allclose(capped, expected)
    assert ease_into_beats(poses, beats, 0.0) is poses and ease_into_beats(poses, beats[:1], 1.0) is poses
    with pytest.raises(ValueError, match="beat easing"):
        ease_into_beats(poses, beats, 1.5)


def test_beat_easing_eases_less_only_around_a_fast_passage() -> None:
    from mdlt.generate import ease_into_beats, frames_beyond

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
    assert speed[far].max() < 0.1 * 0.01 + 3e-4     # far from the passage the arm all but stops on the beat
    assert speed[near].min() > 0.5 * 0.015          # in it, the easing is halved (to 0.225 here)
    # As one strength for the whole piece would have had to be: 0.225 everywhere.
    whole = np.unwrap(ease_into_beats(poses, beats, 0.225, limits), axis=0)
    assert np.abs(np.diff(whole[:, 0]))[far].min() > 0.7 * 0.01


def test_generation_within_dynamics_keeps_every_frame_reachable_and_feeds_it_back() -> None:
    from mdlt.generate import within_dynamics
    from mdlt.robot import RobotConfig
    from mdlt.robot.safety import Limits

    # One step: inside the limits a pose is kept as it is; beyond them it is the nearest reachable one.
    last, last_step = torch.zeros(1, 2), torch.tensor([[0.01, 0.0]])
    max_step, max_change = torch.tensor([0.05, 0.05]), torch.tensor([0.002, 0.002])
    inside = torch.tensor([[0.011, 0.001]])
    torch.testing.assert_close(within_dynamics(inside, last, last_step, max_step, max_change), inside, rtol=0, atol=0)
    np.testing.assert_allclose(within_dynamics(torch.tensor([[1.0, -1.0]]), last, last_step, max_step, max_change),
                               [[0.012, -0.002]])
    fps = 60.0
    limits = Limits.from_robot(RobotConfig(), joints=4, fraction=0.8)
    for variant in ("transformer", "mamba"):
        model = _model(variant)
        pieces = [_features(n, seed) for seed, n in enumerate([90, 40])]
        free = generate(model, pieces, device="cpu", progress=False)
        kept = generate(model, pieces, device="cpu", progress=False, dynamics=limits.per_frame(fps))
        def steps(q: np.ndarray, order: int) -> np.ndarray:  # from rest at the first frame
            z = np.concatenate([q[:1], q]).astype(np.float64)
            return np.abs(np.diff(z, n=order, axis=0)) * fps**order

        assert (steps(free[0], 2) > limits.acceleration).any()  # the untrained model's poses are not feasible
        for q in kept:  # float32 poses: 1e-7 rad of rounding is 1e-3 of the limits in a second difference at 60 fps
            assert (steps(q, 1) <= limits.velocity * 1.001).all()
            assert (steps(q, 2) <= limits.acceleration * 1.001).all()
        # What is fed back is the kept pose: teacher-forcing with it reproduces the run.
        (alone,) = generate(model, pieces[:1], device="cpu", progress=False, dynamics=limits.per_frame(fps))
        np.testing.assert_allclose(generate(model, pieces[:1], device="cpu", progress=False, teacher_poses=[alone],
                                            dynamics=limits.per_frame(fps))[0], alone, atol=1e-5)


def _slow_and_beats(fps: float = 60.0, seconds: float = 20.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A small move of the arm's centre (period 10 s) and a swing on 120-bpm beats, joints in proportion 1:2:0.5:0.5."""
    t = np.arange(int(fps * seconds)) / fps
    slow = 0.05 * np.sin(2 * np.pi * t / 10)[:, None] * np.array([1.0, 2.0, 0.5, 0.5])
    beats = 0.05 * np.sin(2 * np.pi * 2 * t)[:, None] * np.ones(4)
    return slow + beats + 0.3, slow, beats


def test_widening_scales_the_slow_moves_to_the_floor_and_keeps_the_beats() -> None:
    from mdlt.generate import WideningConfig, widen_slow_moves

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
    for config, angles in ((WideningConfig(0.8), 10 * poses), (WideningConfig(0.0), poses), (WideningConfig(0.8), poses[:1])):
        assert widen_slow_moves(angles, spread, config, 60.0) is angles
    with pytest.raises(ValueError, match="widening"):
        WideningConfig(floor=-0.1)
    with pytest.raises(ValueError, match="widening"):
        WideningConfig(max_gain=0.5)


def test_widening_adds_no_frame_beyond_the_arms_limits_and_keeps_angles_on_the_circle() -> None:
    from mdlt.generate import WideningConfig, frames_beyond, widen_slow_moves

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
    from mdlt.generate import dance_spread

    poses, _, _ = _slow_and_beats()
    turned = np.angle(np.exp(1j * (poses + np.pi - 0.3)))  # every joint crosses ±π
    np.testing.assert_allclose(dance_spread([turned[:600], turned[600:]]), poses.std(axis=0), rtol=1e-6)
