"""Reading audio files: checked for trouble, mixed to mono and resampled to fps × hop Hz as they are read.

One reader, `read_blocks`, serves the offline path (`load_audio`, the whole piece) and the live one
(`mdlt dance --stream`, block by block), with the same checks: a missing, empty, truncated or unreadable
file, NaN or infinite samples, audio shorter than `features.min_seconds` or silent. It never holds more
than one block of the file's own samples (a one-hour 44.1 kHz stereo file is 1.3 GB as float32).
Resampling is soxr's streaming resampler, which gives the same bits as `librosa.resample` of the whole.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mdlt.audio.recipe import SOXR_QUALITIES, FeatureConfig

__all__ = ["BadAudioError", "check_audio_file", "check_finite", "check_not_silent", "load_audio", "read_blocks"]


class BadAudioError(ValueError):
    """An audio file that cannot give trustworthy features: unreadable, truncated, silent, short, NaN."""


def _check_wav_complete(path: Path) -> None:
    """BadAudioError if a RIFF/WAVE file's data chunk claims more bytes than the file holds.

    libsndfile reads a truncated WAV without complaint (it returns what is there), so a download cut
    short would pass as a shorter piece; the header says how long it should be.
    """
    size = path.stat().st_size
    with path.open("rb") as f:
        header = f.read(12)
        if len(header) < 12 or header[:4] != b"RIFF" or header[8:12] != b"WAVE":
            return
        offset = 12
        while offset + 8 <= size:
            f.seek(offset)
            chunk = f.read(8)
            chunk_size = int.from_bytes(chunk[4:], "little")
            if chunk[:4] == b"data":
                available = size - offset - 8
                # 0 and 0xFFFFFFFF are what streaming writers put when the length is unknown.
                if 0 < chunk_size < 0xFFFFFFFF and chunk_size > available:
                    raise BadAudioError(
                        f"{path}: truncated WAV: the header declares {chunk_size} bytes of audio, "
                        f"the file holds {available}"
                    )
                return
            offset += 8 + chunk_size + (chunk_size & 1)


def check_audio_file(path: Path) -> None:
    """FileNotFoundError or BadAudioError naming `path` for a missing, empty or truncated audio file."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such audio file")
    if path.stat().st_size == 0:
        raise BadAudioError(f"{path}: empty file (0 bytes)")
    _check_wav_complete(path)


def check_not_silent(path: Path, peak: float, config: FeatureConfig) -> None:
    """BadAudioError naming `path` when the audio's absolute peak `peak` is below `config.silence_dbfs`."""
    peak_dbfs = 20 * np.log10(peak) if peak > 0 else -np.inf
    if peak_dbfs < config.silence_dbfs:
        raise BadAudioError(
            f"{path}: silent: its peak is {peak_dbfs:.1f} dBFS, "
            f"below features.silence_dbfs = {config.silence_dbfs} dBFS"
        )


def check_finite(features: np.ndarray, what: str) -> np.ndarray:
    """`features` if every value is finite; BadAudioError naming `what` (a file, frames) otherwise."""
    if not np.isfinite(features).all():
        raise BadAudioError(f"{what}: the features came out with NaN or infinite values")
    return features


def read_blocks(
    path: str | Path, config: FeatureConfig, block_seconds: float
) -> Iterator[tuple[np.ndarray, float, bool]]:
    """Mono float32 blocks of the file at `config.sample_rate`, `block_seconds` of the file at a time.

    Yields (samples, seconds of the file read so far, is_last). Errors name the file: a missing, empty,
    truncated or unreadable file and one shorter than `min_seconds` before the first block, NaN samples
    when their block is read, silence after the last block (a live stream only knows it at the end).
    Channels are averaged as `librosa.load(mono=True)` does.
    """
    import librosa
    import soundfile as sf
    import soxr

    path = Path(path)
    check_audio_file(path)
    try:
        source = sf.SoundFile(path)
    except (sf.SoundFileError, RuntimeError) as err:
        reason = getattr(err, "error_string", None) or str(err)
        raise BadAudioError(f"{path}: not a readable audio file ({reason})") from err
    with source:
        rate = source.samplerate
        if source.frames == 0:
            raise BadAudioError(f"{path}: contains no audio samples")
        if source.frames / rate < config.min_seconds:
            raise BadAudioError(
                f"{path}: {source.frames / rate:.3f} s long, shorter than features.min_seconds = {config.min_seconds} s"
            )
        resampler = None
        if rate != config.sample_rate:
            resampler = soxr.ResampleStream(
                rate, config.sample_rate, 1, dtype="float32", quality=SOXR_QUALITIES[config.resample]
            )
        block = max(1, int(round(block_seconds * rate)))
        read, produced, peak = 0, 0, 0.0
        while True:
            try:
                data = source.read(block, dtype="float32", always_2d=True)
            except (sf.SoundFileError, RuntimeError) as err:
                raise BadAudioError(f"{path}: unreadable after {read / rate:.3f} s ({err})") from err
            last = len(data) < block or read + len(data) >= source.frames
            finite = np.isfinite(data).all(axis=1)
            if not finite.all():
                first = read + int(np.argmin(finite))
                raise BadAudioError(f"{path}: NaN or infinite samples (the first at {first / rate:.3f} s)")
            read += len(data)
            mono = librosa.to_mono(data.T)
            peak = max(peak, float(np.abs(mono).max(initial=0.0)))
            if last:
                if read == 0:
                    raise BadAudioError(f"{path}: contains no audio samples")
                if read / rate < config.min_seconds:  # a header may claim more than the file holds
                    raise BadAudioError(
                        f"{path}: {read / rate:.3f} s long, shorter than features.min_seconds = {config.min_seconds} s"
                    )
                check_not_silent(path, peak, config)
            if resampler is not None:
                mono = resampler.resample_chunk(mono, last=last)
                if last:  # librosa.resample's length, ceil(n · target / rate): soxr may differ by a sample
                    want = -(-read * config.sample_rate // rate) - produced
                    mono = np.pad(mono, (0, max(0, want - len(mono))))[: max(0, want)]
                produced += len(mono)
            yield mono, read / rate, last
            if last:
                return


def load_audio(path: str | Path, config: FeatureConfig = FeatureConfig()) -> np.ndarray:
    """The audio file as mono float32 samples at `config.sample_rate`, checked for trouble.

    Reads anything libsndfile reads (wav, flac, ogg, mp3, ...), any rate and channel count; the same
    samples as `librosa.load(path, sr=config.sample_rate, res_type=config.resample)`. FileNotFoundError
    for a missing file, BadAudioError (a ValueError) naming the file for one that is empty, truncated,
    not audio, contains NaN or infinite samples, is shorter than `min_seconds` or is silent.
    """
    return np.concatenate([samples for samples, _, _ in read_blocks(path, config, block_seconds=10.0)])
