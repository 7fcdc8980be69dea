"""The synthetic generator: determinism, musical tempo, beat-locked arm motion, AIST++ layout."""

from __future__ import annotations

import json
from pathlib import Path

import librosa
import numpy as np
import pytest
import soundfile as sf
from scipy.signal import argrelmin
from scipy.spatial.transform import Rotation

from mdlt.data.aistpp import GENRES, AistppLayout, load_motion, music_tempo
from mdlt.data.synthetic import SynthConfig, generate


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _manifest(root: Path) -> dict[str, dict]:
    return {p["music_id"]: p for p in json.loads((root / "synthetic.json").read_text())["pieces"]}


def test_same_seed_gives_identical_files(synthetic_root: Path, tmp_path: Path) -> None:
    again = generate(
        tmp_path / "again", SynthConfig(seed=3, genres=("BR", "HO"), pieces=2, seconds=(6.0, 8.0)), progress=False
    )
    first, second = _files(synthetic_root), _files(again)
    assert sorted(first) == sorted(second)
    # synthetic.json, SYNTHETIC.md, the mdlt-output marker, 4 songs, 3 split lists, the ignore list,
    # 2 choreographies x (motion + keypoints2d) per song
    assert len(first) == 3 + 4 + 3 + 1 + 4 * 2 * 2
    for name in first:
        assert first[name] == second[name], name


def test_another_seed_gives_other_music_and_dance(synthetic_root: Path, tmp_path: Path) -> None:
    other = generate(
        tmp_path / "other", SynthConfig(seed=4, genres=("BR", "HO"), pieces=2, seconds=(6.0, 8.0)), progress=False
    )
    for music_id in ("mBR0", "mHO1"):
        a, _ = sf.read(synthetic_root / "audio" / f"{music_id}.wav")
        b, _ = sf.read(other / "audio" / f"{music_id}.wav")
        n = min(len(a), len(b))
        assert np.abs(a[:n] - b[:n]).mean() > 0.01
    pa, pb = AistppLayout(synthetic_root).pairs(), AistppLayout(other).pairs()
    for x, y in zip(pa, pb):
        ma, mb = load_motion(x.motion_path), load_motion(y.motion_path)
        n = min(ma.n_frames, mb.n_frames)
        # The genre motif is the same for every seed: the choreography's variation (σ 0.08 rad) and the
        # piece's timing and sections differ.
        assert np.abs(ma.poses[:n, 17] - mb.poses[:n, 17]).mean() > 0.02


@pytest.fixture(scope="module")
def default_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The embedded default data set (params.yaml's settings: 3 genres x 6 pieces of 15-30 s)."""
    return generate(tmp_path_factory.mktemp("default") / "raw", SynthConfig(), progress=False)


@pytest.fixture(scope="module")
def every_genre(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """All ten genres, 6 pieces of 15 s each."""
    root = tmp_path_factory.mktemp("genres") / "raw"
    return generate(root, SynthConfig(seed=1, genres=GENRES, seconds=(15.0, 15.0)), progress=False)


@pytest.mark.parametrize("dataset", ["default_set", "every_genre"])
def test_beat_tracker_finds_the_tempo_of_the_music_id(dataset: str, request: pytest.FixtureRequest) -> None:
    root = request.getfixturevalue(dataset)
    for music_id in sorted(_manifest(root)):
        y, sr = sf.read(root / "audio" / f"{music_id}.wav", dtype="float32")
        tempo, _ = librosa.beat.beat_track(y=y, sr=sr, hop_length=512)
        ratio = float(np.atleast_1d(tempo)[0]) / music_tempo(music_id)
        assert min(abs(ratio - r) / r for r in (0.5, 1.0, 2.0)) < 0.05, (music_id, ratio)


def test_every_genre_has_its_own_timbre_and_rhythm() -> None:
    """SPEC §2.3: genre-specific timbre and rhythm, for all ten genres (BR and JS once sounded alike)."""
    from mdlt.data.synthetic_music import _tone, genre_style

    sr = 22050
    spectra = {}
    for genre in GENRES:
        tone = _tone(220.0, sr, sr, genre_style(genre))  # one second: FFT bin k is k Hz
        harmonics = np.abs(np.fft.rfft(tone))[220 * np.arange(1, 13)]
        spectra[genre] = harmonics / np.linalg.norm(harmonics)
    for i, a in enumerate(GENRES):
        for b in GENRES[i + 1 :]:
            assert np.linalg.norm(spectra[a] - spectra[b]) > 0.06, (a, b)
    patterns = {(s.kick, s.snare, s.hat) for s in map(genre_style, GENRES)}
    assert len(patterns) == len(GENRES)


def test_pieces_of_a_genre_are_produced_unlike_each_other(tmp_path: Path) -> None:
    """`varied`: each piece its own level and brightness (as real songs differ), the plan unchanged;
    the plain production gives every piece of a genre nearly the same level and spectrum."""

    def sound(varied: bool) -> tuple[dict, np.ndarray]:
        config = SynthConfig(genres=("BR", "HO"), pieces=6, seconds=(6.0, 6.0), varied=varied)
        root = generate(tmp_path / str(varied), config, progress=False)
        figures = []
        for music_id in sorted(_manifest(root)):
            y, sr = sf.read(root / "audio" / f"{music_id}.wav")
            figures.append(
                (20 * np.log10(np.sqrt(np.mean(y**2))), librosa.feature.spectral_centroid(y=y, sr=sr).mean())
            )
        return _manifest(root), np.array(figures).reshape(2, 6, 2)  # genre x piece x (RMS dBFS, centroid Hz)

    plain, plain_sound = sound(False)
    varied, varied_sound = sound(True)
    for music_id, piece in varied.items():  # the production has its own generator: same tempo, beat, key, sections
        assert {k: v for k, v in piece.items() if k != "production"} == {
            k: v for k, v in plain[music_id].items() if k != "production"
        }
    assert all(p["production"]["lead"] == 0 and p["production"]["peak"] == 0.9 for p in plain.values())
    level_spread, brightness_spread = varied_sound.std(axis=1).mean(axis=0)
    plain_level, plain_brightness = plain_sound.std(axis=1).mean(axis=0)
    assert level_spread > 3.0 > 1.5 > plain_level  # dB between pieces of a genre
    assert brightness_spread > 3 * plain_brightness  # Hz of spectral centroid


def _arm_speed(poses: np.ndarray) -> np.ndarray:
    """Summed angular speed (rad/s) of the right shoulder, elbow and wrist rotations, per frame step."""
    speed = 0.0
    for joint in (17, 19, 21):
        rot = Rotation.from_rotvec(poses[:, joint].astype(np.float64))
        speed = speed + (rot[:-1].inv() * rot[1:]).magnitude() * 60.0
    return speed


def test_right_arm_slows_into_the_beats(default_set: Path) -> None:
    """Arm speed minima concentrate near beats, and the arm moves far slower there than mid-beat."""
    manifest = _manifest(default_set)
    for pair in AistppLayout(default_set).pairs():
        plan = manifest[pair.music_id]
        speed = _arm_speed(load_motion(pair.motion_path).poses)
        step_times = (np.arange(len(speed)) + 0.5) / 60.0  # speed i is between frames i and i+1
        phase = ((step_times - plan["first_beat"]) * plan["bpm"] / 60.0) % 1.0
        beat_distance = np.minimum(phase, 1.0 - phase)  # in beats
        assert speed[beat_distance < 0.08].mean() < 0.6 * speed[beat_distance > 0.35].mean(), pair.music_id
        minima = argrelmin(speed, order=3)[0]
        frames_per_beat = 3600.0 / plan["bpm"]
        near = float(np.mean(beat_distance[minima] * frames_per_beat <= 2.5))
        chance = 5.0 / frames_per_beat  # share of all time within 2.5 frames of a beat
        assert near > 2.5 * chance, (pair.music_id, near, chance)


def test_arm_moves_smoothly_across_sections(default_set: Path) -> None:
    """No jumps: a new section changes the next key pose, never the pose mid-move."""
    for pair in AistppLayout(default_set).pairs():
        speed = _arm_speed(load_motion(pair.motion_path).poses)  # a 0.3 rad jump alone would be 18 rad/s
        assert speed.max() < 12.0 and np.abs(np.diff(speed)).max() < 5.0, pair.music_id


def test_arm_amplitude_follows_loudness(default_set: Path) -> None:
    """Arm speed averaged over a bar rises and falls with the music's loudness."""
    from scipy.ndimage import uniform_filter1d

    from mdlt.data.synthetic_music import loudness

    for pair in AistppLayout(default_set).pairs():
        motion = load_motion(pair.motion_path)
        y, sr = sf.read(pair.audio_path)
        loud = loudness(y, sr, np.arange(1, motion.n_frames) / 60.0)
        bar_frames = int(4 * 3600 / music_tempo(pair.music_id))
        bar_speed = uniform_filter1d(_arm_speed(motion.poses), bar_frames)
        assert np.corrcoef(loud, bar_speed)[0, 1] > 0.4, pair.music_id


def test_generated_set_is_in_the_aistpp_layout(synthetic_root: Path) -> None:
    layout = AistppLayout(synthetic_root)
    pairs = layout.pairs()
    assert [p.music_id for p in pairs] == ["mBR0", "mBR1", "mHO0", "mHO1"]
    # The first choreography of the first piece is on the ignore list, so the rule picks the second.
    assert layout.ignore_list() == ["gBR_sBM_cAll_d11_mBR0_ch01"]
    assert pairs[0].sequence == "gBR_sBM_cAll_d12_mBR0_ch07"
    assert pairs[1].sequence == "gBR_sBM_cAll_d11_mBR1_ch02"
    manifest = _manifest(synthetic_root)
    for pair in pairs:
        motion = load_motion(pair.motion_path, pair.keypoints2d_path)
        assert motion.poses.dtype == np.float32 and motion.poses.shape[1:] == (24, 3)
        assert abs(motion.fps - 60.0) < 1e-3
        seconds = manifest[pair.music_id]["seconds"]
        assert seconds - 0.55 < motion.n_frames / 60.0 <= seconds  # the dance ends before the music
        assert 0.5 < motion.trans[:, 1].mean() < 1.2  # metres after dividing by smpl_scaling
        info = sf.info(pair.audio_path)
        assert info.samplerate == 22050 and abs(info.duration - seconds) < 0.01
    assert "not recorded" in (synthetic_root / "SYNTHETIC.md").read_text()


def test_interrupted_generation_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import mdlt.data.synthetic as synthetic

    calls = []

    def failing(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return original(*args, **kwargs)

    original = synthetic._write_piece
    monkeypatch.setattr(synthetic, "_write_piece", failing)
    with pytest.raises(KeyboardInterrupt):
        generate(tmp_path / "raw", SynthConfig(genres=("BR",), pieces=2, seconds=(3.0, 3.0)), progress=False)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"genres": ("XX",)}, "unknown genre 'XX'"),
        ({"genres": ()}, "at least one genre"),
        ({"pieces": 7}, "pieces must be 1..6"),
        ({"seconds": (10.0, 5.0)}, "seconds must be"),
        ({"varied": "yes"}, "varied must be true or false"),
    ],
)
def test_bad_settings_are_refused(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        SynthConfig(**kwargs)
