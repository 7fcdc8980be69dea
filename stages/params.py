"""DVC stage `params`: check every section of params.yaml (unknown keys, wrong types) before any work."""

import argparse

from mdlt.cli import stage_main
from mdlt.config import load_params
from mdlt.project import ProjectConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    args = parser.parse_args()
    config = ProjectConfig.from_params(load_params(args.params))
    print(f"{args.params}: every section checked (dataset {config.dataset}, protocol {config.protocol}, "
          f"folds {list(config.train_folds)})")


if __name__ == "__main__":
    stage_main("params", main)
