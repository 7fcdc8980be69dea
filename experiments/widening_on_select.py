"""Choose `evaluate.widening` / `dance.widening` on selection pieces only (docs/pipeline.md).

Generates each fold's `select` pieces once as `evaluate` does up to the widening (the pipeline's best.pt
of each variant, MDLT-T crossfade, within the default share of the arm's limits, smoothed at the
default σ), widens the arm's slow moves (`mdlt.generate.widen_slow_moves`, held to the UR3's limits
as `evaluate` holds it) at several settings, eases them into the beats as `evaluate` does, and scores
every version as `evaluate` does, beside the truth and the random dance on the same pieces. The
`test` pieces are not touched.

    python experiments/widening_on_select.py [--models data/models] [--folds 0 1 2] \\
        [--settings 0,1,4 0.6,1,4 0.8,1,4 1,1,4 0.8,0.5,4 0.8,2,4 0.8,1,2]   # floor,seconds,max_gain
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from mdlt.data.schema import read_table
from mdlt.generate import WideningConfig, arm_dynamics, ease_into_beats, widen_slow_moves
from mdlt.project import ProjectConfig
from mdlt.robot import Ur3
# The sibling script's helpers: the same generation, scoring and tables.
from smoothing_on_select import (SHOWN, easing_beats, generated_on_select, print_table, reference_rows, scored_row,
                                 summarised)

SHOWN = (*SHOWN, "over_velocity")


def setting(text: str) -> WideningConfig:
    floor, seconds, max_gain = (float(x) for x in text.split(","))
    return WideningConfig(floor, seconds, max_gain)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", default="data/models")
    parser.add_argument("--pairs", default="data/pairs/synthetic.parquet")
    parser.add_argument("--folds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--variants", nargs="+", default=["transformer", "mamba"])
    parser.add_argument("--settings", type=setting, nargs="+",
                        default=[setting(s) for s in ("0,1,4", "0.6,1,4", "0.8,1,4", "1,1,4", "0.8,0.5,4", "0.8,2,4",
                                                      "0.8,1,2")])
    args = parser.parse_args()
    project = ProjectConfig.load()
    config = dataclasses.replace(project.evaluate, generation=("crossfade",), beat_easing=0.0,
                                 widening=WideningConfig(floor=0.0))
    robot_config = project.robot
    wrists = (robot_config.wrist_2, robot_config.wrist_3)
    pairs = read_table(args.pairs, "pairs")
    rows = []
    with Ur3(robot_config) as robot:
        for variant, fold, checkpoint, result, true, beats, generated in generated_on_select(
                args.models, pairs, args.folds, config, robot_config, args.variants):
            fps, tracks = result["fps"], sorted(true)
            limits = arm_dynamics(robot_config, 1.0, fps)  # as `evaluate` widens and eases: within the UR3 limits
            spread = np.asarray(checkpoint.dance_spread)  # the training dances' (the pipeline's checkpoints have it)
            rows += reference_rows(variant, fold, result, "widening", SHOWN)
            eased_into = easing_beats(pairs, beats, checkpoint, project.evaluate)
            for widening in args.settings:
                angles = {t: ease_into_beats(widen_slow_moves(q, spread, widening, fps, limits), eased_into[t],
                                             project.evaluate.beat_easing, limits) for t, q in generated.items()}
                summary = summarised(angles, true, beats, fps, config, robot, wrists)
                spread_share = np.mean([np.linalg.norm(angles[t].std(axis=0)) / np.linalg.norm(spread) for t in tracks])
                name = f"{widening.floor:g},{widening.seconds:g},{widening.max_gain:g}"
                rows.append({**scored_row(variant, fold, {"widening": name}, summary, SHOWN), "spread": spread_share})
            print(f"{variant} fold {fold}: scored on {', '.join(tracks)}", flush=True)
    print_table(rows, ["widening"], (*SHOWN, "spread"))


if __name__ == "__main__":
    main()
