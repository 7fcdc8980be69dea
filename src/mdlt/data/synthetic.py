"""The embedded synthetic data set: music and SMPL dance in the AIST++ on-disk layout.

Every piece is generated from (seed, genre, piece index), so a seed gives the same files byte for
byte. The music has the genre's tempo from the AIST++ id scheme (80 + 10·idx BPM, House 110 + 5·idx),
a genre timbre and drum pattern, bass and chords, and sections of different intensity. The dance is
a full-body SMPL pose sequence; its right arm swings between two key poses, one key per beat (eased,
so the arm slows into every beat), around a centre that rises with the section's intensity, with an
amplitude that follows the music's loudness, a genre style, a small per-dancer variation and smoothed
noise. What the arm does is thus audible in a short window of music (intensity, beat, backbeat, genre),
so the mapping is learnable from the audio features, yet not trivial (docs/synthetic.md).

The set is synthetic and says so: `SYNTHETIC.md` and `synthetic.json` (the generator's settings and
each piece's tempo, key and sections) lie beside the AIST++-style folders.
"""

from __future__ import annotations

import json
import pickle
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import soundfile as sf
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from mdlt.data.aistpp import GENRES, MOTION_FPS, PIECES_PER_GENRE
from mdlt.data.synthetic_music import (
    PLAIN,
    GenreStyle,
    MusicPlan,
    draw_production,
    genre_style,
    loudness,
    master,
    plan_piece,
    render_mix,
)
from mdlt.fileio import atomic_dir

# rad, σ of each choreography's perturbation of its genre's key poses: no two dancers move the same,
# yet the music decides most of the motion.
_VARIATION = 0.08

MAX_SECONDS = 600.0  # longest generated piece: its audio and dance are rendered whole in memory


@dataclass(frozen=True)
class SynthConfig:
    """Settings of the generator (`params.yaml: data.synthetic`)."""

    seed: int = 0
    genres: tuple[str, ...] = ("BR", "HO", "JS")
    pieces: int = PIECES_PER_GENRE  # pieces per genre (music ids m<G>0 .. m<G>{pieces-1})
    seconds: tuple[float, float] = (15.0, 30.0)  # range of piece durations
    sample_rate: int = 22050  # of the WAV files; the features stage resamples
    varied: bool = True  # each piece its own mix, timbre, lead line, saturation, noise and level; False: one for all

    def __post_init__(self) -> None:
        if not isinstance(self.varied, bool):
            raise ValueError(f"data.synthetic.varied must be true or false, got {self.varied!r}")
        if not self.genres:
            raise ValueError("data.synthetic.genres: give at least one genre")
        for genre in self.genres:
            genre_style(genre)
        if len(set(self.genres)) != len(self.genres):
            raise ValueError(f"data.synthetic.genres: repeated genre in {list(self.genres)}")
        if not 1 <= self.pieces <= PIECES_PER_GENRE:
            raise ValueError(f"data.synthetic.pieces must be 1..{PIECES_PER_GENRE}, got {self.pieces}")
        low, high = self.seconds
        if not 2.0 <= low <= high <= MAX_SECONDS:
            raise ValueError(
                f"data.synthetic.seconds must be [min, max] with 2 <= min <= max <= {MAX_SECONDS} "
                f"(a piece is rendered whole in memory), got {self.seconds}"
            )
        if not 8000 <= self.sample_rate <= 192_000:
            raise ValueError(f"data.synthetic.sample_rate must be 8000 to 192000 Hz, got {self.sample_rate}")


# ----------------------------------------------------------------------------------------------
# Dance


def _rot(axis: str, angle: np.ndarray) -> Rotation:
    return Rotation.from_euler(axis, np.asarray(angle, dtype=np.float64).reshape(-1, 1))


def arm_keyframes(style: GenreStyle, rng: np.random.Generator) -> np.ndarray:
    """This choreography's (2, 2, 4) key poses: the genre motif with a small personal variation."""
    low = np.array([-0.4, -1.3, 0.1, 0.05])
    high = np.array([1.2, 1.3, 2.0, 0.9])
    return np.clip(style.motif + rng.normal(0.0, _VARIATION, style.motif.shape), low, high)


def _move_body(
    poses: np.ndarray,
    t: np.ndarray,
    beats: np.ndarray,
    loud: np.ndarray,
    amp: np.ndarray,
    left: np.ndarray,
    ease: np.ndarray,
    rng: np.random.Generator,
) -> np.ndarray:
    """Everything but the right arm moves with the beat too, with its own phase: the left arm's `left`
    poses (N, 4), legs, spine, head and heading are set in `poses` (N, 24, 3); returns the pelvis
    translation (N, 3)."""
    bounce = (1.0 + np.cos(2 * np.pi * beats)) / 2.0 * (0.4 + 0.6 * loud)  # 1 on the beat
    sway = np.sin(np.pi * beats)  # one side per beat
    poses[:, 16] = (_rot("y", -left[:, 0]) * _rot("z", 0.9 - 0.5 * left[:, 1])).as_rotvec()
    poses[:, 18] = _rot("y", -(0.3 + left[:, 2] * ease)).as_rotvec()
    for knee, hip in ((4, 1), (5, 2)):
        poses[:, knee, 0] = 0.1 + 0.35 * bounce
        poses[:, hip, 0] = -0.05 - 0.2 * bounce
    for joint, gain in ((3, 0.05), (6, 0.05), (9, 0.04)):
        poses[:, joint] = (_rot("z", gain * sway * amp) * _rot("x", 0.03 + 0.04 * bounce)).as_rotvec()
    poses[:, 15, 0] = 0.12 * bounce - 0.05  # head nods on the beat
    # Global orientation: the dancer turns slowly and leans a little; the pelvis dips on the beat.
    heading = rng.uniform(-np.pi, np.pi) + 0.8 * np.sin(2 * np.pi * t / rng.uniform(8.0, 16.0))
    lean = 0.06 * np.sin(2 * np.pi * t / rng.uniform(3.0, 6.0))
    poses[:, 0] = (_rot("y", heading) * _rot("x", lean)).as_rotvec()
    return np.column_stack(
        [
            0.15 * np.sin(2 * np.pi * t / 11.0 + rng.uniform(0, 6.3)),
            0.92 - 0.06 * bounce,
            0.15 * np.cos(2 * np.pi * t / 13.0 + rng.uniform(0, 6.3)),
        ]
    )


def dance(
    plan: MusicPlan, style: GenreStyle, audio: np.ndarray, sr: int, n_frames: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Full-body SMPL poses (N, 24, 3) axis-angle and pelvis translation (N, 3) metres."""
    t = np.arange(n_frames) / MOTION_FPS
    beats = (t - plan.first_beat) / plan.beat_period  # position in beats
    loud = loudness(audio, sr, t)
    amp = 0.3 + 0.7 * loud  # arm amplitude follows loudness
    keyframes = arm_keyframes(style, rng)  # (2, 2, 4): [quiet, loud] x [on-key, off-key]
    neutral = np.array([0.3, -0.9, 0.6, 0.3]) + rng.normal(0.0, 0.05, 4)

    # One key pose per 1/keys_per_beat beats, eased in and out so the arm slows into every key. The
    # arm swings between an on-key pose (keys 0, 2, ...: from the bar's first beat) and an off-key
    # pose (the snare beats 2 and 4 at one key per beat), so what it does next is what a listener
    # hears: the beat, the bar's backbeat, and how intense the section is.
    keys = np.maximum(beats, 0.0) * style.keys_per_beat
    k = np.floor(keys).astype(int)
    ease = (1.0 - np.cos(np.pi * (keys - k))) / 2.0
    # Each key pose blends the quiet and loud pairs by the intensity of the section the key falls in,
    # so a change of section changes the next key, never the pose mid-move.
    key_index = np.arange(k.max() + 2)
    key_times = plan.first_beat + key_index / style.keys_per_beat * plan.beat_period
    quiet = min(plan.section_intensity)
    blend = np.clip((plan.intensity_at(key_times) - quiet) / (1.0 - quiet), 0.0, 1.0)[:, None]
    swing = key_index % 2
    key_poses = (1.0 - blend) * keyframes[0, swing] + blend * keyframes[1, swing]  # (keys, 4)
    start, end = key_poses[k], key_poses[k + 1]
    motif = start + (end - start) * ease[:, None]
    noise = gaussian_filter1d(rng.normal(0.0, 1.0, (n_frames, 4)), sigma=10.0, axis=0)
    noise *= 0.02 / noise.std()  # slow noise of 0.02 rad: a dancer never repeats exactly
    arm = neutral + amp[:, None] * (motif - neutral) + noise  # (N, 4): pan, lift, elbow, wrist
    pan, lift, elbow, wrist = arm.T

    poses = Rotation.identity(n_frames * 24).as_rotvec().reshape(n_frames, 24, 3)
    # Right arm (SMPL 17 shoulder, 19 elbow, 21 wrist). The rest arm points along -x (SMPL's right);
    # the shoulder turns it up by `lift` (about z) and forward by `pan` (about y).
    poses[:, 17] = (_rot("y", pan) * _rot("z", -lift)).as_rotvec()
    poses[:, 19] = _rot("y", elbow).as_rotvec()
    poses[:, 21] = _rot("z", -wrist).as_rotvec()

    left = keyframes[0, (k + 1) % 2] * 0.5  # the left arm mirrors the swing in opposition, smaller
    trans = _move_body(poses, t, beats, loud, amp, left, ease, rng)
    return poses.astype(np.float32), trans.astype(np.float32)


# ----------------------------------------------------------------------------------------------
# Writing the set


def _sequence_names(genre: str, index: int) -> list[str]:
    """The listed sequences of one music piece: two choreographies by different dancers."""
    music = f"m{genre}{index}"
    return [f"g{genre}_sBM_cAll_d{d:02d}_{music}_ch{c:02d}" for d, c in ((11, index + 1), (12, index + 7))]


def _write_pickle(path: Path, obj: dict) -> None:
    path.write_bytes(pickle.dumps(obj, protocol=4))


def _write_piece(root: Path, genre: str, index: int, config: SynthConfig) -> dict:
    rng = np.random.default_rng([config.seed, GENRES.index(genre), index])
    # The production has a generator of its own: the plan, the drums and the dance draw as without it.
    production_rng = np.random.default_rng([config.seed, GENRES.index(genre), index, 1])
    production = draw_production(production_rng) if config.varied else PLAIN
    style = genre_style(genre)
    music_id = f"m{genre}{index}"
    plan = plan_piece(music_id, rng, config.seconds)
    music = render_mix(plan, style, config.sample_rate, rng, production, production_rng)
    audio = master(music, production, config.sample_rate, production_rng)
    sf.write(root / "audio" / f"{music_id}.wav", audio, config.sample_rate, subtype="PCM_16")
    # The dancers hear the music, not the noise: the arm's amplitude follows the mix before mastering.
    audio = music / np.abs(music).max()

    sequences = _sequence_names(genre, index)
    for sequence in sequences:
        # The dance ends up to half a second before the music, as recorded dances do.
        n_frames = int((plan.seconds - rng.uniform(0.0, 0.5)) * MOTION_FPS)
        poses, trans = dance(plan, style, audio, config.sample_rate, n_frames, rng)
        scaling = np.array([rng.uniform(85.0, 100.0)], dtype=np.float32)
        _write_pickle(
            root / "annotations" / "motions" / f"{sequence}.pkl",
            {
                "smpl_loss": float(rng.uniform(1.0, 3.0)),
                "smpl_poses": poses.reshape(n_frames, 72),
                "smpl_scaling": scaling,
                "smpl_trans": (trans * scaling[0]).astype(np.float32),
            },
        )
        stamps = np.round(np.arange(n_frames) * 1e6 / MOTION_FPS).astype(np.int64)
        _write_pickle(root / "annotations" / "keypoints2d" / f"{sequence}.pkl", {"timestamps": stamps})
    info = asdict(plan)
    info["production"] = asdict(production)
    info["sequences"] = sequences
    return info


def generate(out_dir: str | Path, config: SynthConfig = SynthConfig(), progress: bool = True) -> Path:
    """Write the synthetic data set to `out_dir` (replaced whole), atomically.

    The set is built in a temporary folder beside `out_dir` and moved into place only when
    complete, so an interrupted run leaves no half-written data set behind.
    """
    with atomic_dir(out_dir) as tmp:
        for sub in ("annotations/motions", "annotations/keypoints2d", "annotations/splits", "audio"):
            (tmp / sub).mkdir(parents=True)
        jobs = [(g, i) for g in config.genres for i in range(config.pieces)]
        pieces = [
            _write_piece(tmp, g, i, config)
            for g, i in tqdm(jobs, desc="synthesising", unit="piece", disable=not progress)
        ]
        _write_lists(tmp, pieces)
        manifest = {"synthetic": True, "config": asdict(config), "pieces": pieces}
        (tmp / "synthetic.json").write_text(json.dumps(manifest, indent=1) + "\n")
        (tmp / "SYNTHETIC.md").write_text(_README.format(seed=config.seed, n=len(pieces)))
    return Path(out_dir)


def _write_lists(root: Path, pieces: list[dict]) -> None:
    """Split lists and ignore list in the AIST++ form.

    The first listed choreography of each piece is the one the pair rule selects, except for the
    very first piece, whose first choreography is on the ignore list, so the rule takes the second.
    """
    train, val, test = [], [], []
    for piece in pieces:
        index = int(piece["music_id"][-1])
        first, second = piece["sequences"]
        (test if index == 5 else val if index == 4 else train).append(first)
        train.append(second)
    splits = root / "annotations" / "splits"
    for name, names in (("train", train), ("val", val), ("test", test)):
        (splits / f"crossmodal_{name}.txt").write_text("".join(f"{n}\n" for n in sorted(names)))
    (root / "annotations" / "ignore_list.txt").write_text(f"{pieces[0]['sequences'][0]}\n")


_README = """# Synthetic data set (generated by mdlt, not recorded)

This folder was generated by `mdlt synth` (seed {seed}): {n} music pieces with SMPL dances in the
AIST++ on-disk layout. Nothing in it was recorded from a person or taken from AIST++.
`synthetic.json` lists each piece's tempo, key and sections. The keypoints2d pickles carry only
`timestamps` (the pipeline reads nothing else from them); there are no keypoints3d or cameras.
"""
