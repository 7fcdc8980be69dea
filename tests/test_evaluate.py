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
from mdlt.audio import FeatureConfig, Normaliser, with_weak_edge_beats
from mdlt.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from mdlt.project import ProjectConfig
from mdlt.cli import main as cli_main
from mdlt.data.schema import ANGLE_COLUMNS, FEATURE_COLUMNS, beat_frames, read_table, write_table
from mdlt.baselines import mean_pose, nearest_neighbour, random_dance
from mdlt.evaluate import EvalConfig, evaluate_files
from mdlt.folds import write_folds
from mdlt.generate import (SmoothingConfig, WideningConfig, arm_dynamics, dance_spread, ease_into_beats, generate,
                           widen_slow_moves)
from mdlt.robot import RobotConfig
from mdlt.models import build_model, read_model_config

FPS = 60
NOT_WIDENED = WideningConfig(floor=0.0)
TINY_TRANSFORMER = {"d_model": 16, "encoder_layers": 1, "decoder_layers": 1, "heads": 2, "feedforward": 32,
                    "dropout": 0.0, "context": 8, "max_positions": 400}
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
        angles = np.stack([(0.2 + 0.03 * k) * np.cos(phase), 0.5 - 0.2 * np.cos(phase),
                           1.0 + 0.3 * np.cos(phase), np.full(n, 0.1 * k)], axis=1)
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
    return Checkpoint("transformer", dict(TINY_TRANSFORMER), model.state_dict(), normaliser.to_dict(),
                      dataclasses.asdict(FeatureConfig(fps=FPS)), sorted(train_tracks), sorted(select_tracks),
                      "select", step=7)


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
    folds = write_folds(TRACKS, "aistpp-all", root / "folds.json")
    save_checkpoint(_checkpoint(pairs, folds[1]["train"], folds[1]["select"]), root / "best.pt")
    return {"root": root, "pairs": root / "pairs.parquet", "folds": root / "folds.json", "model": root / "best.pt"}


@pytest.fixture(scope="module")
def evaluated(files: dict[str, Path]) -> dict:
    out, angles = files["root"] / "eval.json", files["root"] / "eval.parquet"
    evaluate_files(files["model"], files["pairs"], folds_path=files["folds"], fold=1, out=out,  # the model as generated:
                   angles_out=angles, config=EvalConfig(smoothing_s=0.0, dynamics_fraction=0.0, beat_easing=0.0, widening=NOT_WIDENED),
                   progress=False)  # raw: smoothing, dynamics, widening and easing have their own tests
    return {"result": json.loads(out.read_text()), "angles": read_table(angles, "angles")}


def test_every_method_is_scored_on_the_fold_tracks(evaluated: dict) -> None:
    result = evaluated["result"]
    assert result["fold"] == "all-1" and result["variant"] == "transformer" and result["step"] == 7
    assert [t["track"] for t in result["tracks"]] == ["mBR1", "mHO1"]
    assert set(result["methods"]) == {"model", "model_sliding", "mean_pose", "random_dance", "nearest_neighbour",
                                      "ground_truth"}
    assert result["generation"] == "crossfade" and result["scored"] == "test" and result["selection"] == "select"
    for method in result["methods"].values():
        assert set(method["per_track"]) == {"mBR1", "mHO1"}
        assert set(method["genres"]) == {"BR", "HO"}
        assert method["all"]["clips"] == 4  # 2 tracks of 4-4.5 s in 2 s clips
        per_track = [method["per_track"][t]["aje"] for t in ("mBR1", "mHO1")]
        assert method["all"]["aje"] == pytest.approx(np.mean(per_track))
        assert method["genres"]["BR"]["aje"] == pytest.approx(per_track[0])
    truth = result["methods"]["ground_truth"]["all"]
    assert truth["aje"] == 0.0 and truth["fid"] == pytest.approx(0.0, abs=1e-6)
    assert truth["fid_k"] == pytest.approx(0.0, abs=1e-6)
    assert truth["bas"] > 0.9  # the true arm turns on the beat
    assert truth["over_velocity"] == 0.0


def test_baselines_are_what_they_claim(files: dict[str, Path], evaluated: dict) -> None:
    pairs = _pairs()
    result = evaluated["result"]
    true = {t: pairs.loc[pairs.track == t, list(ANGLE_COLUMNS)].to_numpy(np.float64) for t in TRACKS}
    train = [true[t] for t in result["train_tracks"]]
    pose = mean_pose(train)
    for track in ("mBR1", "mHO1"):
        expected = metrics.aje(np.tile(pose, (len(true[track]), 1)), true[track])
        assert result["methods"]["mean_pose"]["per_track"][track]["aje"] == pytest.approx(expected)
        assert result["methods"]["mean_pose"]["per_track"][track]["over_velocity"] == 0.0
    # random dance: seeded, an unbroken stretch of a training dance at least as long as the track
    draws = random_dance(train, [len(true["mBR1"]), len(true["mHO1"])], np.random.default_rng(0))
    for q in draws:
        if any(len(d) >= len(q) for d in train):
            assert any(np.array_equal(q, d[s:s + len(q)]) for d in train for s in range(len(d) - len(q) + 1))
    assert any(len(d) >= len(true["mBR1"]) for d in train)  # so the check above ran at least once
    # no training dance long enough: one is tiled from its start
    (tiled,) = random_dance(train, [1000], np.random.default_rng(0))
    assert len(tiled) == 1000 and any(np.array_equal(tiled[:len(d)], d) and np.array_equal(tiled[len(d):2 * len(d)], d)
                                      for d in train)
    for track, q in zip(("mBR1", "mHO1"), draws):
        assert result["methods"]["random_dance"]["per_track"][track]["aje"] == pytest.approx(metrics.aje(q, true[track]))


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


def test_generated_angles_are_written_in_the_angles_schema(files: dict[str, Path], evaluated: dict) -> None:
    from mdlt.checkpoint import load_checkpoint

    table = evaluated["angles"]
    assert sorted(table["track"].unique()) == ["mBR1", "mHO1"]
    checkpoint = load_checkpoint(files["model"])
    pairs = _pairs()
    features = pairs.loc[pairs.track == "mHO1", list(FEATURE_COLUMNS)].to_numpy()
    model, audio = checkpoint.build_model(), [checkpoint.build_normaliser().transform(features)]
    (expected,) = generate(model, audio, device="cpu", progress=False, generation="crossfade")
    got = table.loc[table.track == "mHO1", list(ANGLE_COLUMNS)].to_numpy()
    assert np.allclose(got, expected, atol=1e-5)
    # The same checkpoint generated the paper's way, scored beside it (an inference setting).
    (sliding,) = generate(model, audio, device="cpu", progress=False, generation="sliding")
    true = pairs.loc[pairs.track == "mHO1", list(ANGLE_COLUMNS)].to_numpy(np.float64)
    assert not np.allclose(sliding, expected, atol=1e-3)
    assert evaluated["result"]["methods"]["model_sliding"]["per_track"]["mHO1"]["aje"] == pytest.approx(
        metrics.aje(sliding.astype(np.float64), true), rel=1e-5)
    q = got.astype(np.float64)
    assert evaluated["result"]["methods"]["model"]["per_track"]["mHO1"]["aje"] == pytest.approx(
        metrics.aje(q, pairs.loc[pairs.track == "mHO1", list(ANGLE_COLUMNS)].to_numpy(np.float64)), rel=1e-5)


def test_dishonest_evaluations_are_refused(files: dict[str, Path]) -> None:
    from mdlt.folds import read_folds

    fold = read_folds(files["folds"])[1]
    with pytest.raises(ValueError, match="training tracks"):
        evaluate_files(files["model"], files["pairs"], tracks=fold["train"][:1], progress=False)
    with pytest.raises(ValueError, match="selection tracks the checkpoint was chosen on"):
        evaluate_files(files["model"], files["pairs"], tracks=[fold["select"][0], "mHO1"], progress=False)
    with pytest.raises(ValueError, match="train tracks are not those of fold all-0"):
        evaluate_files(files["model"], files["pairs"], folds_path=files["folds"], fold=0, progress=False)
    # Tuning may look at the selection pieces, when it says so; the result says what was scored.
    tuned = evaluate_files(files["model"], files["pairs"], tracks=fold["select"][:1], progress=False,
                           allow_select=True, config=EvalConfig(generation=("crossfade",)))
    assert tuned["scored"] == "select" and "model_sliding" not in tuned["methods"]
    with pytest.raises(ValueError, match="not in the pairs table"):
        evaluate_files(files["model"], files["pairs"], tracks=["mJS1"], progress=False)
    with pytest.raises(ValueError, match=r"evaluate: unknown key\(s\)"):
        ProjectConfig.from_params({"evaluate": {"seeds": 1}})
    for bad in (["smooth"], [], ["sliding", "sliding"]):
        with pytest.raises(ValueError, match="evaluate.generation"):
            ProjectConfig.from_params({"evaluate": {"generation": bad}})


def test_cli_evaluate_prints_a_table_and_writes_json(files: dict[str, Path], capsys: pytest.CaptureFixture) -> None:
    out = files["root"] / "cli.json"
    code = cli_main(["evaluate", "--model", str(files["model"]), "--pairs", str(files["pairs"]),
                     "--tracks", "mHO1", "--out", str(out), "--params", str(files["root"] / "absent.yaml"),
                     "--generation", "sliding"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "nearest_neighbour" in printed and "fid_k" in printed
    result = json.loads(out.read_text())
    assert [t["track"] for t in result["tracks"]] == ["mHO1"] and result["generation"] == "sliding"
    assert "model_crossfade" not in result["methods"]
    assert cli_main(["evaluate", "--model", str(files["root"] / "none.pt"), "--pairs", str(files["pairs"])]) == 2


def test_generation_within_the_arm_dynamics_is_scored_feasible(files: dict[str, Path], evaluated: dict) -> None:
    config = EvalConfig(smoothing_s=0.0, dynamics_fraction=0.8, beat_easing=0.0, widening=NOT_WIDENED)
    result = evaluate_files(files["model"], files["pairs"], folds_path=files["folds"], fold=1, config=config,
                            progress=False)
    raw, kept = evaluated["result"]["methods"]["model"]["all"], result["methods"]["model"]["all"]
    assert raw["over_acceleration"] > 0.05  # the untrained model's own poses are far from feasible
    assert kept["over_velocity"] == 0 and kept["over_acceleration"] == 0
    assert kept["jerk"] < 0.5 * raw["jerk"] and kept["aje"] != pytest.approx(raw["aje"])


def test_smoothing_is_scored_beside_the_unsmoothed_generation(files: dict[str, Path], evaluated: dict) -> None:
    config = EvalConfig(smoothing_s=0.05, dynamics_fraction=0.0, beat_easing=0.0, widening=NOT_WIDENED)
    result = evaluate_files(files["model"], files["pairs"], folds_path=files["folds"], fold=1, config=config,
                            progress=False)
    methods = result["methods"]
    # The same generation as the default run, before smoothing; smoothed, it is far less jerky.
    assert methods["model_unsmoothed"]["all"]["aje"] == pytest.approx(evaluated["result"]["methods"]["model"]["all"]["aje"])
    assert methods["model"]["all"]["jerk"] < 0.5 * methods["model_unsmoothed"]["all"]["jerk"]
    assert result["config"]["smoothing_s"] == {"transformer": 0.05, "mamba": 0.05}  # one number sets both


def test_smoothing_is_the_checkpoints_variants(files: dict[str, Path], evaluated: dict) -> None:
    # The test checkpoint is MDLT-T's: MDLT-M's σ does not touch it, its own does.
    raw = evaluated["result"]["methods"]["model"]["all"]
    for sigmas, smoothed in (({"transformer": 0.0, "mamba": 0.05}, False), ({"transformer": 0.05, "mamba": 0.0}, True)):
        config = EvalConfig(smoothing_s=SmoothingConfig(**sigmas), dynamics_fraction=0.0, beat_easing=0.0,
                            widening=NOT_WIDENED)
        result = evaluate_files(files["model"], files["pairs"], folds_path=files["folds"], fold=1, config=config,
                                progress=False)
        methods = result["methods"]
        assert ("model_unsmoothed" in methods) is smoothed
        assert (methods["model"]["all"]["jerk"] < 0.5 * raw["jerk"]) is smoothed
        assert result["config"]["smoothing_s"] == sigmas


def test_beat_easing_is_scored_beside_the_models_own_timing(files: dict[str, Path], evaluated: dict) -> None:
    config = EvalConfig(smoothing_s=0.0, dynamics_fraction=0.0, beat_easing=1.0, widening=NOT_WIDENED)
    angles = files["root"] / "eased.parquet"
    result = evaluate_files(files["model"], files["pairs"], folds_path=files["folds"], fold=1, config=config,
                            angles_out=angles, progress=False)
    methods, raw = result["methods"], evaluated["result"]["methods"]["model"]["all"]
    # Not eased (nor smoothed) is the default run's generation; the eased dance slows into every beat.
    for other in ("model_not_eased", "model_unsmoothed"):
        assert methods[other]["all"]["aje"] == pytest.approx(raw["aje"])
    assert methods["model"]["all"]["bas"] > max(0.6, raw["bas"] + 0.3)  # 0.76 against 0.31 when written
    assert methods["model"]["all"]["aje"] != pytest.approx(raw["aje"])
    pairs = read_table(files["pairs"], "pairs")
    # The random dance is also scored eased the same way (what the easing brings without a model): the same
    # draws, each eased into its track's beats within the UR3's limits.
    assert "random_dance_eased" not in evaluated["result"]["methods"]  # not eased: not scored
    true = {t: pairs.loc[pairs.track == t].sort_values("frame") for t in TRACKS}
    train = [true[t][list(ANGLE_COLUMNS)].to_numpy(np.float64) for t in result["train_tracks"]]
    draws = random_dance(train, [len(true["mBR1"]), len(true["mHO1"])], np.random.default_rng(0))
    limits = arm_dynamics(RobotConfig(), 1.0, FPS)
    for track, q in zip(("mBR1", "mHO1"), draws):
        beats = with_weak_edge_beats(true[track]["onset"].to_numpy(), beat_frames(true[track]["beat"]), FeatureConfig())
        expected = ease_into_beats(q, beats, 1.0, limits)
        target = true[track][list(ANGLE_COLUMNS)].to_numpy(np.float64)
        assert not np.allclose(expected, q)
        scores = methods["random_dance_eased"]["per_track"][track]
        assert scores["aje"] == pytest.approx(metrics.aje(expected, target))
        assert scores["aje"] != pytest.approx(methods["random_dance"]["per_track"][track]["aje"])
    assert methods["random_dance_eased"]["all"]["bas"] > methods["random_dance"]["all"]["bas"]  # a true dance: 0.62, 0.61
    # Every beat keeps the pose generated for it.
    eased, made = read_table(angles, "angles"), evaluated["angles"]
    for track in ("mBR1", "mHO1"):
        beats = np.flatnonzero(pairs[pairs["track"] == track].sort_values("frame")["beat"].to_numpy() > 0.5)
        assert len(beats) > 3
        pick = [f"q{j}" for j in range(1, 5)]
        np.testing.assert_allclose(eased[eased["track"] == track][pick].to_numpy()[beats],
                                   made[made["track"] == track][pick].to_numpy()[beats], atol=1e-6)



def test_widening_is_scored_beside_the_models_own_amplitude(files: dict[str, Path]) -> None:
    # The untrained model jitters over more than the training dances' spread (a motion wide enough stays
    # as it is); with its output layer scaled down it hardly moves, as a trained one on unlike music.
    quiet = load_checkpoint(files["model"])
    quiet.state_dict["head.weight"] = 0.02 * quiet.state_dict["head.weight"]
    quiet_path = save_checkpoint(quiet, files["root"] / "quiet.pt")
    made = {}
    for floor in (0.0, 0.8):
        config = EvalConfig(smoothing_s=0.05, dynamics_fraction=0.0, beat_easing=0.0,
                            widening=WideningConfig(floor, 1.0, 100.0))
        made[floor] = files["root"] / f"widened-{floor}.parquet"
        result = evaluate_files(quiet_path, files["pairs"], folds_path=files["folds"], fold=1, config=config,
                                angles_out=made[floor], progress=False)
        if floor:
            methods = result["methods"]
            assert methods["model_not_widened"]["all"]["aje"] == pytest.approx(plain["aje"])
            assert methods["model"]["all"]["aje"] != pytest.approx(plain["aje"])
            assert result["config"]["widening"] == {"floor": 0.8, "seconds": 1.0, "max_gain": 100.0}
        else:
            plain = result["methods"]["model"]["all"]
            assert "model_not_widened" not in result["methods"]
    # The headline is each piece's own generation widened to the training dances' spread, within the
    # UR3's limits (widen_slow_moves' own behaviour has its tests in test_generate.py).
    pairs = read_table(files["pairs"], "pairs")
    train = [g.sort_values("frame")[list(ANGLE_COLUMNS)].to_numpy() for _, g in
             pairs[pairs["track"].isin(result["train_tracks"])].groupby("track")]
    limits = arm_dynamics(RobotConfig(), 1.0, FPS)
    widened, own = read_table(made[0.8], "angles"), read_table(made[0.0], "angles")
    for track in ("mBR1", "mHO1"):
        new, old = (t[t["track"] == track][list(ANGLE_COLUMNS)].to_numpy(np.float64) for t in (widened, own))
        expected = widen_slow_moves(old, dance_spread(train), config.widening, FPS, limits)
        np.testing.assert_allclose(new, expected, atol=1e-6)
        assert np.linalg.norm(new.std(axis=0)) > 1.2 * np.linalg.norm(old.std(axis=0))
