"""Cross-validation protocols (SPEC §6): which tracks each fold trains on, selects on and tests on.

Every fold has three disjoint sets:

* `test`:   the protocol's held-out pieces, scored once, by `evaluate`.
  - `aistpp-genre`: per genre, fold k tests piece k and trains on the genre's other pieces.
  - `aistpp-all`:   fold k tests piece k of every genre and trains on all the other pieces (on a partial
    copy, where a genre lacks piece k, fold k tests the pieces k that exist).
  - `phantomdance`: the ids sorted, cut into `n_folds` contiguous blocks; fold k tests block k.
* `select`: a held-aside selection pool, on which training chooses its best checkpoint (and every
  tuning decision is made). It is the same for every fold and no fold tests it, so a setting chosen on
  it and applied to all folds has seen no fold's test piece. For the AIST++ protocols the pool is the
  pieces numbered `select_pieces` (the digit of a music id: mBR5 is piece 5) in every genre: the
  protocol's folds are built over the other pieces (`aistpp-genre`: a genre's folds select on that
  genre's pool pieces); a genre that lacks a held piece number simply has no such pool piece. For
  `phantomdance` (no genres), `phantomdance_select` ids drawn once from all ids by a generator seeded
  with `select_seed`; the blocks are cut over the remaining sorted ids. `select_pieces: []` (or
  `phantomdance_select: 0`) is the documented fallback for sets too small to spare pieces, and the
  paper's configuration: no selection set, every piece is tested by one fold; training then keeps its
  last checkpoint as best.pt (the paper's own rule, best on `test`, is still recorded, labelled).
* `train`:  the rest of the fold's training side.

The synthetic set uses the AIST++ protocols over its genres and pieces. The training stage reads
folds from `data/folds/<protocol>.json` and nowhere else; `read_folds` checks them again.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mdlt.data.aistpp import PIECES_PER_GENRE, check_music_id
from mdlt.fileio import atomic_path

PROTOCOLS = ("aistpp-genre", "aistpp-all", "phantomdance")
SETS = ("train", "select", "test")
MIN_TESTED = 2  # piece numbers a protocol must have left to test: one fold trains while the other tests


@dataclass(frozen=True)
class FoldsConfig:
    """`params.yaml: folds`."""

    phantomdance_folds: int = 10  # number of blocks of the phantomdance protocol (the ids left after selection)
    select_pieces: tuple[int, ...] = (5,)  # AIST++ piece numbers held aside as every fold's select; () = none
    phantomdance_select: int = 26  # ids held aside once as every fold's select set (phantomdance); 0 = none
    select_seed: int = 0  # seeds the draw of the phantomdance selection ids

    def __post_init__(self) -> None:
        for key in ("phantomdance_folds", "phantomdance_select", "select_seed"):
            value = getattr(self, key)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"params.yaml: folds.{key} must be an integer >= 0, got {value!r}")
        # A list given in code is stored as the tuple params.yaml gives, so the two compare equal.
        object.__setattr__(self, "select_pieces", _checked_pieces(self.select_pieces))


def _checked_pieces(pieces: object) -> tuple[int, ...]:
    """`folds.select_pieces` as a tuple: distinct piece numbers 0..5 that leave `MIN_TESTED` to test."""
    numbers = f"0..{PIECES_PER_GENRE - 1}"
    if not isinstance(pieces, (list, tuple)):
        raise ValueError(f"params.yaml: folds.select_pieces must be a list of piece numbers {numbers}, got {pieces!r}")
    pieces = tuple(pieces)
    if not all(isinstance(p, int) and not isinstance(p, bool) and 0 <= p < PIECES_PER_GENRE for p in pieces):
        raise ValueError(
            f"params.yaml: folds.select_pieces must be a list of piece numbers {numbers}, got {list(pieces)}"
        )
    if len(set(pieces)) != len(pieces):
        raise ValueError(f"params.yaml: folds.select_pieces must be distinct piece numbers, got {list(pieces)}")
    if PIECES_PER_GENRE - len(pieces) < MIN_TESTED:
        raise ValueError(
            f"params.yaml: folds.select_pieces must leave at least {MIN_TESTED} of the piece numbers "
            f"{numbers} to test, got {list(pieces)}"
        )
    return pieces


def _by_genre(tracks: list[str]) -> dict[str, dict[int, str]]:
    genres: dict[str, dict[int, str]] = defaultdict(dict)
    for track in tracks:
        genre, index = check_music_id(track)
        genres[genre][index] = track
    return dict(sorted(genres.items()))


def _pool(tracks: list[str], protocol: str, config: FoldsConfig) -> list[str]:
    """The held-aside selection pool of `tracks` (module docstring): every fold's select set, tested by none."""
    if protocol != "phantomdance":
        return [t for t in tracks if check_music_id(t)[1] in config.select_pieces]
    count = config.phantomdance_select
    if count > len(tracks) - MIN_TESTED:
        raise ValueError(
            f"folds: phantomdance has {len(tracks)} ids, too few to hold {count} aside for selection and "
            f"still test {MIN_TESTED} folds (folds.phantomdance_select: 0 for no selection set)"
        )
    rng = np.random.default_rng(config.select_seed)
    return sorted(rng.choice(tracks, size=count, replace=False).tolist()) if count else []


def _test_splits(tracks: list[str], protocol: str, n_folds: int) -> list[tuple[str, list[str], list[str]]]:
    """(name, training side, test) of every fold of `protocol` over `tracks` (the pool already left out)."""
    if protocol == "aistpp-genre":
        folds = []
        for genre, pieces in _by_genre(tracks).items():
            if len(pieces) < MIN_TESTED:
                raise ValueError(
                    f"folds: genre {genre} has {len(pieces)} piece(s) outside folds.select_pieces; "
                    f"aistpp-genre needs at least {MIN_TESTED} in every genre (aistpp-all needs "
                    f"{MIN_TESTED} piece numbers in all)"
                )
            for index, track in sorted(pieces.items()):
                folds.append((f"{genre}-{index}", [t for t in pieces.values() if t != track], [track]))
        return folds
    if protocol == "aistpp-all":
        genres = _by_genre(tracks)
        indices = sorted({i for pieces in genres.values() for i in pieces})
        if len(indices) < MIN_TESTED:
            raise ValueError(
                f"folds: aistpp-all needs at least {MIN_TESTED} piece numbers outside "
                f"folds.select_pieces, the tracks have {indices}"
            )
        # A partial copy may lack some genre's piece k: fold k then tests the pieces k that exist.
        return [
            (f"all-{i}", [t for t in tracks if check_music_id(t)[1] != i], [p[i] for p in genres.values() if i in p])
            for i in indices
        ]
    if not 2 <= n_folds <= len(tracks):
        raise ValueError(
            f"folds: phantomdance needs 2 <= folds.phantomdance_folds <= {len(tracks)} (the ids "
            f"left after folds.phantomdance_select), got {n_folds}"
        )
    bounds = [round(k * len(tracks) / n_folds) for k in range(n_folds + 1)]
    return [
        (f"pd-{k}", tracks[: bounds[k]] + tracks[bounds[k + 1] :], tracks[bounds[k] : bounds[k + 1]])
        for k in range(n_folds)
    ]


def make_folds(tracks: list[str], protocol: str, config: FoldsConfig = FoldsConfig()) -> list[dict]:
    """The folds of `protocol` over `tracks`: a list of {name, train, select, test}, in fold order."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}: expected one of {', '.join(PROTOCOLS)}")
    tracks = sorted(set(tracks))
    if not tracks:
        raise ValueError("folds: no tracks")
    pool = _pool(tracks, protocol, config)
    folds = []
    for name, side, test in _test_splits(sorted(set(tracks) - set(pool)), protocol, config.phantomdance_folds):
        select = pool
        if protocol == "aistpp-genre":  # a genre's fold trains on that genre only: it selects on the same genre
            select = [t for t in pool if check_music_id(t)[0] == check_music_id(test[0])[0]]
        folds.append({"name": name, "train": sorted(side), "select": sorted(select), "test": sorted(test)})
    check_no_selection_leak(folds)
    return folds


def check_no_selection_leak(folds: list[dict], where: str = "folds", hint: str = "") -> None:
    """ValueError when some fold's select piece is some fold's test piece (SPEC §6: a setting chosen on
    the selection pieces is applied to every fold, so it must not have seen any fold's test)."""
    tested = {track: fold["name"] for fold in folds for track in fold["test"]}
    for fold in folds:
        leaked = sorted(set(fold["select"]) & set(tested))
        if leaked:
            raise ValueError(
                f"{where}: fold {fold['name']} selects on {leaked}, tested by fold {tested[leaked[0]]}: "
                f"the selection pieces must be tested by no fold{hint}"
            )


def write_folds(tracks: list[str], protocol: str, out: str | Path, config: FoldsConfig = FoldsConfig()) -> list[dict]:
    """Make the folds of `protocol` (checked by `make_folds`: no selection leak) and write them to `out`
    (JSON), atomically."""
    folds = make_folds(tracks, protocol, config)
    with atomic_path(out) as tmp:
        tmp.write_text(json.dumps({"protocol": protocol, "folds": folds}, indent=1) + "\n")
    return folds


def read_folds(path: str | Path) -> list[dict]:
    """The folds of a `data/folds/<protocol>.json` file, checked: the three sets, disjoint, train and
    test non-empty, and no fold's select piece tested by any fold."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such folds file")
    try:
        data = json.loads(path.read_text())
        folds = data["folds"]
    except (json.JSONDecodeError, KeyError, TypeError, RecursionError) as err:
        raise ValueError(f"{path}: not a folds file ({type(err).__name__})") from err
    if not isinstance(folds, list):
        raise ValueError(f"{path}: not a folds file (folds is not a list)")
    for fold in folds:
        if not isinstance(fold, dict) or not {"name", *SETS} <= set(fold):
            raise ValueError(
                f"{path}: every fold needs name, train, select and test (a folds file from before "
                "the selection sets: re-run `dvc repro folds`)"
            )
        if not all(isinstance(fold[s], list) and all(isinstance(t, str) for t in fold[s]) for s in SETS):
            raise ValueError(f"{path}: fold {fold['name']}: train, select and test must be lists of track names")
        for i, first in enumerate(SETS):
            for second in SETS[i + 1 :]:
                overlap = set(fold[first]) & set(fold[second])
                if overlap:
                    raise ValueError(f"{path}: fold {fold['name']} has {sorted(overlap)} in both {first} and {second}")
        if not fold["train"] or not fold["test"]:
            raise ValueError(f"{path}: fold {fold['name']} has an empty training or test set")
    check_no_selection_leak(
        folds, str(path), " (folds from before the held-aside selection pool: re-run `dvc repro folds`)"
    )
    return folds


def fold_sets(folds_path: str | Path, index: int) -> dict:
    """Fold number `index` of a folds file: {name, train, select, test}."""
    folds = read_folds(folds_path)
    if not 0 <= index < len(folds):
        raise ValueError(
            f"{folds_path}: fold index {index} is out of range (the file has {len(folds)} folds, 0..{len(folds) - 1})"
        )
    return folds[index]
