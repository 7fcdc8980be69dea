"""The other dances of a music piece: listed per track, retargeted, paired to the audio frames, and the
`second_dancer` reference the evaluation scores like a model."""

from __future__ import annotations

import hashlib
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import soundfile as sf
from test_phantomdance import known_poses, write_phantomdance

from mdlt.cli import main
from mdlt.data.aistpp import AistppLayout, select_others, select_pairs
from mdlt.data.dataset import OtherDance, list_tracks, load_other_motion
from mdlt.data.schema import (
    ANGLE_COLUMNS,
    FEATURE_COLUMNS,
    detect_kind,
    empty_dancers,
    read_table,
    validate,
    write_table,
)
from mdlt.inspection import summarise
from mdlt.metrics import aje
from mdlt.retarget import RetargetConfig, retarget_dataset, retarget_motion, retarget_with_dancers
from mdlt.skeleton import bundled_rest_joints, forward_kinematics
from mdlt.sync import second_dancer, sync_dancers, sync_tables, write_dancer_pairs

DANCERS_COLUMNS = ["track", "dancer", "frame", "t", *ANGLE_COLUMNS]
FPS = 60.0


def fake_features(root: Path) -> pd.DataFrame:
    """A features table of every track of a raw folder: as many frames as the music at 60 fps, random values."""
    tables = []
    for k, track in enumerate(list_tracks("synthetic", root)):
        n = int(sf.info(str(track.audio_path)).duration * FPS) + 1
        values = np.random.default_rng(k).random((n, len(FEATURE_COLUMNS)), dtype=np.float32)
        index = pd.DataFrame({"track": track.track, "frame": np.arange(n, dtype=np.int64), "t": np.arange(n) / FPS})
        tables.append(pd.concat([index, pd.DataFrame(values, columns=list(FEATURE_COLUMNS))], axis=1))
    return pd.concat(tables, ignore_index=True)


@pytest.fixture(scope="module")
def retargeted(synthetic_root: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The angles table and the dancers table of the small synthetic set."""
    return retarget_with_dancers("synthetic", synthetic_root, RetargetConfig(jobs=2), progress=False)


@pytest.fixture(scope="module")
def paired(synthetic_root: Path, retargeted) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The pairs table and the dancers pairs table of the small synthetic set (on fake features)."""
    features = fake_features(synthetic_root)
    angles, dancers = retargeted
    return sync_tables(features, angles, "synthetic")[0], sync_dancers(features, dancers)


# --- Listing -----------------------------------------------------------------------------------


def test_the_other_dances_are_listed(synthetic_root: Path) -> None:
    layout = AistppLayout(synthetic_root)
    ignored = set(layout.ignore_list())
    assert len(ignored) == 1
    for track in list_tracks("synthetic", synthetic_root):
        own = track.motion_path.stem
        # Two dancers per synthetic piece: one other, except where the ignore list removed the first.
        if any(name in ignored for name in layout.sequences() if f"_{track.track}_" in name):
            assert track.others == ()
            continue
        assert len(track.others) == 1
        other = track.others[0]
        assert isinstance(other, OtherDance) and other.sequence > own and f"_{track.track}_" in other.sequence
        assert other.sequence not in ignored and other.motion_path == layout.motion_path(other.sequence)
        assert other.keypoints2d_path == layout.keypoints2d_path(other.sequence) and other.keypoints2d_path.is_file()
        assert load_other_motion("synthetic", other).name == other.sequence
    assert sum(len(t.others) for t in list_tracks("synthetic", synthetic_root)) == len(layout.sequences()) - 1 - 4


def test_select_others_is_the_pair_rule_s_remainder() -> None:
    names = [
        "gBR_sBM_cAll_d04_mBR0_ch01",
        "gBR_sFM_cAll_d05_mBR0_ch09",
        "gBR_sBM_cAll_d06_mBR0_ch03",
        "gHO_sBM_cAll_d20_mHO1_ch02",
        "gHO_sBM_cAll_d21_mHO1_ch04",
        "gJS_sBM_cAll_d01_mJS2_ch01",
    ]
    ignore = ["gBR_sBM_cAll_d04_mBR0_ch01"]
    assert select_pairs(names, ignore) == {
        "mBR0": "gBR_sBM_cAll_d06_mBR0_ch03",
        "mHO1": "gHO_sBM_cAll_d20_mHO1_ch02",
        "mJS2": "gJS_sBM_cAll_d01_mJS2_ch01",
    }
    assert select_others(names, ignore) == {
        "mBR0": ["gBR_sFM_cAll_d05_mBR0_ch09"],
        "mHO1": ["gHO_sBM_cAll_d21_mHO1_ch04"],
    }


def test_a_missing_other_motion_names_the_file(synthetic_root: Path, tmp_path: Path) -> None:
    import shutil

    root = shutil.copytree(synthetic_root, tmp_path / "raw")
    other = list_tracks("synthetic", root)[1].others[0]
    other.motion_path.unlink()
    with pytest.raises(FileNotFoundError, match=rf"{other.sequence}\.pkl: motion of listed sequence"):
        list_tracks("synthetic", root)


def test_phantomdance_has_no_other_dances(tmp_path: Path) -> None:
    root = tmp_path / "phantomdance"
    (root / "motion").mkdir(parents=True)
    (root / "music").mkdir()
    rest = bundled_rest_joints()
    joints, global_rot = forward_kinematics(*known_poses(12), rest)
    for track in ("001", "002"):
        write_phantomdance(root / "motion" / f"{track}.json", joints, global_rot)
        (root / "music" / f"{track}.wav").write_bytes(b"")
    assert [t.others for t in list_tracks("phantomdance", root)] == [(), ()]
    angles, dancers = retarget_with_dancers("phantomdance", root, RetargetConfig(jobs=1), progress=False)
    assert angles["track"].unique().tolist() == ["001", "002"]
    assert dancers.empty and list(dancers.columns) == DANCERS_COLUMNS
    out = write_table(dancers, tmp_path / "d.parquet", "dancers")
    assert read_table(out).empty and "no other dances" in summarise(out)
    features = pd.concat(
        [
            pd.DataFrame({"track": "001", "frame": np.arange(3, dtype=np.int64), "t": np.arange(3) / 30.0}),
            pd.DataFrame(np.zeros((3, len(FEATURE_COLUMNS)), np.float32), columns=list(FEATURE_COLUMNS)),
        ],
        axis=1,
    )
    assert sync_dancers(features, dancers).empty
    assert second_dancer(empty_dancers(), "001", 10) is None


# --- The tables --------------------------------------------------------------------------------


def test_the_dancers_table_retargets_every_other_dance(synthetic_root: Path, retargeted) -> None:
    angles, dancers = retargeted
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert angles.equals(retarget_dataset("synthetic", synthetic_root, RetargetConfig(jobs=2), progress=False))
    assert list(dancers.columns) == DANCERS_COLUMNS
    assert validate(dancers, "dancers") is dancers and detect_kind(list(dancers.columns)) == "dancers"
    tracks = list_tracks("synthetic", synthetic_root)
    expected = [(t.track, o.sequence) for t in tracks for o in t.others]
    assert list(dancers.groupby(["track", "dancer"], sort=False).size().index) == expected
    for track in tracks:
        for other in track.others:
            rows = dancers[(dancers["track"] == track.track) & (dancers["dancer"] == other.sequence)]
            motion = load_other_motion("synthetic", other)
            assert rows["frame"].tolist() == list(range(motion.n_frames))
            assert np.allclose(rows["t"], motion.frame_times())
            assert np.array_equal(rows[list(ANGLE_COLUMNS)].to_numpy(), retarget_motion(motion).astype(np.float32))


def test_dancers_frames_align_with_the_pairs_table(synthetic_root: Path, retargeted, paired) -> None:
    pairs, dancer_pairs = paired
    _, dancers = retargeted
    assert list(dancer_pairs.columns) == DANCERS_COLUMNS and validate(dancer_pairs, "dancers") is dancer_pairs
    assert set(dancer_pairs["track"]) == set(dancers["track"])
    features = fake_features(synthetic_root)
    for (track, dancer), rows in dancer_pairs.groupby(["track", "dancer"]):
        audio = features[features["track"] == track]
        own = pairs[pairs["track"] == track]
        n = min(len(rows), len(own))
        assert rows["frame"].tolist() == list(range(len(rows))) and len(rows) <= len(audio)
        assert np.array_equal(rows["t"].to_numpy()[:n], own["t"].to_numpy()[:n])  # same t per frame
        # Paired as the main table pairs the own dance: nearest motion timestamp, tail beyond its end dropped.
        motion = dancers[(dancers["track"] == track) & (dancers["dancer"] == dancer)]
        motion_t = motion["t"].to_numpy()
        assert rows["t"].max() <= motion_t[-1] + 0.5 / FPS
        if len(rows) < len(audio):  # the next audio frame is past the dance's end
            assert audio["t"].to_numpy()[len(rows)] > motion_t[-1] + 0.5 / FPS
        nearest = np.argmin(np.abs(rows["t"].to_numpy()[:, None] - motion_t[None, :]), axis=1)
        assert np.array_equal(rows[list(ANGLE_COLUMNS)].to_numpy(), motion[list(ANGLE_COLUMNS)].to_numpy()[nearest])


def test_second_dancer_is_another_dance_of_the_same_music(paired) -> None:
    pairs, dancer_pairs = paired
    first = {t: r[list(ANGLE_COLUMNS)].to_numpy(np.float64) for t, r in pairs.groupby("track")}

    def held(q: np.ndarray, n: int) -> np.ndarray:  # a dance on n frames, as second_dancer aligns one
        return q[np.minimum(np.arange(n), len(q) - 1)]

    scored = 0
    for track, own in first.items():
        second = second_dancer(dancer_pairs, track, len(own))
        if not (dancer_pairs["track"] == track).any():
            assert second is None
            continue
        assert second.shape == (len(own), 4) and second.dtype == np.float64
        between = aje(second, own)
        assert between > 0.02  # a different dancer, not a copy
        # Measured on the default set (seed 0, 17 tracks with another dancer): AJE 0.047-0.108 rad against
        # 0.23-0.29 for another track's dance (mean over them), at most 0.41 of it, and below the nearest
        # other track's (0.15-0.20) on every track; on this set 0.054-0.111, at most 0.48 of the mean.
        random = [aje(held(q, len(own)), own) for o, q in first.items() if o != track]
        assert between < 0.6 * np.mean(random) and between < min(random)
        scored += 1
    assert scored == 3  # mBR0's first dance is ignore-listed: it has no other dancer


def test_second_dancer_holds_its_last_pose_and_picks_the_first_dancer() -> None:
    def dance(track: str, dancer: str, n: int, value: float) -> pd.DataFrame:
        table = pd.DataFrame(
            {"track": track, "dancer": dancer, "frame": np.arange(n, dtype=np.int64), "t": np.arange(n) / FPS}
        )
        for k, column in enumerate(ANGLE_COLUMNS):
            table[column] = (value + np.arange(n) + k / 10).astype(np.float32)
        return table

    dancers = pd.concat([dance("mBR1", "gBR_b", 5, 100.0), dance("mBR1", "gBR_a", 3, 0.0)], ignore_index=True)
    q = second_dancer(dancers, "mBR1", 6)
    assert q.shape == (6, 4) and q.dtype == np.float64
    assert np.allclose(q[:, 0], [0, 1, 2, 2, 2, 2]) and np.allclose(q[:, 3], [0.3, 1.3, 2.3, 2.3, 2.3, 2.3])
    assert np.allclose(second_dancer(dancers, "mBR1", 2)[:, 0], [0, 1])  # cut to the track's frames
    assert second_dancer(dancers, "mHO0", 6) is None
    with pytest.raises(ValueError, match="n_frames must be >= 1"):
        second_dancer(dancers, "mBR1", 0)
    with pytest.raises(ValueError, match=r"'gBR_a': frames are not 0\.\.1"):
        second_dancer(dancers.drop(index=5), "mBR1", 6)


def test_schema_refuses_a_repeated_dancer_frame(retargeted) -> None:
    _, dancers = retargeted
    with pytest.raises(ValueError, match=r"1 duplicate \(track, dancer, frame\) keys, first \('mBR1', 'gBR_"):
        validate(pd.concat([dancers, dancers.iloc[[3]]], ignore_index=True), "dancers", "d.parquet")
    with pytest.raises(ValueError, match=r"d\.parquet: column 'dancer' has missing values"):
        validate(dancers.assign(dancer=dancers["dancer"].where(dancers.index != 2)), "dancers", "d.parquet")


# --- The stages --------------------------------------------------------------------------------


@pytest.mark.slow
def test_cli_writes_both_tables_and_keeps_the_main_ones(synthetic_root: Path, tmp_path: Path, capsys) -> None:
    params = tmp_path / "params.yaml"
    params.write_text("dataset: synthetic\nretarget:\n  jobs: 2\n")
    features = write_table(fake_features(synthetic_root), tmp_path / "features.parquet", "features")

    def digest(path: Path) -> str:
        return hashlib.sha256(path.read_bytes()).hexdigest()

    plain, angles, dancers = (
        tmp_path / "plain.parquet",
        tmp_path / "angles.parquet",
        tmp_path / "angles.dancers.parquet",
    )
    assert main(["retarget", "--raw", str(synthetic_root), "--out", str(plain), "--params", str(params)]) == 0
    assert (
        main(
            [
                "retarget",
                "--raw",
                str(synthetic_root),
                "--out",
                str(angles),
                "--dancers-out",
                str(dancers),
                "--params",
                str(params),
            ]
        )
        == 0
    )
    assert digest(plain) == digest(angles) and read_table(dancers).groupby(["track", "dancer"]).ngroups == 3
    sync = ["sync", "--features", str(features), "--angles", str(angles), "--dataset", "synthetic", "--fps", "60"]
    assert main([*sync, "--out", str(tmp_path / "plain_pairs.parquet")]) == 0
    out = tmp_path / "pairs.dancers.parquet"
    assert (
        main([*sync, "--out", str(tmp_path / "pairs.parquet"), "--dancers", str(dancers), "--dancers-out", str(out)])
        == 0
    )
    for suffix in (".parquet", ".json"):
        assert digest(tmp_path / f"plain_pairs{suffix}") == digest(tmp_path / f"pairs{suffix}")
    assert read_table(out, "dancers").equals(write_dancer_pairs(features, dancers, tmp_path / "again.parquet"))
    assert "3 other dances" in capsys.readouterr().out
    summary = summarise(out)
    assert "dancers table, valid" in summary and "other dances: 3" in summary
    assert main([*sync, "--out", str(tmp_path / "x.parquet"), "--dancers", str(dancers)]) == 2
    assert "give both --dancers and --dancers-out" in capsys.readouterr().err
