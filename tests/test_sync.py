"""Pairing audio frames with motion frames, on the real AIST++ keypoints2d timestamps."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mdlt.data.aistpp import AistppLayout, load_timestamps
from mdlt.data.schema import ANGLE_COLUMNS, FEATURE_COLUMNS, read_table, write_table
from mdlt.sync import nearest_frames, sync_tables, write_pairs


def features_of(track: str, n_frames: int, fps: float = 60.0, seed: int = 0) -> pd.DataFrame:
    """A features table of one track with random feature values, frame i at i / fps."""
    values = np.random.default_rng(seed).random((n_frames, len(FEATURE_COLUMNS)), dtype=np.float32)
    index = pd.DataFrame({"track": track, "frame": np.arange(n_frames, dtype=np.int64), "t": np.arange(n_frames) / fps})
    return pd.concat([index, pd.DataFrame(values, columns=list(FEATURE_COLUMNS))], axis=1)


def angles_of(track: str, times: np.ndarray) -> pd.DataFrame:
    """An angles table whose q1 encodes the motion frame index, so pairing can be read back."""
    n = len(times)
    table = pd.DataFrame({"track": track, "frame": np.arange(n, dtype=np.int64), "t": times.astype(np.float64)})
    for k, column in enumerate(ANGLE_COLUMNS):
        table[column] = (np.arange(n) * 1e-3 + k).astype(np.float32)
    return table


def paired_motion_frames(pairs: pd.DataFrame) -> np.ndarray:
    return np.round(pairs["q1"].to_numpy(np.float64) * 1e3).astype(int)


@pytest.fixture(scope="module")
def real_times(aistpp_sample: Path) -> np.ndarray:
    """Seconds of the 576 motion frames of a real AIST++ sequence (keypoints2d timestamps)."""
    path = AistppLayout(aistpp_sample).keypoints2d_path("gBR_sBM_cAll_d04_mBR2_ch08")
    return load_timestamps(path) * 1e-6


def brute_force_nearest(audio_t: np.ndarray, motion_t: np.ndarray) -> np.ndarray:
    return np.argmin(np.abs(audio_t[:, None] - motion_t[None, :]), axis=1)


def test_every_audio_frame_gets_the_nearest_motion_frame(real_times: np.ndarray) -> None:
    # Audio at 60 fps, offset by a third of a frame so that no tie decides the result.
    audio_t = np.arange(570) / 60.0 + 1 / 180
    assert np.array_equal(nearest_frames(audio_t, real_times), brute_force_nearest(audio_t, real_times))
    pairs, report = sync_tables(features_of("mBR2", 570), angles_of("mBR2", real_times), "aistpp")
    assert np.array_equal(paired_motion_frames(pairs), brute_force_nearest(pairs["t"].to_numpy(), real_times))
    assert report[0].frames == 570 and report[0].dropped == 0


def test_audio_longer_than_motion_drops_the_tail(real_times: np.ndarray) -> None:
    pairs, report = sync_tables(features_of("mBR2", 700), angles_of("mBR2", real_times), "aistpp")
    # The last motion frame (9.583 s) covers audio up to half a frame later: frames 0..575.
    assert len(pairs) == 576 and report[0].dropped == 700 - 576
    assert pairs["t"].max() <= real_times[-1] + 0.5 / 60
    assert paired_motion_frames(pairs)[-1] == 575
    # No pose is repeated to pad: every motion frame is used exactly once at equal rates.
    assert len(set(paired_motion_frames(pairs))) == 576


def test_motion_longer_than_audio_ends_with_the_audio(real_times: np.ndarray) -> None:
    pairs, report = sync_tables(features_of("mBR2", 300), angles_of("mBR2", real_times), "aistpp")
    assert len(pairs) == 300 and report[0].dropped == 0
    assert paired_motion_frames(pairs)[-1] == 299


def test_jittered_timestamps_still_pair_to_the_nearest(real_times: np.ndarray) -> None:
    jitter = np.random.default_rng(1).uniform(-0.006, 0.006, len(real_times))
    motion_t = np.sort(real_times + jitter)
    pairs, _ = sync_tables(features_of("mBR2", 560), angles_of("mBR2", motion_t), "aistpp")
    assert np.array_equal(paired_motion_frames(pairs), brute_force_nearest(pairs["t"].to_numpy(), motion_t))


def test_motion_at_30_fps_pairs_with_audio_at_60() -> None:
    pairs, _ = sync_tables(features_of("0001", 120), angles_of("0001", np.arange(60) / 30.0), "phantomdance")
    frames = paired_motion_frames(pairs)
    assert np.array_equal(frames, brute_force_nearest(pairs["t"].to_numpy(), np.arange(60) / 30.0))
    assert pairs["genre"].isna().all()


def test_tracks_missing_on_one_side_are_an_error(real_times: np.ndarray) -> None:
    features = pd.concat([features_of("mBR2", 100), features_of("mBR3", 100)], ignore_index=True)
    with pytest.raises(ValueError, match=r"only in features \['mBR3'\]"):
        sync_tables(features, angles_of("mBR2", real_times), "aistpp")


def test_write_pairs_and_sidecar(tmp_path: Path, real_times: np.ndarray) -> None:
    features = pd.concat([features_of("mBR2", 700), features_of("mJS2", 200, seed=1)], ignore_index=True)
    angles = pd.concat([angles_of("mBR2", real_times), angles_of("mJS2", real_times)], ignore_index=True)
    write_table(features, tmp_path / "f.parquet", "features")
    write_table(angles, tmp_path / "a.parquet", "angles")
    write_pairs(
        tmp_path / "f.parquet", tmp_path / "a.parquet", "aistpp", 60, tmp_path / "p.parquet", tmp_path / "p.json"
    )
    pairs = read_table(tmp_path / "p.parquet")
    assert list(pairs.columns[:4]) == ["track", "genre", "frame", "t"] and list(pairs.columns[-4:]) == list(
        ANGLE_COLUMNS
    )
    assert pairs.shape[1] == 4 + 438 + 4
    assert dict(pairs.groupby("genre")["track"].first()) == {"BR": "mBR2", "JS": "mJS2"}
    info = json.loads((tmp_path / "p.json").read_text())
    assert info["schema_version"] == 1 and info["fps"] == 60 and info["dropped_frames"] == 124
    assert info["per_track"] == {"mBR2": {"frames": 576, "dropped": 124}, "mJS2": {"frames": 200, "dropped": 0}}
    # Feature values are carried through unchanged.
    assert np.array_equal(
        pairs[pairs.track == "mJS2"][list(FEATURE_COLUMNS)].to_numpy(),
        features[features.track == "mJS2"][list(FEATURE_COLUMNS)].to_numpy(),
    )


def test_mdlt_sync_pairs_aistpp_tables_made_outside_dvc(aistpp_sample: Path, tmp_path: Path) -> None:
    """`mdlt retarget` names a track by its sequence; the features table by its music id."""
    from mdlt.cli import main

    sequence = "gBR_sBM_cAll_d04_mBR2_ch08"
    angles = tmp_path / "angles.parquet"
    assert (
        main(
            [
                "retarget",
                str(aistpp_sample / "annotations" / "motions" / f"{sequence}.pkl"),
                "--out",
                str(angles),
                "--params",
                str(tmp_path / "none.yaml"),
            ]
        )
        == 0
    )
    assert set(read_table(angles, "angles")["track"]) == {sequence}
    features = tmp_path / "features.parquet"
    write_table(features_of("mBR2", 570), features, "features")
    pairs = tmp_path / "pairs.parquet"
    assert (
        main(
            [
                "sync",
                "--features",
                str(features),
                "--angles",
                str(angles),
                "--dataset",
                "aistpp",
                "--fps",
                "60",
                "--out",
                str(pairs),
            ]
        )
        == 0
    )
    table = read_table(pairs, "pairs")
    assert set(table["track"]) == {"mBR2"} and set(table["genre"]) == {"BR"} and len(table) == 570
    assert json.loads(pairs.with_suffix(".json").read_text())["dataset"] == "aistpp"
    # Two dances to one music piece cannot both be paired with it.
    both = pd.concat(
        [read_table(angles, "angles"), read_table(angles, "angles").assign(track="gBR_sFM_cAll_d06_mBR2_ch21")]
    )
    write_table(both, tmp_path / "two.parquet", "angles")
    assert (
        main(
            [
                "sync",
                "--features",
                str(features),
                "--angles",
                str(tmp_path / "two.parquet"),
                "--dataset",
                "aistpp",
                "--fps",
                "60",
                "--out",
                str(tmp_path / "p2.parquet"),
            ]
        )
        == 2
    )
    assert not (tmp_path / "p2.parquet").exists()
