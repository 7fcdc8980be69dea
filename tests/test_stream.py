"""--stream: frame-by-frame generation equals the offline step, same length as offline, latency reported."""

from __future__ import annotations

import numpy as np
import pytest
from test_dance import make_checkpoint, make_song

from mdlt.audio import FeatureConfig, extract_features
from mdlt.checkpoint import load_checkpoint
from mdlt.cli import main
from mdlt.deploy import DeployConfig, LiveChain
from mdlt.deploy.steps import StreamingSmoother, project_dynamics, smooth
from mdlt.generate import generate
from mdlt.robot import RobotConfig
from mdlt.robot.safety import Limits
from mdlt.stream import IncrementalGenerator, StreamConfig, StreamingFeatures, stream_dance


@pytest.fixture(scope="module")
def song(tmp_path_factory):
    return make_song(tmp_path_factory.mktemp("stream") / "song.flac", 4.0, rate=22050, channels=1, seed=1)


@pytest.mark.parametrize(
    "variant, generation", [("transformer", "sliding"), ("transformer", "crossfade"), ("mamba", None)]
)
@pytest.mark.parametrize("chunk", [1, 7, 60])
def test_incremental_generation_equals_batched_generation(variant, generation, chunk, song, tmp_path) -> None:
    """Heard in chunks of any size (7 frames: windows of 20 open across a chunk's end, and are encoded
    again when the rest arrives), frame by frame generation gives the offline frames."""
    checkpoint = load_checkpoint(make_checkpoint(tmp_path / "m.pt", variant, song))
    model = checkpoint.build_model()
    if generation:
        model.generation = generation
    features = checkpoint.build_normaliser().transform(extract_features(song, FeatureConfig()))[:60]
    offline = generate(model, [features], device="cpu", progress=False)[0]
    live = IncrementalGenerator(model, "cpu")
    poses = []
    for i in range(0, len(features), chunk):
        live.hear(features[i : i + chunk])
        poses.extend(live.step() for _ in features[i : i + chunk])
    np.testing.assert_allclose(np.stack(poses), offline, atol=1e-5)
    with pytest.raises(ValueError, match="every heard frame is generated"):
        live.step()
    if variant == "transformer" and generation == "crossfade":  # the audio kept: from the older open window on
        h, last_heard = model.config.context // 2, (len(features) - 1) // chunk * chunk
        kept_from = max(0, last_heard - last_heard % h - h)
        assert live.state["ahead_from"] == kept_from and live.state["ahead"].shape[1] == len(features) - kept_from


def test_streaming_features_match_offline_away_from_the_live_edge(song) -> None:
    config = FeatureConfig()
    offline = extract_features(song, config)
    from mdlt.audio import load_audio

    samples = load_audio(song, config)
    live = StreamingFeatures(config, context_s=8.0)
    chunks = [live.push(samples[i : i + 15360], final=i + 15360 >= len(samples)) for i in range(0, len(samples), 15360)]
    streamed = np.concatenate(chunks)
    assert streamed.shape == offline.shape
    # MFCCs need no future beyond the STFT window, only the dB reference (ref=max) is the buffer's
    # maximum so far: they agree closely with offline ones.
    mfcc_error = np.abs(streamed[:, :20] - offline[:, :20]).mean()
    assert mfcc_error < 0.1 * np.abs(offline[:, :20]).mean()
    # The warm-up before a stream (first-call costs paid before the music) leaves nothing behind.
    warmed = StreamingFeatures(config, context_s=8.0)
    warmed.warm_up()
    assert warmed.emitted == 0 and len(warmed.buffer) == 0
    again = [
        warmed.push(samples[i : i + 15360], final=i + 15360 >= len(samples)) for i in range(0, len(samples), 15360)
    ]
    np.testing.assert_array_equal(np.concatenate(again), streamed)


def test_stream_has_offline_length_and_reports_latency(song, tmp_path, capsys) -> None:
    ckpt = make_checkpoint(tmp_path / "m.pt", "mamba", song)
    out_live, out_offline = tmp_path / "live.csv", tmp_path / "offline.csv"
    assert main(["dance", str(song), "--model", str(ckpt), "--out", str(out_live), "--stream"]) == 0
    printed = capsys.readouterr().out
    assert "latency per frame: median" in printed and "worst" in printed
    assert main(["dance", str(song), "--model", str(ckpt), "--out", str(out_offline)]) == 0
    import pandas as pd

    assert len(pd.read_csv(out_live)) == len(pd.read_csv(out_offline)) == 1 + int(4.0 * 30720) // 512

    checkpoint = load_checkpoint(ckpt)
    result = stream_dance(
        song,
        checkpoint.build_model(),
        checkpoint.build_normaliser(),
        FeatureConfig(),
        StreamConfig(chunk_s=0.5, context_s=4.0),
        device="cpu",
        progress=False,
    )
    assert len(result.poses) == len(result.latency_s) == 241
    # A frame waits for the rest of its chunk: the latency is positive and, for a chunk's first
    # frame, most of a chunk long.
    assert (result.latency_s > 0).all() and result.latency_s.max() >= 0.4


@pytest.mark.parametrize("sigma", [0.0, 2.5, 6.0])
def test_the_streaming_smoother_gives_the_offline_smoothing_frame_by_frame(sigma) -> None:
    rng = np.random.default_rng(3)
    poses = np.cumsum(rng.normal(0, 0.3, (150, 4)), axis=0)  # crosses ±π: smoothed unwrapped, as offline
    smoother = StreamingSmoother(sigma)
    given, when = [], []
    for i, pose in enumerate(poses):
        out = smoother.push(pose[None])
        given.extend(out)
        when.extend([i] * len(out))
        assert len(smoother.buffer) <= 2 * smoother.reach + 1  # bounded, however long the stream
    given.extend(smoother.push(np.zeros((0, 4)), final=True))
    np.testing.assert_allclose(np.stack(given), smooth(poses, sigma), atol=1e-9)
    # Frame i is given out when frame i + reach (scipy's int(4σ + 0.5)) has come, not before.
    assert smoother.reach == int(4 * sigma + 0.5)
    assert when == [i + smoother.reach for i in range(len(when))]


def test_a_smoothed_stream_is_the_stream_smoothed_later_by_its_reach(song, tmp_path) -> None:
    checkpoint = load_checkpoint(make_checkpoint(tmp_path / "m.pt", "transformer", song))
    model, normaliser = checkpoint.build_model(), checkpoint.build_normaliser()
    config = StreamConfig(chunk_s=0.5, context_s=4.0)
    plain = stream_dance(song, model, normaliser, FeatureConfig(), config, device="cpu", progress=False)
    chain = DeployConfig(smoothing_s=0.1)  # 6 frames at 60 fps
    smoothed = stream_dance(
        song,
        model,
        normaliser,
        FeatureConfig(),
        config,
        device="cpu",
        progress=False,
        live=LiveChain(60.0, RobotConfig(), chain),
    )
    projected = project_dynamics(
        plain.poses, Limits.from_robot(RobotConfig(), 4, chain.dynamics_fraction).per_frame(60)
    )
    np.testing.assert_allclose(smoothed.poses, smooth(projected, 6.0), atol=1e-6)
    assert np.abs(np.diff(smoothed.poses, 2, axis=0)).mean() < 0.5 * np.abs(np.diff(plain.poses, 2, axis=0)).mean()
    # Each frame waits for the 24 frames its Gaussian reaches (0.4 s at 60 fps), or for the end.
    reach_s = 24 / 60
    assert np.median(smoothed.latency_s) > np.median(plain.latency_s) + 0.5 * reach_s


@pytest.mark.parametrize("kind", ["silent", "truncated", "empty"])
def test_stream_checks_the_audio_as_the_offline_path_does(kind, song, tmp_path, capsys) -> None:
    """A silent, truncated or empty file is refused by --stream with the offline path's message, and
    no trajectory is written."""
    import soundfile as sf

    bad = tmp_path / f"{kind}.wav"
    if kind == "silent":
        sf.write(bad, np.zeros(22050 * 3, np.float32), 22050)
    elif kind == "truncated":
        sf.write(bad, np.random.default_rng(0).uniform(-0.5, 0.5, 22050 * 3).astype(np.float32), 22050)
        bad.write_bytes(bad.read_bytes()[: 22050 * 2])  # the header still claims 3 s
    else:
        bad.write_bytes(b"")
    ckpt = make_checkpoint(tmp_path / "m.pt", "mamba", song)
    out = tmp_path / "live.csv"
    assert main(["dance", str(bad), "--model", str(ckpt), "--out", str(out), "--stream"]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and {"silent": "silent", "truncated": "truncated", "empty": "empty file"}[kind] in err
    assert not out.exists()
