"""Choose `evaluate.beat_easing` / `dance.beat_easing` on selection pieces only (docs/pipeline.md).

Generates each fold's `select` pieces once as `evaluate` does (the pipeline's best.pt of each variant,
MDLT-T crossfade, within the default share of the arm's limits, smoothed at the default σ), eases the
angles into the music's beats (`mdlt.generate.ease_into_beats`, the features' `beat` column, halved beat
by beat where it would add a frame beyond the UR3's limits, as `evaluate` eases) at several strengths and
scores every version as `evaluate` does, beside the truth and the random dance on the same pieces, the
random dance also eased the same way (what the easing brings without the model). The `test` pieces
are not touched. With `--weak-edge-beats` it also eases into the beats with those of a quiet intro
and ending that the column drops (`mdlt.audio.with_weak_edge_beats`; rows "+edges") and scores BAS
against those beats too (`bas_all`; `bas` stays SPEC's, against the column).

    python experiments/easing_on_select.py [--models data/models] [--folds 0 1 2] [--strengths 0 0.2 0.3 0.5 1]
        [--widened] [--weak-edge-beats]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools

import numpy as np

from mdlt.baselines import random_dance
from mdlt.data.schema import ANGLE_COLUMNS, read_table
from mdlt.generate import WideningConfig, arm_dynamics, ease_into_beats
from mdlt.project import ProjectConfig
from mdlt.robot import Ur3
# The sibling script's helpers: the same generation, scoring and tables.
from smoothing_on_select import (SHOWN, by_track, easing_beats, generated_on_select, print_table, reference_rows,
                                 scored_row, summarised)

SHOWN = (*SHOWN, "over_velocity")
SHOWN_ALL = (*SHOWN, "bas_all")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", default="data/models")
    parser.add_argument("--pairs", default="data/pairs/synthetic.parquet")
    parser.add_argument("--folds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--strengths", type=float, nargs="+", default=[0, 0.2, 0.3, 0.5, 1])
    parser.add_argument("--widened", action="store_true",
                        help="ease the widened angles, as evaluate does now (default: not widened, as the first "
                             "table in docs/pipeline.md was measured, before the widening existed)")
    parser.add_argument("--weak-edge-beats", action="store_true",
                        help="ease also into the weak beats of a quiet intro and ending (and score BAS on them too)")
    args = parser.parse_args()
    shown = SHOWN_ALL if args.weak_edge_beats else SHOWN
    project = ProjectConfig.load()
    widening = project.evaluate.widening if args.widened else WideningConfig(floor=0.0)
    config = dataclasses.replace(project.evaluate, generation=("crossfade",), beat_easing=0.0, widening=widening)
    robot_config = project.robot
    wrists = (robot_config.wrist_2, robot_config.wrist_3)
    pairs = read_table(args.pairs, "pairs")
    rows = []
    with Ur3(robot_config) as robot:
        for variant, fold, checkpoint, result, true, beats, generated in generated_on_select(
                args.models, pairs, args.folds, config, robot_config):
            fps, tracks = result["fps"], sorted(true)
            limits = arm_dynamics(robot_config, 1.0, fps)  # as `evaluate` eases: within the UR3 limits
            train = by_track(pairs[pairs["track"].isin(checkpoint.train_tracks)], list(ANGLE_COLUMNS))
            random = dict(zip(tracks, random_dance([train[t] for t in result["train_tracks"]],  # as `evaluate` draws it
                                                   [len(true[t]) for t in tracks], np.random.default_rng(config.seed))))
            easings = {"": beats}
            references = reference_rows(variant, fold, result, "strength", SHOWN)
            if args.weak_edge_beats:  # what evaluate eases into by default, and BAS against those beats
                all_beats = easing_beats(pairs, beats, checkpoint, dataclasses.replace(project.evaluate,
                                                                                       ease_weak_beats=True))
                easings[" +edges"] = all_beats
                angles_of = {"ground_truth": true, "random_dance": random}
                for row in references:
                    row["bas_all"] = summarised(angles_of[row["strength"]], true, all_beats, fps, config, robot,
                                                wrists)["bas"]
            rows += references
            for strength in args.strengths:
                # The model's dance eased, and the random dance eased the same way: what the easing
                # alone brings.
                for (method, made), (label, eased_into) in itertools.product(
                        (("model", generated), ("random_dance", random)), easings.items()):
                    if strength == 0 and label:
                        continue  # not eased: the beats do not matter
                    angles = {t: ease_into_beats(q, eased_into[t], strength, limits) for t, q in made.items()}
                    summary = summarised(angles, true, beats, fps, config, robot, wrists)
                    if args.weak_edge_beats:
                        summary["bas_all"] = summarised(angles, true, all_beats, fps, config, robot, wrists)["bas"]
                    name = f"{strength:g}{label}" if method == "model" else f"random_dance eased {strength:g}{label}"
                    rows.append(scored_row(variant, fold, {"strength": name}, summary, shown))
            print(f"{variant} fold {fold}: scored on {', '.join(tracks)}", flush=True)
    print_table(rows, ["strength"], shown)


if __name__ == "__main__":
    main()
