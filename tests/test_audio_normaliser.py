"""The per-column min–max normaliser to [0.1, 0.9]: fitted on training pieces only, saved, reused."""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mdlt.audio import FEATURE_COLUMNS, Normaliser, features_table
from mdlt.data.dataset import list_tracks

TRAIN = ["mBR0", "mHO1"]
COLUMNS = list(FEATURE_COLUMNS)


@pytest.fixture(scope="module")
def table(synthetic_root: Path) -> pd.DataFrame:
    tracks = [(t.track, t.audio_path) for t in list_tracks("synthetic", synthetic_root)]
    return features_table(tracks, jobs=2, progress=False)


def rows(table: pd.DataFrame, tracks: list[str]) -> np.ndarray:
    return table.loc[table["track"].isin(tracks), COLUMNS].to_numpy()


def test_training_pieces_map_into_the_target_range_exactly(table: pd.DataFrame) -> None:
    normaliser = Normaliser.fit_tracks(table, TRAIN)
    out = normaliser.transform(rows(table, TRAIN))
    assert out.dtype == np.float32
    varying = ~normaliser.constant
    assert varying.sum() > 400  # tempo_000 (lag 0) is constant; almost nothing else is
    np.testing.assert_array_equal(out[:, varying].min(axis=0), np.float32(0.1))
    np.testing.assert_array_equal(out[:, varying].max(axis=0), np.float32(0.9))
    # linear in between: the midpoint of a column's range maps to 0.5
    column = COLUMNS.index("onset")
    mid = (normaliser.low[column] + normaliser.high[column]) / 2
    probe = normaliser.low[None, :].astype(np.float32)
    probe[0, column] = mid
    assert abs(normaliser.transform(probe)[0, column] - 0.5) < 1e-6


def test_fitting_never_sees_the_other_pieces(table: pd.DataFrame) -> None:
    normaliser = Normaliser.fit_tracks(table, TRAIN)
    tampered = table.copy()
    others = ~tampered["track"].isin(TRAIN)
    tampered.loc[others, COLUMNS] = np.float32(1e6)  # would dominate any statistic that saw them
    again = Normaliser.fit_tracks(tampered, TRAIN)
    np.testing.assert_array_equal(again.low, normaliser.low)
    np.testing.assert_array_equal(again.high, normaliser.high)
    np.testing.assert_array_equal(normaliser.low, rows(table, TRAIN).min(axis=0))
    with pytest.raises(ValueError, match=r"tracks \['mJS9'\] are not in the table"):
        Normaliser.fit_tracks(table, ["mBR0", "mJS9"])


def test_other_pieces_are_not_clipped(table: pd.DataFrame) -> None:
    normaliser = Normaliser.fit_tracks(table, TRAIN)
    held_out = rows(table, ["mBR1", "mHO0"])
    out = normaliser.transform(held_out)
    assert (out < 0.1).any() and (out > 0.9).any()  # new music leaves the fitted range ...
    column = COLUMNS.index("mfcc_00")
    low, high = normaliser.low[column], normaliser.high[column]
    expected = 0.1 + 0.8 * (held_out[:, column] - low) / (high - low)
    np.testing.assert_allclose(out[:, column], expected, rtol=1e-6)  # ... in proportion


def test_save_and_load_reproduce_the_transform_bit_for_bit(table: pd.DataFrame, tmp_path: Path) -> None:
    normaliser = Normaliser.fit_tracks(table, TRAIN)
    path = normaliser.save(tmp_path / "normaliser.json")
    loaded = Normaliser.load(path)
    frames = rows(table, ["mBR1", "mHO0"])
    assert np.array_equal(loaded.transform(frames), normaliser.transform(frames))
    again = Normaliser.from_dict(json.loads(json.dumps(normaliser.to_dict())))
    assert np.array_equal(again.low, normaliser.low) and np.array_equal(again.high, normaliser.high)
    assert [p.name for p in tmp_path.iterdir()] == ["normaliser.json"]


def test_constant_columns_map_to_the_middle_without_dividing_by_zero() -> None:
    # varying; constant; zero; rounding noise around 0 (like tempo_383); small but real variation
    frames = np.array(
        [[1.0, 5.0, 0.0, 2e-16, 0.0], [3.0, 5.0, 0.0, -1e-16, 1e-3], [2.0, 5.0, 0.0, 0.0, 5e-4]], np.float32
    )
    normaliser = Normaliser.fit(frames)
    assert normaliser.constant.tolist() == [False, True, True, True, False]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a division by zero would warn
        out = normaliser.transform(np.array([[2.0, 7.0, -1.0, 3e-16, 5e-4]], np.float32))
    np.testing.assert_allclose(out, [[0.5, 0.5, 0.5, 0.5, 0.5]])


def test_on_real_features_only_the_tempogram_edges_are_constant(table: pd.DataFrame) -> None:
    constant = Normaliser.fit_tracks(table, TRAIN).constant
    names = [c for c, flag in zip(COLUMNS, constant) if flag]
    assert names[0] == "tempo_000" and "tempo_383" in names  # lag 0 is always 1; the last lag is FFT noise
    assert all(n == "tempo_000" or int(n[-3:]) >= 370 for n in names), names


def test_bad_input_and_bad_files_are_errors(tmp_path: Path) -> None:
    normaliser = Normaliser.fit(np.eye(3, dtype=np.float32))
    with pytest.raises(ValueError, match="fitted on 3 columns, got 2"):
        normaliser.transform(np.zeros((4, 2), np.float32))
    with pytest.raises(ValueError, match="NaN or infinite"):
        Normaliser.fit(np.array([[0.0, np.nan]]))
    with pytest.raises(ValueError, match="at least one frame"):
        Normaliser.fit(np.zeros((0, 3)))
    broken = tmp_path / "broken.json"
    broken.write_text('{"kind": "mdlt.Normaliser", "low": [0, 1]')
    with pytest.raises(ValueError, match=re.escape(str(broken))):
        Normaliser.load(broken)
    mismatched = tmp_path / "mismatched.json"
    mismatched.write_text(json.dumps({"kind": "mdlt.Normaliser", "target": [0.1, 0.9], "low": [0, 1], "high": [1]}))
    with pytest.raises(ValueError, match=re.escape(f"{mismatched}: Normaliser: low and high must be equal-length")):
        Normaliser.load(mismatched)
    with pytest.raises(FileNotFoundError, match="no such normaliser file"):
        Normaliser.load(tmp_path / "absent.json")
