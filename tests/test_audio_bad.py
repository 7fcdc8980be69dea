"""Bad audio: every case is an error naming the file, or (skip_bad) a warning and a report entry."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from mdlt.audio import BadAudioError, FeatureConfig, SkippedAudioWarning, extract_features, write_features

RATE = 22050


def music(seconds: float = 3.0) -> np.ndarray:
    t = np.arange(int(seconds * RATE)) / RATE
    clicks = (np.sin(2 * np.pi * 2 * t) > 0.995).astype(float)  # two clicks a second
    return (0.3 * np.sin(2 * np.pi * 220 * t) + 0.5 * clicks).astype(np.float32)


def _truncated(path: Path) -> None:
    sf.write(path, music(), RATE, subtype="PCM_16")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # a download cut short: the header still claims it all


def _header_only(path: Path) -> None:
    sf.write(path, np.zeros(0, np.float32), RATE)


def _with_nan(path: Path) -> None:
    audio = music()
    audio[RATE // 2 : RATE // 2 + 10] = np.nan
    sf.write(path, audio, RATE, subtype="FLOAT")


BAD_CASES = {
    "missing": (lambda path: None, FileNotFoundError, "no such audio file"),
    "zero_bytes": (lambda path: path.write_bytes(b""), BadAudioError, "empty file (0 bytes)"),
    "header_only": (_header_only, BadAudioError, "contains no audio samples"),
    "truncated": (
        _truncated,
        BadAudioError,
        "truncated WAV: the header declares 132300 bytes of audio, the file holds 66128",
    ),
    "not_audio": (
        lambda path: path.write_text("track,bpm\nmBR0,80\n" * 50),
        BadAudioError,
        "not a readable audio file (Format not recognised",
    ),
    "silent": (
        lambda path: sf.write(path, np.zeros(3 * RATE, np.float32), RATE),
        BadAudioError,
        "silent: its peak is -inf dBFS, below features.silence_dbfs = -60.0 dBFS",
    ),
    "near_silent": (
        lambda path: sf.write(path, 10 ** (-70 / 20) * music() / np.abs(music()).max(), RATE, subtype="FLOAT"),
        BadAudioError,
        "silent: its peak is -70.0 dBFS",
    ),
    "too_short": (
        lambda path: sf.write(path, music(0.5), RATE),
        BadAudioError,
        "0.500 s long, shorter than features.min_seconds = 1.0 s",
    ),
    "nan_samples": (_with_nan, BadAudioError, "NaN or infinite samples (the first at 0.500 s)"),
}


@pytest.mark.parametrize("case", BAD_CASES)
def test_bad_audio_is_an_error_naming_the_file(tmp_path: Path, case: str) -> None:
    make, error, message = BAD_CASES[case]
    path = tmp_path / f"{case}.wav"
    make(path)
    with pytest.raises(error, match=re.escape(f"{path}: {message}")):
        extract_features(path)


def test_inf_samples_are_rejected_too(tmp_path: Path) -> None:
    audio = music()
    audio[-1] = np.inf
    path = tmp_path / "inf.wav"
    sf.write(path, audio, RATE, subtype="FLOAT")
    with pytest.raises(
        BadAudioError,
        match=re.escape(f"{path}: NaN or infinite samples (the first at {(len(audio) - 1) / RATE:.3f} s)"),
    ):
        extract_features(path)


def test_a_wav_of_unknown_length_from_a_streaming_writer_is_read(tmp_path: Path) -> None:
    """Data size 0xFFFFFFFF means "unknown" (streamed WAV), not truncated."""
    path = tmp_path / "stream.wav"
    sf.write(path, music(), RATE, subtype="PCM_16")
    data = bytearray(path.read_bytes())
    at = data.index(b"data") + 4
    data[at : at + 4] = (0xFFFFFFFF).to_bytes(4, "little")
    path.write_bytes(bytes(data))
    assert extract_features(path).shape[1] == 438


def test_without_skip_bad_one_bad_piece_stops_the_table_and_nothing_is_written(tmp_path: Path) -> None:
    good, bad = tmp_path / "good.wav", tmp_path / "bad.wav"
    sf.write(good, music(), RATE)
    bad.write_bytes(b"")
    out = tmp_path / "out.parquet"
    with pytest.raises(BadAudioError, match=re.escape(f"{bad}: empty file")):
        write_features(
            [("good", good), ("bad", bad)], FeatureConfig(), out, tmp_path / "r.json", jobs=1, progress=False
        )
    assert sorted(tmp_path.iterdir()) == sorted([good, bad])


def test_skip_bad_warns_leaves_the_pieces_out_and_reports_them(tmp_path: Path) -> None:
    good, bad, missing = tmp_path / "good.wav", tmp_path / "bad.wav", tmp_path / "missing.wav"
    sf.write(good, music(), RATE)
    sf.write(bad, np.zeros(2 * RATE, np.float32), RATE)
    out, report = tmp_path / "out.parquet", tmp_path / "out.report.json"
    config = FeatureConfig(skip_bad=True)
    with pytest.warns(SkippedAudioWarning, match="features: skipped piece") as caught:
        table = write_features(
            [("good", good), ("bad", bad), ("missing", missing)], config, out, report, jobs=2, progress=False
        )
    assert sorted(str(w.message).split(":")[1] for w in caught) == [" skipped piece bad", " skipped piece missing"]
    assert table["track"].unique().tolist() == ["good"]
    content = json.loads(report.read_text())
    assert [(s["track"], s["audio_path"]) for s in content["skipped"]] == [("bad", str(bad)), ("missing", str(missing))]
    assert "silent" in content["skipped"][0]["error"] and "no such audio file" in content["skipped"][1]["error"]
    assert content["frames_per_piece"] == {"good": len(table)}


def test_skip_bad_with_nothing_left_is_an_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.wav"
    bad.write_bytes(b"")
    with pytest.warns(SkippedAudioWarning), pytest.raises(ValueError, match="none of the 1 pieces could be read"):
        write_features([("bad", bad)], FeatureConfig(skip_bad=True), tmp_path / "o.parquet", jobs=1, progress=False)
    assert not (tmp_path / "o.parquet").exists()
