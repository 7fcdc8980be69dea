"""The 438-d audio features: recipe, frame timing, beats and tempo, invariance, table, stage and CLI."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import runpy
import sys
from pathlib import Path

import librosa
import numpy as np
import pandas as pd
import pytest
import soundfile as sf
import soxr
import yaml
from scipy.signal import butter, sosfiltfilt

from mdlt.audio import (
    FEATURE_COLUMNS,
    FeatureConfig,
    extract_features,
    features_from_signal,
    load_audio,
    with_weak_edge_beats,
)
from mdlt.data.aistpp import music_tempo
from mdlt.data.schema import read_table
from mdlt.project import ProjectConfig, load_params

ROOT = Path(__file__).resolve().parents[1]
BEAT = FEATURE_COLUMNS.index("beat")
TEMPO0 = FEATURE_COLUMNS.index("tempo_000")
# librosa marks what it will remove in 1.0 with FutureWarning: the recipe must not use any of it.
pytestmark = pytest.mark.filterwarnings("error::FutureWarning")
BLOCKS = {
    "mfcc": slice(0, 20),
    "dmfcc": slice(20, 40),
    "chroma": slice(40, 52),
    "onset": slice(52, 53),
    "tempogram": slice(54, 438),
}


def tones_and_hits(rate: int, seconds: float = 4.0) -> np.ndarray:
    """Four harmonic notes and a noise hit every half second, low-passed at 4 kHz, at `rate` Hz."""
    rng = np.random.default_rng(1)
    t = np.arange(int(seconds * rate)) / rate
    y = np.zeros_like(t)
    for f0, t0 in ((220.0, 0.0), (277.2, 1.0), (329.6, 2.0), (440.0, 3.0)):
        envelope = np.clip((t - t0) / 0.01, 0, 1) * np.exp(-np.clip(t - t0, 0, None) / 0.8)
        y += 0.2 * envelope * sum(np.sin(2 * np.pi * h * f0 * t) / h for h in range(1, 6))
    n = int(0.05 * rate)
    for hit in np.arange(0.25, seconds, 0.5):
        i = int(hit * rate)
        y[i : i + n] += 0.5 * rng.standard_normal(n) * np.exp(-np.arange(n) / (0.01 * rate))
    # Below 4 kHz, so that 16 kHz audio (8 kHz Nyquist) carries all of it, down to librosa's 80 dB floor.
    return sosfiltfilt(butter(8, 4000, fs=rate, output="sos"), y).astype(np.float32)


# ----------------------------------------------------------------------------------------------
# Columns, config, frame timing


def test_columns_are_the_438_of_the_spec_in_order() -> None:
    assert len(FEATURE_COLUMNS) == 438
    assert FEATURE_COLUMNS[:2] == ("mfcc_00", "mfcc_01") and FEATURE_COLUMNS[19] == "mfcc_19"
    assert FEATURE_COLUMNS[20] == "dmfcc_00" and FEATURE_COLUMNS[39] == "dmfcc_19"
    assert FEATURE_COLUMNS[40:52] == tuple(f"chroma_{i:02d}" for i in range(12))
    assert FEATURE_COLUMNS[52:54] == ("onset", "beat")
    assert FEATURE_COLUMNS[54] == "tempo_000" and FEATURE_COLUMNS[-1] == "tempo_383"


def test_the_features_section_gives_a_recipe_per_dataset() -> None:
    recipes = ProjectConfig.load(ROOT / "params.yaml").recipes
    assert recipes["synthetic"] == FeatureConfig() and recipes["aistpp"].sample_rate == 30720
    assert (recipes["phantomdance"].fps, recipes["phantomdance"].sample_rate) == (30.0, 15360)
    assert ProjectConfig.from_params({"features": {"fps": 25}}).recipes["phantomdance"].fps == 25.0
    with pytest.raises(ValueError, match="features.fps has no entry for data set 'aistpp'"):
        ProjectConfig.from_params({"dataset": "aistpp", "features": {"fps": {"synthetic": 60}}})
    with pytest.raises(ValueError, match=r"features: unknown key\(s\) n_mfc"):
        ProjectConfig.from_params({"features": {"n_mfc": 13}})
    with pytest.raises(ValueError, match="features.hop must be an integer"):
        ProjectConfig.from_params({"features": {"hop": 256.5}})
    with pytest.raises(ValueError, match="features.delta_width must be odd"):
        FeatureConfig(delta_width=4)
    with pytest.raises(ValueError, match="fps × hop is a whole sample rate"):
        dataclasses.replace(FeatureConfig(), fps=60.001)


@pytest.mark.parametrize("file_rate, fps", [(30720, 60), (22050, 60), (22050, 30)])
def test_frame_count_is_one_plus_samples_over_hop_at_the_target_rate(tmp_path: Path, file_rate: int, fps: int) -> None:
    n = int(2.3 * file_rate) + 77
    path = tmp_path / "piece.wav"
    sf.write(path, tones_and_hits(file_rate, 2.5)[:n], file_rate, subtype="FLOAT")
    config = FeatureConfig(fps=fps)
    features = extract_features(path, config)
    samples = int(np.ceil(n * config.sample_rate / file_rate))  # what resampling to fps × hop gives
    assert features.shape == (1 + samples // config.hop, 438)
    assert features.dtype == np.float32 and np.isfinite(features).all()


def test_the_recipe_is_bit_identical_to_the_straightforward_one(tmp_path: Path) -> None:
    """One STFT, row-wise median filters and one-pass masks change no bit (bench/features.py)."""
    spec = importlib.util.spec_from_file_location("bench_features", ROOT / "bench" / "features.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    path = bench.write_pieces(tmp_path, ["JS"], 4.0)[0]
    config = FeatureConfig()
    assert np.array_equal(extract_features(path, config), bench.straightforward(path, config, {}))


def test_a_long_piece_in_chunks_gives_the_whole_piece_recipe(tmp_path: Path) -> None:
    """Bounded memory changes nothing a model could see: a 50-s piece in five 10-s chunks (each
    computed with 2 s of context on either side; the tuning, dB scales and tempo over the whole)
    agrees with the piece computed at once within 1e-6 of every block's range, beats identical."""
    from mdlt.audio import recipe

    spec = importlib.util.spec_from_file_location("bench_features", ROOT / "bench" / "features.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    config = FeatureConfig()
    y = load_audio(bench.write_pieces(tmp_path, ["BR"], 50.0)[0], config)
    whole = features_from_signal(y, config, chunk_seconds=100.0)
    assert len(recipe._chunk_spans(len(whole), config, 100.0)) == 1
    assert len(recipe._chunk_spans(len(whole), config, 10.0)) == 5
    chunked = features_from_signal(y, config, chunk_seconds=10.0)
    assert chunked.shape == whole.shape
    for block, columns in BLOCKS.items():
        error = np.abs(chunked[:, columns] - whole[:, columns]).max()
        assert error <= 1e-6 * np.ptp(whole[:, columns]), (block, error)
    assert np.array_equal(chunked[:, BEAT], whole[:, BEAT]) and chunked[:, BEAT].sum() >= 40


# ----------------------------------------------------------------------------------------------
# Beats and tempo


@pytest.mark.filterwarnings("ignore:Trying to estimate tuning from empty frequency set")  # clicks have no pitch
def test_click_track_beats_land_on_the_clicks_and_the_tempogram_peaks_at_their_lag() -> None:
    config = FeatureConfig()
    bpm, fps = 100.0, config.fps
    clicks_s = np.arange(0.5, 11.5, 60.0 / bpm)
    y = librosa.clicks(times=clicks_s, sr=config.sample_rate, length=12 * config.sample_rate).astype(np.float32)
    features = features_from_signal(y, config)
    beats = np.flatnonzero(features[:, BEAT])
    clicks = np.round(clicks_s * fps).astype(int)
    assert set(np.unique(features[:, BEAT])) == {0.0, 1.0}
    beat_to_click = np.abs(beats[:, None] - clicks[None, :]).min(axis=1)
    click_to_beat = np.abs(clicks[:, None] - beats[None, :]).min(axis=1)
    assert np.mean(beat_to_click <= 1) >= 0.9  # every marked beat is at a click ...
    assert np.mean(click_to_beat <= 1) >= 0.9  # ... and every click is marked
    lag = 60.0 * fps / bpm  # 36 frames
    mean_tempogram = features[:, TEMPO0 + 1 :].mean(axis=0)  # lags 1..383
    assert abs(1 + np.argmax(mean_tempogram) - lag) <= 1


@pytest.mark.filterwarnings("ignore:Trying to estimate tuning from empty frequency set")  # clicks have no pitch
def test_the_easing_finds_the_weak_beats_of_a_quiet_intro_that_the_beat_column_drops() -> None:
    config = FeatureConfig()
    bpm, fps = 100.0, config.fps
    clicks_s = np.arange(0.5, 15.5, 60.0 / bpm)
    loud_from = 7.0  # the intro's clicks 30 dB down: librosa's trim drops their beats from `beat`
    y = sum(
        librosa.clicks(times=[c], sr=config.sample_rate, length=16 * config.sample_rate)
        * (1.0 if c >= loud_from else 0.03)
        for c in clicks_s
    ).astype(np.float32)
    features = features_from_signal(y, config)
    column = np.flatnonzero(features[:, BEAT])
    clicks = np.round(clicks_s * fps).astype(int)
    intro = clicks[clicks_s < loud_from - 0.3]
    assert column[0] > intro[-1]  # none of the intro's beats is in the column
    beats = with_weak_edge_beats(features[:, BEAT - 1], column, config)
    assert set(column) <= set(beats)  # the column's beats stay ...
    added = np.setdiff1d(beats, column)
    assert len(added) >= len(intro)  # ... and the intro's are found (all 11 when written) ...
    # ... each at a click (within 2 frames: the first lands 2 late), none in the silence before or after.
    assert np.abs(added[:, None] - clicks[None, :]).min(axis=1).max() <= 2
    assert np.diff(beats).min() >= 0.5 * 60.0 * fps / bpm  # no beat crowds the column's first
    # Nothing to extend without a beat in the column; a silent onset envelope has none.
    assert len(with_weak_edge_beats(features[:, BEAT - 1], np.array([], int), config)) == 0
    np.testing.assert_array_equal(with_weak_edge_beats(np.zeros(len(features)), column, config), column)


# ----------------------------------------------------------------------------------------------
# Sample rate and channels


def test_sample_rate_and_channels_do_not_change_the_features(tmp_path: Path) -> None:
    """Same music at 48 kHz mono, 48 kHz stereo, 44.1 kHz and 16 kHz.

    Tolerance: every block (MFCC, delta, chroma, onset, tempogram) within 2 % of its range on the
    48 kHz reference, the stereo file within 0.01 %; beat frames identical. (Measured: 16 kHz at most
    0.9 %, from the MFCC deltas; 44.1 kHz 0.01 %.)
    """
    reference = tones_and_hits(48000)
    side = 0.1 * np.random.default_rng(5).standard_normal(len(reference)).astype(np.float32)
    files = {"stereo": (np.column_stack([reference + side, reference - side]), 48000, 1e-4)}
    for rate in (44100, 16000):
        files[str(rate)] = (soxr.resample(reference, 48000, rate, "VHQ"), rate, 0.02)
    sf.write(tmp_path / "ref.wav", reference, 48000, subtype="FLOAT")
    expected = extract_features(tmp_path / "ref.wav")
    for name, (audio, rate, tolerance) in files.items():
        sf.write(tmp_path / f"{name}.wav", audio, rate, subtype="FLOAT")
        got = extract_features(tmp_path / f"{name}.wav")
        assert got.shape == expected.shape, name
        for block, columns in BLOCKS.items():
            span = np.ptp(expected[:, columns])
            assert np.abs(got[:, columns] - expected[:, columns]).max() <= tolerance * span, (name, block)
        assert np.array_equal(got[:, BEAT], expected[:, BEAT]), name


# ----------------------------------------------------------------------------------------------
# The stage on the synthetic set: table, parquet, report


@pytest.fixture(scope="module")
def stage_run(synthetic_root: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[pd.DataFrame, dict, Path]:
    """stages/features.py run (in this process) on the 4-piece synthetic set, 2 processes."""
    folder = tmp_path_factory.mktemp("features")
    params = load_params(ROOT / "params.yaml")
    params["dataset"] = "synthetic"
    params["features"]["jobs"] = 2
    (folder / "params.yaml").write_text(yaml.safe_dump(params))
    out, report = folder / "synthetic.parquet", folder / "synthetic.report.json"
    argv = [
        "stages/features.py",
        "--params",
        str(folder / "params.yaml"),
        "--raw",
        str(synthetic_root),
        "--out",
        str(out),
        "--report",
        str(report),
    ]
    saved, sys.argv = sys.argv, argv
    try:
        runpy.run_path(str(ROOT / "stages" / "features.py"), run_name="__main__")
    finally:
        sys.argv = saved
    return read_table(out, "features"), json.loads(report.read_text()), out  # as the sync stage reads it


def test_stage_writes_the_table_schema_and_report(
    stage_run: tuple[pd.DataFrame, dict, Path], synthetic_root: Path
) -> None:
    table, report, out = stage_run
    assert list(table.columns) == ["track", "frame", "t", *FEATURE_COLUMNS]
    assert all(table[c].dtype == np.float32 for c in FEATURE_COLUMNS)
    assert table["frame"].dtype == np.int64 and table["t"].dtype == np.float64
    assert sorted(table["track"].unique()) == ["mBR0", "mBR1", "mHO0", "mHO1"]
    for track, rows in table.groupby("track"):
        info = sf.info(synthetic_root / "audio" / f"{track}.wav")
        samples = int(np.ceil(info.frames * 30720 / info.samplerate))
        assert rows["frame"].tolist() == list(range(1 + samples // 512))
        np.testing.assert_array_equal(rows["t"].to_numpy(), rows["frame"].to_numpy() / 60.0)
    assert report["skipped"] == [] and report["frames"] == len(table)
    assert report["frames_per_piece"] == table.groupby("track").size().to_dict()
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(".")] == []  # no temp files left


def test_beat_column_implies_the_tempo_of_the_music_id(stage_run: tuple[pd.DataFrame, dict, Path]) -> None:
    table = stage_run[0]
    for track, rows in table.groupby("track"):
        beats = rows["frame"].to_numpy()[rows["beat"].to_numpy() == 1]
        assert len(beats) >= 6, track
        bpm = 60.0 * 60.0 / np.median(np.diff(beats))
        ratio = bpm / music_tempo(track)
        # half or double tempo is the same beat; 3 % covers the whole-frame beat positions
        assert min(abs(ratio / octave - 1) for octave in (0.5, 1.0, 2.0)) < 0.03, (track, bpm)


def test_cli_reads_wav_flac_ogg_and_mp3(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from mdlt.cli import main

    audio = np.round(tones_and_hits(44100, 3.0) * 32767).astype(np.int16)  # the same samples in every file
    for suffix in ("wav", "flac", "ogg", "mp3"):
        sf.write(tmp_path / f"song_{suffix}.{suffix}", audio, 44100)
    out = tmp_path / "songs.parquet"
    paths = sorted(str(p) for p in tmp_path.glob("song_*"))
    assert (
        main(
            [
                "features",
                *paths,
                "--out",
                str(out),
                "--fps",
                "30",
                "--jobs",
                "1",
                "--params",
                str(tmp_path / "none.yaml"),
            ]
        )
        == 0
    )
    assert "at 30 fps" in capsys.readouterr().out
    table = pd.read_parquet(out)
    frames = table.groupby("track").size()
    assert set(frames.index) == {"song_wav", "song_flac", "song_ogg", "song_mp3"}
    assert frames["song_wav"] == 1 + int(np.ceil(3.0 * 15360)) // 512
    assert abs(frames["song_mp3"] - frames["song_wav"]) <= 2  # mp3 adds encoder padding
    lossless = table.set_index("track").loc[["song_wav", "song_flac"], list(FEATURE_COLUMNS)].to_numpy()
    half = len(lossless) // 2
    assert np.array_equal(lossless[:half], lossless[half:])  # lossless: the same features


def test_cli_reports_a_bad_file_by_name(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from mdlt.cli import main

    bad = tmp_path / "notes.wav"
    bad.write_text("not audio\n" * 20)
    assert main(["features", str(bad), "--out", str(tmp_path / "x.parquet"), "--jobs", "1"]) == 2
    assert f"{bad}: not a readable audio file" in capsys.readouterr().err
    assert not (tmp_path / "x.parquet").exists()
