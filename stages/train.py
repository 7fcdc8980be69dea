"""DVC stage `train@<variant>-<fold>`: train one variant on one fold into data/models/<variant>-<fold>/."""

import argparse
import json

from mdlt.cli import stage_main
from mdlt.config import load_params
from mdlt.train import train_from_params


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--pairs", required=True, help="the sync stage's pairs parquet")
    parser.add_argument("--folds", required=True, help="the folds stage's JSON file")
    parser.add_argument("--fold", required=True, type=int, help="index of the fold in the folds file")
    parser.add_argument("--variant", required=True, choices=("transformer", "mamba"))
    parser.add_argument("--out", required=True, help="model folder: best.pt, last.pt, run.json, live/")
    args = parser.parse_args()
    summary = train_from_params(load_params(args.params), args.pairs, args.folds, args.fold, args.variant, args.out)
    print(json.dumps(summary))


if __name__ == "__main__":
    stage_main("train", main)
