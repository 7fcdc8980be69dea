"""DVC stage `features`: the 438 raw audio features of every piece -> data/features/<dataset>.parquet."""

import argparse

from mdlt.audio import CHUNK_SECONDS, FeatureConfig, write_features
from mdlt.cli import stage_main
from mdlt.config import load_params, section
from mdlt.data.dataset import list_tracks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--raw", default=None, help="default: data/raw/<dataset>")
    parser.add_argument("--out", default=None, help="default: data/features/<dataset>.parquet")
    parser.add_argument("--report", default=None, help="default: data/features/<dataset>.report.json")
    args = parser.parse_args()
    params = load_params(args.params)
    dataset = params["dataset"]
    features = section(params, "features")
    tracks = list_tracks(dataset, args.raw or f"data/raw/{dataset}")
    write_features(
        [(t.track, t.audio_path) for t in tracks],
        FeatureConfig.from_params(features, dataset),
        args.out or f"data/features/{dataset}.parquet",
        args.report or f"data/features/{dataset}.report.json",
        jobs=features.get("jobs"),
        chunk_seconds=features.get("chunk_seconds", CHUNK_SECONDS),
    )


if __name__ == "__main__":
    stage_main("features", main)
