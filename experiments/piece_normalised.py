"""A trial: each piece's features scaled by that piece's own range (per-song normalisation), as speech
recognisers normalise each utterance against the channel, to see whether music unlike the embedded
generator's then moves the arm more (issue: motion that dances; docs/pipeline.md).

`table` writes a copy of the pairs table whose 438 feature columns are min-max scaled to [0, 1] over
each track (a column constant within a track: 0.5); training on it (the fold's normaliser is fitted on
these scaled features, as always) is then `experiments/defaults_on_select.py --pairs <copy>`, which
scores the selection pieces. `dance` runs `experiments/other_music.py`'s figures with the same
per-song scaling applied to each song's features before the checkpoint's normaliser.

    python experiments/piece_normalised.py table --out data/experiments/piecenorm/pairs.parquet
    python experiments/piece_normalised.py dance --models DIR [--out data/experiments/piecenorm/music]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from mdlt.audio import Normaliser
from mdlt.data.schema import FEATURE_COLUMNS, read_table, write_table


def per_song(frames: np.ndarray) -> np.ndarray:
    """(N, C) features min-max scaled to [0, 1] column by column over these frames (constant: 0.5)."""
    return Normaliser.fit(frames, target=(0.0, 1.0)).transform(frames)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("what", choices=["table", "dance"])
    parser.add_argument("--pairs", type=Path, default=Path("data/pairs/synthetic.parquet"))
    parser.add_argument("--models", type=Path, help="dance: a folder of run folders, as other_music.py takes")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    if args.what == "table":
        if args.out is None:
            parser.error("table needs --out, the scaled copy's path")
        if args.out.resolve() == args.pairs.resolve():
            parser.error(f"--out {args.out} is the input table: write the scaled copy elsewhere")
        table = read_table(args.pairs, "pairs")
        columns = list(FEATURE_COLUMNS)
        for _, rows in table.groupby("track").groups.items():
            table.loc[rows, columns] = per_song(table.loc[rows, columns].to_numpy(np.float64))
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_table(table, args.out, "pairs")
        print(f"{args.out}: {table['track'].nunique()} tracks, features scaled per track")
        return
    if args.models is None:
        parser.error("dance needs --models, a folder of run folders")
    # dance: every transform of raw song features (mdlt dance's) scales them per song first.
    plain = Normaliser.transform
    Normaliser.transform = lambda self, frames: plain(self, per_song(frames))
    sys.path.insert(0, str(Path(__file__).parent))
    import other_music

    sys.argv = [
        "other_music.py",
        "--models",
        str(args.models),
        "--pairs",
        str(args.pairs),
        "--out",
        str(args.out or Path("data/experiments/piecenorm/music")),
    ]
    other_music.main()


if __name__ == "__main__":
    main()
