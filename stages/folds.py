"""DVC stage `folds`: the cross-validation folds of `protocol` over the paired tracks."""

import argparse
import json
from pathlib import Path

from mdlt.cli import stage_main
from mdlt.config import load_params, section
from mdlt.folds import FoldsConfig, write_folds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--pairs-info", required=True, help="the sync stage's JSON sidecar")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    params = load_params(args.params)
    tracks = sorted(json.loads(Path(args.pairs_info).read_text())["per_track"])
    write_folds(tracks, params["protocol"], args.out, FoldsConfig.from_params(section(params, "folds")))


if __name__ == "__main__":
    stage_main("folds", main)
