"""Choose `evaluate.dynamics_fraction` / `dance.dynamics_fraction` on selection pieces only (docs/pipeline.md).

Generates each fold's `select` pieces with the pipeline's best.pt of each variant (MDLT-T crossfade),
without and with the UR3's velocity and acceleration limits (times a fraction) kept inside the
generation loop (`mdlt.generate.within_dynamics`: each frame is moved to the nearest reachable pose,
which is fed back), smooths them at the default σ and scores every version as `evaluate` does. The
`test` pieces are not touched.

    python experiments/dynamics_on_select.py [--models data/models] [--folds 0 1 2] [--fractions 0 1 0.8 0.6]
"""

from __future__ import annotations

import argparse

import numpy as np

from mdlt.checkpoint import load_checkpoint
from mdlt.data.schema import ANGLE_COLUMNS, beat_frames, read_table
from mdlt.generate import arm_dynamics, generate, smooth, torch_threads
from mdlt.project import ProjectConfig
from mdlt.robot import Ur3
from smoothing_on_select import by_track, print_table, scored_row, summarised  # the sibling script, scored the same way


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", default="data/models")
    parser.add_argument("--pairs", default="data/pairs/synthetic.parquet")
    parser.add_argument("--folds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--fractions", type=float, nargs="+", default=[0.0, 1.0, 0.8, 0.6],
                        help="of the UR3 limits kept while generating; 0 = off")
    args = parser.parse_args()
    project = ProjectConfig.load()
    config, robot_config = project.evaluate, project.robot
    wrists = (robot_config.wrist_2, robot_config.wrist_3)
    pairs = read_table(args.pairs, "pairs")
    rows = []
    with Ur3(robot_config) as robot:
        for variant in ("transformer", "mamba"):
            for fold in args.folds:
                checkpoint = load_checkpoint(f"{args.models}/{variant}-{fold}/best.pt")
                recipe, normaliser = checkpoint.feature_recipe(), checkpoint.build_normaliser()
                model, fps = checkpoint.build_model("cpu"), recipe.fps
                tracks = sorted(checkpoint.select_tracks)
                mine = pairs[pairs["track"].isin(tracks)]
                true = by_track(mine, list(ANGLE_COLUMNS))
                beats = {t: beat_frames(b[:, 0]) for t, b in by_track(mine, ["beat"]).items()}
                features = [normaliser.transform(by_track(mine, list(recipe.columns))[t]) for t in tracks]
                for fraction in args.fractions:
                    dynamics = arm_dynamics(robot_config, fraction, fps)
                    with torch_threads(config.threads):
                        made = generate(model, features, device="cpu", progress=False, generation="crossfade",
                                        dynamics=dynamics)
                    for sigma in (0.0, config.smoothing_s.of(variant) * fps):
                        angles = {t: smooth(q.astype(np.float64), sigma) for t, q in zip(tracks, made)}
                        summary = summarised(angles, true, beats, fps, config, robot, wrists)
                        rows.append(scored_row(variant, fold, {"fraction": fraction, "sigma": sigma}, summary))
                print(f"{variant} fold {fold}: scored on {', '.join(tracks)}", flush=True)
    print_table(rows, ["fraction", "sigma"])


if __name__ == "__main__":
    main()
