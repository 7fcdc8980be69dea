"""The train stage: window sampler, loss, checkpoints, resume, normaliser provenance, bad input."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from mdlt.audio import FeatureConfig, Normaliser
from mdlt.checkpoint import load_checkpoint
from mdlt.cli import main
from mdlt.data.schema import ANGLE_COLUMNS, FEATURE_COLUMNS, write_table
from mdlt.deploy import dance_spread
from mdlt.folds import FoldsConfig, read_folds, write_folds
from mdlt.models import MambaConfig, TransformerConfig, build_model, resolve_device
from mdlt.project import ProjectConfig
from mdlt.train import (
    TrackSet,
    TrainConfig,
    VariantWeights,
    draw_window_ends,
    drop_tempogram,
    gather_windows,
    precision,
    rollout_inputs,
    sample_windows,
    start_at_pose,
    train_fold,
    window_loss,
)

K = 8
# Tiny models with the paper's audio gains (1, 1): these tests are on the training loop, not on the gains.
SMALL = {
    "transformer": TransformerConfig(
        d_model=16,
        encoder_layers=1,
        decoder_layers=1,
        heads=2,
        feedforward=32,
        dropout=0.1,
        context=K,
        max_positions=256,
        frame_gain=1.0,
        tempogram_gain=1.0,
    ),
    "mamba": MambaConfig(d_model=16, layers=1, dropout=0.1, context=16, frame_gain=1.0, tempogram_gain=1.0),
}
FAST = TrainConfig(steps=30, eval_every=15, batch_size=8, lr=1e-3, threads=1, log_every=5)
TRACKS = [f"m{genre}{i}" for genre in ("BR", "HO") for i in range(3)]


def _pairs_table(seed: int = 0) -> pd.DataFrame:
    """Six short pieces whose arm angles follow a beat-like oscillation that the features carry."""
    rng = np.random.default_rng(seed)
    parts = []
    for k, track in enumerate(TRACKS):
        n = 90 + 15 * k
        t = np.arange(n) / 60.0
        phase = 2 * np.pi * (1.5 + 0.2 * k) * t
        features = rng.uniform(0, 1, (n, len(FEATURE_COLUMNS))) * (1 + k)  # a different range per track
        features[:, 0], features[:, 1] = np.sin(phase), np.cos(phase)
        angles = np.stack([0.5 * np.sin(phase), 0.3 * np.cos(phase), -0.8 + 0.2 * np.sin(phase), -1.2 + 0 * t], 1)
        angles[:, 0] += 2 * np.pi * (k == 1)  # an unwrapped angle: targets are wrapped to [-π, π)
        part = pd.DataFrame(features.astype(np.float32), columns=list(FEATURE_COLUMNS))
        part[list(ANGLE_COLUMNS)] = angles.astype(np.float32)
        part.insert(0, "t", t)
        part.insert(0, "frame", np.arange(n, dtype=np.int64))
        part.insert(0, "genre", track[1:3])
        part.insert(0, "track", track)
        parts.append(part)
    return pd.concat(parts, ignore_index=True)


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, pd.DataFrame]:
    root = tmp_path_factory.mktemp("train_data")
    table = _pairs_table()
    write_table(table, root / "pairs.parquet", "pairs")
    # Piece 2 of each genre held aside for selection; fold k tests piece k (0, 1) of each genre.
    write_folds(TRACKS, "aistpp-all", root / "folds.json", FoldsConfig(select_pieces=[2]))
    return root / "pairs.parquet", root / "folds.json", table


def _train(data, out: Path, variant: str = "transformer", config: TrainConfig = FAST, fold: int = 0) -> dict:
    pairs, folds, _ = data
    return train_fold(pairs, folds, fold, variant, out, SMALL[variant], FeatureConfig(), config, progress=False)


def _track_set(table: pd.DataFrame) -> TrackSet:
    return TrackSet.from_table(table, TRACKS[:3], Normaliser.fit_tracks(table, TRACKS), FEATURE_COLUMNS)


def test_windows_end_at_the_drawn_frame_with_shifted_poses_and_a_zero_start_pose(data) -> None:
    tracks = _track_set(data[2])
    piece, end = torch.tensor([0, 0, 1, 2, 2]), torch.tensor([0, 3, K - 1, K, 119])
    windows = gather_windows(tracks, piece, end, K)
    assert windows.audio.shape == (5, K, 438) and windows.prev.shape == windows.target.shape == (5, K, 4)
    np.testing.assert_array_equal(windows.start.numpy(), [0, 0, 0, 1, 112])
    np.testing.assert_array_equal(windows.valid.sum(1).numpy(), [1, 4, K, K, K])
    assert not windows.valid[0, 1:].any() and windows.valid[1, :4].all()  # right padding
    assert torch.all(windows.audio[~windows.valid] == 0) and torch.all(windows.target[~windows.valid] == 0)
    for row in range(5):
        audio, poses = tracks.piece(int(piece[row]))
        lo, n = int(windows.start[row]), int(windows.valid[row].sum())
        np.testing.assert_array_equal(windows.target[row, :n].numpy(), poses[lo : lo + n])
        np.testing.assert_array_equal(windows.audio[row, :n].numpy(), audio[lo : lo + n])
        expected_prev = np.concatenate([np.zeros((1, 4), np.float32), poses[:-1]])[lo : lo + n]  # shift by one
        np.testing.assert_array_equal(windows.prev[row, :n].numpy(), expected_prev)
    assert torch.all(windows.prev[0, 0] == 0) and torch.all(windows.prev[2, 0] == 0)  # frame 0: zero pose
    assert torch.any(windows.prev[3, 0] != 0)  # mid-piece: the true pose
    assert np.abs(tracks.poses.numpy()).max() < np.pi  # wrapped targets


def test_vectorised_sampler_equals_a_per_sample_loop_on_the_same_draws(data) -> None:
    tracks = _track_set(data[2])
    generator = torch.Generator().manual_seed(5)
    piece, end = draw_window_ends(tracks.lengths, 64, generator)
    assert torch.all(end >= 0) and torch.all(end < tracks.lengths[piece])
    fast = gather_windows(tracks, piece, end, K)
    for b in range(64):  # the straightforward construction, window by window
        audio, poses = tracks.piece(int(piece[b]))
        prev = np.concatenate([np.zeros((1, 4), np.float32), poses[:-1]])
        t = int(end[b])
        lo = max(0, t - K + 1)
        want = np.zeros((K, 4), np.float32)
        want[: t + 1 - lo] = prev[lo : t + 1]
        np.testing.assert_array_equal(fast.prev[b].numpy(), want)
        want_audio = np.zeros((K, 438), np.float32)
        want_audio[: t + 1 - lo] = audio[lo : t + 1]
        np.testing.assert_array_equal(fast.audio[b].numpy(), want_audio)
        assert fast.start[b] == lo and fast.valid[b].sum() == t + 1 - lo
    # Same seed, same batch; end frames reach both ends of the pieces over many draws.
    again = sample_windows(tracks, 64, K, torch.Generator().manual_seed(5))
    assert torch.equal(again.audio, fast.audio)
    _, many = draw_window_ends(tracks.lengths[:1], 20000, torch.Generator().manual_seed(1))
    assert many.min() == 0 and many.max() == tracks.lengths[0] - 1


def test_tempogram_dropout_replaces_the_tempogram_of_a_share_of_the_windows_only(data) -> None:
    tracks = _track_set(data[2])
    tempogram = torch.tensor([c.startswith("tempo_") for c in FEATURE_COLUMNS])
    assert int(tempogram.sum()) == 384
    batch = sample_windows(tracks, 400, K, torch.Generator().manual_seed(0))
    before = batch.audio.clone()
    drop_tempogram(batch, tempogram, 0.3, torch.Generator().manual_seed(1))
    changed = (batch.audio != before).any(dim=2)  # (B, K)
    dropped = changed.any(dim=1)
    assert 0.25 < float(dropped.float().mean()) < 0.35
    assert torch.equal(batch.audio[:, :, ~tempogram], before[:, :, ~tempogram])  # other features kept
    assert torch.all(batch.audio[dropped][..., tempogram][batch.valid[dropped]] == 0.5)
    assert torch.equal(batch.audio[~dropped], before[~dropped])
    assert not (changed & ~batch.valid).any()  # padding stays zero


def test_loss_counts_real_frames_only_and_pulls_saturated_outputs_back() -> None:
    target = torch.zeros(1, 3, 4)
    predicted = torch.tensor([[[0.1] * 4, [3.0] * 4, [5.0] * 4]])  # frame 2 is padding
    valid = torch.tensor([[True, True, False]])
    assert window_loss(predicted, target, valid).item() == pytest.approx((0.01 + 9.0) / 2, rel=1e-6)
    # An output near +π for a target near -π must move down through 0 (tanh·π cannot pass ±π).
    near_pi = torch.full((1, 1, 4), 3.1, requires_grad=True)
    window_loss(near_pi, torch.full((1, 1, 4), -3.1), torch.ones(1, 1, dtype=torch.bool)).backward()
    assert torch.all(near_pi.grad > 0)


def test_velocity_loss_scores_frame_to_frame_changes_of_real_frames_across_pi() -> None:
    # True q1 crosses +π (3.1 -> -3.13 wraps to a change of +0.053); the other joints stay at 0.
    target = torch.zeros(1, 4, 4)
    target[0, :, 0] = torch.tensor([3.0, 3.1, -3.13, 0.0])
    valid = torch.tensor([[True, True, True, False]])  # frame 3 is padding
    change = 2 * math.pi - 6.23
    predicted = torch.zeros(1, 4, 4)
    predicted[0, :3, 0] = torch.tensor([2.9, 3.0, 3.0 + change])  # offset by -0.1, then the true changes
    plain = window_loss(predicted, target, valid).item()
    assert window_loss(predicted, target, valid, velocity_weight=100.0).item() == pytest.approx(plain, abs=1e-6)
    predicted[0, 2, 0] = 3.0  # frame 2 still: misses a change
    predicted[0, 3, 1] = 9.0  # padding: never counted
    expected = window_loss(predicted, target, valid).item() + 100.0 * change**2 / (2 * 4)
    assert window_loss(predicted, target, valid, velocity_weight=100.0).item() == pytest.approx(expected, rel=1e-5)


def test_swing_loss_scores_each_windows_spread_not_its_place_across_pi() -> None:
    # Window 0: true q1 goes 3.0, 3.1, -3.13, across +π (3.153 unwrapped); frame 3 is padding.
    # Window 1: true q2 swings by ±0.1 (std 0.1).
    target = torch.zeros(2, 4, 4)
    target[0, :, 0] = torch.tensor([3.0, 3.1, -3.13, 0.0])
    target[1, :, 1] = torch.tensor([0.1, -0.1, 0.1, -0.1])
    valid = torch.tensor([[True, True, True, False], [True, True, True, True]])
    predicted = target.clone()
    predicted[0, :3, 0] = torch.tensor([3.0, 3.1, 3.1 + 2 * math.pi - 6.23]) - 0.5  # the true swing, lower
    predicted[0, 3, 0] = 7.0  # padding: never counted
    predicted[1, :, 1] = 0.0  # no swing at all

    def swing(p: torch.Tensor) -> float:
        return window_loss(p, target, valid, swing_weight=30.0).item() - window_loss(p, target, valid).item()

    # Only window 1's q2 misses its spread, by 0.1: one of 2 windows x 4 joints.
    assert swing(predicted) == pytest.approx(30.0 * 0.1**2 / 8, rel=1e-2)  # 1e-4 rad: the sqrt guard
    predicted[1, :, 1] = 3 * target[1, :, 1]  # three times the swing
    assert swing(predicted) == pytest.approx(30.0 * 0.2**2 / 8, rel=1e-3)
    predicted[1, :, 1] = -target[1, :, 1] + 0.4  # mirrored and moved
    assert swing(predicted) == pytest.approx(0.0, abs=1e-6)


PAGE_FAULTS = """
import ctypes, resource, sys, torch
from mdlt.train import keep_freed_memory
libc = ctypes.CDLL("libc.so.6")
libc.mallopt(-3, 128 << 10)  # glibc's initial mmap and trim thresholds, held fixed (they adapt on their own)
libc.mallopt(-1, 128 << 10)
keep_freed_memory()
for i in range(20):
    if i == 5:
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    hidden = torch.ones(16, 20, 2048)  # 2.5 MiB, an MDLT-T feed-forward activation of batch 16
    out = hidden * 2
    del hidden, out
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's allocator")
def test_keep_freed_memory_stops_page_faults_on_reallocated_activations() -> None:
    def faults(**env: str) -> int:
        run = subprocess.run(
            [sys.executable, "-c", PAGE_FAULTS], capture_output=True, text=True, check=True, env={**os.environ, **env}
        )
        return int(run.stdout)

    kept = faults()
    returned = faults(MALLOC_TRIM_THRESHOLD_="131072")  # a user's own setting: keep_freed_memory leaves it
    assert returned > 15 * 600, returned  # each allocation faults its pages in again
    assert kept < returned / 4, (kept, returned)  # at most a few one-off heap extensions


@pytest.mark.parametrize("variant", ["transformer", "mamba"])
def test_rollout_passes_feed_the_models_own_poses_as_a_free_run_would(data, variant: str) -> None:
    torch.manual_seed(0)
    model = build_model(variant, SMALL[variant]).eval()  # the free run below: generation, without dropout
    table = data[2]
    tracks = TrackSet.from_table(table, TRACKS, Normaliser.fit_tracks(table, TRACKS, FEATURE_COLUMNS), FEATURE_COLUMNS)
    k = SMALL[variant].context
    batch = sample_windows(tracks, 6, k, torch.Generator().manual_seed(3))
    # The free run from each window's first pose input, one frame at a time (both models are causal
    # in their pose input, so later inputs cannot change an earlier output).
    free = batch.prev.clone()
    with torch.no_grad():
        for j in range(k - 1):
            free[:, j + 1] = model(batch.audio, free, batch.valid, batch.start)[:, j]
    free *= batch.valid[..., None]
    model.train()  # as in a training step: the passes still run without dropout, and the mode is kept
    torch.testing.assert_close(rollout_inputs(model, batch, k), free, atol=1e-6, rtol=0)
    assert model.training
    two = rollout_inputs(model, batch, 2)  # one pass: exact at positions 0 and 1, the true poses' successors after
    torch.testing.assert_close(two[:, :2], free[:, :2], atol=1e-6, rtol=0)
    assert (two[:, 2:] - free[:, 2:]).abs().max() > 1e-3
    torch.testing.assert_close(rollout_inputs(model, batch, 1), batch.prev)
    with_dropout = rollout_inputs(model, batch, k, dropout=True)  # train.rollout_dropout: the step's dropout
    assert model.training and (with_dropout[:, 1:] - free[:, 1:]).abs().max() > 1e-3


@pytest.mark.parametrize("variant", ["transformer", "mamba"])
def test_a_fresh_model_starts_at_the_given_pose(variant: str) -> None:
    torch.manual_seed(0)
    model = build_model(variant, SMALL[variant]).eval()
    pose = np.array([0.3, -1.2, 2.0, -0.5])
    audio, prev = torch.rand(4, 8, len(FEATURE_COLUMNS)), torch.randn(4, 8, 4)
    valid, start = torch.ones(4, 8, dtype=torch.bool), torch.zeros(4, dtype=torch.long)
    before = model(audio, prev, valid, start)
    start_at_pose(model, pose)
    after = model(audio, prev, valid, start)
    target = torch.as_tensor(pose, dtype=torch.float32)
    error_before, error_after = (before - target).abs().mean(), (after - target).abs().mean()
    assert error_after < 0.15 and error_before > 8 * error_after  # measured: 1.3 -> 0.1 rad


@pytest.mark.parametrize("variant", ["transformer", "mamba"])
def test_short_training_lowers_the_loss_and_writes_checkpoints_and_curves(data, tmp_path: Path, variant: str) -> None:
    config = TrainConfig(
        steps=80,
        eval_every=40,
        batch_size=8,
        lr=3e-3,
        threads=1,
        log_every=5,
        loss_smoothing=0.5,
        rollout_passes=1,
        pose_offset=0.0,
        velocity_weight=0.0,
    )  # teacher forcing, plain L2:
    # the loss can fall near zero
    summary = _train(data, tmp_path, variant, config)
    assert summary["step"] == 80 and summary["resumed_from"] is None
    losses = pd.read_csv(tmp_path / "live" / "plots" / "metrics" / "train" / "loss.tsv", sep="\t")
    assert losses["step"].tolist() == list(range(5, 81, 5))
    assert losses["loss"].iloc[-1] < 0.3 * losses["loss"].iloc[0]
    curves = tmp_path / "live" / "plots" / "metrics"
    aje, test_aje = (pd.read_csv(curves / s / "aje.tsv", sep="\t") for s in ("select", "test"))
    assert aje["step"].tolist() == test_aje["step"].tolist() == [40, 80]
    assert (curves / "select" / "fid.tsv").is_file()
    best, last = load_checkpoint(tmp_path / "best.pt", variant), load_checkpoint(tmp_path / "last.pt", variant)
    assert last.step == 80 and best.step in (40, 80) and best.metrics["aje"] == pytest.approx(aje["aje"].min())
    assert last.optimizer is not None and set(last.rng) >= {"torch", "sampler"}
    fold = read_folds(data[1])[0]
    assert best.train_tracks == fold["train"] and best.select_tracks == fold["select"] and best.selection == "select"
    assert len(fold["train"]) == 2 and not set(fold["select"]) & {"mBR0", "mHO0"}  # test: piece 0 of each genre
    summary_file = json.loads((tmp_path / "summary.json").read_text())
    assert (
        summary_file == {k: v for k, v in summary.items() if k != "resumed_from"} and summary["best_step"] == best.step
    )
    # The paper's figure: the lowest test AJE over training, whichever step it came at.
    assert summary["paper_aje"] == pytest.approx(test_aje["aje"].min())
    assert summary["paper_step"] == int(test_aje["step"][test_aje["aje"].idxmin()])
    assert best.features["fps"] == 60.0 and best.model_config["d_model"] == 16
    assert best.build_model().context == SMALL[variant].context


@pytest.mark.parametrize("variant", ["transformer", "mamba"])
def test_bfloat16_products_keep_float32_weights_poses_and_about_the_float32_loss(
    data, tmp_path: Path, variant: str
) -> None:
    torch.manual_seed(0)
    model = build_model(variant, SMALL[variant]).train()
    table = data[2]
    tracks = TrackSet.from_table(table, TRACKS, Normaliser.fit_tracks(table, TRACKS, FEATURE_COLUMNS), FEATURE_COLUMNS)
    batch = sample_windows(tracks, 6, SMALL[variant].context, torch.Generator().manual_seed(3))
    losses = {}
    for name in ("float32", "bfloat16"):
        torch.manual_seed(1)  # the same dropout masks
        with precision(torch.device("cpu"), name):
            prev = rollout_inputs(model, batch, 3)
            predicted = model(batch.audio, prev, batch.valid, batch.start)
        assert prev.dtype == predicted.dtype == torch.float32  # the pose head runs in float32 (models/embedding.py)
        losses[name] = window_loss(predicted, batch.target, batch.valid, 100.0)
        model.zero_grad()
        losses[name].backward()
        assert all(
            p.grad.dtype == torch.float32 and torch.isfinite(p.grad).all()
            for p in model.parameters()
            if p.grad is not None
        )
    # bfloat16 keeps 8 bits of mantissa: the loss moves by a few tenths of a per cent (measured 0.2 and 0.3 %).
    assert losses["bfloat16"].item() == pytest.approx(losses["float32"].item(), rel=0.03)
    assert losses["bfloat16"].item() != losses["float32"].item()  # it did run in bfloat16
    summary = _train(data, tmp_path, variant, dataclasses.replace(FAST, precision="bfloat16"))
    assert summary["step"] == FAST.steps
    assert load_checkpoint(tmp_path / "best.pt", variant).state_dict["head.weight"].dtype == torch.float32


def test_resume_after_a_stop_equals_an_uninterrupted_run(data, tmp_path: Path) -> None:
    whole = _train(data, tmp_path / "whole")
    half = TrainConfig(**{**FAST.__dict__, "steps": FAST.steps // 2})
    assert _train(data, tmp_path / "parts", config=half)["step"] == 15
    resumed = _train(data, tmp_path / "parts")
    assert resumed["resumed_from"] == 15 and resumed["step"] == whole["step"] == 30
    assert "resumed_from" not in json.loads((tmp_path / "parts" / "summary.json").read_text())  # history, not result
    a, b = (load_checkpoint(tmp_path / name / "last.pt").state_dict for name in ("whole", "parts"))
    for key in a:
        torch.testing.assert_close(b[key], a[key], atol=1e-6, rtol=0)
    assert resumed["best_select_aje"] == pytest.approx(whole["best_select_aje"], abs=1e-6)
    assert resumed["paper_aje"] == pytest.approx(whole["paper_aje"], abs=1e-6)
    curve = pd.read_csv(tmp_path / "parts" / "live" / "plots" / "metrics" / "train" / "loss.tsv", sep="\t")
    assert curve["step"].tolist() == list(range(5, 31, 5))  # one curve, no repeated steps
    # A different training setting does not continue the old run: it starts afresh.
    changed = _train(data, tmp_path / "parts", config=TrainConfig(**{**FAST.__dict__, "lr": 5e-4}))
    assert changed["resumed_from"] is None
    assert json.loads((tmp_path / "parts" / "run.json").read_text())["train"]["lr"] == 5e-4


def test_the_same_run_writes_the_same_bytes(data, tmp_path: Path) -> None:
    # DVC hashes the model folder: a re-run of an unchanged stage must not look like a new model.
    config = TrainConfig(**{**FAST.__dict__, "steps": 4, "eval_every": 2})
    for name in ("a", "b"):
        _train(data, tmp_path / name, "mamba", config)
    # `dvc repro` after a change elsewhere in the package re-runs the stage on the finished folder: it
    # continues the run, with nothing left to train, and must leave the bytes a fresh run writes.
    assert _train(data, tmp_path / "a", "mamba", config)["resumed_from"] == 4
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert {"best.pt", "last.pt", "run.json", "summary.json"} <= {str(f) for f in files}
    assert files == sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    for file in files:  # the whole folder, which DVC hashes: dvclive's files too
        assert (tmp_path / "a" / file).read_bytes() == (tmp_path / "b" / file).read_bytes(), file


def test_each_variant_trains_with_its_own_swing_weight(data, tmp_path: Path) -> None:
    def trained(variant: str, swing: VariantWeights) -> dict[str, torch.Tensor]:
        out = tmp_path / f"{variant}-{swing.mamba}"
        _train(data, out, variant, TrainConfig(**{**FAST.__dict__, "steps": 2, "eval_every": 2, "swing_weight": swing}))
        return load_checkpoint(out / "last.pt", variant).state_dict

    for variant, moved in (("mamba", True), ("transformer", False)):  # only MDLT-M's weight changes
        a, b = trained(variant, VariantWeights(mamba=0.0)), trained(variant, VariantWeights(mamba=50.0))
        assert any(not torch.equal(a[k], b[k]) for k in a) == moved, variant


def test_checkpoint_normaliser_is_fitted_on_the_training_tracks_only(data, tmp_path: Path) -> None:
    _train(data, tmp_path, "mamba", TrainConfig(**{**FAST.__dict__, "steps": 2, "eval_every": 2}), fold=1)
    checkpoint = load_checkpoint(tmp_path / "best.pt", "mamba")
    table = data[2]
    fold = read_folds(data[1])[1]
    train_tracks = fold["train"]
    assert checkpoint.train_tracks == train_tracks and len(train_tracks) == 2  # neither select nor test tracks
    normaliser = checkpoint.build_normaliser()
    fitted = Normaliser.fit_tracks(table, train_tracks)
    np.testing.assert_array_equal(normaliser.low, fitted.low)
    np.testing.assert_array_equal(normaliser.high, fitted.high)
    everything = Normaliser.fit_tracks(table, TRACKS)  # test track mHO2 has the widest feature range
    assert np.abs(normaliser.high - everything.high).max() > 1.0
    # So is the spread `mdlt dance` widens to: the training dances' (float32 rounding apart).
    dances = [table[table["track"] == t][list(ANGLE_COLUMNS)].to_numpy() for t in train_tracks]
    np.testing.assert_allclose(checkpoint.dance_spread, dance_spread(dances), rtol=1e-5)
    assert (
        np.abs(np.asarray(checkpoint.dance_spread) - dance_spread([table[list(ANGLE_COLUMNS)].to_numpy()])).max() > 1e-3
    )


def test_device_auto_resolves_and_unavailable_cuda_is_refused(data, tmp_path: Path) -> None:
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    summary = _train(
        data, tmp_path, "mamba", TrainConfig(**{**FAST.__dict__, "steps": 1, "eval_every": 1, "device": "auto"})
    )
    assert summary["step"] == 1
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            _train(data, tmp_path / "cuda", config=TrainConfig(**{**FAST.__dict__, "device": "cuda"}))


def test_bad_inputs_give_clear_errors(data, tmp_path: Path) -> None:
    pairs, folds, table = data
    with pytest.raises(FileNotFoundError, match="no such folds file"):
        train_fold(pairs, tmp_path / "none.json", 0, "mamba", tmp_path / "m", SMALL["mamba"], FeatureConfig(), FAST)
    with pytest.raises(ValueError, match=r"fold index 2 is out of range \(the file has 2 folds"):
        _train(data, tmp_path / "m", "mamba", fold=2)
    fewer = tmp_path / "fewer.parquet"
    write_table(table[table["track"] != "mHO2"], fewer, "pairs")
    with pytest.raises(ValueError, match=r"names track\(s\) \['mHO2'\] that .*fewer.parquet does not hold"):
        train_fold(fewer, folds, 0, "mamba", tmp_path / "m", SMALL["mamba"], FeatureConfig(), FAST)
    with pytest.raises(
        ValueError,
        match=r"model.mamba: audio_dim 438 and tempogram_dim 300 do not match the "
        r"features \(438 columns, the last 384 the tempogram\)",
    ):
        train_fold(
            pairs,
            folds,
            0,
            "mamba",
            tmp_path / "m",
            dataclasses.replace(SMALL["mamba"], tempogram_dim=300),
            FeatureConfig(),
            FAST,
        )
    with pytest.raises(ValueError, match="train: unknown key.*batchsize"):
        ProjectConfig.from_params({"train": {"batchsize": 4, "folds": [0]}})
    with pytest.raises(ValueError, match="train.steps must be a positive integer"):
        TrainConfig(steps=0)
    with pytest.raises(ValueError, match="train.pose_offset must be >= 0"):
        TrainConfig(pose_offset=-0.1)
    with pytest.raises(ValueError, match="train.rollout_passes must be a positive integer"):
        TrainConfig(rollout_passes=0)
    with pytest.raises(ValueError, match=r"train.tempogram_dropout must be in \[0, 1\)"):
        TrainConfig(tempogram_dropout=1.0)
    with pytest.raises(ValueError, match="train.velocity_weight must be >= 0"):
        TrainConfig(velocity_weight=-1.0)
    with pytest.raises(ValueError, match="train.swing_weight.mamba must be >= 0, got -0.5"):
        VariantWeights(mamba=-0.5)
    with pytest.raises(ValueError, match="train.swing_weight must map transformer and mamba to weights, got 3.0"):
        TrainConfig(swing_weight=3.0)
    with pytest.raises(ValueError, match="train.precision must be one of float32, bfloat16, got 'float16'"):
        TrainConfig(precision="float16")
    assert not (tmp_path / "m").exists()  # nothing written for a refused run


def test_cli_train_runs_the_stage_call(data, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    pairs, folds, _ = data
    params = yaml_params(tmp_path)
    assert (
        main(
            [
                "train",
                "--pairs",
                str(pairs),
                "--folds",
                str(folds),
                "--fold",
                "1",
                "--variant",
                "transformer",
                "--out",
                str(tmp_path / "model"),
                "--params",
                str(params),
            ]
        )
        == 0
    )
    assert "transformer all-1: step 4" in capsys.readouterr().out
    assert load_checkpoint(tmp_path / "model" / "best.pt", "transformer").train_tracks == read_folds(folds)[1]["train"]
    assert (
        main(
            [
                "train",
                "--pairs",
                str(pairs),
                "--folds",
                str(folds),
                "--fold",
                "9",
                "--variant",
                "mamba",
                "--out",
                str(tmp_path / "model"),
                "--params",
                str(params),
            ]
        )
        == 2
    )
    assert "fold index 9 is out of range" in capsys.readouterr().err


def project_params() -> dict:
    """The repository's params.yaml."""
    import yaml

    return yaml.safe_load((Path(__file__).resolve().parents[1] / "params.yaml").read_text())


def yaml_params(tmp_path: Path) -> Path:
    """The project's params.yaml with a tiny model and a 4-step training."""
    import yaml

    params = project_params()
    params["model"]["transformer"] = {
        k: v for k, v in dataclasses.asdict(SMALL["transformer"]).items() if k not in ("audio_dim", "pose_dim")
    }
    params["train"] = {**params["train"], "steps": 4, "eval_every": 4, "batch_size": 4, "threads": 1}
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    return path


def test_test_pieces_cannot_change_which_checkpoint_is_best(data, tmp_path: Path) -> None:
    """best.pt is chosen on the selection pieces: other music for a test piece changes the paper's
    figure (lowest test AJE over training) but neither the chosen step nor its weights."""
    pairs, folds, table = data
    test_track = read_folds(folds)[0]["test"][0]
    changed = table.copy()
    rows = changed["track"] == test_track
    noise = np.random.default_rng(5).uniform(-50, 50, (int(rows.sum()), len(FEATURE_COLUMNS))).astype(np.float32)
    changed.loc[rows, list(FEATURE_COLUMNS)] = noise
    write_table(changed, tmp_path / "changed.parquet", "pairs")
    config = TrainConfig(**{**FAST.__dict__, "steps": 24, "eval_every": 6})
    runs = {}
    for name, table_path in (("same", pairs), ("changed", tmp_path / "changed.parquet")):
        runs[name] = train_fold(
            table_path,
            folds,
            0,
            "transformer",
            tmp_path / name,
            SMALL["transformer"],
            FeatureConfig(),
            config,
            progress=False,
        )
    assert abs(runs["same"]["paper_aje"] - runs["changed"]["paper_aje"]) > 1e-5  # the test piece was generated (3e-4)
    assert runs["same"]["best_step"] == runs["changed"]["best_step"]
    a, b = (load_checkpoint(tmp_path / name / "best.pt").state_dict for name in ("same", "changed"))
    for key in a:
        torch.testing.assert_close(b[key], a[key], atol=0, rtol=0)


def test_without_a_selection_set_best_is_the_last_checkpoint(tmp_path: Path) -> None:
    table = _pairs_table()
    write_table(table, tmp_path / "pairs.parquet", "pairs")

    write_folds(TRACKS, "aistpp-all", tmp_path / "folds.json", FoldsConfig(select_pieces=()))
    summary = train_fold(
        tmp_path / "pairs.parquet",
        tmp_path / "folds.json",
        0,
        "mamba",
        tmp_path / "m",
        SMALL["mamba"],
        FeatureConfig(),
        TrainConfig(**{**FAST.__dict__, "steps": 6, "eval_every": 3}),
        progress=False,
    )
    best = load_checkpoint(tmp_path / "m" / "best.pt")
    assert summary["selection"] == best.selection == "last" and best.step == 6 and best.select_tracks == []
    assert summary["best_select_aje"] is None and math.isfinite(summary["paper_aje"])


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["transformer", "mamba"])
def test_torchrun_two_processes_train_as_one_with_the_same_batch(data, tmp_path: Path, variant: str) -> None:
    """`torchrun --nproc_per_node 2 -m mdlt.cli train` (gloo, CPU): DistributedDataParallel over two
    shares of each batch takes the steps one process takes (dropout off, so that the two draw the same
    random numbers): the same losses and weights to 1e-5, and rank 0 alone writes."""
    pairs, folds, _ = data
    small = {k: v for k, v in dataclasses.asdict(SMALL[variant]).items() if k != "dropout"}
    params = {
        "dataset": "synthetic",
        "model": {variant: {**small, "dropout": 0.0}},
        "train": {
            "steps": 6,
            "eval_every": 6,
            "batch_size": 8,
            "lr": 1e-3,
            "threads": 1,
            "log_every": 1,
            "loss_smoothing": 0.0,
            "seeds": [0],
        },
    }
    (tmp_path / "params.yaml").write_text(json.dumps(params))
    args = [
        "train",
        "--pairs",
        str(pairs),
        "--folds",
        str(folds),
        "--fold",
        "0",
        "--variant",
        variant,
        "--params",
        str(tmp_path / "params.yaml"),
        "--out",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    one = subprocess.run(
        [sys.executable, "-m", "mdlt.cli", *args, str(tmp_path / "one")],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert one.returncode == 0, one.stderr[-2000:]
    two = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc_per_node",
            "2",
            "-m",
            "mdlt.cli",
            *args,
            str(tmp_path / "two"),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert two.returncode == 0, two.stderr[-2000:]
    assert two.stdout.count("best.pt") == 1  # one summary line: rank 0's

    def losses(run: str) -> np.ndarray:
        return pd.read_csv(tmp_path / run / "live" / "plots" / "metrics" / "train" / "loss.tsv", sep="\t")[
            "loss"
        ].to_numpy()

    assert len(losses("one")) == 6
    np.testing.assert_allclose(losses("two"), losses("one"), rtol=1e-5)
    # The weights give the same dance. (Not compared one by one: the attention's key bias has no gradient
    # but rounding noise, which Adam scales up to full steps in both runs alike, yet differently.)
    one_model, two_model = (load_checkpoint(tmp_path / run / "last.pt").build_model() for run in ("one", "two"))
    rng = torch.Generator().manual_seed(0)
    audio, prev = torch.rand(2, 16, 438, generator=rng), torch.rand(2, 16, 4, generator=rng)
    valid, start = torch.ones(2, 16, dtype=torch.bool), torch.zeros(2, dtype=torch.long)
    with torch.no_grad():
        torch.testing.assert_close(
            two_model(audio, prev, valid, start), one_model(audio, prev, valid, start), rtol=1e-5, atol=1e-5
        )
