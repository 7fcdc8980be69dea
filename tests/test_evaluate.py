"""The evaluate stage's library (SPEC §6): a checkpoint and three baselines scored on held-out tracks."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from mdlt import metrics
from mdlt.audio import FeatureConfig, Normaliser
from mdlt.baselines import mean_pose, nearest_neighbour, random_dance
from mdlt.checkpoint import Checkpoint, save_checkpoint
from mdlt.cli import main as cli_main
from mdlt.data.schema import ANGLE_COLUMNS, FEATURE_COLUMNS, read_table, write_table
from mdlt.deploy import DeployConfig, deploy_piece
from mdlt.evaluate import LAYERS, TRACK_METRICS, evaluate_files, summary
from mdlt.folds import FoldsConfig, write_folds
from mdlt.generate import generate
from mdlt.models import build_model, read_model_config
from mdlt.project import ProjectConfig
from mdlt.robot import RobotConfig

FPS = 60
TINY_TRANSFORMER = {
    "d_model": 16,
    "encoder_layers": 1,
    "decoder_layers": 1,
    "heads": 2,
    "feedforward": 32,
    "dropout": 0.0,
    "context": 8,
    "max_positions": 400,
}
TRACKS = [f"m{g}{i}" for g in ("BR", "HO") for i in range(3)]


def _pairs(seed: int = 0) -> pd.DataFrame:
    """6 tracks of 4-5 s: a beat every 30 (BR) or 24 (HO) frames marked in `beat` and `onset`, and an
    arm that turns round on every beat, within the UR3's limits, with a track-specific amplitude; the other
    features are noise."""
    rng = np.random.default_rng(seed)
    tables = []
    for k, track in enumerate(TRACKS):
        n = 240 + 12 * k
        period = 30 if "BR" in track else 24
        frame = np.arange(n)
        features = rng.normal(size=(n, len(FEATURE_COLUMNS))).astype(np.float32)
        beat = (frame % period == period // 2).astype(np.float32)
        features[:, FEATURE_COLUMNS.index("beat")] = beat
        features[:, FEATURE_COLUMNS.index("onset")] = 5 * beat
        phase = np.pi * (frame - period // 2) / period  # turns on every beat
        angles = np.stack(
            [
                (0.2 + 0.03 * k) * np.cos(phase),
                0.5 - 0.2 * np.cos(phase),
                1.0 + 0.3 * np.cos(phase),
                np.full(n, 0.1 * k),
            ],
            axis=1,
        )
        table = pd.DataFrame(features, columns=FEATURE_COLUMNS)
        table[list(ANGLE_COLUMNS)] = metrics.wrap_angle(angles).astype(np.float32)
        table.insert(0, "t", frame / FPS)
        table.insert(0, "frame", frame)
        table.insert(0, "genre", track[1:3])
        table.insert(0, "track", track)
        tables.append(table)
    return pd.concat(tables, ignore_index=True)


def _checkpoint(pairs: pd.DataFrame, train_tracks: list[str], select_tracks: list[str]) -> Checkpoint:
    """An untrained tiny MDLT-T with the normaliser fitted on the training tracks only."""
    torch.manual_seed(0)
    model = build_model("transformer", read_model_config("transformer", TINY_TRANSFORMER))
    normaliser = Normaliser.fit_tracks(pairs, train_tracks)
    return Checkpoint(
        "transformer",
        dict(TINY_TRANSFORMER),
        model.state_dict(),
        normaliser.to_dict(),
        dataclasses.asdict(FeatureConfig(fps=FPS)),
        sorted(train_tracks),
        sorted(select_tracks),
        "select",
        step=7,
    )


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """Frame-by-frame generation of a tiny model is all overhead: on a busy 2-core machine more intra-op
    threads only contend (35 s instead of 5 s for this module's evaluation)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("evaluate")
    pairs = _pairs()
    write_table(pairs, root / "pairs.parquet", "pairs")
    folds = write_folds(TRACKS, "aistpp-all", root / "folds.json", FoldsConfig(select_pieces=[2]))  # test pieces 0, 1
    save_checkpoint(_checkpoint(pairs, folds[1]["train"], folds[1]["select"]), root / "best.pt")
    return {"root": root, "pairs": root / "pairs.parquet", "folds": root / "folds.json", "model": root / "best.pt"}


def _dancers(pairs: pd.DataFrame) -> pd.DataFrame:
    """A second dancer for every track: the first's dance a little delayed and scaled, 10 frames shorter."""
    parts = []
    for track, rows in pairs.groupby("track"):
        q = rows[list(ANGLE_COLUMNS)].to_numpy(np.float64)
        other = 0.9 * np.roll(q, 3, axis=0)[:-10]
        part = pd.DataFrame(other.astype(np.float32), columns=list(ANGLE_COLUMNS))
        part.insert(0, "t", np.arange(len(other)) / FPS)
        part.insert(0, "frame", np.arange(len(other)))
        part.insert(0, "dancer", f"{track}-d2")
        part.insert(0, "track", track)
        parts.append(part)
    return pd.concat(parts, ignore_index=True)


@pytest.fixture(scope="module")
def evaluated(files: dict[str, Path]) -> dict:
    root = files["root"]
    write_table(_dancers(_pairs()), root / "dancers.parquet", "dancers")
    out, angles, deployed = root / "eval.json", root / "eval.parquet", root / "eval.deployed.parquet"
    evaluate_files(
        files["model"],
        files["pairs"],
        folds_path=files["folds"],
        fold=1,
        out=out,
        angles_out=angles,
        deployed_out=deployed,
        dancers_path=root / "dancers.parquet",
        progress=False,
    )
    return {
        "result": json.loads(out.read_text()),
        "angles": read_table(angles, "angles"),
        "deployed": read_table(deployed, "angles"),
    }


def _rows(result: dict, method: str, layer: str) -> dict[str, dict]:
    return {r["track"]: r for r in result["rows"] if r["method"] == method and r["layer"] == layer}


def test_every_method_is_scored_on_the_fold_tracks_in_both_layers(evaluated: dict) -> None:
    result = evaluated["result"]
    assert result["fold"] == "all-1" and result["variant"] == "transformer" and result["step"] == 7
    assert [t["track"] for t in result["tracks"]] == ["mBR1", "mHO1"]
    assert result["methods"] == [
        "model",
        "model_sliding",
        "mean_pose",
        "random_dance",
        "nearest_neighbour",
        "second_dancer",
        "ground_truth",
    ]
    assert result["generation"] == "crossfade" and result["scored"] == "test" and result["selection"] == "select"
    assert len(result["rows"]) == len(result["methods"]) * 2 * len(LAYERS)
    assert all(set(TRACK_METRICS) <= set(r) for r in result["rows"])
    truth = summary(result, "own")["ground_truth"]
    assert truth["aje"] == 0.0 and truth["fid"] == pytest.approx(0.0, abs=1e-6) and truth["range"] == 1.0
    assert truth["bas_music"] > 0.9 and truth["beat_lock"] > 0.5  # turns on the beat (exact turns tie: no bas_motion)
    assert truth["over_velocity"] == 0.0
    # Every method's deployment: the share of frames each step of the chain changed.
    assert set(result["changed"]) == set(result["methods"])
    assert list(result["changed"]["model"]) == ["project", "smooth", "widen", "ease", "filter"]


def test_own_is_generate_and_deployed_is_the_chain_that_mdlt_dance_runs(
    files: dict[str, Path], evaluated: dict
) -> None:
    from mdlt.checkpoint import load_checkpoint

    checkpoint = load_checkpoint(files["model"])
    pairs = _pairs()
    rows = pairs.loc[pairs.track == "mHO1"]
    features = rows[list(FEATURE_COLUMNS)].to_numpy(np.float64)
    model, audio = checkpoint.build_model(), [checkpoint.build_normaliser().transform(features)]
    with torch.no_grad():
        (expected,) = generate(model, audio, device="cpu", progress=False, generation="crossfade")
    own = evaluated["angles"].loc[evaluated["angles"].track == "mHO1", list(ANGLE_COLUMNS)].to_numpy()
    np.testing.assert_allclose(own, expected, atol=1e-5)  # batched with the other piece: float rounding
    # deployed = deploy_piece (what `mdlt dance` runs: tests/test_dance.py) of that own output
    recipe = checkpoint.feature_recipe()
    raw = rows[list(recipe.columns)].to_numpy(np.float64)
    chain, _ = deploy_piece(own.astype(np.float64), raw, recipe, RobotConfig(), DeployConfig(), checkpoint.dance_spread)
    got = evaluated["deployed"].loc[evaluated["deployed"].track == "mHO1", list(ANGLE_COLUMNS)].to_numpy()
    np.testing.assert_allclose(got, chain.poses.astype(np.float32), atol=1e-5)
    true = rows[list(ANGLE_COLUMNS)].to_numpy(np.float64)
    result = evaluated["result"]
    assert _rows(result, "model", "own")["mHO1"]["aje"] == pytest.approx(
        metrics.aje(own.astype(np.float64), true), rel=1e-5
    )
    (sliding,) = generate(model, audio, device="cpu", progress=False, generation="sliding")
    assert not np.allclose(sliding, expected, atol=1e-3)  # the same checkpoint generated the paper's way
    assert _rows(result, "model_sliding", "own")["mHO1"]["aje"] == pytest.approx(
        metrics.aje(sliding.astype(np.float64), true), rel=1e-5
    )


def test_baselines_are_what_they_claim(files: dict[str, Path], evaluated: dict) -> None:
    pairs = _pairs()
    result = evaluated["result"]
    true = {t: pairs.loc[pairs.track == t, list(ANGLE_COLUMNS)].to_numpy(np.float64) for t in TRACKS}
    train = [true[t] for t in result["train_tracks"]]
    pose = mean_pose(train)
    for track in ("mBR1", "mHO1"):
        expected = metrics.aje(np.tile(pose, (len(true[track]), 1)), true[track])
        assert _rows(result, "mean_pose", "own")[track]["aje"] == pytest.approx(expected)
        assert _rows(result, "mean_pose", "own")[track]["over_velocity"] == 0.0
        # the second dancer: the dancers table's, its missing last frames holding its last pose
        other = 0.9 * np.roll(true[track], 3, axis=0)[:-10]
        held = np.concatenate([other, np.repeat(other[-1:], 10, axis=0)]).astype(np.float32).astype(np.float64)
        assert _rows(result, "second_dancer", "own")[track]["aje"] == pytest.approx(
            metrics.aje(held, true[track]), rel=1e-6
        )
    # random dance: seeded, an unbroken stretch of a training dance at least as long as the track
    draws = random_dance(train, [len(true["mBR1"]), len(true["mHO1"])], np.random.default_rng(0))
    for q in draws:
        if any(len(d) >= len(q) for d in train):
            assert any(np.array_equal(q, d[s : s + len(q)]) for d in train for s in range(len(d) - len(q) + 1))
    assert any(len(d) >= len(true["mBR1"]) for d in train)  # so the check above ran at least once
    (tiled,) = random_dance(train, [1000], np.random.default_rng(0))  # none long enough: one tiled from its start
    assert len(tiled) == 1000 and any(
        np.array_equal(tiled[: len(d)], d) and np.array_equal(tiled[len(d) : 2 * len(d)], d) for d in train
    )
    for track, q in zip(("mBR1", "mHO1"), draws):
        assert _rows(result, "random_dance", "own")[track]["aje"] == pytest.approx(metrics.aje(q, true[track]))


@pytest.mark.xfail(
    strict=True,
    reason="issue 46, not met: on this fixture (2 training pieces per genre) FID_k against the training "
    "clips ranks the mean pose (16.1) below the ground truth (17.6); and a random dance, being training "
    "motion, scores at or below the truth against a training reference (embedded set: 6.3 against 8.8)",
)
def test_fid_k_against_the_training_dances_tells_standing_from_dancing(evaluated: dict) -> None:
    """Standing still scores worse than a random dance, and both worse than the true dance (which is of
    the training dances' kind): the reference is the fold's training clips, not the test clips."""
    own = summary(evaluated["result"], "own")
    assert own["mean_pose"]["fid_k"] > own["random_dance"]["fid_k"] > own["ground_truth"]["fid_k"]


def test_beat_lock_tells_the_true_dance_from_a_random_one_and_standing(evaluated: dict) -> None:
    """The true dance locks to its music's beats well above a random training dance; standing still has
    no range and no beats."""
    own = summary(evaluated["result"], "own")
    assert own["ground_truth"]["beat_lock"] > own["random_dance"]["beat_lock"] + 0.3
    assert own["mean_pose"]["range"] == pytest.approx(0.0, abs=1e-9)


def test_circular_mean_pose_crosses_pi() -> None:
    frames = [np.array([[np.pi - 0.1], [-np.pi + 0.1]])]
    assert abs(metrics.wrap_angle(mean_pose(frames) - np.pi)[0]) < 1e-9  # plain mean would say 0


def test_nearest_neighbour_retrieves_the_matching_training_window() -> None:
    rng = np.random.default_rng(5)
    train_features = [rng.normal(size=(100, 6)), rng.normal(size=(80, 6))]
    train_angles = [rng.normal(size=(100, 4)), rng.normal(size=(80, 4))]
    # the query replays frames 30..79 of track 1, then 10..39 of track 0
    query = np.concatenate([train_features[1][30:80], train_features[0][10:40]])
    (found,) = nearest_neighbour(train_features, train_angles, [query], window=25)
    assert np.array_equal(found, np.concatenate([train_angles[1][30:80], train_angles[0][10:40]]))


def test_dishonest_evaluations_are_refused(files: dict[str, Path]) -> None:
    from mdlt.folds import read_folds

    fold = read_folds(files["folds"])[1]
    with pytest.raises(ValueError, match="training tracks"):
        evaluate_files(files["model"], files["pairs"], tracks=fold["train"][:1], progress=False)
    with pytest.raises(ValueError, match="train tracks are not those of fold all-0"):
        evaluate_files(files["model"], files["pairs"], folds_path=files["folds"], fold=0, progress=False)
    with pytest.raises(ValueError, match="not in the pairs table"):
        evaluate_files(files["model"], files["pairs"], tracks=["mJS1"], progress=False)
    with pytest.raises(ValueError, match=r"evaluate: unknown key\(s\)"):
        ProjectConfig.from_params({"evaluate": {"seeds": 1}})
    for bad in (["smooth"], [], ["sliding", "sliding"]):
        with pytest.raises(ValueError, match="evaluate.generation"):
            ProjectConfig.from_params({"evaluate": {"generation": bad}})


def test_cli_evaluate_prints_a_table_and_writes_json(files: dict[str, Path], capsys: pytest.CaptureFixture) -> None:
    out = files["root"] / "cli.json"
    code = cli_main(
        [
            "evaluate",
            "--model",
            str(files["model"]),
            "--pairs",
            str(files["pairs"]),
            "--tracks",
            "mHO1",
            "--out",
            str(out),
            "--params",
            str(files["root"] / "absent.yaml"),
            "--generation",
            "sliding",
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "nearest_neighbour" in printed and "fid_k" in printed and "deployed" in printed
    result = json.loads(out.read_text())
    assert [t["track"] for t in result["tracks"]] == ["mHO1"] and result["generation"] == "sliding"
    assert "model_crossfade" not in result["methods"] and "second_dancer" not in result["methods"]
    assert cli_main(["evaluate", "--model", str(files["root"] / "none.pt"), "--pairs", str(files["pairs"])]) == 2


def test_the_second_dancer_is_scored_on_the_pieces_that_have_one(files: dict[str, Path], tmp_path: Path) -> None:
    """A piece only one dancer danced has no second-dancer row; the fold's other pieces keep theirs."""
    dancers = _dancers(_pairs())
    write_table(dancers[dancers["track"] == "mBR1"], tmp_path / "dancers.parquet", "dancers")
    out = tmp_path / "eval.json"
    evaluate_files(
        files["model"],
        files["pairs"],
        folds_path=files["folds"],
        fold=1,
        out=out,
        dancers_path=tmp_path / "dancers.parquet",
        progress=False,
    )
    result = json.loads(out.read_text())
    for layer in ("own", "deployed"):
        assert set(_rows(result, "second_dancer", layer)) == {"mBR1"}
        assert set(_rows(result, "ground_truth", layer)) == {"mBR1", "mHO1"}
