"""DVC stage `sync`: pair audio feature frames with retargeted poses into data/pairs/<dataset>.parquet."""

import argparse

from mdlt.cli import stage_main
from mdlt.config import load_params
from mdlt.sync import write_pairs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--features", required=True)
    parser.add_argument("--angles", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--sidecar", required=True)
    args = parser.parse_args()
    params = load_params(args.params)
    dataset = params["dataset"]
    write_pairs(args.features, args.angles, dataset, params["features"]["fps"][dataset], args.out, args.sidecar)


if __name__ == "__main__":
    stage_main("sync", main)
