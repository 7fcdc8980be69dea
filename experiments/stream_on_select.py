"""Choose `dance.stream.smoothing` on selection pieces only (docs/robot.md, "Live streaming").

For each variant and fold, the pipeline's best.pt dances each of the fold's `select` pieces live, as
`mdlt dance --stream` does (`mdlt.dance.generate_poses`, the params.yaml `dance` settings), with the
streamed smoothing on and off, and offline with the same smoothing and nothing after it (offline
widening and easing need the whole song: off here, so that only the live features differ); the script
prints, before the safety filter, AJE against the true dance (over the frames the pairs table has) and
against that offline generation, mean jerk and the share of frames over the UR3 acceleration limit,
and the median and worst latency per frame. The `test` pieces are not touched.

    python experiments/stream_on_select.py [--models data/models] [--folds 0 1 2]
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import pandas as pd

from mdlt import metrics
from mdlt.checkpoint import load_checkpoint
from mdlt.dance import generate_poses
from mdlt.data.dataset import list_tracks
from mdlt.data.schema import ANGLE_COLUMNS, read_table
from mdlt.project import ProjectConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", default="data/models")
    parser.add_argument("--pairs", default="data/pairs/synthetic.parquet")
    parser.add_argument("--raw", default="data/raw/synthetic")
    parser.add_argument("--folds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    project = ProjectConfig.load()
    robot = project.robot
    pairs = read_table(args.pairs, "pairs")
    music = {t.track: t.audio_path for t in list_tracks("synthetic", args.raw)}
    limits = (np.asarray(robot.velocity_limits), np.asarray(robot.acceleration_limits))
    rows = []
    for variant in ("transformer", "mamba"):
        for fold in args.folds:
            checkpoint = load_checkpoint(f"{args.models}/{variant}-{fold}/best.pt")
            model, normaliser, recipe = checkpoint.build_model("cpu"), checkpoint.build_normaliser(), checkpoint.feature_recipe()
            for track in sorted(checkpoint.select_tracks):
                true = pairs[pairs["track"] == track].sort_values("frame")[list(ANGLE_COLUMNS)].to_numpy(np.float64)
                offline = None
                for mode, smoothing in (("offline", True), ("live", False), ("live", True)):
                    live = mode == "live"
                    config = dataclasses.replace(project.dance, stream=dataclasses.replace(project.dance.stream,
                                                                                          smoothing=smoothing),
                                                 widening=dataclasses.replace(project.dance.widening, floor=0.0),
                                                 beat_easing=0.0)
                    made = generate_poses(music[track], model, normaliser, recipe, config, stream=live,
                                          progress=False, robot=robot)
                    n = min(len(true), len(made.poses))
                    q = np.asarray(made.poses[:n], np.float64)
                    offline = q if offline is None else offline
                    feasible = metrics.feasibility(q, recipe.fps, *limits)
                    rows.append({"variant": variant, "fold": fold, "track": track, "mode": mode,
                                 "smoothing": smoothing, "aje": metrics.aje(q, true[:n]),
                                 "aje_vs_offline": metrics.aje(q, offline), "jerk": feasible["jerk"],
                                 "over_acceleration": feasible["over_acceleration"],
                                 "latency_median": float(np.median(made.latency_s)) if live else np.nan,
                                 "latency_worst": float(made.latency_s.max()) if live else np.nan})
                    print(rows[-1], flush=True)
    table = pd.DataFrame(rows)
    print(table.groupby(["variant", "fold", "mode", "smoothing"]).mean(numeric_only=True).to_string())
    print(table.groupby(["variant", "mode", "smoothing"]).mean(numeric_only=True).to_string())


if __name__ == "__main__":
    main()
