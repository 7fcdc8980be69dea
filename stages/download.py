"""DVC stage `download`: bring the selected data set into data/raw/<dataset>/."""

import argparse

from mdlt.cli import stage_main
from mdlt.config import load_params
from mdlt.data.download import download


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--out", default=None, help="default: data/raw/<dataset>")
    args = parser.parse_args()
    params = load_params(args.params)
    download(params, args.out or f"data/raw/{params['dataset']}")


if __name__ == "__main__":
    stage_main("download", main)
