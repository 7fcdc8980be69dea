"""Cross-validation protocols: train, select and test sets per fold, the selection pool held aside."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest

from mdlt.data.aistpp import GENRES
from mdlt.folds import FoldsConfig, check_no_selection_leak, make_folds, read_folds, write_folds
from mdlt.project import ProjectConfig

ROOT = Path(__file__).resolve().parents[1]
AISTPP = [f"m{g}{i}" for g in GENRES for i in range(6)]
SYNTHETIC = [f"m{g}{i}" for g in ("BR", "HO", "JS") for i in range(6)]
NO_POOL = FoldsConfig(select_pieces=())


def _check_partition(folds: list[dict], tracks: list[str]) -> None:
    """Per fold, three disjoint sets; every fold the same pool; over folds, every track outside the pool
    tested once and no pool track tested."""
    for fold in folds:
        sets = [set(fold[s]) for s in ("train", "select", "test")]
        assert sum(map(len, sets)) == len(set.union(*sets)), fold["name"]
    pool = {t for f in folds for t in f["select"]}
    tested = Counter(t for f in folds for t in f["test"])
    assert set(tested) == set(tracks) - pool and set(tested.values()) == {1}


def test_aistpp_all_holds_piece_5_of_every_genre_aside() -> None:
    folds = make_folds(AISTPP, "aistpp-all")
    assert [f["name"] for f in folds] == [f"all-{k}" for k in range(5)]
    pool = sorted(f"m{g}5" for g in GENRES)
    for k, fold in enumerate(folds):
        assert fold["select"] == pool and len(fold["test"]) == 10 and len(fold["train"]) == 40
        assert {t[-1] for t in fold["test"]} == {str(k)} and sorted(t[1:3] for t in fold["test"]) == sorted(GENRES)
        assert set(fold["train"]) | set(fold["select"]) | set(fold["test"]) == set(AISTPP)
    _check_partition(folds, AISTPP)


def test_another_pool_and_no_pool() -> None:
    folds = make_folds(AISTPP, "aistpp-all", FoldsConfig(select_pieces=[3, 0]))
    assert [f["name"] for f in folds] == ["all-1", "all-2", "all-4", "all-5"]
    assert all({t[-1] for t in f["select"]} == {"0", "3"} and len(f["select"]) == 20 for f in folds)
    _check_partition(folds, AISTPP)
    # No pool: the paper's six folds, every piece tested once, all of the training side trains.
    folds = make_folds(AISTPP, "aistpp-all", NO_POOL)
    assert len(folds) == 6 and all(f["select"] == [] and len(f["train"]) == 50 for f in folds)
    _check_partition(folds, AISTPP)


def test_aistpp_genre_selects_on_its_genres_pool_piece() -> None:
    folds = make_folds(AISTPP, "aistpp-genre")
    assert Counter(f["name"].split("-")[0] for f in folds) == {g: 5 for g in GENRES}
    for fold in folds:
        genre = fold["name"].split("-")[0]
        assert fold["select"] == [f"m{genre}5"] and len(fold["train"]) == 4 and len(fold["test"]) == 1
        assert {t[1:3] for t in fold["train"] + fold["test"]} == {genre}
    _check_partition(folds, AISTPP)


def test_phantomdance_holds_a_seeded_draw_aside_and_cuts_blocks_over_the_rest() -> None:
    ids = [f"{i:04d}" for i in range(260)]
    folds = make_folds(list(reversed(ids)), "phantomdance", FoldsConfig(phantomdance_folds=10))
    pool = folds[0]["select"]
    assert len(folds) == 10 and len(pool) == 26 and all(f["select"] == pool for f in folds)
    rest = [i for i in ids if i not in pool]
    bounds = [round(k * 234 / 10) for k in range(11)]
    for k, fold in enumerate(folds):
        assert fold["test"] == rest[bounds[k] : bounds[k + 1]]  # contiguous blocks of the sorted ids left
        assert fold["train"] == sorted(set(rest) - set(fold["test"]))
    _check_partition(folds, ids)
    # The draw is seeded: the same settings give the same pool, another seed another.
    assert make_folds(ids, "phantomdance") == folds
    assert make_folds(ids, "phantomdance", FoldsConfig(select_seed=1))[0]["select"] != pool
    unpooled = make_folds(ids, "phantomdance", FoldsConfig(phantomdance_select=0))
    assert [f["test"] for f in unpooled] == [ids[26 * k : 26 * (k + 1)] for k in range(10)]
    with pytest.raises(ValueError, match=r"phantomdance has 30 ids, too few to hold 29 .*folds.phantomdance_select"):
        make_folds(ids[:30], "phantomdance", FoldsConfig(phantomdance_select=29))


def test_synthetic_set_follows_the_same_rules() -> None:
    folds = make_folds(SYNTHETIC, "aistpp-all")
    assert len(folds) == 5 and all((len(f["train"]), len(f["select"]), len(f["test"])) == (12, 3, 3) for f in folds)
    _check_partition(folds, SYNTHETIC)
    genre_folds = make_folds(SYNTHETIC, "aistpp-genre")
    assert len(genre_folds) == 15 and all((len(f["train"]), len(f["select"])) == (4, 1) for f in genre_folds)
    _check_partition(genre_folds, SYNTHETIC)


@pytest.mark.parametrize(
    "tracks",
    [
        [
            f"m{g}{i}"
            for g in ProjectConfig().sources["synthetic"].genres
            for i in range(ProjectConfig().sources["synthetic"].pieces)
        ],
        AISTPP,
    ],
    ids=["synthetic", "aistpp"],
)
def test_the_default_folds_test_no_selection_piece(tracks: list[str]) -> None:
    """The issue's rule (SPEC §6): over the default folds, no fold's select piece is tested by any fold."""
    project = ProjectConfig.load(ROOT / "params.yaml")
    for protocol in dict.fromkeys([project.protocol, "aistpp-all", "aistpp-genre"]):
        folds = make_folds(tracks, protocol, project.folds)
        tested = {t for f in folds for t in f["test"]}
        for fold in folds:
            assert fold["select"] and not set(fold["select"]) & tested, (protocol, fold["name"])
            assert not set(fold["train"]) & set(fold["select"]) and not set(fold["train"]) & set(fold["test"])
            assert not set(fold["select"]) & set(fold["test"])


def test_a_selection_piece_another_fold_tests_is_refused(tmp_path: Path) -> None:
    folds = make_folds(SYNTHETIC, "aistpp-all", NO_POOL)
    check_no_selection_leak(folds)
    # The rule before the pool: fold 2 selects on mJS1 from its training side, which fold 1 tests.
    folds[2]["train"].remove("mJS1")
    folds[2]["select"].append("mJS1")
    with pytest.raises(ValueError, match=r"^folds: fold all-2 selects on \['mJS1'\], tested by fold all-1"):
        check_no_selection_leak(folds)
    path = tmp_path / "leak.json"
    path.write_text(json.dumps({"protocol": "aistpp-all", "folds": folds}))
    with pytest.raises(ValueError, match=r"leak\.json: fold all-2 selects on .*re-run `dvc repro folds`"):
        read_folds(path)


def test_too_small_for_a_selection_pool_is_one_clear_error_or_the_documented_fallback() -> None:
    tracks = [f"m{g}{i}" for g in ("BR", "HO") for i in (0, 5)]  # the pool leaves one piece number to test
    with pytest.raises(ValueError, match=r"aistpp-all needs at least 2 piece numbers outside folds\.select_pieces"):
        make_folds(tracks, "aistpp-all")
    with pytest.raises(ValueError, match=r"genre BR has 1 piece\(s\) outside folds\.select_pieces"):
        make_folds(tracks, "aistpp-genre")
    folds = make_folds(tracks, "aistpp-all", NO_POOL)
    assert [f["name"] for f in folds] == ["all-0", "all-5"] and all(f["select"] == [] for f in folds)
    _check_partition(folds, tracks)


def test_aistpp_all_on_a_partial_copy_tests_the_pieces_that_exist() -> None:
    partial = [t for t in AISTPP if t not in ("mHO3", "mBR0", "mBR5")]
    folds = make_folds(partial, "aistpp-all")
    assert [f["name"] for f in folds] == [f"all-{i}" for i in range(5)]
    assert "mHO3" not in folds[3]["test"] and len(folds[3]["test"]) == 9 and len(folds[0]["test"]) == 9
    assert all(len(f["select"]) == 9 and "mBR5" not in f["select"] for f in folds)  # BR lacks its pool piece
    _check_partition(folds, partial)
    # The shared AIST++ sample's three pieces: BR has only piece 2, JS pieces 2 and 4; none is held aside.
    sample = make_folds(["mBR2", "mJS2", "mJS4"], "aistpp-all")
    assert [(f["train"], f["select"], f["test"]) for f in sample] == [
        (["mJS4"], [], ["mBR2", "mJS2"]),
        (["mBR2", "mJS2"], [], ["mJS4"]),
    ]
    held = make_folds(["mBR2", "mJS2", "mJS4", "mJS3"], "aistpp-all", FoldsConfig(select_pieces=[4]))
    assert [(f["name"], f["select"]) for f in held] == [("all-2", ["mJS4"]), ("all-3", ["mJS4"])]


@pytest.mark.parametrize(
    ("pieces", "message"),
    [
        ([6], "must be a list of piece numbers 0..5"),
        ([-1], "must be a list of piece numbers 0..5"),
        ([True], "must be a list of piece numbers 0..5"),
        ("5", "must be a list of piece numbers 0..5"),
        ([5, 5], "must be distinct piece numbers"),
        ([0, 1, 2, 3, 4], "must leave at least 2 of the piece numbers"),
    ],
)
def test_bad_select_pieces(pieces: object, message: str) -> None:
    with pytest.raises(ValueError, match=rf"^params\.yaml: folds\.select_pieces {message}"):
        FoldsConfig(select_pieces=pieces)
    assert FoldsConfig(select_pieces=[5]) == FoldsConfig()  # a list in code is the tuple params.yaml gives


def test_bad_inputs(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown protocol"):
        make_folds(AISTPP, "leave-one-out")
    with pytest.raises(ValueError, match=r"aistpp-genre needs at least 2 in every genre \(aistpp-all needs"):
        make_folds(["mBR2", "mJS2", "mJS4"], "aistpp-genre")
    with pytest.raises(ValueError, match=r"aistpp-all needs at least 2 piece numbers .*, the tracks have \[2\]"):
        make_folds(["mBR2", "mJS2"], "aistpp-all")
    with pytest.raises(ValueError, match="unknown AIST"):
        make_folds(["0001", "0002"], "aistpp-all")
    with pytest.raises(ValueError, match="folds: unknown key"):
        ProjectConfig.from_params({"folds": {"select": 1}})
    with pytest.raises(ValueError, match="folds.phantomdance_select must be an integer"):
        FoldsConfig(phantomdance_select=-1)
    # The key before the pool, in a params.yaml, is refused by name.
    old = tmp_path / "params.yaml"
    old.write_text((ROOT / "params.yaml").read_text().replace("  select_pieces: [5]", "  select_per_genre: 1", 1))
    with pytest.raises(ValueError, match=r"^params\.yaml: folds: unknown key\(s\) select_per_genre; known:"):
        ProjectConfig.load(old)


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
