"""Broken or hostile data files: each is refused with an error naming the file and the problem.

(The pickle with a code payload is covered by tests/test_aistpp.py; archives by tests/test_fetch.py.)
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from mdlt.data.aistpp import load_motion, load_timestamps
from mdlt.data.download import import_aistpp
from mdlt.data.fetch import Manifest
from mdlt.data.phantomdance import PHANTOMDANCE_BONES, read_motion_json


def _motion(n: int = 10, **changes: object) -> dict:
    data = {
        "smpl_poses": np.zeros((n, 72), np.float32),
        "smpl_trans": np.zeros((n, 3), np.float32),
        "smpl_scaling": np.array([93.0], np.float32),
        "smpl_loss": 1.0,
    }
    data.update(changes)
    return {k: v for k, v in data.items() if v is not None}


def _pickle(path: Path, obj: object) -> Path:
    path.write_bytes(pickle.dumps(obj, protocol=4))
    return path


def _json(path: Path, obj: object) -> Path:
    path.write_text(json.dumps(obj))
    return path


def _pd(frames: int = 4) -> dict:
    return {
        "bone_name": list(PHANTOMDANCE_BONES),
        "root_positions": [[0.0, 1.0, 0.0] for _ in range(frames)],
        "rotations": [[[0.0, 0.0, 0.0, 1.0] for _ in range(24)] for _ in range(frames)],
    }


# ----------------------------------------------------------------------------------------------
# Pickles: wrong keys, wrong shapes


def test_pickle_missing_keys(tmp_path: Path) -> None:
    path = _pickle(tmp_path / "seq.pkl", _motion(smpl_trans=None))
    with pytest.raises(ValueError, match=r"seq\.pkl: missing keys \['smpl_trans'\]"):
        load_motion(path)


def test_pickle_that_is_not_a_dict(tmp_path: Path) -> None:
    path = _pickle(tmp_path / "seq.pkl", [np.zeros((10, 72))])
    with pytest.raises(ValueError, match=r"seq\.pkl: expected a dict, got list"):
        load_motion(path)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"smpl_poses": np.zeros((10, 69), np.float32)}, r"smpl_poses must be \(N, 72\) with N > 0, got \(10, 69\)"),
        ({"smpl_poses": np.zeros((0, 72)), "smpl_trans": np.zeros((0, 3))}, r"smpl_poses must be \(N, 72\) with N > 0"),
        ({"smpl_trans": np.zeros((11, 3))}, r"smpl_trans must be \(10, 3\), got \(11, 3\)"),
        ({"smpl_scaling": np.array([1.0, 2.0])}, r"smpl_scaling must be one positive number"),
        ({"smpl_scaling": np.array([0.0])}, r"smpl_scaling must be one positive number"),
    ],
)
def test_pickle_wrong_shapes(tmp_path: Path, changes: dict, message: str) -> None:
    path = _pickle(tmp_path / "seq.pkl", _motion(**changes))
    with pytest.raises(ValueError, match=rf"seq\.pkl: {message}"):
        load_motion(path)


def test_timestamps_wrong_count_or_order(tmp_path: Path) -> None:
    motion = _pickle(tmp_path / "seq.pkl", _motion())
    stamps = _pickle(tmp_path / "k2d.pkl", {"timestamps": np.arange(9, dtype=np.int64)})
    with pytest.raises(ValueError, match=r"k2d\.pkl: 9 timestamps but .*seq\.pkl has 10 frames"):
        load_motion(motion, stamps)
    _pickle(stamps, {"timestamps": np.array([0, 2, 1], dtype=np.int64)})
    with pytest.raises(ValueError, match=r"k2d\.pkl: timestamps are not strictly increasing"):
        load_timestamps(stamps)


# ----------------------------------------------------------------------------------------------
# NaN and inf


@pytest.mark.parametrize("key", ["smpl_poses", "smpl_trans"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_pickle_nan_or_inf(tmp_path: Path, key: str, bad: float) -> None:
    data = _motion()
    data[key] = data[key].copy()
    data[key][3, 1] = bad
    path = _pickle(tmp_path / "seq.pkl", data)
    with pytest.raises(ValueError, match=rf"seq\.pkl: {key} has 1 NaN/inf values"):
        load_motion(path)


@pytest.mark.parametrize(("key", "bad"), [("root_positions", float("nan")), ("rotations", float("inf"))])
def test_json_nan_or_inf(tmp_path: Path, key: str, bad: float) -> None:
    data = _pd()
    (data[key][0] if key == "root_positions" else data[key][0][5])[1] = bad
    path = tmp_path / "dance.json"
    # JSON has no NaN; Python and many exporters still write the bare literals NaN and Infinity.
    path.write_text(json.dumps(data))
    assert ("NaN" if key == "root_positions" else "Infinity") in path.read_text()
    with pytest.raises(ValueError, match=rf"dance\.json: {key} has 1 NaN/inf values \(first in frame 0\)"):
        read_motion_json(path)


def test_nan_in_a_local_copy_stops_the_stage_and_writes_nothing(tmp_path: Path) -> None:
    root = tmp_path / "copy"
    for sub in ("motions", "splits"):
        (root / "annotations" / sub).mkdir(parents=True)
    (root / "audio").mkdir()
    sequence = "gBR_sBM_cAll_d04_mBR2_ch08"
    (root / "annotations" / "splits" / "crossmodal_train.txt").write_text(f"{sequence}\n")
    (root / "annotations" / "ignore_list.txt").write_text("")
    (root / "audio" / "mBR2.wav").write_bytes(b"")
    data = _motion()
    data["smpl_poses"][2, 5] = np.nan
    _pickle(root / "annotations" / "motions" / f"{sequence}.pkl", data)
    with pytest.raises(ValueError, match=rf"{sequence}\.pkl: smpl_poses has 1 NaN/inf values"):
        import_aistpp(root, tmp_path / "raw" / "aistpp", progress=False)
    assert list((tmp_path / "raw").iterdir()) == []


# ----------------------------------------------------------------------------------------------
# Empty files


def test_empty_pickle(tmp_path: Path) -> None:
    path = tmp_path / "seq.pkl"
    path.write_bytes(b"")
    with pytest.raises(ValueError, match=r"seq\.pkl: empty file, expected a pickle"):
        load_motion(path)


def test_empty_keypoints2d_pickle(tmp_path: Path) -> None:
    motion = _pickle(tmp_path / "seq.pkl", _motion())
    (tmp_path / "k2d.pkl").write_bytes(b"")
    with pytest.raises(ValueError, match=r"k2d\.pkl: empty file"):
        load_motion(motion, tmp_path / "k2d.pkl")


@pytest.mark.parametrize("content", ["", "  \n"])
def test_empty_json(tmp_path: Path, content: str) -> None:
    path = tmp_path / "dance.json"
    path.write_text(content)
    with pytest.raises(ValueError, match=r"dance\.json: empty file, expected a PhantomDance motion JSON"):
        read_motion_json(path)


def test_empty_manifest_is_an_empty_record_but_a_broken_one_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "downloads.json"
    path.write_text("")
    assert Manifest(path).entries == {}
    path.write_text('{"fullset.zip": {"bytes": "12"')
    with pytest.raises(ValueError, match=r"downloads\.json: not valid JSON"):
        Manifest(path)
    path.write_text('{"fullset.zip": {"bytes": "12", "sha256": "ab"}}')
    with pytest.raises(ValueError, match=r"downloads\.json: expected \{file: \{bytes, sha256"):
        Manifest(path)


# ----------------------------------------------------------------------------------------------
# JSON: mismatched T and other broken structure


def test_json_mismatched_frame_counts(tmp_path: Path) -> None:
    data = _pd(4)
    data["root_positions"].append([0.0, 1.0, 0.0])
    path = _json(tmp_path / "dance.json", data)
    with pytest.raises(ValueError, match=r"dance\.json: root_positions has 5 frames but rotations has 4"):
        read_motion_json(path)


def test_json_truncated(tmp_path: Path) -> None:
    path = tmp_path / "dance.json"
    path.write_text(json.dumps(_pd())[:-40])
    with pytest.raises(ValueError, match=r"dance\.json: not valid JSON"):
        read_motion_json(path)


def test_json_nested_too_deeply(tmp_path: Path) -> None:
    path = tmp_path / "dance.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ValueError, match=r"dance\.json: not a PhantomDance motion file \(JSON nested too deeply\)"):
        read_motion_json(path)


def test_json_too_large_is_refused_unread(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import mdlt.data.phantomdance as phantomdance

    path = tmp_path / "dance.json"
    path.write_text(json.dumps(_pd()))
    monkeypatch.setattr(phantomdance, "MAX_MOTION_JSON_BYTES", path.stat().st_size - 1)
    with pytest.raises(ValueError, match=r"dance\.json: .* MiB is more than a PhantomDance motion file holds"):
        read_motion_json(path)


def test_json_missing_keys_or_not_an_object(tmp_path: Path) -> None:
    data = _pd()
    del data["rotations"]
    with pytest.raises(ValueError, match=r"dance\.json: missing keys \['rotations'\]"):
        read_motion_json(_json(tmp_path / "dance.json", data))
    with pytest.raises(ValueError, match=r"dance\.json: expected a JSON object, got list"):
        read_motion_json(_json(tmp_path / "dance.json", [_pd()]))


def test_json_with_strings_for_numbers(tmp_path: Path) -> None:
    data = _pd()
    data["root_positions"][1] = ["0", "1", "x"]
    with pytest.raises(ValueError, match=r"dance\.json: root_positions is not a rectangular array of numbers"):
        read_motion_json(_json(tmp_path / "dance.json", data))
