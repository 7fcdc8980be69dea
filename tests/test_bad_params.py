"""Bad keys and values in params.yaml: a one-line ValueError naming the key, before any work is done."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from mdlt.cli import main
from mdlt.models import read_model_config
from mdlt.project import ProjectConfig


@pytest.mark.parametrize(
    ("variant", "key", "value"),
    [
        ("transformer", "d_model", -4),
        ("transformer", "heads", True),
        ("transformer", "feedforward", 2.5),
        ("transformer", "dropout", 1.0),
        ("mamba", "d_state", 0),
        ("mamba", "expand", "2"),
        ("mamba", "dropout", -0.1),
    ],
)
def test_model_sizes_must_be_positive_integers(variant: str, key: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"model\.{variant}\.{key}"):
        read_model_config(variant, {key: value})


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("seeds", [1.5]),
        ("seeds", [-1]),
        ("seeds", []),
        ("seeds", 0),
        ("folds", [True]),
        ("steps", True),
        ("batch_size", 16.0),
    ],
)
def test_train_counts_must_be_integers(key: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"train\.{key}"):
        ProjectConfig.from_params({"train": {key: value}})


def test_train_seeds_are_a_list_of_distinct_seeds() -> None:
    assert ProjectConfig.from_params({"train": {"seeds": [3, 1]}}).train_seeds == (3, 1)
    with pytest.raises(ValueError, match=r"train\.seeds lists a seed twice: \(1, 1\)"):
        ProjectConfig.from_params({"train": {"seeds": [1, 1]}})
    with pytest.raises(ValueError, match=r"train\.seed: the seeds are train\.seeds, a list"):
        ProjectConfig.from_params({"train": {"seed": 1}})


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (3.0, r"train\.swing_weight must be a mapping, got 3\.0"),
        ({"mamba": -1}, r"train\.swing_weight\.mamba must be >= 0, got -1"),
        ({"mamba": True}, r"train\.swing_weight\.mamba must be a finite number"),
        ({"mdlt_m": 3}, r"train\.swing_weight: unknown key\(s\) mdlt_m; known: mamba, transformer"),
    ],
)
def test_the_swing_weight_is_a_weight_per_variant(value: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ProjectConfig.from_params({"train": {"swing_weight": value}})
    weights = ProjectConfig.from_params({"train": {"swing_weight": {"transformer": 1}}}).train.swing_weight
    assert (weights.of("transformer"), weights.of("mamba")) == (1.0, 0.0)  # a variant left out keeps its default


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"bogus": 1}, r"data\.synthetic: unknown key\(s\) bogus"),
        ({"seed": 1.5}, r"data\.synthetic\.seed"),
        ({"pieces": 2.5}, r"data\.synthetic\.pieces"),
        ({"seconds": [10, float("inf")]}, r"data\.synthetic\.seconds"),
    ],
)
def test_synthetic_section_is_checked(values: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ProjectConfig.from_params({"data": {"synthetic": values}})


@pytest.mark.parametrize(
    ("section", "values", "message"),
    [
        ("deploy", {"floor": -0.5}, r"params\.yaml: deploy\.widening: widening needs floor >= 0"),
        ("deploy", {"max_gain": 0.5}, r"params\.yaml: deploy\.widening: widening needs .* max_gain >= 1"),
        ("deploy", {"seconds": 0}, r"deploy\.widening: widening needs .* seconds > 0"),
        ("deploy", {"gain": 2}, r"deploy\.widening: unknown key"),
    ],
)
def test_widening_is_checked_where_it_is(section: str, values: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ProjectConfig.from_params({section: {"widening": values}})


def test_model_info_gives_one_line_for_a_negative_width(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    params = tmp_path / "params.yaml"
    params.write_text(
        (Path(__file__).resolve().parents[1] / "params.yaml").read_text().replace("d_model: 128", "d_model: -4", 1)
    )
    assert main(["model-info", "--params", str(params)]) == 2
    err = capsys.readouterr().err
    assert "d_model must be a positive integer" in err and "Traceback" not in err


def test_show_pose_refuses_a_figure_name_it_would_not_honour(aistpp_sample: Path, tmp_path: Path) -> None:
    motion = aistpp_sample / "annotations" / "motions" / "gBR_sBM_cAll_d04_mBR2_ch08.pkl"
    assert main(["show-pose", str(motion), "--out", str(tmp_path / "pose.jpg")]) == 2
    assert not (tmp_path / "pose.jpg").exists()


REPO = Path(__file__).resolve().parents[1]


def committed_params() -> dict:
    return yaml.safe_load((REPO / "params.yaml").read_text())


def test_the_committed_params_read_as_one_tree_whose_defaults_they_are() -> None:
    config = ProjectConfig.from_params(committed_params())
    assert config.dataset == "synthetic" and config.train_folds == (0, 1, 2)
    assert config.features.fps == 60.0 and config.models["mamba"].context == 120
    assert config.robot.render.lookat == (0.0, 0.0, 0.15)  # a YAML list, read as the tuple it is
    # The dataclasses' defaults (the library's, and a command's without a params file) are params.yaml's.
    assert config == ProjectConfig() == ProjectConfig.from_params({})


def test_relative_paths_in_a_params_file_are_relative_to_its_folder(tmp_path: Path) -> None:
    params = committed_params()
    params["data"]["aistpp"]["root"] = "copies/aistpp"
    params["retarget"]["smpl_model_dir"] = "models/smpl"
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    config = ProjectConfig.load(tmp_path / "params.yaml")
    assert config.sources["aistpp"].root == tmp_path / "copies" / "aistpp"
    assert config.sources["aistpp"].manifest == tmp_path / "manifests" / "downloads.json"
    assert config.retarget.smpl_model_dir == str(tmp_path / "models" / "smpl")
    assert ProjectConfig.load(REPO / "params.yaml").sources["aistpp"].manifest == REPO / "manifests" / "downloads.json"
    assert ProjectConfig.load(tmp_path / "absent.yaml", required=False) == ProjectConfig()
    with pytest.raises(FileNotFoundError, match="absent.yaml: no such parameters file"):
        ProjectConfig.load(tmp_path / "absent.yaml")


# One bad key or value in every section, including those no stage about to run reads.
@pytest.mark.parametrize(
    ("where", "key", "value", "message"),
    [
        ("", "trian", {}, r"unknown top-level key\(s\) trian"),
        ("", "protocol", "aistpp-everything", r"protocol must be one of"),
        ("data", "aistp", {}, r"data: unknown data set\(s\) aistp"),
        ("data.aistpp", "rooot", "/data", r"data\.aistpp: unknown key\(s\) rooot"),
        ("data.phantomdance", "root", 5, r"data\.phantomdance"),
        ("features", "hopp", 256, r"features: unknown key\(s\) hopp"),
        ("features.fps", "aist", 60, r"features\.fps: unknown data set\(s\) aist"),
        ("features.fps", "aistpp", "sixty", r"features\.fps must be a finite number"),
        ("features", "jobs", -1, r"features\.jobs"),
        ("features", "chunk_seconds", 2, r"features\.chunk_seconds must be a number of seconds of at least 10"),
        ("features", "resample", "kaiser_best", r"features\.resample must be one of soxr_vhq"),
        ("retarget", "smpl_gender", 3, r"retarget\.smpl_gender must be a string"),
        ("robot.render", "lookat", [1, 2], r"robot\.render\.lookat must be a list of 3"),
        ("folds", "select_seed", "zero", r"folds\.select_seed must be an integer"),
        ("folds", "select_pieces", [5, 6], r"folds\.select_pieces must be a list of piece numbers 0\.\.5"),
        ("folds", "select_pieces", 5, r"folds\.select_pieces must be a list, got 5"),
        ("folds", "select_per_genre", 1, r"folds: unknown key\(s\) select_per_genre"),
        ("model", "mamba2", {}, r"model: unknown variant\(s\) mamba2"),
        ("model.transformer", "causal_encoder", "yes", r"model\.transformer\.causal_encoder must be true or false"),
        ("train", "rolout_passes", 2, r"train: unknown key\(s\) rolout_passes"),
        ("train", "lr", "fast", r"train\.lr must be a finite number"),
        ("train", "rollout_dropout", "no", r"train\.rollout_dropout must be true or false"),
        ("train", "folds", [0.5], r"train\.folds must be a non-empty list"),
        ("dance.video", "fps", float("inf"), r"dance\.video\.fps must be a finite number"),
        ("dance.stream", "chunks", 1, r"dance\.stream: unknown key\(s\) chunks"),
        ("dance.video", "quality", 0, r"dance\.video\.quality must be 1 to 10"),
        ("deploy", "smoothing_s", -0.1, r"deploy needs .*smoothing_s >= 0"),
        ("deploy", "dynamics_fraction", 1.5, r"deploy needs 0 <= dynamics_fraction <= 1"),
        ("deploy", "beat_easing", -0.2, r"deploy needs .*0 <= beat_easing <= 1"),
        ("deploy", "limit_fraction", 0.0, r"deploy needs .*0 < limit_fraction <= 1"),
        ("dance", "smoothing_s", 0.1, r"dance: unknown key\(s\) smoothing_s"),
        ("other_music", "seconds", 1, r"params\.yaml: other_music: seconds must be 4 to 600"),
        ("other_music", "swing", 2, r"other_music: unknown key\(s\) swing"),
        ("other_music", "jobs", -2, r"params\.yaml: other_music: jobs must be 0 \(all cores\) or more"),
        ("other_music", "selection_seed", -1, r"params\.yaml: other_music: seed and selection_seed must be 0 or more"),
        ("other_music", "selection_songs", 0, r"params\.yaml: other_music: selection_songs must be 1 or more"),
        ("report", "video_fps", 2.5, r"report\.video_fps must be an integer"),
    ],
)
def test_every_section_names_a_bad_key(where: str, key: str, value: object, message: str) -> None:
    params = committed_params()
    node = params
    for name in filter(None, where.split(".")):
        node = node[name]
    node[key] = value
    with pytest.raises(ValueError, match=message):
        ProjectConfig.from_params(params)


def test_yaml_reads_1e_4_as_a_string_and_a_float_field_takes_it() -> None:
    assert ProjectConfig.from_params(yaml.safe_load("train:\n  lr: 1e-4")).train.lr == pytest.approx(1e-4)


@pytest.mark.slow
def test_the_params_stage_gives_one_line_for_a_typo(tmp_path: Path) -> None:
    bad = tmp_path / "params.yaml"
    bad.write_text((REPO / "params.yaml").read_text().replace("  velocity_weight:", "  velocity_wieght:", 1))
    result = subprocess.run(
        [sys.executable, str(REPO / "stages" / "params.py"), "--params", str(bad)], capture_output=True, text=True
    )
    assert result.returncode == 2
    assert "train: unknown key(s) velocity_wieght" in result.stderr and "Traceback" not in result.stderr
    good = subprocess.run(
        [sys.executable, str(REPO / "stages" / "params.py"), "--params", str(REPO / "params.yaml")],
        capture_output=True,
        text=True,
    )
    assert good.returncode == 0, good.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["synth", "--out", "{tmp}/set", "--seconds", "100000"], r"data\.synthetic\.seconds must be .* <= 600"),
        (["synth", "--out", "{tmp}/set", "--seconds", "nan"], r"data\.synthetic\.seconds"),
        (["synth", "--out", "{tmp}/set", "--sample-rate", "10000000"], r"sample_rate must be 8000 to 192000 Hz"),
        (
            ["features", "{song}", "--out", "{tmp}/f.parquet", "--fps", "inf"],
            r"features\.fps must be a positive number of at most 1000",
        ),
        (
            ["features", "{song}", "--out", "{tmp}/f.parquet", "--fps", "1000000"],
            r"features\.fps must be a positive number of at most 1000",
        ),
    ],
)
def test_numbers_that_would_take_unbounded_memory_are_refused(
    args: list[str], message: str, tmp_path: Path, synthetic_root: Path, capsys
) -> None:
    song = sorted((synthetic_root / "audio").glob("*.wav"))[0]
    args = [a.format(tmp=tmp_path, song=song) for a in args]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert list(tmp_path.iterdir()) == []
