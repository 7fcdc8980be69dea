"""Cross-validation protocols (SPEC §6): which tracks each fold trains on, selects on and tests on.

Every fold has three disjoint sets:

* `test`:   the protocol's held-out pieces, scored once, by `evaluate`.
  - `aistpp-genre`: per genre, fold k tests piece k and trains on the genre's other pieces.
  - `aistpp-all`:   fold k tests piece k of every genre and trains on all the other pieces (on a partial
    copy, where a genre lacks piece k, fold k tests the pieces k that exist).
  - `phantomdance`: the ids sorted, cut into `n_folds` contiguous blocks; fold k tests block k.
* `select`: pieces taken from the fold's training side, on which training chooses its best checkpoint
  (and every tuning decision is made). The rule: for the AIST++ protocols, `select_per_genre` pieces
  of each genre; for `phantomdance` (no genres), `phantomdance_select` ids; drawn without replacement
  from the fold's training side by a generator seeded with (`select_seed`, fold index), so that the
  same settings give the same sets. `select_per_genre: 0` (or `phantomdance_select: 0`) is the
  documented fallback for sets too small to spare a piece: no selection set; training then keeps its
  last checkpoint as best.pt (the paper's own rule, best on `test`, is still recorded, labelled).
* `train`:  the rest of the training side.

The synthetic set uses the AIST++ protocols over its genres and pieces. The training stage reads
folds from `data/folds/<protocol>.json` and nowhere else.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mdlt.data.aistpp import check_music_id
from mdlt.fileio import atomic_path

PROTOCOLS = ("aistpp-genre", "aistpp-all", "phantomdance")
SETS = ("train", "select", "test")


@dataclass(frozen=True)
class FoldsConfig:
    """`params.yaml: folds`."""

    phantomdance_folds: int = 10   # number of blocks of the phantomdance protocol (260 ids: 26 each)
    select_per_genre: int = 1      # selection pieces per genre (AIST++ protocols); 0 = no selection set
    phantomdance_select: int = 26  # selection ids per fold (phantomdance protocol); 0 = no selection set
    select_seed: int = 0           # seeds the draw of the selection pieces

    def __post_init__(self) -> None:
        for key in ("phantomdance_folds", "select_per_genre", "phantomdance_select", "select_seed"):
            value = getattr(self, key)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"params.yaml: folds.{key} must be an integer >= 0, got {value!r}")


def _by_genre(tracks: list[str]) -> dict[str, dict[int, str]]:
    genres: dict[str, dict[int, str]] = defaultdict(dict)
    for track in tracks:
        genre, index = check_music_id(track)
        genres[genre][index] = track
    return dict(sorted(genres.items()))


def _test_splits(tracks: list[str], protocol: str, n_folds: int) -> list[tuple[str, list[str], list[str]]]:
    """(name, training side, test) of every fold of `protocol`."""
    if protocol == "aistpp-genre":
        folds = []
        for genre, pieces in _by_genre(tracks).items():
            if len(pieces) < 2:
                raise ValueError(f"folds: genre {genre} has {len(pieces)} piece; aistpp-genre needs at least 2 in "
                                 "every genre (aistpp-all needs 2 piece numbers in all)")
            for index, track in sorted(pieces.items()):
                folds.append((f"{genre}-{index}", [t for t in pieces.values() if t != track], [track]))
        return folds
    if protocol == "aistpp-all":
        genres = _by_genre(tracks)
        indices = sorted({i for pieces in genres.values() for i in pieces})
        if len(indices) < 2:
            raise ValueError(f"folds: aistpp-all needs at least 2 piece numbers, the tracks have {indices}")
        # A partial copy may lack some genre's piece k: fold k then tests the pieces k that exist.
        return [(f"all-{i}", [t for t in tracks if check_music_id(t)[1] != i], [p[i] for p in genres.values() if i in p])
                for i in indices]
    if protocol == "phantomdance":
        if not 2 <= n_folds <= len(tracks):
            raise ValueError(f"folds: phantomdance needs 2 <= n_folds <= {len(tracks)} tracks, got {n_folds}")
        bounds = [round(k * len(tracks) / n_folds) for k in range(n_folds + 1)]
        return [(f"pd-{k}", tracks[: bounds[k]] + tracks[bounds[k + 1]:], tracks[bounds[k]: bounds[k + 1]])
                for k in range(n_folds)]
    raise ValueError(f"unknown protocol {protocol!r}: expected one of {', '.join(PROTOCOLS)}")


def _selection(name: str, side: list[str], protocol: str, config: FoldsConfig, rng: np.random.Generator) -> list[str]:
    """The selection pieces of one fold's training side (module docstring)."""
    if protocol == "phantomdance":
        groups, count = {"all ids": side}, config.phantomdance_select
        knob = "folds.phantomdance_select"
    else:
        groups = defaultdict(list)
        for track in side:
            groups[check_music_id(track)[0]].append(track)
        count, knob = config.select_per_genre, "folds.select_per_genre"
    chosen = []
    for group, members in sorted(groups.items()):
        if count and len(members) <= count:
            raise ValueError(f"folds: fold {name}: {group} has {len(members)} training piece(s), too few to take "
                             f"{count} for selection and still train ({knob}: 0 for no selection set, docs/pipeline.md)")
        chosen += rng.choice(sorted(members), size=count, replace=False).tolist() if count else []
    return chosen


def make_folds(tracks: list[str], protocol: str, config: FoldsConfig = FoldsConfig()) -> list[dict]:
    """The folds of `protocol` over `tracks`: a list of {name, train, select, test}, in fold order."""
    tracks = sorted(set(tracks))
    if not tracks:
        raise ValueError("folds: no tracks")
    folds = []
    for index, (name, side, test) in enumerate(_test_splits(tracks, protocol, config.phantomdance_folds)):
        select = _selection(name, side, protocol, config, np.random.default_rng([config.select_seed, index]))
        folds.append({"name": name, "train": sorted(set(side) - set(select)), "select": sorted(select),
                      "test": sorted(test)})
    return folds


def write_folds(tracks: list[str], protocol: str, out: str | Path, config: FoldsConfig = FoldsConfig()) -> list[dict]:
    """Make the folds of `protocol` and write them to `out` (JSON), atomically."""
    folds = make_folds(tracks, protocol, config)
    with atomic_path(out) as tmp:
        tmp.write_text(json.dumps({"protocol": protocol, "folds": folds}, indent=1) + "\n")
    return folds


def read_folds(path: str | Path) -> list[dict]:
    """The folds of a `data/folds/<protocol>.json` file, checked: the three sets, disjoint, train and
    test non-empty."""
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
            raise ValueError(f"{path}: every fold needs name, train, select and test (a folds file from before "
                             "the selection sets: re-run `dvc repro folds`)")
        if not all(isinstance(fold[s], list) and all(isinstance(t, str) for t in fold[s]) for s in SETS):
            raise ValueError(f"{path}: fold {fold['name']}: train, select and test must be lists of track names")
        for i, first in enumerate(SETS):
            for second in SETS[i + 1:]:
                overlap = set(fold[first]) & set(fold[second])
                if overlap:
                    raise ValueError(f"{path}: fold {fold['name']} has {sorted(overlap)} in both {first} and {second}")
        if not fold["train"] or not fold["test"]:
            raise ValueError(f"{path}: fold {fold['name']} has an empty training or test set")
    return folds


def fold_sets(folds_path: str | Path, index: int) -> dict:
    """Fold number `index` of a folds file: {name, train, select, test}."""
    folds = read_folds(folds_path)
    if not 0 <= index < len(folds):
        raise ValueError(f"{folds_path}: fold index {index} is out of range (the file has {len(folds)} folds, "
                         f"0..{len(folds) - 1})")
    return folds[index]
