"""Audio features: the 438-d recipe of SPEC §3, the features table, and the per-column normaliser.

Each piece is loaded mono at sr = fps × hop (60 × 512 = 30 720 Hz for AIST++ and synthetic, 30 × 512
for PhantomDance) and described with librosa's centred frames, hop 512, frame i at time i/fps:

    mfcc_00..19      MFCC of the dB mel spectrogram (n_fft 2048, power_to_db(ref=max))
    dmfcc_00..19     delta(mfcc, width=3)
    chroma_00..11    chroma_cqt of the harmonic part of hpss(y), 7 octaves
    onset            onset_strength of the percussive part (mean over mel bands)
    beat             one-hot of beat_track(onset_envelope=onset)
    tempo_000..383   tempogram(onset_envelope=onset, win_length=384)

`extract_features` gives bit for bit what the straightforward one-call-per-feature recipe gives
(`bench/features.py` measures both), sharing work only where no bit changes: one STFT serves the mel
spectrogram and the harmonic/percussive split, the two HPSS median filters run through scipy's fast
1-D rank filter (rows laid end to end) instead of its generic n-D one, and both soft masks come from
one pass.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import pandas as pd

from mdlt.config import read_section
from mdlt.data.schema import FEATURE_COLUMNS, SCHEMA_VERSION, feature_columns, write_table
from mdlt.fileio import atomic_path, check_outputs
from mdlt.workers import parallel_map, resolve_jobs

__all__ = [
    "FEATURE_COLUMNS", "BadAudioError", "FeatureConfig", "Normaliser", "SkippedAudioWarning", "check_finite",
    "extract_features", "features_from_signal", "features_table", "load_audio", "write_features",
]
_AGGREGATES: dict[str, Callable[..., np.ndarray]] = {"mean": np.mean, "median": np.median}
_CQT_FMIN = 32.70319566257483  # C1, librosa's default lowest CQT bin
# Bounds that keep a mistyped frame rate from asking for unbounded memory (a frame per fps-th of a
# second, each resampled at fps × hop): far beyond any motion capture rate and any audio rate.
MAX_FPS = 1000
MAX_SAMPLE_RATE = 384_000


class BadAudioError(ValueError):
    """An audio file that cannot give trustworthy features: unreadable, truncated, silent, short, NaN."""


class SkippedAudioWarning(UserWarning):
    """A piece left out of a features table because `features.skip_bad` is on."""


@dataclass(frozen=True)
class FeatureConfig:
    """The feature recipe (`params.yaml: features`); the defaults are those of params.yaml.

    `fps` is one number here; params.yaml gives it per data set (see `from_params`).
    """

    fps: float = 60.0  # feature frames per second; the audio is resampled to fps × hop Hz
    hop: int = 512  # samples between frames at that rate
    n_fft: int = 2048  # STFT window of the mel spectrograms and the harmonic/percussive split
    n_mels: int = 128  # mel bands of the MFCC and onset spectrograms
    n_mfcc: int = 20  # MFCC coefficients (and as many deltas)
    delta_width: int = 3  # frames in the delta filter (odd, >= 3)
    hpss_kernel: int = 31  # median filter length of the harmonic/percussive split, frames and bins
    chroma_octaves: int = 7  # octaves of the constant-Q transform above C1
    onset_aggregate: str = "mean"  # how onset strength combines the mel bands: mean or median
    tempogram_win: int = 384  # tempogram window in frames (= number of tempo columns)
    resample: str = "soxr_hq"  # librosa resampler used to reach fps × hop Hz
    min_seconds: float = 1.0  # shorter audio is rejected
    silence_dbfs: float = -60.0  # audio whose peak stays below this level (dB full scale) is rejected
    skip_bad: bool = False  # leave bad pieces out with a warning (listed in the report) instead of failing

    def __post_init__(self) -> None:
        def need(ok: bool, key: str, what: str) -> None:
            if not ok:
                raise ValueError(f"params.yaml: features.{key} must be {what}, got {getattr(self, key)!r}")

        need(math.isfinite(self.fps) and 0 < self.fps <= MAX_FPS, "fps", f"a positive number of at most {MAX_FPS}")
        need(self.hop > 0, "hop", "positive")
        need(self.fps * self.hop <= MAX_SAMPLE_RATE, "hop", f"such that fps × hop, the rate the audio is resampled "
             f"to, is at most {MAX_SAMPLE_RATE} Hz")
        need(abs(self.fps * self.hop - round(self.fps * self.hop)) < 1e-9, "fps",
             "such that fps × hop is a whole sample rate")
        need(self.n_fft > 0, "n_fft", "positive")
        need(1 <= self.n_mfcc <= self.n_mels, "n_mfcc", f"between 1 and n_mels = {self.n_mels}")
        need(self.delta_width >= 3 and self.delta_width % 2 == 1, "delta_width", "odd and at least 3")
        need(self.hpss_kernel >= 1, "hpss_kernel", "at least 1")
        need(self.chroma_octaves >= 1, "chroma_octaves", "at least 1")
        # The CQT halves the rate once per octave below the top, so the hop must survive the halvings.
        halvings = 2 ** (self.chroma_octaves - 1)
        need(self.hop % halvings == 0, "hop", f"a multiple of 2^(chroma_octaves-1) = {halvings}")
        need(_CQT_FMIN * 2**self.chroma_octaves < self.sample_rate / 2, "chroma_octaves",
             f"small enough that C1 + that many octaves stays below {self.sample_rate / 2:.0f} Hz (fps × hop / 2)")
        need(self.onset_aggregate in _AGGREGATES, "onset_aggregate", f"one of {', '.join(_AGGREGATES)}")
        need(self.tempogram_win >= 1, "tempogram_win", "at least 1")
        need(self.min_seconds > 0, "min_seconds", "positive")
        need(self.silence_dbfs < 0, "silence_dbfs", "negative (dB below full scale)")

    @property
    def sample_rate(self) -> int:
        """The rate the audio is resampled to: fps × hop."""
        return round(self.fps * self.hop)

    @property
    def columns(self) -> tuple[str, ...]:
        """The feature column names of this recipe, in order (438 with the defaults)."""
        return feature_columns(self.n_mfcc, self.tempogram_win)

    @classmethod
    def from_params(cls, section: dict[str, Any], dataset: str | None = None) -> "FeatureConfig":
        """The config of `params.yaml: features`.

        `features.fps` may be one number or a mapping data set → fps; a mapping needs `dataset`.
        The key `jobs` belongs to the stage, not the recipe, and is ignored here.
        """
        values = {key: value for key, value in section.items() if key != "jobs"}
        fps = values.get("fps", cls.fps)
        if isinstance(fps, dict):
            if dataset is None:
                raise ValueError("params.yaml: features.fps is given per data set, so the data set must be named")
            if dataset not in fps:
                raise ValueError(f"params.yaml: features.fps has no entry for data set {dataset!r} (has {sorted(fps)})")
            values["fps"] = fps[dataset]
        return read_section(cls, values, "features", ignore=("jobs",))


# ----------------------------------------------------------------------------------------------
# Reading audio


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


def load_audio(path: str | Path, config: FeatureConfig = FeatureConfig()) -> np.ndarray:
    """The audio file as mono float32 samples at `config.sample_rate`, checked for trouble.

    Reads anything libsndfile reads (wav, flac, ogg, mp3, ...), any rate and channel count; channels
    are averaged as `librosa.load(mono=True)` does. FileNotFoundError for a missing file,
    BadAudioError (a ValueError) naming the file for one that is empty, truncated, not audio,
    contains NaN or infinite samples, is shorter than `min_seconds` or is silent.
    """
    import librosa
    import soundfile as sf

    path = Path(path)
    check_audio_file(path)
    try:
        data, file_rate = sf.read(path, dtype="float32", always_2d=True)
    except (sf.SoundFileError, RuntimeError) as err:
        reason = getattr(err, "error_string", None) or str(err)
        raise BadAudioError(f"{path}: not a readable audio file ({reason})") from err
    if data.shape[0] == 0:
        raise BadAudioError(f"{path}: contains no audio samples")
    finite = np.isfinite(data)
    if not finite.all():
        first = int(np.argmin(finite.all(axis=1)))
        raise BadAudioError(
            f"{path}: {int((~finite).sum())} NaN or infinite samples (the first at {first / file_rate:.3f} s)"
        )
    y = librosa.to_mono(data.T)
    seconds = len(y) / file_rate
    if seconds < config.min_seconds:
        raise BadAudioError(f"{path}: {seconds:.3f} s long, shorter than features.min_seconds = {config.min_seconds} s")
    check_not_silent(path, float(np.abs(y).max()), config)
    if file_rate != config.sample_rate:
        y = librosa.resample(y, orig_sr=file_rate, target_sr=config.sample_rate, res_type=config.resample)
    return y


# ----------------------------------------------------------------------------------------------
# The recipe


def _median_rows(a: np.ndarray, size: int) -> np.ndarray:
    """scipy's median filter along the last axis: the values of `median_filter(a, size=(1, size),
    mode="reflect")` (librosa's HPSS call), several times faster.

    scipy takes its fast 1-D rank filter only for 1-D input, so the rows, each padded by its own
    reflection (scipy's "reflect" is numpy's "symmetric"), are filtered as one long 1-D array; no
    window reaches past its row's padding, so every median sees the same values as before.
    """
    from scipy.ndimage import median_filter

    pad = size // 2
    padded = np.pad(a, ((0, 0), (pad, pad)), mode="symmetric")
    filtered = median_filter(padded.ravel(), size=size, mode="reflect").reshape(padded.shape)
    return np.ascontiguousarray(filtered[:, pad : pad + a.shape[1]])


def _soft_masks(harmonic: np.ndarray, percussive: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The harmonic and percussive soft masks of librosa's HPSS (power 2, margin 1), in one pass.

    Same operations as `librosa.util.softmask(h, p, power=2, split_zeros=True)` and its mirror,
    hence the same bits: bins where both filters are ~0 get 0.5 in each mask.
    """
    scale = np.maximum(harmonic, percussive)
    silent = scale < np.finfo(scale.dtype).tiny
    scale[silent] = 1
    h = (harmonic / scale) ** 2.0
    p = (percussive / scale) ** 2.0
    total = h + p
    loud = ~silent
    mask_h = np.divide(h, total, out=np.full_like(h, 0.5), where=loud)
    mask_p = np.divide(p, total, out=np.full_like(p, 0.5), where=loud)
    return mask_h, mask_p


def features_from_signal(y: np.ndarray, config: FeatureConfig = FeatureConfig()) -> np.ndarray:
    """The (T, 438) float32 features of mono samples `y` at `config.sample_rate`; T = 1 + len(y) // hop."""
    import librosa

    sr, hop, n_fft = config.sample_rate, config.hop, config.n_fft
    stft = librosa.stft(y, n_fft=n_fft, hop_length=hop)
    magnitude, phase = librosa.magphase(stft)

    # MFCC from the dB mel spectrogram of that STFT (melspectrogram(y=y) would compute it again).
    mel = librosa.feature.melspectrogram(S=magnitude**2.0, sr=sr, n_fft=n_fft, n_mels=config.n_mels)
    mfcc = librosa.feature.mfcc(S=librosa.power_to_db(mel, ref=np.max), n_mfcc=config.n_mfcc)
    dmfcc = librosa.feature.delta(mfcc, width=config.delta_width)

    # librosa.effects.hpss(y) on the same STFT: median along time (harmonic) and frequency (percussive).
    along_time = _median_rows(magnitude, config.hpss_kernel)
    along_freq = _median_rows(np.ascontiguousarray(magnitude.T), config.hpss_kernel).T
    mask_h, mask_p = _soft_masks(along_time, along_freq)
    y_harm, y_perc = (
        librosa.istft((magnitude * mask) * phase, n_fft=n_fft, hop_length=hop, length=len(y), dtype=y.dtype)
        for mask in (mask_h, mask_p)
    )

    chroma = librosa.feature.chroma_cqt(y=y_harm, sr=sr, hop_length=hop, n_octaves=config.chroma_octaves)
    onset = librosa.onset.onset_strength(
        y=y_perc, sr=sr, hop_length=hop, n_fft=n_fft, n_mels=config.n_mels,
        aggregate=_AGGREGATES[config.onset_aggregate],
    )
    _, beat_frames = librosa.beat.beat_track(onset_envelope=onset, sr=sr, hop_length=hop)
    beat = np.zeros_like(onset)
    beat[beat_frames] = 1.0
    tempogram = librosa.feature.tempogram(
        onset_envelope=onset, sr=sr, hop_length=hop, win_length=config.tempogram_win
    )
    return np.vstack([mfcc, dmfcc, chroma, onset, beat, tempogram]).T.astype(np.float32)


def extract_features(audio_path: str | Path, config: FeatureConfig = FeatureConfig()) -> np.ndarray:
    """The raw (unnormalised) (T, 438) float32 features of an audio file; frame i is at time i/fps.

    Errors as `load_audio`, plus BadAudioError if the recipe produced a non-finite value.
    """
    return check_finite(features_from_signal(load_audio(audio_path, config), config), str(audio_path))


def check_finite(features: np.ndarray, what: str) -> np.ndarray:
    """`features` if every value is finite; BadAudioError naming `what` (a file, frames) otherwise."""
    if not np.isfinite(features).all():
        raise BadAudioError(f"{what}: the features came out with NaN or infinite values")
    return features


# ----------------------------------------------------------------------------------------------
# Tables of many pieces


def _compile_in_parent(config: FeatureConfig) -> None:
    """Run the recipe once on four seconds of noise before starting workers.

    librosa's numba functions are compiled on first use and cached on disk. Workers that compile
    them at the same moment can write a corrupt cache that later crashes every process that loads
    it (seen as a segfault in the beat tracker on a fresh environment). Compiled here, in the
    parent, the forked workers inherit the compiled code and never write the cache.
    """
    noise = np.random.default_rng(0).uniform(-0.5, 0.5, 4 * config.sample_rate).astype(np.float32)
    with warnings.catch_warnings():  # whatever librosa says about noise is not the user's concern
        warnings.simplefilter("ignore")
        features_from_signal(noise, config)


def _extract_all(
    tracks: Sequence[tuple[str, str | Path]], config: FeatureConfig, jobs: int | None, progress: bool
) -> tuple[dict[str, np.ndarray], list[dict[str, str]]]:
    """Features of every piece, in parallel processes; skipped pieces with their errors."""
    from tqdm import tqdm

    results: dict[str, np.ndarray] = {}
    skipped: list[dict[str, str]] = []

    def collect(name: str, path: Path, features: np.ndarray | None, error: Exception | None) -> None:
        if error is None:
            results[name] = features
            return
        if not config.skip_bad:
            raise error
        warnings.warn(f"features: skipped piece {name}: {error}", SkippedAudioWarning, stacklevel=3)
        skipped.append({"track": name, "audio_path": str(path), "error": str(error)})

    workers = min(resolve_jobs(jobs, "features.jobs"), len(tracks))
    if workers > 1:
        _compile_in_parent(config)
    with tqdm(total=len(tracks), desc="features", unit="piece", disable=not progress) as bar:
        for i, (features, error) in parallel_map(_features_or_error, [(path, config) for _, path in tracks], workers):
            name, path = tracks[i]
            collect(name, Path(path), features, error)
            bar.update()
    return results, skipped


def _features_or_error(path: str | Path, config: FeatureConfig) -> tuple[np.ndarray | None, Exception | None]:
    """A worker's result: the features, or the bad-audio error that `collect` may skip."""
    try:
        return extract_features(path, config), None
    except (BadAudioError, FileNotFoundError) as err:
        return None, err


def features_table(
    tracks: Sequence[tuple[str, str | Path]],
    config: FeatureConfig = FeatureConfig(),
    jobs: int | None = None,
    progress: bool = True,
) -> pd.DataFrame:
    """One row per frame of every piece: `track`, `frame`, `t` (s), then the raw feature columns.

    `tracks` are (track name, audio path) pairs; rows follow their order. Pieces run in `jobs`
    processes (None or 0: all cores). With `config.skip_bad`, bad pieces are left out with a
    SkippedAudioWarning and listed in `table.attrs["skipped"]` (track, audio_path, error);
    without it the first bad piece raises. ValueError if no piece is left.
    """
    names = [name for name, _ in tracks]
    if not names:
        raise ValueError("features: no pieces given")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f"features: track names must be unique, repeated: {repeated}")
    results, skipped = _extract_all(tracks, config, jobs, progress)
    skipped.sort(key=lambda entry: names.index(entry["track"]))  # input order, not completion order
    kept = [n for n in names if n in results]
    if not kept:
        raise ValueError(f"features: none of the {len(names)} pieces could be read: {skipped}")
    lengths = [len(results[n]) for n in kept]
    frame = np.concatenate([np.arange(n, dtype=np.int64) for n in lengths])
    index = pd.DataFrame({"track": np.repeat(kept, lengths), "frame": frame, "t": frame / config.fps})
    values = pd.DataFrame(np.concatenate([results[n] for n in kept]), columns=list(config.columns))
    table = pd.concat([index, values], axis=1)
    table.attrs["skipped"] = skipped
    return table


def write_features(
    tracks: Sequence[tuple[str, str | Path]],
    config: FeatureConfig,
    out: str | Path,
    report: str | Path | None = None,
    jobs: int | None = None,
    progress: bool = True,
) -> pd.DataFrame:
    """`features_table` written to `out` (parquet, schema `features` of mdlt.data.schema) and, if
    given, a JSON report to `report`: the skipped pieces with their errors and the frames of every
    kept piece. Both are written atomically; nothing is written if the table cannot be built.
    """
    check_outputs({f"the audio of {name}": path for name, path in tracks}, {"the features table": out,
                                                                           "the report": report})
    table = features_table(tracks, config, jobs, progress)
    write_table(table, out, "features")
    if report is not None:
        frames = table.groupby("track", sort=False).size()
        summary = {
            "schema_version": SCHEMA_VERSION,
            "fps": config.fps,
            "pieces": len(frames),
            "frames": int(frames.sum()),
            "skipped": table.attrs["skipped"],
            "frames_per_piece": {str(k): int(v) for k, v in frames.items()},
        }
        with atomic_path(report) as tmp:
            tmp.write_text(json.dumps(summary, indent=1) + "\n")
    return table


# ----------------------------------------------------------------------------------------------
# Normalisation


@dataclass(frozen=True, eq=False)
class Normaliser:
    """Per-column min–max scaling to [0.1, 0.9], fitted on the training pieces only.

    `transform` maps each column's fitted minimum to `target[0]` and maximum to `target[1]`
    linearly. It does NOT clip: new music (or a validation piece) may leave the fitted range, and
    its values then fall outside the target range in proportion. A column that was constant in the
    fitted frames (within float32 rounding, see `constant`) carries no information; it maps to the
    middle of the target range (0.5) whatever its value, with no division by zero.
    """

    low: np.ndarray  # (C,) float64 per-column minimum of the fitted frames
    high: np.ndarray  # (C,) float64 per-column maximum
    target: tuple[float, float] = (0.1, 0.9)

    def __post_init__(self) -> None:
        low, high = np.asarray(self.low, np.float64), np.asarray(self.high, np.float64)
        if low.ndim != 1 or low.shape != high.shape or not low.size:
            raise ValueError(f"Normaliser: low and high must be equal-length vectors, got {low.shape} and {high.shape}")
        if not (np.isfinite(low).all() and np.isfinite(high).all() and (high >= low).all()):
            raise ValueError("Normaliser: low and high must be finite with high >= low")
        t_low, t_high = self.target
        if not t_low < t_high:
            raise ValueError(f"Normaliser: target must be (low, high) with low < high, got {self.target}")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        object.__setattr__(self, "target", (float(t_low), float(t_high)))

    @property
    def constant(self) -> np.ndarray:
        """Columns whose fitted values differ by no more than float32 rounding (4 ulp) at their
        magnitude, taken as at least 1, the scale of the features (the tempogram's lag 0 is 1).

        So a column of rounding noise around 0 counts as constant too, e.g. the tempogram's last lag,
        exactly 0 but for FFT rounding (~1e-16): stretched to [0.1, 0.9] it would be pure noise.
        """
        magnitude = np.maximum(1.0, np.maximum(np.abs(self.low), np.abs(self.high)))
        return self.high - self.low <= 4 * np.finfo(np.float32).eps * magnitude

    @classmethod
    def fit(cls, frames: np.ndarray, target: tuple[float, float] = (0.1, 0.9)) -> "Normaliser":
        """Fit on (N, C) frames: the training pieces' rows, never validation ones."""
        frames = _check_frames(frames)
        return cls(frames.min(axis=0).astype(np.float64), frames.max(axis=0).astype(np.float64), target)

    @classmethod
    def fit_tracks(
        cls, table: pd.DataFrame, tracks: Sequence[str], columns: Sequence[str] = FEATURE_COLUMNS,
        target: tuple[float, float] = (0.1, 0.9),
    ) -> "Normaliser":
        """Fit on the rows of `tracks` only (e.g. a fold's training pieces) of a features table."""
        if not tracks:
            raise ValueError("Normaliser: no tracks to fit on")
        missing = sorted(set(tracks) - set(table["track"].unique()))
        if missing:
            raise ValueError(f"Normaliser: tracks {missing} are not in the table")
        rows = table["track"].isin(list(tracks)).to_numpy()
        return cls.fit(table.loc[rows, list(columns)].to_numpy(), target)

    def transform(self, frames: np.ndarray) -> np.ndarray:
        """(N, C) frames scaled column by column, float32 (computed in float64, in blocks)."""
        frames = _check_frames(frames, len(self.low))
        t_low, t_high = self.target
        constant = self.constant
        span = np.where(constant, 1.0, self.high - self.low)
        width = np.where(constant, 0.0, t_high - t_low)
        offset = np.where(constant, (t_low + t_high) / 2, t_low)
        out = np.empty(frames.shape, np.float32)
        for start in range(0, len(frames), 8192):  # bounds the float64 temporaries
            block = frames[start : start + 8192].astype(np.float64)
            out[start : start + 8192] = (block - self.low) / span * width + offset
        return out

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (floats round-trip exactly)."""
        return {"kind": "mdlt.Normaliser", "version": 1, "target": list(self.target),
                "low": self.low.tolist(), "high": self.high.tolist()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Normaliser":
        if not isinstance(data, dict) or data.get("kind") != "mdlt.Normaliser":
            raise ValueError("not a saved mdlt.Normaliser (missing kind: mdlt.Normaliser)")
        missing = [k for k in ("target", "low", "high") if k not in data]
        if missing:
            raise ValueError(f"saved Normaliser lacks {missing}")
        return cls(np.asarray(data["low"], np.float64), np.asarray(data["high"], np.float64), tuple(data["target"]))

    def save(self, path: str | Path) -> Path:
        """Write as JSON, atomically."""
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(self.to_dict()) + "\n")
        return Path(path)

    @classmethod
    def load(cls, path: str | Path) -> "Normaliser":
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such normaliser file")
        try:
            return cls.from_dict(json.loads(path.read_text()))
        except (ValueError, TypeError, RecursionError) as err:  # json.JSONDecodeError is a ValueError
            raise ValueError(f"{path}: {err}") from err


def _check_frames(frames: np.ndarray, n_columns: int | None = None) -> np.ndarray:
    frames = np.asarray(frames)
    if frames.ndim != 2 or not len(frames):
        raise ValueError(f"Normaliser: expected (frames, columns) with at least one frame, got shape {frames.shape}")
    if n_columns is not None and frames.shape[1] != n_columns:
        raise ValueError(f"Normaliser: fitted on {n_columns} columns, got {frames.shape[1]}")
    if not np.isfinite(frames).all():
        raise ValueError("Normaliser: frames contain NaN or infinite values")
    return frames
