"""Music the embedded generator did not make (mdlt.data.other_music) and how far a model dances to it
(mdlt.dance_range): the clips are what they say, the figures measure what they say."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import librosa
import numpy as np
import pandas as pd
import pytest
import soundfile as sf
from test_dance import make_checkpoint, make_song

from mdlt.checkpoint import load_checkpoint, save_checkpoint
from mdlt.cli import main
from mdlt.dance import DanceConfig, dance
from mdlt.dance_range import dance_range, motion_figures, swing, training_spreads
from mdlt.data.other_music import CLIPS, OtherMusicConfig, selection_variation, write_other_music
from mdlt.data.schema import ANGLE_COLUMNS
from mdlt.deploy import DeployConfig, WideningConfig

FPS = 60.0


@pytest.fixture(scope="module")
def clips(tmp_path_factory) -> dict[str, Path]:
    return write_other_music(tmp_path_factory.mktemp("other") / "clips")


def _tempo(y: np.ndarray, sr: int) -> float:
    return float(np.atleast_1d(librosa.beat.beat_track(y=y, sr=sr)[0])[0])


def test_the_clips_are_what_they_say(clips, tmp_path) -> None:
    assert list(clips) == list(CLIPS)
    audio = {}
    for name, path in clips.items():
        info = sf.info(path)
        assert (info.samplerate, info.channels, info.subtype) == (44100, 1, "PCM_16")
        assert info.frames == int(22.0 * 44100)
        audio[name], sr = sf.read(path)
        assert np.abs(audio[name]).max() == pytest.approx(0.9, abs=1e-3)
    # The electronic track speeds up half way, from 124 to 140 bpm; the waltz is at 84.
    half = len(audio["electronic-speeding-up"]) // 2
    assert _tempo(audio["electronic-speeding-up"][:half], sr) == pytest.approx(124, rel=0.03)
    assert _tempo(audio["electronic-speeding-up"][half:], sr) == pytest.approx(140, rel=0.03)
    assert _tempo(audio["waltz-swelling"], sr) == pytest.approx(84, rel=0.03)

    def rms(y: np.ndarray, start: float, end: float) -> float:
        return float(np.sqrt(np.mean(y[int(start * sr) : int(end * sr)] ** 2)))

    assert rms(audio["waltz-swelling"], 18, 22) > 2.5 * rms(audio["waltz-swelling"], 0, 4)  # it swells
    chorus = audio["verse-and-chorus"]
    assert rms(chorus, 8, 14.5) > 2 * max(rms(chorus, 0, 7), rms(chorus, 15.5, 22))  # a loud chorus between verses
    assert np.mean(np.abs(audio["noisy-phone-mix"]) > 0.899) > 0.01  # clipped
    # The same settings give the same audio; another seed other audio.
    short = [
        write_other_music(tmp_path / f"short{k}", OtherMusicConfig(seconds=5.0, seed=seed))
        for k, seed in enumerate((100, 100, 7))
    ]
    assert sf.info(short[0]["pop-vocal"]).frames == 5 * 44100
    for name in CLIPS:
        first, again, other = (sf.read(s[name])[0] for s in short)
        np.testing.assert_array_equal(first, again)
        assert not np.array_equal(first, other)


def _octave_free(found: float, expected: float) -> bool:
    """The beat tracker's tempo is `expected` to 3 %, or its half or double (at these tempos it often halves)."""
    return min(abs(found * k / expected - 1) for k in (0.5, 1, 2)) < 0.03


def test_the_selection_songs_are_other_songs_of_the_same_kinds(clips, tmp_path) -> None:
    """Settings are chosen on the selection songs, so they must not be the scored clips: each kind twice,
    at the tempo its variation draws, and the scored clips are the same whether or not they exist."""
    config = OtherMusicConfig(selection_seed=200, selection_songs=2)
    songs = write_other_music(tmp_path / "selection", config, selection=True)
    assert list(songs) == [f"{name}-{j}" for name in CLIPS for j in range(2)]
    for j in range(2):
        waltz = np.random.default_rng(200 + len(CLIPS) * j + list(CLIPS).index("waltz-swelling"))
        y, sr = sf.read(songs[f"waltz-swelling-{j}"])
        assert _octave_free(_tempo(y, sr), 84 * selection_variation(waltz).tempo_scale)
        fast = selection_variation(np.random.default_rng(200 + len(CLIPS) * j + 1))  # electronic-speeding-up
        y = sf.read(songs[f"electronic-speeding-up-{j}"])[0]
        assert _octave_free(_tempo(y[: len(y) // 2], sr), 124 * fast.tempo_scale)
    for name in CLIPS:
        scored = sf.read(clips[name])[0]
        for j in range(2):
            assert not np.array_equal(sf.read(songs[f"{name}-{j}"])[0], scored)
    again = write_other_music(tmp_path / "scored", config)  # the scored clips do not depend on the selection
    assert list(again) == list(CLIPS)
    for name in CLIPS:
        np.testing.assert_array_equal(sf.read(again[name])[0], sf.read(clips[name])[0])


def test_bad_settings_are_refused() -> None:
    for bad, key in (
        (dict(seconds=2.0), "seconds"),
        (dict(sample_rate=1000), "sample_rate"),
        (dict(swing_seconds=0.0), "swing_seconds"),
        (dict(selection_songs=0), "selection_songs"),
        (dict(jobs=-1), "jobs"),
    ):
        with pytest.raises(ValueError, match=f"^{key} must be"):
            OtherMusicConfig(**bad)


def test_swing_keeps_the_beats_and_drops_the_slow_moves() -> None:
    t = np.arange(int(20 * FPS)) / FPS
    beats = 0.3 * np.sin(2 * np.pi * 2.0 * t)  # two swings a second
    slow = 0.8 * (t / t[-1])  # the arm's centre drifting over the piece
    arm = np.stack([beats + slow, slow], axis=1)
    swung = swing(arm, FPS, 2.0)
    inner = slice(int(2 * FPS), -int(2 * FPS))  # away from the ends, where the moving mean is one-sided
    np.testing.assert_allclose(swung[inner, 0], beats[inner], atol=0.01)  # the window is not whole periods
    np.testing.assert_allclose(swung[inner, 1], 0.0, atol=1e-9)


def test_a_training_dance_spans_the_training_range() -> None:
    rng = np.random.default_rng(0)
    arms = {f"m{k}": rng.normal(0.5 * k, 0.2 + 0.1 * k, (600, 4)) for k in range(3)}
    pairs = pd.concat(
        [pd.DataFrame({"track": k, "frame": np.arange(600), **dict(zip(ANGLE_COLUMNS, a.T))}) for k, a in arms.items()]
    )
    spreads = training_spreads(pairs, list(arms), FPS, 2.0)
    whole = motion_figures(np.concatenate(list(arms.values())), FPS, spreads, 2.0)
    np.testing.assert_allclose(whole["range"], 1.0, atol=1e-3)  # the training dances against themselves
    # A piece spans less than the set whose pieces sit apart; half the motion is half the range.
    one = motion_figures(arms["m0"], FPS, spreads, 2.0)
    half = motion_figures(0.5 * arms["m0"], FPS, spreads, 2.0)
    assert all(r < 0.5 for r in one["range"])
    np.testing.assert_allclose(half["range"], 0.5 * np.array(one["range"]), rtol=1e-9)
    np.testing.assert_allclose(half["swing"], 0.5 * np.array(one["swing"]), rtol=1e-9)
    with pytest.raises(ValueError, match="none of the checkpoint's training tracks"):
        training_spreads(pairs, ["mXX"], FPS, 2.0)


def _pairs_and_generated(tracks: list[str], test: list[str]) -> tuple[pd.DataFrame, pd.DataFrame]:
    rng = np.random.default_rng(1)
    frames = [
        pd.DataFrame({"track": t, "frame": np.arange(400), **dict(zip(ANGLE_COLUMNS, rng.normal(0, 0.3, (4, 400))))})
        for t in tracks + test
    ]
    pairs = pd.concat(frames, ignore_index=True)
    generated = pairs[pairs["track"].isin(test)].copy()
    generated[list(ANGLE_COLUMNS)] *= 0.5  # the model's test pieces: half the true motion
    return pairs, generated


@pytest.mark.slow
def test_dance_range_measures_what_mdlt_dance_does(tmp_path) -> None:
    song = make_song(tmp_path / "song.wav", 6.0)
    checkpoint = load_checkpoint(make_checkpoint(tmp_path / "m.pt", "mamba", song))
    path = save_checkpoint(dataclasses.replace(checkpoint, train_tracks=["mA", "mB"]), tmp_path / "trained.pt")
    pairs, generated = _pairs_and_generated(["mA", "mB"], ["mT"])
    clips = {"song": song, "other": make_song(tmp_path / "other.wav", 5.0, seed=3)}
    config, chain = DanceConfig(device="cpu"), DeployConfig(widening=WideningConfig(0.0))
    result = dance_range(
        path, clips, pairs, generated, config, other=OtherMusicConfig(jobs=2), progress=False, chain=chain
    )
    assert result["variant"] == "mamba"
    rows = {(r["kind"], r["music"]): r for r in result["rows"]}
    assert set(rows) == {("other music", "song"), ("other music", "other"), ("test piece", "mT"), ("true dance", "mT")}
    made = dance(song, path, config, progress=False, chain=chain)  # what `mdlt dance` prints
    np.testing.assert_allclose(
        rows["other music", "song"]["range"],
        made.range_share * np.asarray(checkpoint.dance_spread) / training_spreads(pairs, ["mA", "mB"], FPS, 2.0)[0],
        rtol=1e-6,
    )
    assert rows["other music", "song"]["filter_share"] == made.safety.frames_changed / made.safety.frames
    np.testing.assert_allclose(
        rows["test piece", "mT"]["range"], 0.5 * np.array(rows["true dance", "mT"]["range"]), rtol=1e-5
    )
    # A test piece the checkpoint trained on is no held-out comparison.
    seen = pd.concat([generated, pairs[pairs["track"] == "mA"]])
    with pytest.raises(ValueError, match=r"trained\.pt: .* trained or selected on \(mA\)"):
        dance_range(path, clips, pairs, seen, config, progress=False)


def test_the_command_writes_the_figures_and_refuses_bad_input(tmp_path, capsys) -> None:
    song = make_song(tmp_path / "song.wav", 5.0)
    checkpoint = load_checkpoint(make_checkpoint(tmp_path / "m.pt", "transformer", song))
    path = save_checkpoint(dataclasses.replace(checkpoint, train_tracks=["mA"]), tmp_path / "trained.pt")
    from mdlt.data.schema import FEATURE_COLUMNS, write_table

    pairs, generated = _pairs_and_generated(["mA"], ["mT"])
    index = pairs[["track"]].assign(genre="BR", frame=pairs["frame"], t=pairs["frame"] / FPS)
    features = pd.DataFrame(
        np.zeros((len(pairs), len(FEATURE_COLUMNS)), np.float32), columns=FEATURE_COLUMNS, index=pairs.index
    )
    angles = pairs[list(ANGLE_COLUMNS)].astype(np.float32)
    write_table(pd.concat([index, features, angles], axis=1), tmp_path / "pairs.parquet", "pairs")
    write_table(
        pd.concat(
            [index.loc[generated.index, ["track", "frame", "t"]], generated[list(ANGLE_COLUMNS)].astype(np.float32)],
            axis=1,
        ),
        tmp_path / "generated.parquet",
        "angles",
    )
    (tmp_path / "clips").mkdir()
    sf.write(tmp_path / "clips" / "short.wav", sf.read(song)[0][: 4 * 44100], 44100)
    params = tmp_path / "params.yaml"
    params.write_text("dataset: synthetic\ndance:\n  device: cpu\nother_music:\n  jobs: 1\n")
    args = [
        "dance-range",
        "--model",
        str(path),
        "--clips",
        str(tmp_path / "clips"),
        "--pairs",
        str(tmp_path / "pairs.parquet"),
        "--generated",
        str(tmp_path / "generated.parquet"),
        "--params",
        str(params),
    ]
    assert main([*args, "--out", str(tmp_path / "out.json")]) == 0
    written = json.loads((tmp_path / "out.json").read_text())
    assert [(r["kind"], r["music"]) for r in written["rows"]] == [
        ("other music", "short"),
        ("test piece", "mT"),
        ("true dance", "mT"),
    ]
    assert "short" in capsys.readouterr().out
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main([*args[:3], "--clips", str(empty), *args[5:], "--out", str(tmp_path / "x.json")]) == 2
    assert f"{empty}: no .wav clips" in capsys.readouterr().err
    assert main([*args[:3], "--clips", str(tmp_path / "none"), *args[5:], "--out", str(tmp_path / "x.json")]) == 2
    assert "no such folder of clips" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()
    clip = tmp_path / "clips" / "short.wav"
    before = clip.read_bytes()
    assert main([*args, "--out", str(clip)]) == 2  # the result would overwrite a clip
    assert "the clip short; refusing to overwrite an input" in capsys.readouterr().err
    assert clip.read_bytes() == before
