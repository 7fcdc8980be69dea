"""Music the embedded generator did not make: five clips to check that the models dance beyond it.

The embedded data set's music (`mdlt.data.synthetic_music`) is one generator's: its drums, its
instruments, its form. These clips are synthesised by other means, so that the pipeline can measure
how `mdlt dance` moves to music outside what the models were trained on (`mdlt.dance_range`):

    pop-vocal               a pop song (96 bpm) with a formant-synthesised "vocal" over pad chords
    electronic-speeding-up  a four-on-the-floor track that speeds up half way (124 to 140 bpm), a noise riser
    waltz-swelling          plucked strings (Karplus–Strong) in 3/4 without drums, swelling from quiet to loud
    noisy-phone-mix         the first two mixed, with pink noise, loud and clipped, as a phone records it
    verse-and-chorus        pop in sections: a quiet verse without drums, a loud chorus, the verse again

Clip k draws from `numpy.random.default_rng(seed + k)`: the same settings give the same audio.

These five are scored: the report shows how the models dance to them, so no setting may be chosen on
them. `write_other_music(..., selection=True)` writes other songs of the same kinds for that,
`selection_songs` of each: song j of kind k draws a tempo (0.8 to 1.25 times its namesake's) and a key
(−5 to +6 semitones) from `default_rng(selection_seed + 5 j + k)`, and its notes and sounds after them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import soundfile as sf
from scipy.signal import lfilter

from mdlt.fileio import atomic_dir


@dataclass(frozen=True)
class OtherMusicConfig:
    """`params.yaml: other_music`; defaults match it."""

    seconds: float = 22.0  # length of each clip
    sample_rate: int = 44100  # Hz of the written clips (16-bit WAV)
    seed: int = 100  # clip k is drawn from seed + k
    selection_seed: int = 200  # the selection songs' draws (module docstring)
    selection_songs: int = 2  # selection songs of each kind
    swing_seconds: float = 2.0  # the beat-scale swing: the motion less its moving mean over this long
    jobs: int = 0  # worker processes over the clips while dancing them (0 = all cores)

    def __post_init__(self) -> None:
        if not 4.0 <= self.seconds <= 600.0:
            raise ValueError(f"seconds must be 4 to 600, got {self.seconds}")
        if not 8000 <= self.sample_rate <= 192_000:
            raise ValueError(f"sample_rate must be 8000 to 192000 Hz, got {self.sample_rate}")
        if not 0 < self.swing_seconds <= self.seconds / 2:
            raise ValueError(f"swing_seconds must be in (0, seconds / 2], got {self.swing_seconds}")
        if self.seed < 0 or self.selection_seed < 0:
            raise ValueError(f"seed and selection_seed must be 0 or more, got {self.seed} and {self.selection_seed}")
        if self.selection_songs < 1:
            raise ValueError(f"selection_songs must be 1 or more, got {self.selection_songs}")
        if self.jobs < 0:
            raise ValueError(f"jobs must be 0 (all cores) or more, got {self.jobs}")


@dataclass(frozen=True)
class Variation:
    """How a clip differs from its scored namesake: the same kind of song at another tempo and key."""

    tempo_scale: float = 1.0  # every tempo times this
    transpose: int = 0  # every pitched note moved by this many semitones (the drums stay)

    @property
    def pitch(self) -> float:
        """The frequency factor of `transpose`."""
        return 2 ** (self.transpose / 12)


SCORED = Variation()


def _envelope(n: int, attack: float, decay: float, rate: int) -> np.ndarray:
    t = np.arange(n) / rate
    return np.minimum(t / attack, 1.0) * np.exp(-t / decay)


def _place(track: np.ndarray, sound: np.ndarray, at: float, rate: int, gain: float = 1.0) -> None:
    """Add `sound` into `track` from `at` seconds on, cut at the track's end."""
    start = int(at * rate)
    end = min(len(track), start + len(sound))
    if start < end:
        track[start:end] += gain * sound[: end - start]


def _saw(freq: float, n: int, rng: np.random.Generator, rate: int) -> np.ndarray:
    """Three slightly detuned sawtooths: a pad."""
    t = np.arange(n) / rate
    return sum(2 * ((f * t + rng.uniform()) % 1.0) - 1 for f in (freq * 0.996, freq, freq * 1.004)) / 3


def _vowel(f0: np.ndarray, formants: list[tuple[float, float]], rate: int) -> np.ndarray:
    """A glottal pulse train at pitch f0 (Hz per sample) through resonators at the vowel's formants."""
    pulses = np.diff(np.floor(np.cumsum(f0 / rate)), prepend=0.0)
    source = pulses - pulses.mean()
    out = np.zeros_like(source)
    for freq, bandwidth in formants:
        r = np.exp(-np.pi * bandwidth / rate)
        out += lfilter([1 - r], [1, -2 * r * np.cos(2 * np.pi * freq / rate), r * r], source)
    return out


def _pluck(freq: float, n: int, rng: np.random.Generator, rate: int) -> np.ndarray:
    """Karplus–Strong: a noise burst in a decaying delay line."""
    period = max(2, int(rate / freq))
    line = rng.uniform(-1, 1, period)
    out = np.empty(n)
    for i in range(n):
        out[i] = line[i % period]
        line[i % period] = 0.996 * 0.5 * (line[i % period] + line[(i + 1) % period])
    return out


def _midi(note: float) -> float:
    return 440 * 2 ** ((note - 69) / 12)


def _kick_and_clap(kick_hz: float, rng: np.random.Generator, rate: int) -> tuple[np.ndarray, np.ndarray]:
    """A sine kick at `kick_hz` and a noise clap, the pop clips' drums."""
    n_kick = int(0.25 * rate)
    kick = np.sin(2 * np.pi * kick_hz * np.arange(n_kick) / rate) * _envelope(n_kick, 0.002, 0.08, rate)
    clap = rng.standard_normal(int(0.2 * rate)) * _envelope(int(0.2 * rate), 0.001, 0.04, rate)
    return kick, clap


def _place_pad(
    track: np.ndarray,
    chords: list[tuple[int, ...]],
    b: int,
    beat: float,
    rng: np.random.Generator,
    rate: int,
    v: Variation,
) -> None:
    """On every fourth beat `b`, the next of `chords` (moved by `v.transpose`) as a pad held for four beats."""
    if b % 4 == 0:
        pad = sum(_saw(_midi(m + v.transpose), int(4 * beat * rate), rng, rate) for m in chords[(b // 4) % 4])
        _place(track, pad * _envelope(len(pad), 0.3, 3.0, rate), b * beat, rate, 0.12)


def pop_with_vocal(rng: np.random.Generator, seconds: float, rate: int, v: Variation = SCORED) -> np.ndarray:
    n, beat = int(seconds * rate), 60 / (96 * v.tempo_scale)
    track = np.zeros(n)
    kick, clap = _kick_and_clap(55, rng, rate)
    chords = [(57, 60, 64), (53, 57, 60), (48, 52, 55), (55, 59, 62)]  # Am F C G
    for b in range(int(seconds / beat)):
        _place(track, kick, b * beat, rate, 0.8 if b % 2 == 0 else 0.0)
        _place(track, clap, b * beat, rate, 0.35 if b % 2 == 1 else 0.0)
        _place_pad(track, chords, b, beat, rng, rate, v)
    vowels = [
        [(730, 90), (1090, 110), (2440, 170)],
        [(270, 60), (2290, 100), (3010, 120)],
        [(570, 80), (840, 100), (2410, 150)],
    ]  # a, i, o
    melody = (
        220 * v.pitch * 2 ** (rng.choice([0, 2, 3, 5, 7], size=int(seconds / (2 * beat))) / 12)
    )  # a note per two beats
    f0 = np.repeat(melody, int(2 * beat * rate))[:n]
    f0 = np.pad(f0, (0, n - len(f0)), mode="edge") * (1 + 0.01 * np.sin(2 * np.pi * 5.5 * np.arange(n) / rate))
    note = np.arange(n) // int(2 * beat * rate)
    voice = sum(_vowel(f0, v, rate) * (note % 3 == k) for k, v in enumerate(vowels))
    track += 0.5 * voice / (np.abs(voice).max() + 1e-9) * (np.arange(n) > 4 * beat * rate)  # enters after a bar
    return track


def electronic_speeding_up(rng: np.random.Generator, seconds: float, rate: int, v: Variation = SCORED) -> np.ndarray:
    n = int(seconds * rate)
    track = np.zeros(n)
    kick = np.sin(2 * np.pi * np.cumsum(50 + 120 * np.exp(-np.arange(int(0.3 * rate)) / (0.02 * rate))) / rate)
    kick *= _envelope(len(kick), 0.001, 0.12, rate)
    hat = np.diff(rng.standard_normal(int(0.05 * rate)), prepend=0.0) * _envelope(int(0.05 * rate), 0.0005, 0.01, rate)
    t, b = 0.0, 0
    while t < seconds:
        bpm = (124 if t < seconds / 2 else 140) * v.tempo_scale
        _place(track, kick, t, rate, 0.9)
        _place(track, hat, t + 30 / bpm, rate, 0.3)
        bass = np.sin(
            2 * np.pi * 41.2 * v.pitch * 2 ** ((b % 8 in (3, 6)) * 7 / 12) * np.arange(int(0.2 * rate)) / rate
        )
        _place(track, bass * _envelope(len(bass), 0.01, 0.1, rate), t + 30 / bpm, rate, 0.5)
        t, b = t + 60 / bpm, b + 1
    time = np.arange(n) / rate
    riser = rng.standard_normal(n) * np.clip((time - 8) / 3, 0, 1) * (time < 11)
    return track + 0.15 * riser


def waltz_swelling(rng: np.random.Generator, seconds: float, rate: int, v: Variation = SCORED) -> np.ndarray:
    n, beat = int(seconds * rate), 60 / (84 * v.tempo_scale)
    track = np.zeros(n)
    harmony = [(50, 57, 62), (55, 59, 62), (57, 61, 64), (50, 54, 57)]
    for b in range(int(seconds / beat)):
        notes = harmony[(b // 3) % 4]
        pitches = [notes[0] - 12] if b % 3 == 0 else list(notes[1:])  # bass on one, chord on two and three
        for m in pitches:
            _place(track, _pluck(_midi(m + v.transpose), int(beat * rate), rng, rate), b * beat, rate, 0.5)
    return track * np.linspace(0.15, 1.0, n)  # a crescendo over the clip


def noisy_phone_mix(rng: np.random.Generator, seconds: float, rate: int, v: Variation = SCORED) -> np.ndarray:
    mix = 0.6 * pop_with_vocal(rng, seconds, rate, v) + 0.4 * electronic_speeding_up(rng, seconds, rate, v)
    mix /= np.abs(mix).max() + 1e-9
    pink = lfilter(
        [0.049922, -0.095993, 0.050612, -0.004408], [1, -2.494956, 2.017265, -0.522189], rng.standard_normal(len(mix))
    )
    mix = mix + 0.1 * pink / (np.std(pink) + 1e-9) * np.std(mix)
    return np.clip(2.5 * mix, -0.8, 0.8)  # a loud, clipped phone recording


def verse_and_chorus(rng: np.random.Generator, seconds: float, rate: int, v: Variation = SCORED) -> np.ndarray:
    n, beat = int(seconds * rate), 60 / (104 * v.tempo_scale)
    t = np.arange(n) / rate
    start, end = seconds * 15 / 44, seconds * 30 / 44  # the chorus (7.5 to 15 s of 22)
    track = np.zeros(n)
    kick, clap = _kick_and_clap(60, rng, rate)
    chords = [(52, 55, 59), (48, 52, 55), (55, 59, 62), (50, 54, 57)]  # Em C G D
    for b in range(int(seconds / beat)):
        if start <= b * beat < end:
            _place(track, kick, b * beat, rate, 0.8)
            _place(track, clap, b * beat, rate, 0.35 if b % 2 == 1 else 0.0)
        _place_pad(track, chords, b, beat, rng, rate, v)
    melody = 196 * v.pitch * 2 ** (rng.choice([0, 3, 5, 7, 10], size=int(seconds / beat)) / 12)  # a note per beat
    f0 = melody[np.minimum(np.arange(n) // int(beat * rate), len(melody) - 1)]  # the last note held to the end
    voice = _vowel(f0 * (1 + 0.01 * np.sin(2 * np.pi * 5.0 * t)), [(640, 80), (1190, 100), (2390, 150)], rate)
    track += 0.4 * voice / (np.abs(voice).max() + 1e-9)
    level = np.interp(t, [0, start - 0.2, start, end, end + 0.2, seconds], [0.3, 0.3, 1.0, 1.0, 0.3, 0.3])
    return track * level


CLIPS: dict[str, Callable[[np.random.Generator, float, int, Variation], np.ndarray]] = {
    "pop-vocal": pop_with_vocal,
    "electronic-speeding-up": electronic_speeding_up,
    "waltz-swelling": waltz_swelling,
    "noisy-phone-mix": noisy_phone_mix,
    "verse-and-chorus": verse_and_chorus,
}


def selection_variation(rng: np.random.Generator) -> Variation:
    """A selection clip's tempo and key, the first draws of its generator."""
    return Variation(tempo_scale=float(rng.uniform(0.8, 1.25)), transpose=int(rng.integers(-5, 7)))


def write_other_music(
    folder: str | Path, config: OtherMusicConfig = OtherMusicConfig(), selection: bool = False
) -> dict[str, Path]:
    """The five clips as `<name>.wav` in `folder` (each peak-normalised to 0.9, 16-bit); the folder is
    written whole or not at all (`mdlt.fileio.atomic_dir`). Returns name -> path. With `selection`, the
    other songs of the same kinds (module docstring), `<name>-<j>.wav`, on which settings may be chosen."""
    songs = {}  # name -> (generator, seed, whether it draws a variation: a selection song)
    for k, (name, make) in enumerate(CLIPS.items()):
        if not selection:
            songs[name] = (make, config.seed + k, False)
        for j in range(config.selection_songs if selection else 0):
            songs[f"{name}-{j}"] = (make, config.selection_seed + len(CLIPS) * j + k, True)
    folder = Path(folder)
    with atomic_dir(folder) as tmp:
        for name, (make, seed, varied) in songs.items():
            rng = np.random.default_rng(seed)
            audio = make(rng, config.seconds, config.sample_rate, selection_variation(rng) if varied else SCORED)
            sf.write(
                tmp / f"{name}.wav", 0.9 * audio / (np.abs(audio).max() + 1e-9), config.sample_rate, subtype="PCM_16"
            )
    return {name: folder / f"{name}.wav" for name in songs}


__all__ = ["CLIPS", "OtherMusicConfig", "Variation", "selection_variation", "write_other_music"]
