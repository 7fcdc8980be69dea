"""Bench: feature extraction against the straightforward one-call-per-feature recipe.

Generates a few minutes of music with the synthetic generator (one piece per genre), writes it as
WAV, and extracts the 438 features of each piece twice on one core: with the straightforward recipe
below (librosa.load, then one librosa call per feature, `librosa.effects.hpss` included) and with
`mdlt.audio.extract_features`. Prints seconds per minute of audio for both, the speed ratio, the
share of the straightforward time spent in HPSS, the largest absolute difference between the two
results, and the throughput of `features_table` over all cores.

    .venv/bin/python bench/features.py [--minutes-per-piece 1.0] [--genres BR HO JS]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import librosa
import numpy as np
import soundfile as sf

from mdlt.audio import FeatureConfig, extract_features, features_table
from mdlt.data.synthetic_music import MusicPlan, genre_style, render_music
from mdlt.workers import resolve_jobs

FILE_RATE = 22050  # the synthetic data set's WAV rate: both recipes resample it


def straightforward(path: Path, config: FeatureConfig, timings: dict[str, float]) -> np.ndarray:
    """SPEC §3 written the obvious way: every feature from its own librosa call."""
    sr, hop, n_fft = config.sample_rate, config.hop, config.n_fft
    y, _ = librosa.load(path, sr=sr, mono=True, res_type=config.resample)
    mel = librosa.feature.melspectrogram(y=y, sr=sr, n_fft=n_fft, hop_length=hop, n_mels=config.n_mels)
    mfcc = librosa.feature.mfcc(S=librosa.power_to_db(mel, ref=np.max), n_mfcc=config.n_mfcc)
    dmfcc = librosa.feature.delta(mfcc, width=config.delta_width)
    start = time.perf_counter()
    y_harm, y_perc = librosa.effects.hpss(y, kernel_size=config.hpss_kernel, n_fft=n_fft, hop_length=hop)
    timings["hpss"] = timings.get("hpss", 0.0) + time.perf_counter() - start
    chroma = librosa.feature.chroma_cqt(y=y_harm, sr=sr, hop_length=hop, n_octaves=config.chroma_octaves)
    onset = librosa.onset.onset_strength(
        y=y_perc, sr=sr, hop_length=hop, n_fft=n_fft, n_mels=config.n_mels, aggregate=np.mean
    )
    _, beats = librosa.beat.beat_track(onset_envelope=onset, sr=sr, hop_length=hop)
    beat = np.zeros_like(onset)
    beat[beats] = 1.0
    tempogram = librosa.feature.tempogram(onset_envelope=onset, sr=sr, hop_length=hop, win_length=config.tempogram_win)
    return np.vstack([mfcc, dmfcc, chroma, onset, beat, tempogram]).T.astype(np.float32)


def write_pieces(folder: Path, genres: list[str], seconds: float) -> list[Path]:
    paths = []
    for i, genre in enumerate(genres):
        plan = MusicPlan(f"m{genre}{i}", 80.0 + 10 * i, seconds, 0.1, i, (0.35, 1.0, 0.7, 1.0) * 8)
        audio = render_music(plan, genre_style(genre), FILE_RATE, np.random.default_rng(i))
        path = folder / f"{plan.music_id}.wav"
        sf.write(path, audio, FILE_RATE, subtype="PCM_16")
        paths.append(path)
    return paths


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes-per-piece", type=float, default=1.0)
    parser.add_argument("--genres", nargs="+", default=["BR", "HO", "JS"])
    args = parser.parse_args()
    config = FeatureConfig()
    with tempfile.TemporaryDirectory() as tmp:
        paths = write_pieces(Path(tmp), args.genres, 60.0 * args.minutes_per_piece)
        minutes = sum(sf.info(p).duration for p in paths) / 60.0
        warm = Path(tmp) / "warm.wav"  # compiles librosa's numba code before anything is timed
        sf.write(warm, sf.read(paths[0], frames=5 * FILE_RATE)[0], FILE_RATE)
        straightforward(warm, config, {})
        extract_features(warm, config)

        timings: dict[str, float] = {}
        start = time.perf_counter()
        reference = [straightforward(p, config, timings) for p in paths]
        t_plain = time.perf_counter() - start
        start = time.perf_counter()
        ours = [extract_features(p, config) for p in paths]
        t_ours = time.perf_counter() - start
        jobs = resolve_jobs(None)
        start = time.perf_counter()
        features_table([(p.stem, p) for p in paths], config, jobs=jobs, progress=False)
        t_table = time.perf_counter() - start

    diff = max(float(np.abs(a - b).max()) for a, b in zip(reference, ours))
    shapes_equal = all(a.shape == b.shape for a, b in zip(reference, ours))
    print(f"audio: {len(paths)} pieces, {minutes:.2f} min at {FILE_RATE} Hz -> {config.sample_rate} Hz, one core")
    print(
        f"straightforward recipe : {t_plain / minutes:6.2f} s per minute of audio "
        f"({100 * timings['hpss'] / t_plain:.0f} % in librosa.effects.hpss)"
    )
    print(f"mdlt.audio             : {t_ours / minutes:6.2f} s per minute of audio")
    print(f"speed ratio            : {t_plain / t_ours:6.2f} x")
    print(f"max abs difference     : {diff:.3g} (same shapes: {shapes_equal}; tolerance 1e-4)")
    print(
        f"features_table, {jobs} processes: {t_table / minutes:6.2f} s per minute of audio "
        f"(wall, including process start-up; {os.cpu_count()} cores)"
    )


if __name__ == "__main__":
    main()
