"""Bad input across every `mdlt` command: one line naming the file or key, exit status 2, no traceback,
nothing written, and every input byte-identical afterwards.

Each row is (command line, what the message must name). `{…}` are the files of the `world` fixture.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import os
import pickle
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
import torch

from mdlt.audio import FeatureConfig, Normaliser
from mdlt.checkpoint import Checkpoint, save_checkpoint
from mdlt.cli import main
from mdlt.models import build_model, read_model_config

ROOT = Path(__file__).resolve().parents[1]


class Reduced:
    """Pickles as the given __reduce__ value."""

    def __init__(self, reduced: tuple) -> None:
        self.reduced = reduced

    def __reduce__(self):
        return self.reduced


class Payload:
    """Unpickled plainly, it would make the folder `marker`."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.mkdir, (str(self.marker),))


@pytest.fixture(scope="module")
def world(synthetic_root: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Good files to point commands at, and broken ones, in one folder."""
    root = tmp_path_factory.mktemp("world")
    song = root / "song.wav"
    shutil.copy(sorted((synthetic_root / "audio").glob("*.wav"))[0], song)
    motion = root / "motion.pkl"
    shutil.copy(sorted((synthetic_root / "annotations" / "motions").glob("*.pkl"))[0], motion)
    files = {"root": root, "song": song, "motion": motion}
    assert main(["features", str(song), "--out", str(root / "features.parquet")]) == 0
    assert main(["retarget", str(motion), "--out", str(root / "angles.parquet")]) == 0
    files.update(features=root / "features.parquet", angles=root / "angles.parquet")
    recipe = FeatureConfig()
    config = read_model_config("mamba", {"d_model": 16, "layers": 1})
    normaliser = Normaliser(np.zeros(438), np.ones(438))
    files["model"] = save_checkpoint(
        Checkpoint(
            "mamba",
            dataclasses.asdict(config),
            build_model("mamba", config).state_dict(),
            normaliser.to_dict(),
            dataclasses.asdict(recipe),
        ),
        root / "best.pt",
    )
    good = torch.load(files["model"], weights_only=True)
    for name, change in (
        ("mismatched", lambda c: c["model_config"].update(d_model=32)),
        ("nan-weights", lambda c: next(iter(c["state_dict"].values())).fill_(float("nan"))),
        ("string-config", lambda c: c.update(model_config="d_model: 16")),
        ("nan-spread", lambda c: c.update(dance_spread=[0.4, float("nan"), 0.1, 0.2])),
    ):
        tampered = copy.deepcopy(good)
        change(tampered)
        torch.save(tampered, root / f"{name}.pt")
    sr = 22050
    sf.write(root / "silent.wav", np.zeros(3 * sr), sr)
    sf.write(root / "short.wav", 0.3 * np.sin(np.arange(sr // 4)), sr)
    (root / "empty.wav").write_bytes(b"")
    (root / "text.wav").write_text("not audio at all\n" * 50)
    (root / "text.pkl").write_text("not a pickle\n")
    (root / "text.pt").write_text("not a checkpoint\n")
    (root / "text.parquet").write_text("not a table\n")
    (root / "payload.pkl").write_bytes(pickle.dumps({"smpl_poses": Payload(root / "payload-ran")}))
    for name, poses in (
        ("strings", np.full((10, 72), "a")),
        ("complex", np.zeros((10, 72), np.complex64)),
        ("bools", np.zeros((10, 72), bool)),
        ("huge", np.full((10, 72), 1e30, np.float32)),
    ):
        motion_data = {
            "smpl_poses": poses,
            "smpl_trans": np.zeros((10, 3), np.float32),
            "smpl_scaling": np.array([93.0], np.float32),
            "smpl_loss": 1.0,
        }
        (root / f"{name}-poses.pkl").write_bytes(pickle.dumps(motion_data, protocol=4))
    func, args, (version, _, dtype, fortran, raw) = np.zeros((10, 72), np.float32).__reduce__()
    (root / "claims-huge.pkl").write_bytes(
        pickle.dumps(  # an array header claiming 10^12 frames
            {"smpl_poses": Reduced((func, args, (version, (10**12, 72), dtype, fortran, raw)))}, protocol=4
        )
    )
    (root / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    (root / "motion.txt").write_text("a motion?\n")
    (root / "notazip.zip").write_text("PK? no\n")
    (root / "unknown-key.yaml").write_text((ROOT / "params.yaml").read_text().replace("  hop:", "  hopp:", 1))
    (root / "unknown-model-key.yaml").write_text(
        (ROOT / "params.yaml").read_text().replace("    layers: 6", "    n_layers: 6", 1)
    )
    (root / "negative.yaml").write_text((ROOT / "params.yaml").read_text().replace("d_model: 128", "d_model: -4", 1))
    (root / "users-folder").mkdir()
    (root / "users-folder" / "thesis.tex").write_text("precious\n")
    (root / "a-file").write_text("a file, not a folder\n")
    (root / "empty-evals").mkdir()
    (root / "clips").mkdir()
    shutil.copy(song, root / "clips" / "song.wav")
    (root / "one-second-clips.yaml").write_text(
        (ROOT / "params.yaml").read_text().replace("seconds: 22.0", "seconds: 1.0", 1)
    )
    return files


ROWS = [
    # check-params, download (the first two stages)
    (["check-params", "--params", "{root}/unknown-key.yaml"], "hopp"),
    (["check-params", "--params", "{root}/missing.yaml"], "missing.yaml"),
    (["download", "--params", "{root}/missing.yaml", "--out", "{out}/raw"], "missing.yaml"),
    (["download", "--out", "{root}/users-folder"], "users-folder: exists and was not written by mdlt"),
    # synth
    (["synth", "--out", "{out}/set", "--pieces", "0"], "data.synthetic.pieces"),
    (["synth", "--out", "{out}/set", "--genres", "XX"], "XX"),
    (["synth", "--out", "{out}/set", "--seconds", "100000"], "data.synthetic.seconds"),
    (["synth", "--out", "{out}/set", "--sample-rate", "100"], "data.synthetic.sample_rate"),
    (["synth", "--out", "{root}/users-folder"], "users-folder: exists and was not written by mdlt"),
    # fetch
    (["fetch", "aistpp", "--root", "{root}/nowhere", "--out", "{out}/raw"], "nowhere/annotations: missing"),
    (["fetch", "phantomdance", "--archive", "{root}/notazip.zip", "--out", "{out}/raw"], "notazip.zip"),
    (["fetch", "aistpp", "--root", "{root}", "--out", "{root}/users-folder"], "annotations: missing"),
    # features
    (["features", "{root}/missing.wav", "--out", "{out}/f.parquet"], "missing.wav"),
    (["features", "{root}/empty.wav", "--out", "{out}/f.parquet"], "empty.wav"),
    (["features", "{root}/text.wav", "--out", "{out}/f.parquet"], "text.wav"),
    (["features", "{root}/silent.wav", "--out", "{out}/f.parquet"], "silent.wav"),
    (["features", "{root}/short.wav", "--out", "{out}/f.parquet"], "short.wav"),
    (["features", "{song}", "--out", "{song}"], "refusing to overwrite an input"),
    (["features", "{song}", "--out", "{out}"], "is a folder"),
    (["features", "{song}", "--out", "{root}/a-file/f.parquet"], "a-file is a file, not a folder"),
    (["features", "{song}", "--out", "{out}/f.parquet", "--fps", "inf"], "features.fps"),
    (["features", "{song}", "--out", "{out}/f.parquet", "--fps", "0"], "features.fps"),
    (["features", "{song}", "--out", "{out}/f.parquet", "--jobs", "-1"], "jobs"),
    (["features", "{song}", "--out", "{out}/f.parquet", "--params", "{root}/unknown-key.yaml"], "hopp"),
    (["features", "--raw", "{root}/nowhere", "--out", "{out}/f.parquet"], "nowhere"),
    (["features", "{song}", "--raw", "{root}", "--out", "{out}/f.parquet"], "either AUDIO files or --raw"),
    # retarget and show-pose
    (["retarget", "{root}/missing.pkl", "--out", "{out}/a.parquet"], "missing.pkl"),
    (["retarget", "{root}/text.pkl", "--out", "{out}/a.parquet"], "text.pkl"),
    (["retarget", "{root}/payload.pkl", "--out", "{out}/a.parquet"], "payload.pkl"),
    (["retarget", "{root}/deep.json", "--out", "{out}/a.parquet"], "deep.json"),
    (["retarget", "{root}/strings-poses.pkl", "--out", "{out}/a.parquet"], "smpl_poses must hold real numbers"),
    (["retarget", "{root}/complex-poses.pkl", "--out", "{out}/a.parquet"], "smpl_poses must hold real numbers"),
    (["retarget", "{root}/bools-poses.pkl", "--out", "{out}/a.parquet"], "smpl_poses must hold real numbers"),
    (["retarget", "{root}/huge-poses.pkl", "--out", "{out}/a.parquet"], "smpl_poses reaches 1e+30"),
    (["retarget", "{root}/claims-huge.pkl", "--out", "{out}/a.parquet"], "claims-huge.pkl: not a readable pickle"),
    (["retarget", "{root}/motion.txt", "--out", "{out}/a.parquet"], "motion.txt"),
    (["retarget", "{motion}", "--out", "{motion}"], "refusing to overwrite an input"),
    (["retarget", "--raw", "{root}/nowhere", "--out", "{out}/a.parquet"], "nowhere"),
    (["show-pose", "{motion}", "--out", "{out}/pose.jpg"], "pose.jpg"),
    (["show-pose", "{root}/deep.json", "--out", "{out}/pose.png"], "deep.json"),
    # sync, folds, inspect
    (
        ["sync", "--features", "{root}/missing.parquet", "--angles", "{angles}", "--out", "{out}/p.parquet"],
        "missing.parquet",
    ),
    (["sync", "--features", "{angles}", "--angles", "{angles}", "--out", "{out}/p.parquet"], "angles.parquet"),
    (["sync", "--features", "{features}", "--angles", "{angles}", "--out", "{features}"], "refusing to overwrite"),
    (
        ["folds", "--protocol", "aistpp-all", "--pairs", "{features}", "--out", "{out}/f.json"],
        "not a valid pairs table",
    ),
    (["folds", "--protocol", "aistpp-all", "--pairs", "{text_parquet}", "--out", "{out}/f.json"], "text.parquet"),
    (["folds", "--pairs-info", "{root}/missing.json", "--out", "{out}/f.json"], "missing.json: no such file"),
    (["folds", "--pairs-info", "{root}/deep.json", "--out", "{out}/f.json"], "deep.json: not a pairs sidecar"),
    (["inspect", "{text_parquet}"], "text.parquet"),
    (["inspect", "{root}/missing.parquet"], "missing.parquet"),
    # model-info, train, evaluate, report
    (["model-info", "--params", "{root}/negative.yaml"], "d_model"),
    (["model-info", "--params", "{root}/unknown-model-key.yaml"], "n_layers"),
    (
        [
            "train",
            "--pairs",
            "{root}/missing.parquet",
            "--folds",
            "{root}/f.json",
            "--fold",
            "0",
            "--variant",
            "mamba",
            "--out",
            "{out}/run",
        ],
        "no such folds file",
    ),
    (["evaluate", "--model", "{root}/text.pt", "--pairs", "{features}"], "text.pt"),
    (["evaluate", "--model", "{model}", "--pairs", "{features}", "--out", "{model}"], "refusing to overwrite"),
    (
        [
            "report",
            "--evals",
            "{root}/empty-evals",
            "--models",
            "{root}/empty-evals",
            "--pairs",
            "{features}",
            "--audio",
            "{root}",
            "--out",
            "{out}/reports",
        ],
        "transformer-0-s0.json",
    ),
    (
        [
            "report",
            "--evals",
            "{root}/empty-evals",
            "--models",
            "{root}/empty-evals",
            "--pairs",
            "{features}",
            "--audio",
            "{root}",
            "--out",
            "{root}/empty-evals",
        ],
        "refusing to write over an input",
    ),
    (
        [
            "report",
            "--evals",
            "{root}/empty-evals",
            "--models",
            "{root}/empty-evals",
            "--pairs",
            "{features}",
            "--audio",
            "{root}/users-folder",
            "--out",
            "{root}",
        ],
        "refusing to write over an input",
    ),
    # synth-other, dance-range
    (["synth-other", "--out", "{root}/users-folder"], "users-folder: exists and was not written by mdlt"),
    (
        ["synth-other", "--out", "{out}/clips", "--params", "{root}/one-second-clips.yaml"],
        "other_music: seconds must be 4 to 600",
    ),
    *[
        (
            [
                "dance-range",
                "--model",
                model,
                "--clips",
                clips,
                "--pairs",
                pairs,
                "--generated",
                generated,
                "--out",
                out,
            ],
            named,
        )
        for model, clips, pairs, generated, out, named in (
            ("{root}/text.pt", "{root}/clips", "{features}", "{angles}", "{out}/r.json", "text.pt"),
            ("{model}", "{root}/missing-clips", "{features}", "{angles}", "{out}/r.json", "no such folder of clips"),
            ("{model}", "{root}/empty-evals", "{features}", "{angles}", "{out}/r.json", "empty-evals: no .wav clips"),
            (
                "{model}",
                "{root}/clips",
                "{features}",
                "{angles}",
                "{out}/r.json",
                "features.parquet: not a valid pairs table",
            ),
            ("{model}", "{root}/clips", "{features}", "{angles}", "{model}", "refusing to overwrite an input"),
        )
    ],
    # dance
    (["dance", "{root}/missing.wav", "--model", "{model}", "--out", "{out}/d.csv"], "missing.wav"),
    (["dance", "{song}", "--model", "{root}/text.pt", "--out", "{out}/d.csv"], "text.pt"),
    (
        ["dance", "{song}", "--model", "{root}/mismatched.pt", "--out", "{out}/d.csv"],
        "weights do not fit its model config",
    ),
    (["dance", "{song}", "--model", "{root}/nan-weights.pt", "--out", "{out}/d.csv"], "weights hold NaN"),
    (["dance", "{song}", "--model", "{root}/nan-spread.pt", "--out", "{out}/d.csv"], "dance_spread must be 4 finite"),
    (["evaluate", "--model", "{root}/string-config.pt", "--pairs", "{features}"], "model_config must be a mapping"),
    (["dance", "{song}", "--model", "{model}", "--out", "{out}/d.txt"], "d.txt"),
    (
        ["dance", "{song}", "--model", "{model}", "--out", "{out}/d.csv", "--urscript", "{song}"],
        "refusing to overwrite",
    ),
    (["dance", "{root}/silent.wav", "--model", "{model}", "--out", "{out}/d.csv", "--stream"], "silent.wav"),
    (["dance", "{root}/text.wav", "--model", "{model}", "--out", "{out}/d.csv"], "text.wav"),
]


def _screen(err: str) -> list[str]:
    """The lines a terminal shows of `err`, less progress bars: the text after each line's last carriage
    return, without tqdm's bars (a bar may stand above an error, as with pip or git)."""
    shown = (line.rsplit("\r", 1)[-1].strip() for line in err.split("\n"))
    return [line for line in shown if line and not re.search(r"\[\d\d:\d\d", line)]


def _digests(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_the_table_covers_every_command() -> None:
    from mdlt.cli import build_parser

    commands = set(build_parser()._subparsers._group_actions[0].choices)  # every `mdlt` subcommand
    assert commands == {row[0][0] for row in ROWS}
    assert len(ROWS) >= 40


@pytest.mark.parametrize(("args", "named"), ROWS, ids=[f"{r[0][0]}-{i}" for i, r in enumerate(ROWS)])
def test_bad_input_is_one_line_naming_it_and_costs_nothing(
    world: dict, tmp_path: Path, args: list[str], named: str, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    names = {
        "root": world["root"],
        "out": out,
        "song": world["song"],
        "motion": world["motion"],
        "features": world["features"],
        "angles": world["angles"],
        "model": world["model"],
        "text_parquet": world["root"] / "text.parquet",
    }
    before = _digests(world["root"])
    code = main([a.format(**names) for a in args])
    err = capsys.readouterr().err
    assert code == 2, err
    lines = _screen(err)
    assert len(lines) == 1 and "Traceback" not in err and lines[0].startswith(f"mdlt {args[0]}: error: "), err
    assert named in lines[0], err
    assert list(out.iterdir()) == [], "something was written"
    assert _digests(world["root"]) == before, "an input changed"
    assert not (world["root"] / "payload-ran").exists()
