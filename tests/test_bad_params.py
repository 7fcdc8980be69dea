"""Bad values in params.yaml sections: a one-line ValueError naming the key, before any work is done."""

from __future__ import annotations

from pathlib import Path

import pytest

from mdlt.cli import main
from mdlt.data.synthetic import SynthConfig
from mdlt.models import config_from_params
from mdlt.train import TrainConfig


@pytest.mark.parametrize(("variant", "key", "value"), [
    ("transformer", "d_model", -4), ("transformer", "heads", True), ("transformer", "feedforward", 2.5),
    ("transformer", "dropout", 1.0), ("mamba", "d_state", 0), ("mamba", "expand", "2"), ("mamba", "dropout", -0.1),
])
def test_model_sizes_must_be_positive_integers(variant: str, key: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"model\.{variant}\.{key}"):
        config_from_params(variant, {key: value})


@pytest.mark.parametrize(("key", "value"), [("seed", 1.5), ("seed", -1), ("steps", True), ("batch_size", 16.0)])
def test_train_counts_must_be_integers(key: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"train\.{key}"):
        TrainConfig.from_params({key: value})


@pytest.mark.parametrize(("values", "message"), [
    ({"bogus": 1}, "unknown data.synthetic keys"), ({"seed": 1.5}, r"data\.synthetic\.seed"),
    ({"pieces": 2.5}, r"data\.synthetic\.pieces"), ({"seconds": [10, float("inf")]}, r"data\.synthetic\.seconds"),
])
def test_synthetic_section_is_checked(values: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        SynthConfig.from_params(values)


def test_model_info_gives_one_line_for_a_negative_width(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    params = tmp_path / "params.yaml"
    params.write_text((Path(__file__).resolve().parents[1] / "params.yaml").read_text()
                      .replace("d_model: 128", "d_model: -4", 1))
    assert main(["model-info", "--params", str(params)]) == 2
    err = capsys.readouterr().err
    assert "d_model must be a positive integer" in err and "Traceback" not in err


def test_show_pose_refuses_a_figure_name_it_would_not_honour(aistpp_sample: Path, tmp_path: Path) -> None:
    motion = aistpp_sample / "annotations" / "motions" / "gBR_sBM_cAll_d04_mBR2_ch08.pkl"
    assert main(["show-pose", str(motion), "--out", str(tmp_path / "pose.jpg")]) == 2
    assert not (tmp_path / "pose.jpg").exists()
