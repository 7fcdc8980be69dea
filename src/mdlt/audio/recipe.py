"""The feature recipe of SPEC §3: 438 numbers per frame, computed in chunks of bounded memory.

Each piece is loaded mono at sr = fps × hop (60 × 512 = 30 720 Hz for AIST++ and synthetic, 30 × 512
for PhantomDance) and described with librosa's centred frames, hop 512, frame i at time i/fps:

    mfcc_00..19      MFCC of the dB mel spectrogram (n_fft 2048, power_to_db(ref=max))
    dmfcc_00..19     delta(mfcc, width=3)
    chroma_00..11    chroma_cqt of the harmonic part of hpss(y), 7 octaves
    onset            onset_strength of the percussive part (mean over mel bands)
    beat             one-hot of beat_track(onset_envelope=onset)
    tempo_000..383   tempogram(onset_envelope=onset, win_length=384)

`features_from_signal` gives what the straightforward one-call-per-feature recipe gives, to the bit on
pieces up to twice `chunk_seconds` long (`bench/features.py` measures both), sharing work only where no
bit changes: one STFT serves the mel spectrogram and the harmonic/percussive split, the two HPSS median
filters run through scipy's fast 1-D rank filter (rows laid end to end) instead of its generic n-D one,
and both soft masks come from one pass.

Longer pieces are computed in chunks of `chunk_seconds`, so that memory stays bounded (the recipe on a
whole piece holds its STFT, median-filtered copies, CQT and tempogram at once: 0.27 GB per minute).
Each chunk is computed with `margin_frames` of its neighbours on either side, more than any filter of
the recipe reaches, and only its own frames are kept. Four steps of the recipe look at the whole piece,
and get it: the dB scales of both mel spectrograms are relative to their maxima over the piece (kept
whole, 128 rows), the chroma's tuning is estimated over the piece's harmonic part (a first pass), and
the beat tracker's tempo estimate averages the tempogram of the whole onset envelope, which is small.
Chunked and whole recipe agree within 1e-6 of each block's range (tested).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mdlt.data.schema import feature_columns

__all__ = ["CHUNK_SECONDS", "FeatureConfig", "features_from_signal", "margin_frames", "with_weak_edge_beats"]

_AGGREGATES: dict[str, Callable[..., np.ndarray]] = {"mean": np.mean, "median": np.median}
_CQT_FMIN = 32.70319566257483  # C1, librosa's default lowest CQT bin
# Bounds that keep a mistyped frame rate from asking for unbounded memory (a frame per fps-th of a
# second, each resampled at fps × hop): far beyond any motion capture rate and any audio rate.
MAX_FPS = 1000
MAX_SAMPLE_RATE = 384_000
# librosa's soxr resamplers, by the name `features.resample` gives them and soxr's own.
SOXR_QUALITIES = {"soxr_vhq": "VHQ", "soxr_hq": "HQ", "soxr_mq": "MQ", "soxr_lq": "LQ", "soxr_qq": "QQ"}
CHUNK_SECONDS = 60.0  # params.yaml: features.chunk_seconds, the default of library callers
MIN_CHUNK_SECONDS = 10.0  # shorter chunks would spend more on their 2-s margins than on their own frames
_CHROMA_BINS_PER_OCTAVE = 36  # librosa.feature.chroma_cqt's default, which the recipe keeps
_TEMPO_WINDOW_SECONDS = 8.0  # librosa's tempo estimate (beat_track's): autocorrelation window, its ac_size
_PIPTRACK_HOP = 512  # librosa.estimate_tuning's piptrack frames: n_fft 2048, hop n_fft // 4


@dataclass(frozen=True)
class FeatureConfig:
    """The feature recipe (`params.yaml: features`); the defaults are those of params.yaml.

    `fps` is one number here; params.yaml gives it per data set (`mdlt.project`).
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
        need(
            self.fps * self.hop <= MAX_SAMPLE_RATE,
            "hop",
            f"such that fps × hop, the rate the audio is resampled to, is at most {MAX_SAMPLE_RATE} Hz",
        )
        need(
            abs(self.fps * self.hop - round(self.fps * self.hop)) < 1e-9,
            "fps",
            "such that fps × hop is a whole sample rate",
        )
        need(self.n_fft > 0, "n_fft", "positive")
        need(1 <= self.n_mfcc <= self.n_mels, "n_mfcc", f"between 1 and n_mels = {self.n_mels}")
        need(self.delta_width >= 3 and self.delta_width % 2 == 1, "delta_width", "odd and at least 3")
        need(self.hpss_kernel >= 1, "hpss_kernel", "at least 1")
        need(self.chroma_octaves >= 1, "chroma_octaves", "at least 1")
        # The CQT halves the rate once per octave below the top, so the hop must survive the halvings.
        halvings = 2 ** (self.chroma_octaves - 1)
        need(self.hop % halvings == 0, "hop", f"a multiple of 2^(chroma_octaves-1) = {halvings}")
        need(
            _CQT_FMIN * 2**self.chroma_octaves < self.sample_rate / 2,
            "chroma_octaves",
            f"small enough that C1 + that many octaves stays below {self.sample_rate / 2:.0f} Hz (fps × hop / 2)",
        )
        need(self.onset_aggregate in _AGGREGATES, "onset_aggregate", f"one of {', '.join(_AGGREGATES)}")
        need(self.tempogram_win >= 1, "tempogram_win", "at least 1")
        need(self.min_seconds > 0, "min_seconds", "positive")
        need(self.silence_dbfs < 0, "silence_dbfs", "negative (dB below full scale)")
        need(
            self.resample in SOXR_QUALITIES,
            "resample",
            f"one of {', '.join(SOXR_QUALITIES)} (the audio is resampled as it is read, by soxr's streaming resampler)",
        )

    @property
    def sample_rate(self) -> int:
        """The rate the audio is resampled to: fps × hop."""
        return round(self.fps * self.hop)

    @property
    def columns(self) -> tuple[str, ...]:
        """The feature column names of this recipe, in order (438 with the defaults)."""
        return feature_columns(self.n_mfcc, self.tempogram_win)


def check_chunk_seconds(chunk_seconds: float, where: str = "features.chunk_seconds") -> float:
    """`chunk_seconds` as a float; ValueError naming `where` unless it is a number of at least 10 s."""
    if (
        isinstance(chunk_seconds, bool)
        or not isinstance(chunk_seconds, (int, float))
        or not math.isfinite(chunk_seconds)
        or chunk_seconds < MIN_CHUNK_SECONDS
    ):
        raise ValueError(
            f"{where} must be a number of seconds of at least {MIN_CHUNK_SECONDS:g}, got {chunk_seconds!r}"
        )
    return float(chunk_seconds)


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


def margin_frames(config: FeatureConfig) -> int:
    """Frames of context computed on either side of a chunk: the reach of the recipe's filters.

    The longest is the constant-Q filter of the lowest chroma bin (Q·sr/f samples; Q = 1/(2^(1/36) − 1),
    f = C1 lowered by half a bin of tuning), then the HPSS median filter and the STFT window the
    harmonic signal passes through. Rounded up to whole chunk-grid steps (see `_chunk_spans`).
    """
    q = 1.0 / (2.0 ** (1.0 / _CHROMA_BINS_PER_OCTAVE) - 1.0)
    lowest = _CQT_FMIN * 2.0 ** (-0.5 / _CHROMA_BINS_PER_OCTAVE)
    reach = math.ceil(q * config.sample_rate / lowest / config.hop) + config.hpss_kernel // 2
    reach += 2 * math.ceil(config.n_fft / config.hop)
    step = _grid_step(config)
    return -(-reach // step) * step


def _grid_step(config: FeatureConfig) -> int:
    """Chunks start on frames whose sample is a multiple of 512, where librosa's tuning estimate
    (piptrack at hop 512) has a frame too; the CQT's octaves need multiples of 2^(octaves−1), which
    the hop already is (FeatureConfig checks)."""
    return _PIPTRACK_HOP // math.gcd(config.hop, _PIPTRACK_HOP)


def _chunk_spans(frames: int, config: FeatureConfig, chunk_seconds: float) -> list[tuple[int, int, int, int]]:
    """(first, stop, context_first, context_stop) frames of each chunk: it keeps frames [first, stop)
    and is computed on [context_first, context_stop). The last chunk takes the remainder, so every
    chunk holds at least `chunk_seconds` unless the piece is shorter; one chunk up to twice that."""
    step = _grid_step(config)
    length = max(step, round(chunk_seconds * config.fps / step) * step)
    margin = margin_frames(config)
    bounds = [k * length for k in range(max(1, frames // length))] + [frames]
    return [(a, b, max(0, a - margin), min(frames, b + margin)) for a, b in zip(bounds, bounds[1:])]


def _chunk_samples(n_samples: int, frames: int, hop: int, context_first: int, context_stop: int) -> slice:
    """The samples whose centred frames are [context_first, context_stop), up to the piece's end."""
    stop = n_samples if context_stop == frames else context_stop * hop
    return slice(context_first * hop, stop)


def _spectra(y: np.ndarray, config: FeatureConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Of mono samples `y`: the mel power spectrogram, the harmonic signal and the mel power
    spectrogram of the percussive signal (librosa.effects.hpss on the same STFT)."""
    import librosa

    sr, hop, n_fft = config.sample_rate, config.hop, config.n_fft
    magnitude, phase = librosa.magphase(librosa.stft(y, n_fft=n_fft, hop_length=hop))
    mel = librosa.feature.melspectrogram(S=magnitude**2.0, sr=sr, n_fft=n_fft, n_mels=config.n_mels)
    along_time = _median_rows(magnitude, config.hpss_kernel)
    along_freq = _median_rows(np.ascontiguousarray(magnitude.T), config.hpss_kernel).T
    mask_h, mask_p = _soft_masks(along_time, along_freq)
    y_harm, y_perc = (
        librosa.istft((magnitude * mask) * phase, n_fft=n_fft, hop_length=hop, length=len(y), dtype=y.dtype)
        for mask in (mask_h, mask_p)
    )
    # What onset_strength(y=y_perc) computes first, kept as power: its dB scale needs the whole piece.
    percussive_mel = librosa.feature.melspectrogram(
        y=y_perc, sr=sr, n_fft=n_fft, hop_length=hop, n_mels=config.n_mels, fmax=0.5 * sr
    )
    return mel, y_harm, percussive_mel


def _tempogram_frames(padded_onset: np.ndarray, first: int, stop: int, win: int, config: FeatureConfig) -> np.ndarray:
    """Frames [first, stop) of librosa's centred `tempogram(onset_envelope, win_length=win)`, from the
    envelope padded as it pads it (`_pad_onset`): each frame's window lies inside the padded envelope."""
    import librosa

    return librosa.feature.tempogram(
        onset_envelope=padded_onset[first : stop + win - 1],
        sr=config.sample_rate,
        hop_length=config.hop,
        win_length=win,
        center=False,
    )


def _pad_onset(onset: np.ndarray, win: int) -> np.ndarray:
    """The onset envelope padded as librosa's centred tempogram pads it (linear ramps to 0)."""
    return np.pad(onset, (win // 2, win // 2), mode="linear_ramp", end_values=(0, 0))


def _tempo(onset: np.ndarray, spans: list[tuple[int, int, int, int]], config: FeatureConfig) -> np.ndarray:
    """beat_track's tempo estimate (librosa.feature.tempo of the onset envelope), its tempogram averaged
    over the piece chunk by chunk instead of held whole."""
    import librosa

    win = int(librosa.time_to_frames(_TEMPO_WINDOW_SECONDS, sr=config.sample_rate, hop_length=config.hop))
    padded = _pad_onset(onset, win)
    total = sum(_tempogram_frames(padded, a, b, win, config).sum(axis=-1, keepdims=True) for a, b, _, _ in spans)
    return librosa.feature.tempo(tg=total / len(onset), sr=config.sample_rate, hop_length=config.hop)


def _first_pass(
    y: np.ndarray, spans: list[tuple[int, int, int, int]], config: FeatureConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Chunk by chunk: the mel and percussive mel power spectrograms, the harmonic signal, and from
    it the piece's tuning (librosa.estimate_tuning's, whose median and histogram need every chunk)."""
    import librosa

    hop, frames = config.hop, spans[-1][1]
    mel = np.empty((config.n_mels, frames), np.float32)
    percussive_mel = np.empty_like(mel)
    harmonic = np.empty_like(y)
    pitches, magnitudes = [], []
    for a, b, a0, b0 in spans:
        samples = _chunk_samples(len(y), frames, hop, a0, b0)
        chunk_mel, chunk_harmonic, chunk_percussive = _spectra(y[samples], config)
        mel[:, a:b] = chunk_mel[:, a - a0 : b - a0]
        percussive_mel[:, a:b] = chunk_percussive[:, a - a0 : b - a0]
        own = slice(a * hop, len(y) if b == frames else b * hop)
        harmonic[own] = chunk_harmonic[own.start - samples.start : own.stop - samples.start]
        # estimate_tuning's pitches, on its own frames (hop 512) whose centres are this chunk's samples
        pitch, magnitude = librosa.piptrack(y=chunk_harmonic, sr=config.sample_rate)
        offset = samples.start // _PIPTRACK_HOP
        keep = slice(
            -(-own.start // _PIPTRACK_HOP) - offset, None if b == frames else -(-own.stop // _PIPTRACK_HOP) - offset
        )
        found = pitch[:, keep] > 0
        pitches.append(pitch[:, keep][found])
        magnitudes.append(magnitude[:, keep][found])
    pitch, magnitude = np.concatenate(pitches), np.concatenate(magnitudes)
    threshold = np.median(magnitude) if len(magnitude) else 0.0
    tuning = librosa.pitch_tuning(pitch[magnitude >= threshold], bins_per_octave=_CHROMA_BINS_PER_OCTAVE)
    return mel, percussive_mel, harmonic, tuning


def _chroma(
    harmonic: np.ndarray, spans: list[tuple[int, int, int, int]], tuning: float, config: FeatureConfig
) -> np.ndarray:
    """(12, T) chroma_cqt of the harmonic signal, chunk by chunk, with the piece's tuning."""
    import librosa

    frames = spans[-1][1]
    chroma = np.empty((12, frames), np.float32)
    for a, b, a0, b0 in spans:
        samples = harmonic[_chunk_samples(len(harmonic), frames, config.hop, a0, b0)]
        chunk = librosa.feature.chroma_cqt(
            y=samples,
            sr=config.sample_rate,
            hop_length=config.hop,
            n_octaves=config.chroma_octaves,
            tuning=tuning,
            bins_per_octave=_CHROMA_BINS_PER_OCTAVE,
        )
        chroma[:, a:b] = chunk[:, a - a0 : b - a0]
    return chroma


def features_from_signal(
    y: np.ndarray, config: FeatureConfig = FeatureConfig(), chunk_seconds: float = CHUNK_SECONDS
) -> np.ndarray:
    """The (T, 438) float32 features of mono samples `y` at `config.sample_rate`; T = 1 + len(y) // hop.

    Memory grows with the piece only through what is kept whole: besides `y`, the harmonic signal and
    two mel spectrograms while the chunks run (10 bytes per sample with `y`: 1.1 GB for an hour at
    30 720 Hz), then the result (3.4 bytes per sample); the rest is bounded by `chunk_seconds`.
    """
    import librosa

    chunk_seconds = check_chunk_seconds(chunk_seconds)
    sr, hop = config.sample_rate, config.hop
    spans = _chunk_spans(1 + len(y) // hop, config, chunk_seconds)
    mel, percussive_mel, harmonic, tuning = _first_pass(y, spans, config)
    chroma = _chroma(harmonic, spans, tuning, config)
    del harmonic
    mfcc = librosa.feature.mfcc(S=librosa.power_to_db(mel, ref=np.max), n_mfcc=config.n_mfcc)
    del mel
    onset = librosa.onset.onset_strength(
        S=librosa.power_to_db(percussive_mel),
        sr=sr,
        hop_length=hop,
        n_fft=config.n_fft,
        aggregate=_AGGREGATES[config.onset_aggregate],
    )
    del percussive_mel
    _, beat_frames = librosa.beat.beat_track(
        onset_envelope=onset, sr=sr, hop_length=hop, bpm=_tempo(onset, spans, config)
    )
    beat = np.zeros_like(onset)
    beat[beat_frames] = 1.0

    out = np.empty((len(onset), len(config.columns)), np.float32)
    tempo_at = 2 * config.n_mfcc + 14  # after mfcc, dmfcc, 12 chroma, onset and beat
    out[:, :tempo_at] = np.vstack([mfcc, librosa.feature.delta(mfcc, width=config.delta_width), chroma, onset, beat]).T
    padded = _pad_onset(onset, config.tempogram_win)
    for a, b, _, _ in spans:
        out[a:b, tempo_at:] = _tempogram_frames(padded, a, b, config.tempogram_win, config).T
    return out


def with_weak_edge_beats(onset: np.ndarray, beats: np.ndarray, config: FeatureConfig) -> np.ndarray:
    """The `beats` (frames of the features' `beat` column) with the weak beats the tracker trims before
    the first of them and after the last: those of `beat_track(trim=False)` on the same onset envelope
    (the features' `onset`), more than half a beat outside them and within 50 ms of an onset.

    SPEC's `beat` keeps librosa's default, which drops the leading and trailing beats whose onsets are
    weak against the whole piece's: a quiet intro or ending has none, though its music has a pulse. The
    beats between stay exactly the column's. The untrimmed tracker also carries its grid on into
    silence, where no onset is near: those are not beats. Without any column beat there is nothing to
    extend.
    """
    import librosa
    from scipy.ndimage import maximum_filter1d

    beats = np.unique(np.asarray(beats, dtype=np.int64))
    onset = np.asarray(onset, dtype=np.float64).ravel()
    if len(beats) == 0 or not onset.any():
        return beats
    _, untrimmed = librosa.beat.beat_track(
        onset_envelope=onset, sr=config.sample_rate, hop_length=config.hop, trim=False
    )
    half = np.median(np.diff(beats)) / 2 if len(beats) > 1 else 0.0
    heard = maximum_filter1d(onset, 2 * round(0.05 * config.fps) + 1)[untrimmed] > 0
    edges = untrimmed[heard & ((untrimmed < beats[0] - half) | (untrimmed > beats[-1] + half))]
    return np.union1d(beats, edges.astype(np.int64))
