"""Autoregressive generation: consistency with training-time forwards, batching, causality, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from mdlt.generate import generate
from mdlt.models import MambaConfig, MDLTMamba, MDLTTransformer, TransformerConfig

K = 8
SMALL_T = TransformerConfig(
    d_model=32, encoder_layers=2, decoder_layers=2, heads=4, feedforward=64, dropout=0.0, context=K, max_positions=64
)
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
    window_audio[: t + 1 - lo], window_prev[: t + 1 - lo] = audio[lo : t + 1], prev[lo : t + 1]
    valid = torch.arange(K) < t + 1 - lo
    return (
        torch.from_numpy(window_audio)[None],
        torch.from_numpy(window_prev)[None],
        valid[None],
        torch.tensor([lo]),
        t - lo,
    )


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
        [(0, 1.0)],
        [(0, 1.0)],
        [(4, 0.25), (0, 0.75)],
        [(4, 0.5), (0, 0.5)],
        [(4, 1.0)],
    ]  # K = 8: h = 4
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

        expected = [
            output(0, t)
            if t < h
            else (t % h + 1) / h * output(t - t % h, t) + (1 - (t % h + 1) / h) * output(t - t % h - h, t)
            for t in range(30)
        ]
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
    np.testing.assert_allclose(
        generate(model, [audio], device="cpu", teacher_poses=[free], progress=False)[0], free, atol=1e-5
    )
    assert np.abs(free[1:] - free[:-1]).max() > 1e-4  # not a constant output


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
    model = _model("transformer")  # vocabulary of 64 frames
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
        expected = [
            sum(
                weight
                * model(
                    torch.from_numpy(audio[lo : t + 1])[None],
                    torch.from_numpy(prev[lo : t + 1])[None],
                    torch.ones(1, t + 1 - lo, dtype=torch.bool),
                    torch.tensor([lo]),
                )[0, -1].numpy()
                for lo, weight in model.generation_windows(t)
            )
            for t in range(100)
        ]
    np.testing.assert_allclose(generated, np.stack(expected), atol=1e-5)


def test_offline_crossfade_encodes_each_window_once_and_steps_the_decoder_alone() -> None:
    """Offline (the piece's audio ahead), a window's frames are encoded together when it opens: the
    encoder runs once per h = K/2 frames instead of every frame, with the streaming path's result."""
    model = MDLTTransformer(SMALL_T, generation="crossfade").eval()
    audio = _features(30, 11)
    calls = {"encoder": 0, "decoder": 0}
    hooks = [
        model.encoder.layers[0].register_forward_hook(lambda *_: calls.__setitem__("encoder", calls["encoder"] + 1)),
        model.decoder.layers[0].register_forward_hook(lambda *_: calls.__setitem__("decoder", calls["decoder"] + 1)),
    ]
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
