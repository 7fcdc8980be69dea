"""The table schemas: every refused case names the file and the problem."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_sync import angles_of, features_of

from mdlt.data.schema import beat_frames, read_table, write_table


@pytest.fixture()
def angles() -> pd.DataFrame:
    return angles_of("mBR0", np.arange(100) / 60.0)


def test_valid_tables_round_trip(tmp_path: Path, angles: pd.DataFrame) -> None:
    write_table(angles, tmp_path / "a.parquet", "angles")
    back = read_table(tmp_path / "a.parquet")
    pd.testing.assert_frame_equal(back, angles, check_dtype=False)
    assert back["q1"].dtype == np.float32 and back["t"].dtype == np.float64
    features = features_of("mBR0", 50)
    write_table(features, tmp_path / "f.parquet", "features")
    assert read_table(tmp_path / "f.parquet").shape == (50, 3 + 438)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda t: t.drop(columns=["q3"]), r"missing columns \['q3'\]"),
        (lambda t: t.assign(q5=np.float32(0)), r"extra columns \['q5'\]"),
        (lambda t: t.assign(q2=t["q2"].astype(np.float64)), "column 'q2' must be float32"),
        (lambda t: t.assign(frame=t["frame"].astype(float)), "column 'frame' must be integers"),
        (
            lambda t: t.assign(q4=t["q4"].where(t["frame"] != 7)),
            r"1 NaN/inf values in angle columns \(first: 'q4' at track 'mBR0' frame 7\)",
        ),
        (
            lambda t: pd.concat([t, t.iloc[[3]]], ignore_index=True),
            r"1 duplicate \(track, frame\) keys, first \('mBR0', 3\)",
        ),
        (lambda t: t.iloc[:0], "has no rows"),
    ],
)
def test_bad_tables_are_refused(tmp_path: Path, angles: pd.DataFrame, change, message: str) -> None:
    path = tmp_path / "bad.parquet"
    change(angles).to_parquet(path, index=False)  # written by someone else, bypassing write_table
    with pytest.raises(ValueError, match=message) as err:
        read_table(path, "angles")
    assert str(path) in str(err.value)


def test_writer_refuses_before_writing(tmp_path: Path, angles: pd.DataFrame) -> None:
    with pytest.raises(ValueError, match="NaN"):
        write_table(angles.assign(q1=np.float32(np.nan)), tmp_path / "x.parquet", "angles")
    assert list(tmp_path.iterdir()) == []


def test_not_a_table(tmp_path: Path) -> None:
    path = tmp_path / "junk.parquet"
    path.write_bytes(b"not parquet")
    with pytest.raises(ValueError, match="junk.parquet: not a readable parquet file"):
        read_table(path)
    with pytest.raises(FileNotFoundError, match="no such table"):
        read_table(tmp_path / "none.parquet")


def test_beat_frames_are_the_marked_frames_of_a_raw_or_normalised_beat_column() -> None:
    raw = pd.Series([0.0, 1.0, 0.0, 0.0, 1.0])
    normalised = 0.1 + 0.8 * raw  # the Normaliser's [0.1, 0.9]
    assert beat_frames(raw).tolist() == beat_frames(normalised.to_numpy()).tolist() == [1, 4]
    assert beat_frames(np.zeros(3)).size == 0
