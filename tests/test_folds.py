"""Cross-validation protocols: train, select and test sets per fold."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest

from mdlt.data.aistpp import GENRES
from mdlt.folds import FoldsConfig, make_folds, read_folds, write_folds
from mdlt.project import ProjectConfig

AISTPP = [f"m{g}{i}" for g in GENRES for i in range(6)]


def _check_partition(folds: list[dict], tracks: list[str]) -> None:
    """Per fold, three disjoint sets covering the tracks; over folds, every track tested once."""
    for fold in folds:
        sets = [set(fold[s]) for s in ("train", "select", "test")]
        assert sum(map(len, sets)) == len(set.union(*sets)), fold["name"]
    tested = Counter(t for f in folds for t in f["test"])
    assert set(tested) == set(tracks) and set(tested.values()) == {1}


def test_aistpp_all() -> None:
    folds = make_folds(AISTPP, "aistpp-all")
    assert len(folds) == 6
    for k, fold in enumerate(folds):
        assert len(fold["test"]) == 10 and len(fold["select"]) == 10 and len(fold["train"]) == 40
        assert sorted(t[1:3] for t in fold["test"]) == sorted(GENRES)  # one piece per genre
        assert sorted(t[1:3] for t in fold["select"]) == sorted(GENRES)  # and one selection piece per genre
        assert {t[-1] for t in fold["test"]} == {str(k)}
        assert set(fold["train"]) | set(fold["select"]) | set(fold["test"]) == set(AISTPP)
    _check_partition(folds, AISTPP)
    # The draw is seeded: the same settings give the same sets, another seed other selection pieces.
    assert make_folds(AISTPP, "aistpp-all") == folds
    other = make_folds(AISTPP, "aistpp-all", FoldsConfig(select_seed=1))
    assert [f["test"] for f in other] == [f["test"] for f in folds]
    assert [f["select"] for f in other] != [f["select"] for f in folds]


def test_aistpp_genre() -> None:
    folds = make_folds(AISTPP, "aistpp-genre")
    assert len(folds) == 60
    per_genre = Counter(f["name"].split("-")[0] for f in folds)
    assert per_genre == {g: 6 for g in GENRES}
    for fold in folds:
        genre = fold["name"].split("-")[0]
        assert len(fold["train"]) == 4 and len(fold["select"]) == 1 and len(fold["test"]) == 1
        assert {t[1:3] for t in fold["train"] + fold["select"] + fold["test"]} == {genre}
    _check_partition(folds, AISTPP)


def test_phantomdance() -> None:
    ids = [f"{i:04d}" for i in range(260)]
    folds = make_folds(list(reversed(ids)), "phantomdance", FoldsConfig(phantomdance_folds=10))
    assert len(folds) == 10
    for k, fold in enumerate(folds):
        assert fold["test"] == ids[26 * k : 26 * (k + 1)]  # contiguous blocks of the sorted ids
        assert len(fold["select"]) == 26 and len(fold["train"]) == 208
    _check_partition(folds, ids)


def test_synthetic_set_follows_the_same_rules() -> None:
    tracks = [f"m{g}{i}" for g in ("BR", "HO", "JS") for i in range(6)]
    folds = make_folds(tracks, "aistpp-all")
    assert len(folds) == 6 and all((len(f["train"]), len(f["select"]), len(f["test"])) == (12, 3, 3) for f in folds)
    _check_partition(folds, tracks)
    genre_folds = make_folds(tracks, "aistpp-genre")
    assert len(genre_folds) == 18 and all(len(f["train"]) == 4 for f in genre_folds)
    _check_partition(genre_folds, tracks)


def test_too_small_for_a_selection_set_is_one_clear_error_or_the_documented_fallback() -> None:
    tracks = [f"m{g}{i}" for g in ("BR", "HO") for i in range(2)]  # one training-side piece per genre
    with pytest.raises(ValueError, match=r"fold all-0: BR has 1 training piece.*folds.select_per_genre: 0"):
        make_folds(tracks, "aistpp-all")
    folds = make_folds(tracks, "aistpp-all", FoldsConfig(select_per_genre=0))
    assert all(f["select"] == [] and len(f["train"]) == 2 for f in folds)
    _check_partition(folds, tracks)


def test_aistpp_all_on_a_partial_copy_tests_the_pieces_that_exist() -> None:
    partial = [t for t in AISTPP if t not in ("mHO3", "mBR0", "mBR5")]
    folds = make_folds(partial, "aistpp-all")
    assert [f["name"] for f in folds] == [f"all-{i}" for i in range(6)]
    assert "mHO3" not in folds[3]["test"] and len(folds[3]["test"]) == 9 and len(folds[0]["test"]) == 9
    _check_partition(folds, partial)
    # The shared AIST++ sample's three pieces: BR has only piece 2, JS pieces 2 and 4.
    sample = make_folds(["mBR2", "mJS2", "mJS4"], "aistpp-all", FoldsConfig(select_per_genre=0))
    assert [(f["train"], f["test"]) for f in sample] == [(["mJS4"], ["mBR2", "mJS2"]), (["mBR2", "mJS2"], ["mJS4"])]


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match="unknown protocol"):
        make_folds(AISTPP, "leave-one-out")
    with pytest.raises(ValueError, match=r"aistpp-genre needs at least 2 in every genre \(aistpp-all needs"):
        make_folds(["mBR2", "mJS2", "mJS4"], "aistpp-genre")
    with pytest.raises(ValueError, match=r"aistpp-all needs at least 2 piece numbers, the tracks have \[2\]"):
        make_folds(["mBR2", "mJS2"], "aistpp-all")
    with pytest.raises(ValueError, match="unknown AIST"):
        make_folds(["0001", "0002"], "aistpp-all")
    with pytest.raises(ValueError, match="folds: unknown key"):
        ProjectConfig.from_params({"folds": {"select": 1}})
    with pytest.raises(ValueError, match="folds.select_per_genre must be an integer"):
        FoldsConfig(select_per_genre=-1)


def test_folds_file_round_trip_and_checks(tmp_path: Path) -> None:
    path = tmp_path / "aistpp-all.json"
    folds = write_folds(AISTPP, "aistpp-all", path)
    assert read_folds(path) == folds
    data = json.loads(path.read_text())
    for first, second in (("train", "test"), ("select", "test"), ("train", "select")):
        broken = json.loads(json.dumps(data))
        broken["folds"][0][first].append(broken["folds"][0][second][0])
        path.write_text(json.dumps(broken))
        with pytest.raises(ValueError, match=f"in both {first} and {second}"):
            read_folds(path)
    old = {"folds": [{"name": f["name"], "train": f["train"], "val": f["test"]} for f in folds]}
    path.write_text(json.dumps(old))
    with pytest.raises(ValueError, match="before the selection sets"):
        read_folds(path)

