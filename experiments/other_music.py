"""How the trained models dance to music the embedded generator did not make (issue: motion that dances).

Synthesises five 22-s clips by means unlike `mdlt.data.synthetic` (its own drums, instruments and
form): a pop song with a formant-synthesised "vocal", a four-on-the-floor electronic track that
speeds up half way, a plucked 3/4 waltz without drums that swells, a noisy, clipped mix as from a
phone, and a pop song in sections (a quiet verse without drums, a loud chorus, the verse again).
Then, as `mdlt dance` does (offline, within the arm's limits, smoothed, widened, eased,
safety-filtered), each checkpoint dances to each clip, and the script reports the motion's range
(each joint's standard deviation as a share of the training dances'), its beat-scale swing (the
same after a 2-s moving mean is taken off: the motion on the scale of beats, without the moves from
section to section) and the share of frames the UR3 safety filter changed, with the same figures on
the fold's own test pieces (music of the training generator) and for those pieces' true dances, for
comparison.

    python experiments/other_music.py [--models data/models] [--out data/experiments/other_music] [--widening-floor 0]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import soundfile as sf
from scipy.ndimage import uniform_filter1d

from mdlt.checkpoint import load_checkpoint
from mdlt.dance import DanceConfig, dance
from mdlt.data.dataset import list_tracks
from mdlt.data.schema import ANGLE_COLUMNS, read_table
from mdlt.project import ProjectConfig
from mdlt.robot import RobotConfig

RATE = 44100
SECONDS = 22.0


def _envelope(n: int, attack: float, decay: float) -> np.ndarray:
    t = np.arange(n) / RATE
    return np.minimum(t / attack, 1.0) * np.exp(-t / decay)


def _place(track: np.ndarray, sound: np.ndarray, at: float, gain: float = 1.0) -> None:
    start = int(at * RATE)
    end = min(len(track), start + len(sound))
    if start < end:
        track[start:end] += gain * sound[: end - start]


def _saw(freq: float, n: int, rng: np.random.Generator) -> np.ndarray:
    t = np.arange(n) / RATE
    return sum(2 * ((f * t + rng.uniform()) % 1.0) - 1 for f in (freq * 0.996, freq, freq * 1.004)) / 3


def _vowel(f0: np.ndarray, formants: list[tuple[float, float]]) -> np.ndarray:
    """A glottal pulse train at pitch f0 (per sample) through resonators at the vowel's formants."""
    from scipy.signal import lfilter

    phase = np.cumsum(f0 / RATE)
    source = np.diff(np.floor(phase), prepend=0.0) - np.mean(np.diff(np.floor(phase), prepend=0.0))
    out = np.zeros_like(source)
    for freq, bandwidth in formants:
        r = np.exp(-np.pi * bandwidth / RATE)
        out += lfilter([1 - r], [1, -2 * r * np.cos(2 * np.pi * freq / RATE), r * r], source)
    return out


def _pluck(freq: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """Karplus–Strong: a noise burst in a decaying delay line."""
    period = max(2, int(RATE / freq))
    line = rng.uniform(-1, 1, period)
    out = np.empty(n)
    for i in range(n):
        out[i] = line[i % period]
        line[i % period] = 0.996 * 0.5 * (line[i % period] + line[(i + 1) % period])
    return out


def pop_with_vocal(rng: np.random.Generator) -> np.ndarray:
    n, beat = int(SECONDS * RATE), 60 / 96
    track = np.zeros(n)
    kick = np.sin(2 * np.pi * 55 * np.arange(int(0.25 * RATE)) / RATE) * _envelope(int(0.25 * RATE), 0.002, 0.08)
    clap = rng.standard_normal(int(0.2 * RATE)) * _envelope(int(0.2 * RATE), 0.001, 0.04)
    chords = [(57, 60, 64), (53, 57, 60), (48, 52, 55), (55, 59, 62)]  # Am F C G
    for b in range(int(SECONDS / beat)):
        _place(track, kick, b * beat, 0.8 if b % 2 == 0 else 0.0)
        _place(track, clap, b * beat, 0.35 if b % 2 == 1 else 0.0)
        if b % 4 == 0:
            notes = chords[(b // 4) % 4]
            pad = sum(_saw(440 * 2 ** ((m - 69) / 12), int(4 * beat * RATE), rng) for m in notes)
            _place(track, pad * _envelope(len(pad), 0.3, 3.0), b * beat, 0.12)
    vowels = [[(730, 90), (1090, 110), (2440, 170)], [(270, 60), (2290, 100), (3010, 120)],
              [(570, 80), (840, 100), (2410, 150)]]
    melody = 220 * 2 ** (rng.choice([0, 2, 3, 5, 7], size=int(SECONDS / (2 * beat))) / 12)
    f0 = np.repeat(melody, int(2 * beat * RATE))[:n]
    f0 = np.pad(f0, (0, n - len(f0)), mode="edge") * (1 + 0.01 * np.sin(2 * np.pi * 5.5 * np.arange(n) / RATE))
    voice = sum(_vowel(f0, v) * (np.arange(n) // int(2 * beat * RATE) % 3 == k) for k, v in enumerate(vowels))
    track += 0.5 * voice / (np.abs(voice).max() + 1e-9) * (np.arange(n) > 4 * beat * RATE)
    return track


def electronic_speeding_up(rng: np.random.Generator) -> np.ndarray:
    n = int(SECONDS * RATE)
    track = np.zeros(n)
    kick = np.sin(2 * np.pi * np.cumsum(50 + 120 * np.exp(-np.arange(int(0.3 * RATE)) / (0.02 * RATE))) / RATE)
    kick *= _envelope(len(kick), 0.001, 0.12)
    hat = np.diff(rng.standard_normal(int(0.05 * RATE)), prepend=0.0) * _envelope(int(0.05 * RATE), 0.0005, 0.01)
    t, b = 0.0, 0
    while t < SECONDS:
        bpm = 124 if t < SECONDS / 2 else 140
        _place(track, kick, t, 0.9)
        _place(track, hat, t + 30 / bpm, 0.3)
        bass = np.sin(2 * np.pi * 41.2 * 2 ** ((b % 8 in (3, 6)) * 7 / 12) * np.arange(int(0.2 * RATE)) / RATE)
        _place(track, bass * _envelope(len(bass), 0.01, 0.1), t + 30 / bpm, 0.5)
        t, b = t + 60 / bpm, b + 1
    riser = rng.standard_normal(n) * np.clip((np.arange(n) / RATE - 8) / 3, 0, 1) * (np.arange(n) / RATE < 11)
    return track + 0.15 * riser


def waltz_swelling(rng: np.random.Generator) -> np.ndarray:
    n, beat = int(SECONDS * RATE), 60 / 84
    track = np.zeros(n)
    harmony = [(50, 57, 62), (55, 59, 62), (57, 61, 64), (50, 54, 57)]
    for b in range(int(SECONDS / beat)):
        notes = harmony[(b // 3) % 4]
        pitches = [notes[0] - 12] if b % 3 == 0 else list(notes[1:])
        for m in pitches:
            _place(track, _pluck(440 * 2 ** ((m - 69) / 12), int(beat * RATE), rng), b * beat, 0.5)
    return track * np.linspace(0.15, 1.0, n)  # a crescendo over the clip


def noisy_phone_mix(rng: np.random.Generator) -> np.ndarray:
    from scipy.signal import lfilter

    mix = 0.6 * pop_with_vocal(rng) + 0.4 * electronic_speeding_up(rng)
    mix /= np.abs(mix).max() + 1e-9
    pink = lfilter([0.049922, -0.095993, 0.050612, -0.004408], [1, -2.494956, 2.017265, -0.522189],
                   rng.standard_normal(len(mix)))
    mix = mix + 0.1 * pink / (np.std(pink) + 1e-9) * np.std(mix)
    return np.clip(2.5 * mix, -0.8, 0.8)  # a loud, clipped phone recording


def verse_and_chorus(rng: np.random.Generator) -> np.ndarray:
    """Pop in sections, as the generator's pieces have them: a quiet verse of pad and "vocal" without
    drums, a loud chorus with kick and clap, then the verse again (104 bpm)."""
    n, beat = int(SECONDS * RATE), 60 / 104
    t = np.arange(n) / RATE
    start, end = 7.5, 15.0  # the chorus, seconds
    track = np.zeros(n)
    kick = np.sin(2 * np.pi * 60 * np.arange(int(0.25 * RATE)) / RATE) * _envelope(int(0.25 * RATE), 0.002, 0.08)
    clap = rng.standard_normal(int(0.2 * RATE)) * _envelope(int(0.2 * RATE), 0.001, 0.04)
    chords = [(52, 55, 59), (48, 52, 55), (55, 59, 62), (50, 54, 57)]  # Em C G D
    for b in range(int(SECONDS / beat)):
        if start <= b * beat < end:
            _place(track, kick, b * beat, 0.8)
            _place(track, clap, b * beat, 0.35 if b % 2 == 1 else 0.0)
        if b % 4 == 0:
            pad = sum(_saw(440 * 2 ** ((m - 69) / 12), int(4 * beat * RATE), rng) for m in chords[(b // 4) % 4])
            _place(track, pad * _envelope(len(pad), 0.3, 3.0), b * beat, 0.12)
    melody = 196 * 2 ** (rng.choice([0, 3, 5, 7, 10], size=int(SECONDS / beat)) / 12)  # a note per beat
    f0 = melody[np.minimum(np.arange(n) // int(beat * RATE), len(melody) - 1)]  # the last note held to the end
    voice = _vowel(f0 * (1 + 0.01 * np.sin(2 * np.pi * 5.0 * t)), [(640, 80), (1190, 100), (2390, 150)])
    track += 0.4 * voice / (np.abs(voice).max() + 1e-9)
    level = np.interp(t, [0, start - 0.2, start, end, end + 0.2, SECONDS], [0.3, 0.3, 1.0, 1.0, 0.3, 0.3])
    return track * level


CLIPS = {"pop-vocal": pop_with_vocal, "electronic-speeding-up": electronic_speeding_up,
         "waltz-swelling": waltz_swelling, "noisy-phone-mix": noisy_phone_mix, "verse-and-chorus": verse_and_chorus}


def make_clips(folder: Path) -> dict[str, Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for k, (name, make) in enumerate(CLIPS.items()):
        audio = make(np.random.default_rng(100 + k))
        paths[name] = folder / f"{name}.wav"
        sf.write(paths[name], 0.9 * audio / (np.abs(audio).max() + 1e-9), RATE, subtype="PCM_16")
    return paths


SWING_SECONDS = 2.0  # the beat-scale motion: what is left after a moving mean over this long


def swing(arm: np.ndarray, fps: float) -> np.ndarray:
    """(T, J) angles less their centred moving mean over SWING_SECONDS: the motion on the scale of
    beats, without the slow moves of the arm's centre from section to section."""
    return arm - uniform_filter1d(arm, size=int(SWING_SECONDS * fps), axis=0, mode="nearest")


def training_spread(pairs, tracks: list[str], fps: float) -> tuple[np.ndarray, np.ndarray]:
    """The training dances' std per joint: of the angles, and of their beat-scale swing (per track)."""
    arms = [g[list(ANGLE_COLUMNS)].to_numpy() for _, g in pairs[pairs["track"].isin(tracks)].groupby("track")]
    return np.concatenate(arms).std(axis=0), np.concatenate([swing(a, fps) for a in arms]).std(axis=0)


def motion_figures(arm: np.ndarray, fps: float, spread: tuple[np.ndarray, np.ndarray]) -> dict:
    """The motion's range and its beat-scale swing, each joint's std as a share of the training dances'."""
    return {"range": (arm.std(axis=0) / spread[0]).round(3).tolist(),
            "swing": (swing(arm, fps).std(axis=0) / spread[1]).round(3).tolist()}


def danced(checkpoint_path: Path, song: Path, spread: tuple[np.ndarray, np.ndarray], config: DanceConfig,
           robot: RobotConfig) -> dict:
    made = dance(song, checkpoint_path, config, robot, progress=False)
    arm = made.table[list(ANGLE_COLUMNS)].to_numpy()
    return {**motion_figures(arm, made.fps, spread),
            "filter_share": made.safety.frames_changed / made.safety.frames,
            "filter_max_deg": float(np.degrees(made.safety.max_deviation))}


def _percent(shares) -> str:
    return " ".join(f"{100 * s:.0f} %" for s in shares)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", type=Path, default=Path("data/models"))
    parser.add_argument("--pairs", type=Path, default=Path("data/pairs/synthetic.parquet"))
    parser.add_argument("--raw", type=Path, default=Path("data/raw/synthetic"))
    parser.add_argument("--out", type=Path, default=Path("data/experiments/other_music"))
    parser.add_argument("--widening-floor", type=float, help="dance.widening.floor instead of params.yaml's (0: off)")
    args = parser.parse_args()
    project = ProjectConfig.load()
    config, robot = project.dance, project.robot
    if args.widening_floor is not None:
        config = dataclasses.replace(config, widening=dataclasses.replace(config.widening, floor=args.widening_floor))
    clips = make_clips(args.out)
    pairs = read_table(args.pairs, "pairs")
    music = {t.track: t.audio_path for t in list_tracks("synthetic", args.raw)}
    fps = project.features.fps  # the pairs table's frame rate
    rows = []
    for run in sorted(p for p in args.models.iterdir() if (p / "best.pt").is_file()):
        checkpoint = load_checkpoint(run / "best.pt")
        spread = training_spread(pairs, checkpoint.train_tracks, fps)
        test = json.loads((run / "run.json").read_text())["test_tracks"]
        for t in test:  # the true dance of each test piece: how much of the training range one piece spans
            truth = pairs[pairs["track"] == t][list(ANGLE_COLUMNS)].to_numpy()
            rows.append({"run": run.name, "variant": checkpoint.variant, "music": f"true dance {t}",
                         **motion_figures(truth, fps, spread), "filter_share": 0.0, "filter_max_deg": 0.0})
        songs = {**{f"test piece {t}": music[t] for t in test}, **clips}
        for name, song in songs.items():
            rows.append({"run": run.name, "variant": checkpoint.variant, "music": name,
                         **danced(run / "best.pt", song, spread, config, robot)})
            print(json.dumps(rows[-1]), flush=True)
    (args.out / "figures.json").write_text(json.dumps(rows, indent=1) + "\n")
    print("| variant | music | joint std / training dances' (q1 q2 q3 q4), mean over folds | beat-scale swing, the same "
          "| frames the filter changed | largest change |")
    print("|---|---|---|---|---|---|")
    for variant in ("transformer", "mamba"):
        for music_name in ["true dances of the test pieces", "test pieces", *CLIPS]:
            prefix = {"test pieces": "test piece ", "true dances of the test pieces": "true dance "}.get(music_name)
            mine = [r for r in rows if r["variant"] == variant and
                    (r["music"].startswith(prefix) if prefix else r["music"] == music_name)]
            if not mine:
                continue
            print(f"| {variant} | {music_name} | {_percent(np.mean([r['range'] for r in mine], axis=0))} | "
                  f"{_percent(np.mean([r['swing'] for r in mine], axis=0))} | "
                  f"{100 * np.mean([r['filter_share'] for r in mine]):.1f} % | "
                  f"{max(r['filter_max_deg'] for r in mine):.1f}° |")


if __name__ == "__main__":
    main()
