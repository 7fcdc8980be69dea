"""`mdlt dance` end to end on a generated 7 s song: trajectory files, URScript, video, bad inputs."""

from __future__ import annotations

import dataclasses
import re
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import soundfile as sf
import torch
from test_urscript import parse_program

from mdlt.audio import FeatureConfig, Normaliser, features_from_signal, load_audio, with_weak_edge_beats
from mdlt.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from mdlt.cli import main
from mdlt.data.synthetic_music import MusicPlan, genre_style, render_music
from mdlt.deploy import DeployConfig, WideningConfig, deploy_piece
from mdlt.models import MambaConfig, TransformerConfig, build_model
from mdlt.robot import JOINT_NAMES, RobotConfig
from mdlt.robot.safety import Limits, limit_excess

CHAIN_OFF = DeployConfig(
    dynamics_fraction=0.0, smoothing_s=0.0, widening=WideningConfig(0.0), beat_easing=0.0
)  # nothing after the model but the filter
SONG_SECONDS = 7.0
SMALL = {
    "transformer": TransformerConfig(
        d_model=16,
        encoder_layers=1,
        decoder_layers=1,
        heads=2,
        feedforward=32,
        dropout=0.0,
        context=8,
        max_positions=512,
    ),
    "mamba": MambaConfig(d_model=16, layers=1, dropout=0.0),
}


def make_song(path: Path, seconds: float, rate: int = 44100, channels: int = 2, seed: int = 0) -> Path:
    """A synthetic-genre song (mdlt.data.synthetic) at any rate, with `channels` slightly different channels."""
    plan = MusicPlan("mHO1", 115.0, seconds, 0.1, 3, (0.4, 1.0, 0.7, 1.0) * 20)
    mono = render_music(plan, genre_style("HO"), rate, np.random.default_rng(seed))
    sf.write(path, np.stack([mono * (1 - 0.1 * c) for c in range(channels)], axis=1), rate)
    return path


def make_checkpoint(path: Path, variant: str, song: Path) -> Path:
    """A small untrained model with a normaliser fitted on the song's own features."""
    torch.manual_seed(0)
    config = SMALL[variant]
    recipe = FeatureConfig()
    normaliser = Normaliser.fit(features_from_signal(load_audio(song, recipe), recipe))
    save_checkpoint(
        Checkpoint(
            variant,
            dataclasses.asdict(config),
            build_model(variant, config).state_dict(),
            normaliser.to_dict(),
            dataclasses.asdict(recipe),
            dance_spread=[0.4, 0.5, 0.1, 0.2],
        ),
        path,
    )  # as training writes its dances' spread
    return path


@pytest.fixture(scope="module")
def song(tmp_path_factory) -> Path:
    return make_song(tmp_path_factory.mktemp("song") / "song.wav", SONG_SECONDS)


@pytest.fixture(scope="module")
def checkpoints(song, tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("ckpt")
    return {v: make_checkpoint(folder / f"{v}.pt", v, song) for v in SMALL}


def _check_trajectory(table: pd.DataFrame, fps: float = 60.0) -> None:
    assert list(table.columns) == ["t", "q1", "q2", "q3", "q4", *JOINT_NAMES]
    assert abs(len(table) - SONG_SECONDS * fps) <= 1
    np.testing.assert_allclose(np.diff(table["t"]), 1 / fps, rtol=1e-9)
    assert table["t"].iloc[0] == 0.0 and np.isfinite(table.to_numpy()).all()
    np.testing.assert_array_equal(
        table[["shoulder_pan", "shoulder_lift", "elbow", "wrist_1"]].to_numpy(),
        table[["q1", "q2", "q3", "q4"]].to_numpy(),
    )
    assert (table["wrist_2"] == 0.0).all() and (table["wrist_3"] == 0.0).all()  # params.yaml robot.wrist_2/3
    q = table[list(JOINT_NAMES)].to_numpy()
    assert max(limit_excess(q, 1 / fps, Limits.from_robot(RobotConfig())).values()) <= 1.0


def test_song_to_csv_and_urscript(song, checkpoints, tmp_path, capsys) -> None:
    out, script = tmp_path / "dance.csv", tmp_path / "dance.script"
    assert (
        main(
            [
                "dance",
                str(song),
                "--model",
                str(checkpoints["transformer"]),
                "--out",
                str(out),
                "--urscript",
                str(script),
                "--variant",
                "transformer",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "7.0 s of music -> 421 frames at 60 fps" in printed and "safety filter" in printed
    assert "real time" in printed
    table = pd.read_csv(out)
    _check_trajectory(table)
    share = table[["q1", "q2", "q3", "q4"]].to_numpy().std(axis=0) / [0.4, 0.5, 0.1, 0.2]  # the checkpoint's spread
    assert (
        "the arm moves over " + " ".join(f"{100 * r:.0f} %" for r in share) + " of the training dances' range"
        in printed
    )
    assert re.search(r"eased into the music's \d+ beats from \d+\.\d s to \d+\.\d s", printed)
    program = parse_program(script.read_text())
    np.testing.assert_array_equal(program["servoj"], table[list(JOINT_NAMES)].to_numpy())
    np.testing.assert_array_equal(program["movej"], table[list(JOINT_NAMES)].iloc[0].to_numpy())
    np.testing.assert_allclose(program["t"], 1 / 60, rtol=1e-15)
    assert program["v"] == 0.25 and program["lookahead"] == {0.1} and program["gain"] == {300.0}  # params.yaml


def test_song_to_parquet_with_mamba_and_video(song, checkpoints, tmp_path, monkeypatch) -> None:
    import imageio_ffmpeg

    from mdlt.dance import DanceConfig, VideoConfig, run_dance

    robot = RobotConfig(render=dataclasses.replace(RobotConfig().render, width=160, height=128))
    out, video = tmp_path / "dance.parquet", tmp_path / "dance.mp4"
    config = DanceConfig(video=VideoConfig(fps=10))
    result = run_dance(song, checkpoints["mamba"], out, config, robot, video=video, variant="mamba", progress=False)
    _check_trajectory(pd.read_parquet(out))
    assert result.safety.frames == len(result.table)
    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-i", str(video)], capture_output=True, text=True).stderr
    assert "Video: h264" in probe and "160x128" in probe and "10 fps" in probe
    assert "Audio: aac" in probe and "48000 Hz" in probe
    frames = imageio_ffmpeg.count_frames_and_secs(str(video))
    assert frames[0] == 70 and frames[1] == pytest.approx(SONG_SECONDS, abs=0.15)


def test_bad_inputs_give_clear_errors(song, checkpoints, tmp_path, capsys) -> None:
    out = tmp_path / "dance.csv"

    def error(*args: str) -> str:
        assert main(["dance", *args, "--out", str(out)]) == 2
        return capsys.readouterr().err

    assert "no such audio file" in error(str(tmp_path / "missing.wav"), "--model", str(checkpoints["mamba"]))
    noise = tmp_path / "noise.wav"
    noise.write_bytes(b"RIFF not really audio" * 50)
    assert "not a readable audio file" in error(str(noise), "--model", str(checkpoints["mamba"]))
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(checkpoints["mamba"].read_bytes()[:2000])
    assert "not a readable mdlt checkpoint" in error(str(song), "--model", str(corrupt))
    message = error(str(song), "--model", str(checkpoints["mamba"]), "--variant", "transformer")
    assert "a mamba checkpoint, expected transformer" in message
    assert "no such checkpoint" in error(str(song), "--model", str(tmp_path / "none.pt"))
    assert not out.exists() and not list(tmp_path.glob(".dance.csv*"))  # nothing half-written
    assert main(["dance", str(song), "--model", str(checkpoints["mamba"]), "--out", str(tmp_path / "x.txt")]) == 2
    assert "must end in .csv or .parquet" in capsys.readouterr().err


def test_inconsistent_checkpoint_or_wrists_are_refused(song, tmp_path) -> None:
    from mdlt.dance import dance

    config = SMALL["mamba"]
    narrow = Normaliser.fit(np.random.default_rng(0).uniform(size=(10, 100)))
    bad = save_checkpoint(
        Checkpoint(
            "mamba",
            dataclasses.asdict(config),
            build_model("mamba", config).state_dict(),
            narrow.to_dict(),
            dataclasses.asdict(FeatureConfig()),
        ),
        tmp_path / "bad.pt",
    )
    with pytest.raises(ValueError, match="recipe gives 438 features, its normaliser has 100"):
        dance(song, bad, progress=False)
    with pytest.raises(ValueError, match="wrist_2/wrist_3"):
        dance(song, bad, robot=RobotConfig(wrist_2=7.0), progress=False)


def test_generate_poses_offline_and_live_are_what_dance_filters(song, checkpoints) -> None:
    """`generate_poses` (what bench/dance.py compares): offline = the recipe on the whole file then
    `generate`; live = the stream, same length; `dance` exports the offline poses through the filter."""
    from mdlt.dance import DanceConfig, dance, generate_poses, load_dance_checkpoint
    from mdlt.generate import generate, torch_threads
    from mdlt.metrics import aje
    from mdlt.robot.safety import limit_trajectory

    checkpoint, recipe = load_dance_checkpoint(checkpoints["transformer"])
    model, normaliser = checkpoint.build_model(), checkpoint.build_normaliser()
    config = DanceConfig(device="cpu")
    offline = generate_poses(song, model, normaliser, recipe, config, progress=False)  # the model's own output
    live = generate_poses(song, model, normaliser, recipe, config, stream=True, progress=False, chain=CHAIN_OFF)
    assert offline.poses.shape == live.poses.shape == (421, 4)  # 1 + 7 s · 30 720 Hz // 512
    assert offline.features.shape == live.features.shape == (421, 438)
    assert offline.latency_s is None and live.latency_s.shape == (421,) and live.generation_s == 0.0
    assert offline.duration_s == pytest.approx(SONG_SECONDS, abs=1e-3) == live.duration_s
    np.testing.assert_array_equal(offline.features, features_from_signal(load_audio(song, recipe), recipe))
    with torch_threads(config.threads):  # as generate_poses runs: another thread count rounds otherwise
        expected = generate(
            model, [normaliser.transform(offline.features)], device="cpu", progress=False, generation=config.generation
        )[0]
    np.testing.assert_allclose(offline.poses, expected, atol=1e-6)
    # Live features differ from offline ones near the live edge (docs/robot.md), and so do the poses
    # (0.11 rad with this untrained model), but they follow the same music.
    assert 0.01 < aje(live.poses, offline.poses) < 0.5
    safe, _ = limit_trajectory(offline.poses, 1 / recipe.fps, Limits.from_robot(RobotConfig(), joints=4))
    table = dance(song, checkpoints["transformer"], config, progress=False, chain=CHAIN_OFF).table
    np.testing.assert_allclose(table[["q1", "q2", "q3", "q4"]].to_numpy(), safe, atol=1e-6)
    # With the chain on, `dance` is `deploy_piece` of the model's own output: the evaluation's deployed layer.
    chain = DeployConfig()
    danced = dance(song, checkpoints["transformer"], config, progress=False, chain=chain)
    expected, _ = deploy_piece(offline.poses, offline.features, recipe, RobotConfig(), chain, checkpoint.dance_spread)
    np.testing.assert_array_equal(danced.table[["q1", "q2", "q3", "q4"]].to_numpy(), expected.poses)
    assert danced.changed == expected.changed and "deployment chain" in danced.summary()


@pytest.mark.parametrize("stream", [False, True])
def test_mdlt_t_generates_as_dance_generation_says_whatever_mode_it_was_built_in(stream, song, checkpoints) -> None:
    """A checkpoint builds MDLT-T in the paper's sliding mode; `generate_poses` (what `mdlt dance`, its
    bench and the experiments run) generates offline and live in `dance.generation`'s mode all the same,
    and gives the model back in its own mode."""
    from mdlt.dance import DanceConfig, generate_poses, load_dance_checkpoint
    from mdlt.metrics import aje

    checkpoint, recipe = load_dance_checkpoint(checkpoints["transformer"])
    normaliser = checkpoint.build_normaliser()
    config = DanceConfig(device="cpu")
    made = {}
    for built, asked in [("sliding", "crossfade"), ("crossfade", "crossfade"), ("crossfade", "sliding")]:
        model = checkpoint.build_model()
        model.generation = built
        made[built, asked] = generate_poses(
            song,
            model,
            normaliser,
            recipe,
            dataclasses.replace(config, generation=asked),
            stream,
            False,
            chain=CHAIN_OFF,
        ).poses
        assert model.generation == built
    np.testing.assert_allclose(made["sliding", "crossfade"], made["crossfade", "crossfade"], atol=1e-6)
    assert aje(made["crossfade", "sliding"], made["crossfade", "crossfade"]) > 1e-3  # the modes differ


def test_offline_dance_is_eased_into_the_songs_beats(song, checkpoints) -> None:
    from mdlt.dance import DanceConfig, dance, generate_poses, load_dance_checkpoint

    checkpoint, recipe = load_dance_checkpoint(checkpoints["mamba"])
    model, normaliser = checkpoint.build_model(), checkpoint.build_normaliser()
    config = DanceConfig(device="cpu")
    made = generate_poses(song, model, normaliser, recipe, config, progress=False)
    beats = np.flatnonzero(made.features[:, list(recipe.columns).index("beat")] > 0.5)
    assert len(beats) >= 8  # the test song's beat tracker finds its beats
    projected = dataclasses.replace(CHAIN_OFF, dynamics_fraction=0.8)  # the untrained model's output is too fast
    easing = dataclasses.replace(projected, beat_easing=0.5)
    danced = dance(song, checkpoints["mamba"], config, progress=False, chain=easing)
    plain = dance(song, checkpoints["mamba"], config, progress=False, chain=projected)
    eased_q, plain_q = (d.table[["q1", "q2", "q3", "q4"]].to_numpy() for d in (danced, plain))
    np.testing.assert_array_equal(danced.eased_beats, beats)  # `mdlt dance` says which beats it eased into
    assert danced.changed["ease"] > 0.5 and "ease" not in plain.changed  # (each beat keeping its pose: test_deploy)
    between = np.setdiff1d(np.arange(beats[0], beats[-1]), beats)
    assert np.abs(eased_q[between] - plain_q[between]).max() > 1e-4  # the timing between them moved
    assert (
        f"eased into the music's {len(beats)} beats from {beats[0] / 60:.1f} s to {beats[-1] / 60:.1f} s"
        in danced.summary()
    )
    assert plain.eased_beats is None and "eased into" not in plain.summary()


def test_a_quiet_intro_is_eased_into_the_weak_beats_the_beat_column_drops(song, checkpoints, tmp_path) -> None:
    from mdlt.dance import DanceConfig, dance, generate_poses, load_dance_checkpoint

    audio, rate = sf.read(song)
    audio[: 3 * rate] *= 0.1  # the first 3 s 20 dB down: the beat tracker trims their beats from `beat`
    quiet_start = tmp_path / "quiet-start.wav"
    sf.write(quiet_start, audio, rate)
    checkpoint, recipe = load_dance_checkpoint(checkpoints["mamba"])
    model, normaliser = checkpoint.build_model(), checkpoint.build_normaliser()
    config = DanceConfig(device="cpu")
    made = generate_poses(quiet_start, model, normaliser, recipe, config, progress=False)
    columns = list(recipe.columns)
    column = np.flatnonzero(made.features[:, columns.index("beat")] > 0.5)
    assert column[0] > 3 * 60  # no beat in the column before the music is loud
    # By default the easing also takes the intro's weak beats, on the song's grid (every 31-32 frames).
    beats = with_weak_edge_beats(made.features[:, columns.index("onset")], column, recipe)
    intro = beats[beats < column[0]]
    assert len(intro) >= 5 and np.all(np.abs(np.diff(beats) - 31.3) <= 1.5)
    easing = dataclasses.replace(CHAIN_OFF, beat_easing=0.5)
    eased = dance(quiet_start, checkpoints["mamba"], config, progress=False, chain=easing)
    np.testing.assert_array_equal(eased.eased_beats, beats)
    assert f"eased into the music's {len(beats)} beats from {beats[0] / 60:.1f} s" in eased.summary()
    # With deploy.ease_weak_beats false, the column's beats only: the intro is not eased.
    column_only = dataclasses.replace(easing, ease_weak_beats=False)
    np.testing.assert_array_equal(
        dance(quiet_start, checkpoints["mamba"], config, progress=False, chain=column_only).eased_beats, column
    )


def test_offline_dance_is_widened_to_the_checkpoints_spread(song, checkpoints, tmp_path) -> None:
    from mdlt.dance import DanceConfig, dance

    # The untrained model with its output layer scaled down hardly moves, as a trained one on unlike music.
    quiet = load_checkpoint(checkpoints["mamba"])
    quiet.state_dict["head.weight"] = 0.02 * quiet.state_dict["head.weight"]
    path = save_checkpoint(quiet, tmp_path / "quiet.pt")
    config = DanceConfig(device="cpu")
    own = DeployConfig(beat_easing=0.0, widening=WideningConfig(0.0))
    widened = dataclasses.replace(own, widening=WideningConfig(0.8, 1.0, 100.0))
    made = {chain.widening.floor: dance(song, path, config, progress=False, chain=chain) for chain in (own, widened)}
    q = {floor: m.table[["q1", "q2", "q3", "q4"]].to_numpy() for floor, m in made.items()}
    assert np.linalg.norm(q[0.0].std(axis=0)) < 0.1 * np.linalg.norm(quiet.dance_spread)
    assert np.linalg.norm(q[0.8].std(axis=0)) == pytest.approx(0.8 * np.linalg.norm(quiet.dance_spread), rel=1e-3)
    assert made[0.8].safety.frames_changed == 0  # widened within the limits: nothing left for the filter
    np.testing.assert_allclose(made[0.8].range_share, q[0.8].std(axis=0) / quiet.dance_spread, rtol=1e-9)
    # A checkpoint from before the spread was kept says that it dances unwidened.
    old = save_checkpoint(dataclasses.replace(quiet, dance_spread=[]), tmp_path / "old.pt")
    with pytest.warns(UserWarning, match="predates deploy.widening"):
        unwidened = dance(song, old, config, progress=False, chain=widened)
    np.testing.assert_array_equal(unwidened.table.to_numpy(), made[0.0].table.to_numpy())
    assert unwidened.range_share is None and "training dances' range" not in unwidened.summary()
