"""DVC stage `retarget`: the right arm of every track's dance as UR3 joint angles, data/angles/<dataset>.parquet."""

import argparse

from mdlt.cli import stage_main
from mdlt.config import load_params
from mdlt.data.schema import write_table
from mdlt.retarget import RetargetConfig, retarget_dataset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--raw", default=None, help="default: data/raw/<dataset>")
    parser.add_argument("--out", default=None, help="default: data/angles/<dataset>.parquet")
    args = parser.parse_args()
    params = load_params(args.params)
    dataset = params["dataset"]
    table = retarget_dataset(dataset, args.raw or f"data/raw/{dataset}", RetargetConfig.from_params(params))
    out = write_table(table, args.out or f"data/angles/{dataset}.parquet", "angles")
    print(f"wrote {len(table)} frames of {table['track'].nunique()} tracks to {out}")


if __name__ == "__main__":
    stage_main("retarget", main)
