"""`mdlt inspect`: summaries and plots of the project's tables and fold files."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import matplotlib.image
import numpy as np
import pandas as pd
import pytest
from test_sync import angles_of, features_of

from mdlt.data.schema import write_table
from mdlt.folds import FoldsConfig, write_folds
from mdlt.sync import sync_tables

MDLT = str(Path(sys.executable).parent / "mdlt")


@pytest.fixture()
def pairs_path(tmp_path: Path) -> Path:
    features = pd.concat([features_of("mBR0", 240), features_of("mJS1", 120, seed=2)], ignore_index=True)
    features.loc[features["frame"] % 30 == 0, "beat"] = np.float32(1.0)
    angles = pd.concat(
        [angles_of("mBR0", np.arange(200) / 60), angles_of("mJS1", np.arange(200) / 60)], ignore_index=True
    )
    pairs, _ = sync_tables(features, angles, "synthetic")
    return write_table(pairs, tmp_path / "pairs.parquet", "pairs")


def test_summary_of_a_pairs_table(pairs_path: Path) -> None:
    done = subprocess.run([MDLT, "inspect", str(pairs_path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    out = done.stdout
    assert "pairs table, valid" in out
    assert "rows 320, tracks 2" in out and "(60.0 fps)" in out
    assert "frames per track: min 120, median 160, max 200" in out
    assert "genres: BR (1 tracks), JS (1 tracks)" in out
    rows = {
        line.split()[0]: line.split()
        for line in out.splitlines()
        if line.split() and line.split()[0] in ("mfcc", "chroma", "tempo", "angles", "beat")
    }
    assert rows["mfcc"][1] == "20" and rows["chroma"][1] == "12" and rows["tempo"][1] == "384"
    assert rows["angles"][1] == "4" and float(rows["angles"][4]) == pytest.approx(3.199, abs=1e-3)  # q4 at frame 199
    assert rows["beat"][-1] == "0"  # no NaN


def test_summary_of_one_track_and_a_plot(pairs_path: Path, tmp_path: Path) -> None:
    png = tmp_path / "track.png"
    done = subprocess.run(
        [MDLT, "inspect", str(pairs_path), "--track", "mJS1", "--plot", str(png)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "rows 120, tracks 1" in done.stdout
    image = matplotlib.image.imread(png)
    assert image.shape[0] > 500 and image.shape[1] > 1000  # five panels, 11 inches wide
    done = subprocess.run(
        [MDLT, "inspect", str(pairs_path), "--track", "mXX9"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 2 and "no track 'mXX9'" in done.stderr


def test_summary_reports_an_invalid_table(tmp_path: Path) -> None:
    path = tmp_path / "angles.parquet"
    table = angles_of("mBR0", np.arange(10) / 60.0)
    table.loc[3, "q2"] = np.nan
    table.to_parquet(path, index=False)
    from mdlt.inspection import summarise

    text = summarise(path)
    assert "angles table, INVALID" in text and "NaN/inf values in angle columns" in text
    assert text.splitlines()[-2].split()[-1] == "1"  # the angles family row counts one NaN


def test_summary_of_a_folds_file(tmp_path: Path) -> None:
    path = tmp_path / "aistpp-all.json"
    # Piece 2 held aside for selection: the folds test pieces 0 and 1.
    write_folds(
        [f"m{g}{i}" for g in ("BR", "HO") for i in range(3)], "aistpp-all", path, FoldsConfig(select_pieces=[2])
    )
    from mdlt.inspection import summarise

    text = summarise(path)
    assert "2 folds of protocol aistpp-all over 6 tracks" in text
    assert "all-1: train   2, select   2 (mBR2, mHO2), test   2: mBR1, mHO1" in text
