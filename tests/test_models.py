"""MDLT-T and MDLT-M: parameter counts, learning, causality/masking, the Mamba scan and recurrent step."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

import mdlt.models.scan as scan
from mdlt.cli import main
from mdlt.models import (
    MambaConfig,
    MDLTMamba,
    MDLTTransformer,
    TransformerConfig,
    build_model,
    count_parameters,
    read_model_config,
)
from mdlt.models.attention import Attention
from mdlt.models.dropout import Dropout
from mdlt.models.scan import _LinearRecurrence, chunked_scan, reference_scan, selective_scan
from mdlt.models.transformer import window_positions

ROOT = Path(__file__).resolve().parents[1]
SMALL_T = TransformerConfig(
    d_model=32, encoder_layers=2, decoder_layers=2, heads=4, feedforward=64, dropout=0.0, context=20, max_positions=64
)
SMALL_M = MambaConfig(d_model=32, layers=2, dropout=0.0, context=60)


def _piece(frames: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Smooth synthetic audio (1, T, 438) in [0.1, 0.9], poses (1, T, 4) a function of it, shifted poses."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None] / 60.0
    audio = 0.5 + 0.4 * np.sin(2 * np.pi * rng.uniform(0.2, 2.0, 438) * t + rng.uniform(0, 2 * np.pi, 438))
    poses = 1.2 * np.tanh(audio[:, :4] * 3 - 1.5) + 0.3 * np.sin(2 * np.pi * 0.7 * t)
    prev = np.concatenate([np.zeros((1, 4)), poses[:-1]])
    as_tensor = lambda a: torch.tensor(a, dtype=torch.float32)[None]  # noqa: E731
    return as_tensor(audio), as_tensor(poses), as_tensor(prev)


def _expected_transformer(c: TransformerConfig) -> int:
    d, f = c.d_model, c.feedforward
    attention = 4 * d * d + 4 * d  # q, k, v, out projections with biases
    feedforward = d * f + f + f * d + d
    encoder_layer = attention + feedforward + 2 * 2 * d  # two LayerNorms
    decoder_layer = 2 * attention + feedforward + 3 * 2 * d
    return (
        (c.audio_dim + 1) * d
        + (c.pose_dim + 1) * d
        + c.max_positions * d
        + c.encoder_layers * encoder_layer
        + c.decoder_layers * decoder_layer
        + 2 * 2 * d
        + (d + 1) * c.pose_dim
    )  # final norms, head


def _expected_mamba(c: MambaConfig) -> int:
    d, di, n, r = c.d_model, c.expand * c.d_model, c.d_state, math.ceil(c.d_model / 16)
    mixer = (d * 2 * di) + (di * c.d_conv + di) + di * (r + 2 * n) + (r * di + di) + di * n + di + di * d
    return (c.audio_dim + 1) * d + (c.pose_dim + 1) * d + c.layers * (mixer + d) + d + (d + 1) * c.pose_dim


def test_paper_parameter_counts_printed_by_model_info(capsys: pytest.CaptureFixture) -> None:
    paper_t, paper_m = TransformerConfig(), MambaConfig()
    assert (paper_t.d_model, paper_t.encoder_layers, paper_t.heads, paper_t.feedforward, paper_t.context) == (
        128,
        6,
        8,
        2048,
        20,
    )
    assert (paper_m.d_model, paper_m.layers, paper_m.d_state, paper_m.d_conv, paper_m.expand) == (128, 6, 16, 4, 2)
    expected = {"transformer": _expected_transformer(paper_t), "mamba": _expected_mamba(paper_m)}
    assert expected == {"transformer": 7_571_972 + 128 * 8001, "mamba": 757_124}
    assert main(["model-info", "--params", str(ROOT / "params.yaml")]) == 0
    printed = {
        line.split(":")[0]: int(line.split()[1].replace(",", "")) for line in capsys.readouterr().out.splitlines()
    }
    assert printed == expected
    small = {"transformer": _expected_transformer(SMALL_T), "mamba": _expected_mamba(SMALL_M)}
    assert {v: count_parameters(build_model(v, c)) for v, c in (("transformer", SMALL_T), ("mamba", SMALL_M))} == small


def test_read_model_config_names_unknown_keys() -> None:
    assert read_model_config("mamba", {"layers": 3}).layers == 3
    with pytest.raises(ValueError, match="model.mamba: unknown key.*n_layers"):
        read_model_config("mamba", {"n_layers": 3})
    with pytest.raises(ValueError, match="heads"):
        TransformerConfig(d_model=30, heads=8)


@pytest.mark.parametrize("variant", ["transformer", "mamba"])
def test_audio_gains_scale_each_feature_group_about_the_middle_and_keep_the_parameters(variant: str) -> None:
    small = {"transformer": SMALL_T, "mamba": SMALL_M}[variant]
    plain = build_model(variant, dataclasses.replace(small, frame_gain=1.0, tempogram_gain=1.0))
    gained = build_model(variant, dataclasses.replace(small, frame_gain=4.0, tempogram_gain=0.25))
    gained.load_state_dict(plain.state_dict())  # the same parameters: gains are not weights
    audio = torch.rand(2, 5, 438) * 0.8 + 0.1
    expected = audio.clone()
    expected[..., :54] = 0.5 + 4.0 * (audio[..., :54] - 0.5)
    expected[..., 54:] = 0.5 + 0.25 * (audio[..., 54:] - 0.5)
    torch.testing.assert_close(gained.audio_embed(audio), plain.audio_embed(expected), rtol=0, atol=1e-6)
    assert not torch.allclose(gained.audio_embed(audio), plain.audio_embed(audio), atol=1e-3)
    with pytest.raises(ValueError, match=f"model.{variant}.tempogram_gain must be a positive"):
        read_model_config(variant, {"tempogram_gain": 0})
    with pytest.raises(ValueError, match=f"model.{variant}.tempogram_dim must be in 0..438"):
        read_model_config(variant, {"tempogram_dim": 500})


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["transformer", "mamba"])
def test_each_model_overfits_one_short_piece(variant: str) -> None:
    torch.manual_seed(0)
    model = build_model(variant, SMALL_T if variant == "transformer" else SMALL_M)
    audio, poses, prev = _piece(model.context)
    valid, start = torch.ones(1, model.context, dtype=torch.bool), torch.zeros(1, dtype=torch.long)
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(150):
        loss = torch.mean((model(audio, prev, valid, start) - poses) ** 2)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
    assert min(losses[-10:]) < losses[0] / 100, (losses[0], losses[-10:])


def test_attention_equals_torchs_multihead_attention_with_the_same_weights() -> None:
    torch.manual_seed(0)
    ours = Attention(32, 4, dropout=0.0)
    with torch.no_grad():
        ours.in_proj_bias.normal_()  # zero at initialisation: make the test see the biases
        ours.out_proj.bias.normal_()
    torchs = torch.nn.MultiheadAttention(32, 4, batch_first=True)
    torchs.load_state_dict(ours.state_dict())  # the same parameter names and shapes
    query, memory = torch.randn(3, 7, 32), torch.randn(3, 9, 32)
    causal = torch.ones(7, 7, dtype=torch.bool).tril()
    with torch.no_grad():
        expected_self = torchs(query, query, query, attn_mask=~causal, need_weights=False)[0]
        expected_cross = torchs(query, memory, memory, need_weights=False)[0]
        torch.testing.assert_close(ours(query, query, causal), expected_self, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(ours(query, memory, None), expected_cross, atol=1e-5, rtol=1e-5)


def test_transformer_is_causal_in_poses_and_audio_and_ignores_padding() -> None:
    torch.manual_seed(1)
    model = MDLTTransformer(SMALL_T).eval()
    audio, _, prev = _piece(20)
    valid = torch.ones(1, 20, dtype=torch.bool)
    start = torch.tensor([5])
    with torch.no_grad():
        out = model(audio, prev, valid, start)
        changed = prev.clone()
        changed[:, 12:] += 1.0  # future previous poses
        assert torch.allclose(model(audio, changed, valid, start)[:, :12], out[:, :12], atol=1e-6)
        assert not torch.allclose(model(audio, changed, valid, start)[:, 12:], out[:, 12:], atol=1e-3)
        # ...and in the audio: generation never has the music of later frames, so training must not either.
        later_music = audio.clone()
        later_music[:, 12:] = torch.rand(1, 8, 438)
        assert torch.allclose(model(later_music, prev, valid, start)[:, :12], out[:, :12], atol=1e-6)
        assert not torch.allclose(model(later_music, prev, valid, start)[:, 12:], out[:, 12:], atol=1e-3)
        # The last 6 frames are padding: whatever they hold leaves the 14 real frames unchanged.
        valid[:, 14:] = False
        padded = model(audio, prev, valid, start)
        noisy_audio, noisy_prev = audio.clone(), prev.clone()
        noisy_audio[:, 14:] = torch.randn(1, 6, 438)
        noisy_prev[:, 14:] = torch.randn(1, 6, 4)
        assert torch.allclose(model(noisy_audio, noisy_prev, valid, start)[:, :14], padded[:, :14], atol=1e-6)
        # ...and a padded window equals the same real frames unpadded.
        assert torch.allclose(model(audio[:, :14], prev[:, :14], valid[:, :14], start), padded[:, :14], atol=1e-5)


def test_mamba_is_causal() -> None:
    torch.manual_seed(2)
    model = MDLTMamba(SMALL_M).eval()
    audio, _, prev = _piece(50)
    with torch.no_grad():
        out = model(audio, prev)
        future_audio, future_prev = audio.clone(), prev.clone()
        future_audio[:, 30:] = torch.rand(1, 20, 438)
        future_prev[:, 30:] += 1.0
        changed = model(future_audio, future_prev)
    assert torch.allclose(changed[:, :30], out[:, :30], atol=1e-6)
    assert not torch.allclose(changed[:, 30:], out[:, 30:], atol=1e-3)


def test_mamba_recurrent_step_equals_parallel_forward() -> None:
    torch.manual_seed(3)
    model = MDLTMamba(MambaConfig(d_model=32, layers=3, dropout=0.0)).eval()
    audio, prev = torch.rand(3, 70, 438), torch.randn(3, 70, 4)
    with torch.no_grad():
        parallel = model(audio, prev)
        state, stepped = model.initial_state(3), []
        for t in range(70):
            pose, state = model.step(audio[:, t], prev[:, t], state)
            stepped.append(pose)
    assert torch.allclose(torch.stack(stepped, dim=1), parallel, atol=1e-5)


@pytest.mark.parametrize("frames", [1, 7, 16, 50])
def test_chunked_scan_equals_the_sequential_recurrence(frames: int) -> None:
    gen = torch.Generator().manual_seed(frames)
    a = torch.rand(2, frames, 3, 5, generator=gen, dtype=torch.float64)
    x = torch.randn(2, frames, 3, 5, generator=gen, dtype=torch.float64)
    h0 = torch.randn(2, 3, 5, generator=gen, dtype=torch.float64)
    h, expected = h0, []
    for t in range(frames):
        h = a[:, t] * h + x[:, t]
        expected.append(h)
    assert torch.allclose(chunked_scan(a, x, h0), torch.stack(expected, dim=1), atol=1e-12)


def test_linear_recurrence_gradients() -> None:
    gen = torch.Generator().manual_seed(0)
    a = torch.rand(2, 11, 3, 2, generator=gen, dtype=torch.float64).requires_grad_()
    x = torch.randn(2, 11, 3, 2, generator=gen, dtype=torch.float64).requires_grad_()
    h0 = torch.randn(2, 3, 2, generator=gen, dtype=torch.float64).requires_grad_()
    assert torch.autograd.gradcheck(_LinearRecurrence.apply, (a, x, h0))


def _scan_inputs(batch: int, frames: int, width: int, states: int, seed: int) -> list[torch.Tensor]:
    """Float64 inputs of a selective scan in the ranges Mamba produces (dt > 0, A < 0), some extreme."""
    gen = torch.Generator().manual_seed(seed)
    dt = torch.nn.functional.softplus(torch.randn(batch, frames, width, generator=gen, dtype=torch.float64) * 2 - 3)
    A = -torch.exp(torch.randn(width, states, generator=gen, dtype=torch.float64) * 2)
    A[0, 0] = -1e4  # exp(dt A) underflows to 0
    dt[:, :, 1] = 1e-9  # decay 1: the state keeps everything
    x, b, c = (
        torch.randn(*shape, generator=gen, dtype=torch.float64)
        for shape in ((batch, frames, width), (batch, frames, states), (batch, frames, states))
    )
    return [x, dt, A, b, c]


def _assert_scan_matches_reference(exact: list[torch.Tensor], tolerance: float) -> None:
    """selective_scan in float32 against the float64 reference: output and all five gradients."""
    exact = [v.requires_grad_() for v in exact]
    fast = [v.detach().float().requires_grad_() for v in exact]
    expected = reference_scan(*exact)
    y = selective_scan(*fast)
    weights = torch.randn_like(expected)
    grads = torch.autograd.grad((expected * weights).sum(), exact)
    fast_grads = torch.autograd.grad((y * weights.float()).sum(), fast)
    for name, want, got in zip(["y", "x", "dt", "A", "b", "c"], [expected, *grads], [y, *fast_grads]):
        assert (got.double() - want).abs().max().item() <= tolerance * want.abs().max().item(), name


@pytest.mark.parametrize(("batch", "frames", "width", "states"), [(3, 37, 20, 5), (1, 1, 8, 16), (2, 300, 64, 16)])
def test_cpu_scan_kernel_matches_the_float64_reference(batch: int, frames: int, width: int, states: int) -> None:
    _assert_scan_matches_reference(_scan_inputs(batch, frames, width, states, seed=frames), 2e-5)


@pytest.mark.skipif(
    not torch.cuda.is_available() or scan.selective_scan_fn is None, reason="needs a CUDA GPU and mamba_ssm"
)
def test_mamba_ssm_kernel_matches_the_reference_scan() -> None:
    _assert_scan_matches_reference([v.cuda() for v in _scan_inputs(4, 200, 64, 16, seed=2)], 1e-4)


def test_bfloat16_scan_inputs_run_the_cpu_kernel_in_float32() -> None:
    inputs = [v.bfloat16() for v in _scan_inputs(2, 9, 6, 4, seed=1)]  # as under train.precision bfloat16
    y = selective_scan(*inputs)
    assert y.dtype == torch.float32
    torch.testing.assert_close(y, selective_scan(*(v.float() for v in inputs)), rtol=0, atol=0)


def test_float64_scan_runs_the_reference() -> None:
    inputs = _scan_inputs(2, 9, 6, 4, seed=1)
    assert torch.equal(selective_scan(*inputs), reference_scan(*inputs))


@pytest.mark.parametrize("frames", [1, 3, 130])
def test_mamba_forward_without_autograd_equals_the_autograd_path(frames: int) -> None:
    """Rollout passes (no_grad, CPU) run the fused kernels; with autograd on, torch's ops and the scan."""
    torch.manual_seed(frames)
    model = MDLTMamba(MambaConfig(d_model=32, layers=3, dropout=0.0)).eval()
    with torch.no_grad():
        for block in model.blocks:  # away from the initialisation: spread decays, signs of D, large dt
            block.mixer.A_log.add_(torch.randn_like(block.mixer.A_log))
            block.mixer.D.normal_()
            block.mixer.dt_proj.bias.add_(torch.randn_like(block.mixer.dt_proj.bias) * 3)
    audio, prev = torch.rand(2, frames, 438), torch.randn(2, frames, 4)
    with torch.enable_grad():
        expected = model(audio, prev)
    with torch.no_grad():
        fused = model(audio, prev)
        mixer, u = model.blocks[0].mixer, 3 * torch.randn(2, frames, 32)
        mixer_fused = mixer(u)
    with torch.enable_grad():
        mixer_expected = mixer(u)
    assert expected.requires_grad and not fused.requires_grad
    torch.testing.assert_close(fused, expected.detach(), rtol=0, atol=2e-6)
    scale = mixer_expected.abs().max().item()
    assert (mixer_fused - mixer_expected.detach()).abs().max().item() <= 2e-6 * scale
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):  # train.precision bfloat16
        bf16 = model(audio, prev)
    assert bf16.dtype == torch.float32 and (bf16 - expected.detach()).abs().max().item() < 0.05


def test_window_positions_are_absolute_and_stay_inside_the_vocabulary() -> None:
    valid = torch.ones(3, 5, dtype=torch.bool)
    valid[2, 3:] = False  # a window with 3 real frames
    positions = window_positions(torch.tensor([0, 7, 98]), valid, max_positions=100)
    assert positions.tolist() == [[0, 1, 2, 3, 4], [7, 8, 9, 10, 11], [97, 98, 99, 99, 99]]
    # Windows past the vocabulary slide to its end, keeping consecutive positions for the real frames.
    beyond = window_positions(torch.tensor([96, 500]), torch.ones(2, 5, dtype=torch.bool), max_positions=100)
    assert beyond.tolist() == [[95, 96, 97, 98, 99]] * 2
    model = MDLTTransformer(SMALL_T).eval()  # vocabulary 64: frame 1000 must not crash
    audio, _, prev = _piece(20)
    with torch.no_grad():
        out = model(audio, prev, torch.ones(1, 20, dtype=torch.bool), torch.tensor([1000]))
        at_end = model(audio, prev, torch.ones(1, 20, dtype=torch.bool), torch.tensor([44]))
    assert torch.equal(out, at_end)


def test_mamba_mixer_has_the_parameters_of_mamba_ssm() -> None:
    """Same names and shapes as `mamba_ssm.Mamba(d_model=128, d_state=16, d_conv=4, expand=2)`."""
    mixer = MDLTMamba(MambaConfig()).blocks[0].mixer
    assert {name: tuple(p.shape) for name, p in mixer.named_parameters()} == {
        "in_proj.weight": (512, 128),
        "conv1d.weight": (256, 1, 4),
        "conv1d.bias": (256,),
        "x_proj.weight": (8 + 2 * 16, 256),
        "dt_proj.weight": (256, 8),
        "dt_proj.bias": (256,),
        "A_log": (256, 16),
        "D": (256,),
        "out_proj.weight": (128, 256),
    }
    dt = torch.nn.functional.softplus(mixer.dt_proj.bias)  # mamba_ssm's init: dt in [1e-3, 0.1]
    assert 1e-3 - 1e-6 <= dt.min() and dt.max() <= 0.1 + 1e-6


def test_the_papers_transformer_hears_later_music_and_generates_both_ways() -> None:
    """The paper's switches (bidirectional encoder, full cross-attention) make window outputs depend on
    later audio; generation still runs both ways (crossfade without the cache: non-causal)."""
    from mdlt.generate import generate

    config = TransformerConfig(
        d_model=16,
        encoder_layers=1,
        decoder_layers=1,
        heads=2,
        feedforward=32,
        dropout=0.0,
        context=6,
        max_positions=64,
        causal_encoder=False,
        causal_cross_attention=False,
        position_init_std=1.0,
    )
    torch.manual_seed(0)
    model = MDLTTransformer(config).eval()
    audio, prev = torch.rand(1, 6, 438), torch.rand(1, 6, 4)
    valid, start = torch.ones(1, 6, dtype=torch.bool), torch.zeros(1, dtype=torch.long)
    changed = audio.clone()
    changed[:, -1] += 1.0
    before, after = model(audio, prev, valid, start), model(changed, prev, valid, start)
    assert not torch.allclose(before[:, 0], after[:, 0])  # frame 0 heard frame 5's music
    features = np.random.default_rng(0).random((30, 438)).astype(np.float32)
    for generation in ("sliding", "crossfade"):
        poses = generate(model, [features], device="cpu", progress=False, generation=generation)[0]
        assert poses.shape == (30, 4) and np.isfinite(poses).all()
    assert model.generation == "sliding"  # the call's mode is not kept
    assert abs(model.position_embed.weight.std().item() - 1.0) < 0.05


def test_dropout_drops_the_asked_share_and_keeps_the_mean() -> None:
    drop = Dropout(0.1)
    x = torch.ones(1000, 1001)  # not a multiple of a draw's 4 lanes
    torch.manual_seed(0)
    out = drop(x)
    assert abs((out == 0).double().mean().item() - 0.1) < 0.002  # 1e6 draws: std 0.0003
    lanes = (out.flatten()[: 1000 * 1000] == 0).double().view(-1, 4).mean(0)  # each 16-bit lane of a draw
    assert torch.all((lanes - 0.1).abs() < 0.003)  # 2.5e5 each: std 0.0006
    assert abs(out.mean().item() - 1.0) < 0.003
    torch.manual_seed(0)
    assert torch.equal(drop(x), out)  # torch's seed decides the mask
    assert torch.equal(drop.eval()(x), x)
    x = torch.randn(50, 40, requires_grad=True)
    out = Dropout(0.5).train()(x)
    out.sum().backward()
    assert torch.equal(x.grad, (out != 0).float() * 2.0)  # gradient through kept elements only


def test_dropout_after_relu_equals_dropout_of_relu_forward_and_backward() -> None:
    """MDLT-T's feed-forward path (one kernel each way, only its output saved) against the two layers."""
    drop = Dropout(0.1)
    x = torch.randn(320, 2048)
    x[0, :8] = torch.tensor([0.0, -0.0, 1e-40, -1e-40, 1e30, -1e30, 1.0, -1.0])  # zeros, denormals, extremes
    weights = torch.randn(320, 2048)
    grads = []
    for fused in (True, False):
        leaf = x.clone().requires_grad_()
        torch.manual_seed(5)
        hidden = leaf * 1.0  # a fresh tensor, as linear1's output
        out = drop.after_relu(hidden) if fused else drop(torch.relu(hidden))
        (out * weights).sum().backward()
        grads.append((out.detach(), leaf.grad))
    (fused_out, fused_grad), (plain_out, plain_grad) = grads
    assert torch.equal(fused_out, plain_out) and torch.equal(fused_grad, plain_grad)
    assert 0.09 < (fused_out[x > 0] == 0).float().mean().item() < 0.11  # a tenth of the positive units dropped
    with torch.no_grad():
        assert torch.equal(drop.eval().after_relu(x.clone()), torch.relu(x))


def test_models_use_the_fast_dropout_everywhere() -> None:
    for model in (MDLTTransformer(SMALL_T), MDLTMamba(MambaConfig(d_model=32, layers=2))):
        kinds = {type(m) for m in model.modules()}
        assert Dropout in kinds and torch.nn.Dropout not in kinds
