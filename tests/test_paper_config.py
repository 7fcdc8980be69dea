"""The `paper` configuration: ONE documented command (README and docs/pipeline.md) that trains exactly
the published method, checked switch by switch against the paper's values, and a 2-step smoke run."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from mdlt.audio import FeatureConfig
from mdlt.data.schema import ANGLE_COLUMNS, FEATURE_COLUMNS, write_table
from mdlt.folds import read_folds, write_folds
from mdlt.project import ProjectConfig
from mdlt.train import VariantWeights, train_fold

ROOT = Path(__file__).resolve().parents[1]

# The published method (paper/mdlt.tex, SPEC §5), written out here independently of the command.
PAPER_TRAIN = {
    "steps": 250_000,
    "eval_every": 1000,
    "batch_size": 16,
    "lr": 1e-4,
    "rollout_passes": 1,
    "pose_offset": 0.0,
    "velocity_weight": 0.0,
    "tempogram_dropout": 0.0,
    "start_at_pose": False,
    "val_generation": "sliding",
    "swing_weight": VariantWeights(transformer=0.0, mamba=0.0),
}
PAPER_TRANSFORMER = {
    "d_model": 128,
    "encoder_layers": 6,
    "decoder_layers": 6,
    "heads": 8,
    "feedforward": 2048,
    "dropout": 0.1,
    "context": 20,
    "causal_encoder": False,
    "causal_cross_attention": False,
    "position_init_std": 1.0,
    "frame_gain": 1.0,
    "tempogram_gain": 1.0,
}
PAPER_MAMBA = {
    "d_model": 128,
    "layers": 6,
    "d_state": 16,
    "d_conv": 4,
    "expand": 2,
    "dropout": 0.1,
    "context": 120,
    "frame_gain": 1.0,
    "tempogram_gain": 1.0,
}


def _command(path: Path) -> str:
    """The one fenced block of `path` that holds `dvc exp run -n paper`, joined into one line."""
    blocks = [b for b in re.findall(r"```(?:bash)?\n(.*?)```", path.read_text(), re.S) if "dvc exp run -n paper" in b]
    assert len(blocks) == 1, f"{path}: expected one paper command, found {len(blocks)}"
    return blocks[0].replace("\\\n", " ").strip()


def paper_params() -> dict:
    """params.yaml with the README's paper command applied, as `dvc exp run -S` applies it (YAML values)."""
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    words = shlex.split(_command(ROOT / "README.md"))
    assert words[:5] == ["dvc", "exp", "run", "-n", "paper"]
    for flag, assignment in zip(words[5::2], words[6::2]):
        assert flag == "-S"
        key, value = assignment.split("=", 1)
        *parents, leaf = key.split(".")
        node = params
        for name in parents:
            assert name in node, f"-S {key}: no such params.yaml section"
            node = node[name]
        assert leaf in node, f"-S {key}: no such params.yaml key"
        node[leaf] = yaml.safe_load(value)
    return params


def test_the_paper_command_is_written_once_and_the_same_in_readme_and_docs() -> None:
    assert _command(ROOT / "README.md") == _command(ROOT / "docs" / "pipeline.md")


def test_every_switch_of_the_paper_command_has_the_papers_value() -> None:
    paper = ProjectConfig.from_params(paper_params())
    for key, value in PAPER_TRAIN.items():
        assert getattr(paper.train, key) == value, f"train.{key}"
    assert paper.train_folds == (0, 1, 2, 3, 4, 5) and paper.train_seeds == (0,)  # one run per fold
    for key, value in PAPER_TRANSFORMER.items():
        assert getattr(paper.models["transformer"], key) == value, f"model.transformer.{key}"
    for key, value in PAPER_MAMBA.items():
        assert getattr(paper.models["mamba"], key) == value, f"model.mamba.{key}"
    # All of the training side trains (no selection set): the paper's figure is its own selection rule.
    assert paper.folds.select_pieces == ()
    # The paper's own output is the evaluation's `own` layer: nothing after the model to switch off.
    assert (paper.evaluate.generation, paper.dance.generation) == (("sliding",), "sliding")


def test_the_default_is_not_the_paper() -> None:
    """The default keeps the project's switches on (every key the command sets exists: `paper_params`)."""
    train = ProjectConfig.load(ROOT / "params.yaml").train
    assert [getattr(train, k) for k in ("rollout_passes", "start_at_pose", "velocity_weight")] != [1, False, 0.0]


def test_a_two_step_run_of_the_paper_configuration(tmp_path: Path) -> None:
    params = paper_params()
    params["train"].update(steps=2, eval_every=1, threads=1)
    params["model"]["transformer"].update(encoder_layers=1, decoder_layers=1, feedforward=64, max_positions=128)
    params["model"]["mamba"].update(layers=1)
    paper = ProjectConfig.from_params(params)
    tracks = [f"m{g}{i}" for g in ("BR", "HO") for i in range(3)]
    rng = np.random.default_rng(0)
    parts = []
    for track in tracks:
        n = 80
        part = pd.DataFrame(rng.uniform(0, 1, (n, len(FEATURE_COLUMNS))).astype(np.float32), columns=FEATURE_COLUMNS)
        part[list(ANGLE_COLUMNS)] = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
        part.insert(0, "t", np.arange(n) / 60)
        part.insert(0, "frame", np.arange(n))
        part.insert(0, "genre", track[1:3])
        part.insert(0, "track", track)
        parts.append(part)
    write_table(pd.concat(parts, ignore_index=True), tmp_path / "pairs.parquet", "pairs")
    write_folds(tracks, "aistpp-all", tmp_path / "folds.json", paper.folds)
    assert read_folds(tmp_path / "folds.json")[0]["select"] == []
    for variant in ("transformer", "mamba"):
        summary = train_fold(
            tmp_path / "pairs.parquet",
            tmp_path / "folds.json",
            0,
            variant,
            tmp_path / variant,
            paper.models[variant],
            FeatureConfig(),
            paper.train,
            progress=False,
        )
        assert summary["step"] == 2 and summary["selection"] == "last" and summary["paper_step"] in (1, 2)
        assert np.isfinite(summary["paper_aje"])
