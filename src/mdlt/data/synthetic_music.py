"""The embedded synthetic data set's music: each genre's style, a piece's plan, and its audio.

A genre's style (drum pattern, timbre, key mode, and how its dancers move: `GenreStyle.motif`) is the
same for every seed; a piece's plan (tempo from the AIST++ id, first beat, key, section intensities)
is drawn from the piece's generator, and so is its rendering (docs/synthetic.md). A piece's
`Production` (its mix, timbre, a lead line, saturation, noise and level) is drawn from a generator of
its own, so that real songs' sounds fall inside the training range while the plan and the dance stay
what they are; `PLAIN` is one production for every piece. `mdlt.data.synthetic` makes the dance from
the same plan and writes the set.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import lfilter

from mdlt.data.aistpp import GENRES, MOTION_FPS, music_tempo

# Rhythm patterns on a 16-step bar (4 steps per beat): kick, snare, hi-hat. The kick sounds on every
# beat (accented where the pattern has it); the pattern's off-beat kicks are played by the bass, so
# the syncopation colours the rhythm without misleading a beat tracker about the tempo.
_DRUMS = {
    "BR": ("x.....x...x.....", "....x.......x...", "x.x.x.x.x.x.x.x."),
    "PO": ("x...x...x...x...", "....x.......x...", "x.x.x.x.x.x.x.x."),
    "LO": ("x.......x.x.....", "....x.......x...", "xxxxxxxxxxxxxxxx"),
    "MH": ("x..x......x.....", "....x.......x...", "x.x.x.x.x.x.x.x."),
    "LH": ("x.....x.x.......", "....x.......x..x", "x...x...x...x..."),
    "HO": ("x...x...x...x...", "....x.......x...", "..x...x...x...x."),
    "WA": ("x...x...x...x...", "....x.......x...", "x.xxx.xxx.xxx.xx"),
    "KR": ("x..x....x.x..x..", "....x.......x...", "x...x...x...x..."),
    "JS": ("x.......x..x....", "....x.......x...", "x..x..x.x..x..x."),
    "JB": ("x.......x.......", "........x.......", "....x.......x..."),
}


@dataclass(frozen=True)
class GenreStyle:
    """What makes a genre sound and move like itself."""

    kick: str
    snare: str
    hat: str
    rolloff: float  # harmonic amplitude ~ 1/h**rolloff: low = bright (saw-like), high = dull
    odd_only: bool  # square-like timbre (odd harmonics only)
    minor: bool  # minor or major key
    keys_per_beat: float  # arm key poses per beat: 2 = moves on every half beat, 0.5 = every other beat
    motif: np.ndarray = field(
        repr=False
    )  # (2, 2, 4) [quiet, loud] x [on-key, off-key] arm poses: pan, lift, elbow, wrist (rad)


def genre_style(genre: str) -> GenreStyle:
    """The style of an AIST++ genre code; the same for every seed."""
    if genre not in GENRES:
        raise ValueError(f"unknown genre {genre!r}: expected one of {', '.join(GENRES)}")
    g = GENRES.index(genre)
    rng = np.random.default_rng(10_000 + g)
    # pan (forward of the frontal plane +), lift (above shoulder height +), elbow and wrist flexion.
    # Every dancer raises the arm as the music grows (the shared quiet and loud centre poses), each
    # genre in its own way (a per-genre offset); around the centre the arm swings between an on-key
    # and an off-key pose along a genre direction, wider when loud, so it really moves on every key.
    centres = np.array([[0.2, -0.6, 1.1, 0.4], [0.5, 0.6, 0.8, 0.5]]) + rng.normal(0.0, 0.12, (2, 4))
    direction = rng.normal(size=(2, 4))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    swing = direction * np.array([[0.25], [0.35]])  # half the swing, rad: quiet, loud
    motif = np.stack([centres + swing, centres - swing], axis=1)  # (2, 2, 4)
    return GenreStyle(
        *_DRUMS[genre],
        # Five brightnesses, with and without odd-only harmonics: a timbre of its own for each genre.
        rolloff=(0.9, 1.1, 1.35, 1.65, 2.1)[g % 5],
        odd_only=g >= 5,
        minor=genre in ("KR", "WA", "LH", "MH", "BR"),
        keys_per_beat=2.0 if genre in ("KR", "WA") else 0.5 if genre == "JB" else 1.0,
        motif=motif,
    )


@dataclass(frozen=True)
class MusicPlan:
    """The musical facts of one piece, shared by its audio and its dance."""

    music_id: str
    bpm: float
    seconds: float
    first_beat: float  # seconds
    key: int  # pitch class of the tonic, 0 = C
    section_intensity: tuple[float, ...]  # one value per 4-bar section, in (0, 1]

    @property
    def beat_period(self) -> float:
        return 60.0 / self.bpm

    def intensity_at(self, times: np.ndarray) -> np.ndarray:
        """Section intensity at each time (seconds)."""
        bars = np.floor((times - self.first_beat) / (4 * self.beat_period)).astype(int)
        sections = np.clip(bars // 4, 0, len(self.section_intensity) - 1)
        return np.asarray(self.section_intensity)[sections]


def plan_piece(music_id: str, rng: np.random.Generator, seconds: tuple[float, float]) -> MusicPlan:
    """The piece's tempo (from its id), duration in `seconds`, first beat, key and section intensities."""
    bpm = music_tempo(music_id)
    duration = float(np.round(rng.uniform(*seconds), 2))
    n_sections = int(np.ceil(duration / (16 * 60.0 / bpm))) + 1
    # Start quiet, then alternate between moderate and loud sections with some randomness.
    levels = [0.35] + [float(rng.choice([0.55, 0.7])) if i % 2 else 1.0 for i in range(n_sections - 1)]
    return MusicPlan(
        music_id=music_id,
        bpm=bpm,
        seconds=duration,
        first_beat=float(np.round(rng.uniform(0.05, 0.3), 3)),
        key=int(rng.integers(0, 12)),
        section_intensity=tuple(levels),
    )


@dataclass(frozen=True)
class Production:
    """How one piece is mixed and mastered: what makes two pieces of a genre sound unlike each other."""

    timbre: float = 1.0  # multiplies the genre's harmonic rolloff (> 1: duller, < 1: brighter)
    drums: float = 1.0  # mix gains of the drums, chords and bass
    chords: float = 1.0
    bass: float = 1.0
    lead: float = 0.0  # level of a frequency-modulated lead line with vibrato (0: none)
    lead_ratio: float = 1.0  # its modulator / carrier frequency ratio (1: brass-like, 2: reed-like)
    lowpass_hz: float = 0.0  # cutoff of a one-pole low-pass on the mix, as a dull room or speaker (0: none)
    drive: float = 0.0  # tanh saturation of the master, as a loud master or a phone (0: none)
    noise_db: float = 0.0  # coloured noise this many dB below the music's RMS (0: none)
    noise_colour: float = 0.0  # its one-pole low-pass coefficient (0: white, towards 1: darker)
    peak: float = 0.9  # peak level of the finished piece


PLAIN = Production()


def draw_production(rng: np.random.Generator) -> Production:
    """One piece's production: timbre, mix and level differ in every piece; the lead line, low-pass,
    saturation and noise are each in 40-50 % of them."""

    def sometimes(p: float, low: float, high: float) -> float:
        value = float(rng.uniform(low, high))  # drawn either way, so one effect's absence moves no other draw
        return value if rng.uniform() < p else 0.0

    return Production(
        timbre=float(rng.uniform(0.75, 1.3)),
        drums=float(rng.uniform(0.6, 1.4)),
        chords=float(rng.uniform(0.5, 2.0)),
        bass=float(rng.uniform(0.6, 1.5)),
        lead=sometimes(0.5, 0.08, 0.25),
        lead_ratio=float(rng.choice([1.0, 2.0, 3.0])),
        lowpass_hz=sometimes(0.4, 2500.0, 9000.0),
        drive=sometimes(0.4, 1.5, 4.0),
        noise_db=sometimes(0.5, 12.0, 35.0),
        noise_colour=float(rng.uniform(0.0, 0.95)),
        peak=float(rng.uniform(0.3, 0.95)),
    )


def _midi_hz(note: np.ndarray | float) -> np.ndarray:
    return 440.0 * 2.0 ** ((np.asarray(note, dtype=np.float64) - 69.0) / 12.0)


def _tone(freq: float, n: int, sr: int, style: GenreStyle) -> np.ndarray:
    """A harmonic tone of the genre's timbre, `n` samples long."""
    t = np.arange(n) / sr
    harmonics = np.arange(1, 13)
    if style.odd_only:
        harmonics = harmonics[harmonics % 2 == 1]
    harmonics = harmonics[harmonics * freq < 0.45 * sr]
    amps = 1.0 / harmonics**style.rolloff
    return np.sin(2 * np.pi * freq * np.outer(t, harmonics)) @ amps / amps.sum()


def _drum_samples(sr: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    t = np.arange(int(0.3 * sr)) / sr
    sweep = 45.0 + 90.0 * np.exp(-t / 0.03)  # kick: pitch falls from 135 Hz to 45 Hz
    kick = np.sin(2 * np.pi * np.cumsum(sweep) / sr) * np.exp(-t / 0.09)
    noise = rng.standard_normal(len(t))
    snare = 0.6 * np.diff(noise, prepend=0.0) * np.exp(-t / 0.05) + 0.5 * np.sin(2 * np.pi * 190 * t) * np.exp(
        -t / 0.03
    )
    hat = np.diff(np.diff(rng.standard_normal(len(t)), prepend=0.0), prepend=0.0) * np.exp(-t / 0.012)
    return {"kick": kick, "snare": snare / np.abs(snare).max(), "hat": 0.25 * hat / np.abs(hat).max()}


def _lead_note(freq: float, n: int, sr: int, ratio: float) -> np.ndarray:
    """A frequency-modulated note with vibrato and a brightness that fades as it sounds."""
    t = np.arange(n) / sr
    vibrato = 1.0 + 0.012 * np.sin(2 * np.pi * 5.5 * t) * np.minimum(1.0, t / 0.25)  # sets in after the attack
    phase = 2 * np.pi * np.cumsum(freq * vibrato) / sr
    index = 2.5 * np.exp(-t / 0.4) + 0.5
    envelope = np.minimum(1.0, t / 0.03) * np.minimum(1.0, (n - np.arange(n)) / (0.05 * sr))
    return np.sin(phase + index * np.sin(ratio * phase)) * envelope


def render_music(plan: MusicPlan, style: GenreStyle, sr: int, rng: np.random.Generator) -> np.ndarray:
    """The piece, plainly produced, as float32 mono samples in [-1, 1]."""
    return master(render_mix(plan, style, sr, rng), PLAIN, sr, rng)


def render_mix(
    plan: MusicPlan,
    style: GenreStyle,
    sr: int,
    rng: np.random.Generator,
    production: Production = PLAIN,
    production_rng: np.random.Generator | None = None,
) -> np.ndarray:
    """The piece's mix as float64 mono samples, before mastering (`master`).

    `production_rng` draws the lead line's notes (needed when `production.lead`); `rng` draws the rest,
    as for the plain production, so a piece's drums and chords do not depend on its production."""
    style = dataclasses.replace(style, rolloff=style.rolloff * production.timbre)
    n = int(round(plan.seconds * sr))
    audio = np.zeros(n + sr)  # one second of room for the last notes' tails, cut below
    drums = _drum_samples(sr, rng)
    step = plan.beat_period / 4
    n_bars = int(np.ceil((plan.seconds - plan.first_beat) / (16 * step))) + 1
    scale = (0, 2, 3, 5, 7, 8, 10) if style.minor else (0, 2, 4, 5, 7, 9, 11)
    progressions = ((0, 5, 3, 4), (0, 3, 4, 4), (0, 4, 5, 3), (5, 3, 0, 4))
    progression = progressions[int(rng.integers(len(progressions)))]

    def place(sample: np.ndarray, start: float, gain: float) -> None:
        i = int(round(start * sr))
        if 0 <= i < len(audio):
            m = min(len(sample), len(audio) - i)
            audio[i : i + m] += gain * sample[:m]

    bar_len = int(round(16 * step * sr))
    note_len = int(2 * step * sr * 0.9)
    chords: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for bar in range(n_bars):
        bar_start = plan.first_beat + bar * 16 * step
        level = float(plan.intensity_at(np.array([bar_start + 1e-6]))[0])
        for s in range(16):
            t0 = bar_start + s * step
            if s % 4 == 0:  # a kick on every beat, accented where the genre's pattern has one
                place(drums["kick"], t0, production.drums * (1.0 if style.kick[s] == "x" else 0.8))
            if style.snare[s] == "x" and level > 0.4:
                place(drums["snare"], t0, production.drums * 0.5 * level)
            if style.hat[s] == "x" and level > 0.6:
                place(drums["hat"], t0, production.drums * 0.6 * level)
        degree = progression[bar % 4]
        root = 48 + plan.key + scale[degree]
        # Chords: a triad on the scale degree, one swell per bar, louder when intense.
        if degree not in chords:  # the progression has four chords: render each once
            chord = sum(
                _tone(
                    float(_midi_hz(60 + plan.key + scale[(degree + k) % 7] + 12 * ((degree + k) // 7))),
                    bar_len,
                    sr,
                    style,
                )
                for k in (0, 2, 4)
            )
            envelope = np.minimum(1.0, np.arange(bar_len) / (0.05 * sr)) * np.exp(-np.arange(bar_len) / (sr * 2.0))
            bass = _tone(float(_midi_hz(root - 12)), note_len, sr, style)
            chords[degree] = (chord * envelope, bass * np.exp(-np.arange(note_len) / (0.15 * sr)))
        chord, bass = chords[degree]
        place(chord, bar_start, production.chords * 0.12 * (0.4 + level))
        # Bass: the root on every off-beat eighth and on the kick pattern's steps.
        for s in range(16):
            if style.kick[s] == "x" or s % 4 == 2:
                place(bass, bar_start + s * step, production.bass * 0.35 * level)
        # Lead: from the second section on, a tune over the chord, a note per beat or per two beats.
        if production.lead and bar >= 4:
            beats_per_note = int(production_rng.choice([1, 2]))
            for beat in range(0, 4, beats_per_note):
                pitch = 72 + plan.key + scale[(degree + int(production_rng.choice([0, 2, 4, 7]))) % 7]
                note = _lead_note(
                    float(_midi_hz(pitch)), int(beats_per_note * 4 * step * sr * 0.95), sr, production.lead_ratio
                )
                place(note, bar_start + 4 * beat * step, production.lead * level)
    audio = audio[:n]
    # Master gain follows the section intensity (smoothed), so loudness tracks the sections.
    # (smoothed at 200 Hz and interpolated: a 50 ms kernel at the audio rate would be slow.)
    coarse = np.arange(0.0, plan.seconds + 0.01, 0.005)
    gain = gaussian_filter1d(0.3 + 0.7 * plan.intensity_at(coarse), sigma=10.0)
    return audio * np.interp(np.arange(n) / sr, coarse, gain)


def master(music: np.ndarray, production: Production, sr: int, rng: np.random.Generator) -> np.ndarray:
    """The finished piece as float32 mono samples in [-1, 1]: `music` through the production's
    low-pass, saturation and noise, at its peak level (`rng` draws the noise)."""
    audio = music / np.abs(music).max()
    if production.lowpass_hz:
        pole = np.exp(-2 * np.pi * production.lowpass_hz / sr)
        audio = lfilter([1.0 - pole], [1.0, -pole], audio)
    if production.drive:
        audio = np.tanh(production.drive * audio) / np.tanh(production.drive)
    if production.noise_db:
        noise = lfilter(
            [1.0 - production.noise_colour], [1.0, -production.noise_colour], rng.standard_normal(len(audio))
        )
        audio = audio + noise * np.sqrt(np.mean(audio**2)) / np.std(noise) * 10 ** (-production.noise_db / 20)
    return (production.peak * audio / np.abs(audio).max()).astype(np.float32)


def loudness(audio: np.ndarray, sr: int, times: np.ndarray) -> np.ndarray:
    """RMS loudness at each time (seconds), smoothed over ~0.5 s and scaled so its maximum is 1."""
    window = int(sr / MOTION_FPS)
    n_frames = len(audio) // window
    rms = np.sqrt(np.mean(audio[: n_frames * window].reshape(n_frames, window) ** 2, axis=1))
    rms = gaussian_filter1d(rms, sigma=0.25 * MOTION_FPS)  # dynamics, not single drum hits
    frame = np.clip((times * MOTION_FPS).astype(int), 0, n_frames - 1)
    return rms[frame] / rms.max()
