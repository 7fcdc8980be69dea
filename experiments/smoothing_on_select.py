"""Choose `evaluate.smoothing_s` / `dance.smoothing_s` on selection pieces only (docs/pipeline.md).

Generates each fold's `select` pieces once with the pipeline's best.pt of each variant (MDLT-T
crossfade), smooths the angles with `mdlt.generate.smooth` at several σ and scores every version as
`evaluate` does. With `--chained` each smoothed version is then widened and eased into the beats as
`evaluate` does now (held to the UR3's limits); without it, as the first table in docs/pipeline.md was
measured, before the widening and the easing existed. The `test` pieces are not touched.

    python experiments/smoothing_on_select.py [--models data/models] [--folds 0 1 2] [--sigmas 0 1 2 3 5 8] [--chained]
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import pandas as pd

from mdlt.checkpoint import load_checkpoint
from mdlt.data.schema import ANGLE_COLUMNS, beat_frames, read_table
from mdlt.evaluate import evaluate, score_track, summarise
from mdlt.generate import WideningConfig, arm_dynamics, beats_to_ease, ease_into_beats, smooth, widen_slow_moves
from mdlt.project import ProjectConfig
from mdlt.robot import Ur3

SHOWN = ("aje", "over_acceleration", "jerk", "bas", "fid_k", "div_k")


def by_track(table: pd.DataFrame, columns: list[str]) -> dict[str, np.ndarray]:
    return {str(t): rows.sort_values("frame")[columns].to_numpy(np.float64) for t, rows in table.groupby("track")}


def summarised(angles: dict[str, np.ndarray], true: dict[str, np.ndarray], beats: dict[str, np.ndarray], fps: float,
               config, robot, wrists) -> dict:
    """`evaluate`'s summary of the angles (by track) against the true ones of the same tracks."""
    tracks = sorted(angles)
    per_track = {t: score_track(angles[t], true[t], beats[t], fps, config, robot) for t in tracks}
    return summarise(per_track, angles, true, tracks, fps, config, wrists)


def scored_row(variant: str, fold: int, setting: dict, summary: dict, shown=SHOWN) -> dict:
    """One row of a results table: the run, its setting (column: value) and the `shown` metrics of `summary`."""
    return {"variant": variant, "fold": fold, **setting, **{name: summary[name] for name in shown}}


def reference_rows(variant: str, fold: int, result: dict, column: str, shown=SHOWN) -> list[dict]:
    """The ground truth's and the random dance's rows on the same pieces, named in `column`."""
    return [scored_row(variant, fold, {column: method}, result["methods"][method]["all"], shown)
            for method in ("ground_truth", "random_dance")]


def print_table(rows: list[dict], settings: list[str], shown=SHOWN) -> None:
    """Every row, then the mean over folds per variant and setting (a column that mixes names and
    numbers is grouped as text)."""
    table = pd.DataFrame(rows)
    print(table.to_string(index=False))
    print("\nmean over folds:")
    for column in settings:
        if table[column].dtype == object:
            table[column] = table[column].astype(str)
    print(table.groupby(["variant", *settings])[list(shown)].mean().to_string())


def easing_beats(pairs: pd.DataFrame, beats: dict[str, np.ndarray], checkpoint, config) -> dict[str, np.ndarray]:
    """The beats `evaluate` eases into with `config`, by track (`mdlt.generate.beats_to_ease`)."""
    onsets, recipe = by_track(pairs[pairs["track"].isin(list(beats))], ["onset"]), checkpoint.feature_recipe()
    return {t: beats_to_ease(onsets[t][:, 0], b, recipe, config.beat_easing, config.ease_weak_beats)
            for t, b in beats.items()}


def generated_on_select(models: str, pairs: pd.DataFrame, folds: list[int], config, robot_config,
                        variants=("transformer", "mamba")):
    """For each variant and fold, the selection pieces generated as `evaluate` generates them with the
    pipeline's best.pt: (variant, fold, checkpoint, evaluate's result on them, and by track their true
    angles, music beats and generated angles)."""
    for variant in variants:
        for fold in folds:
            checkpoint = load_checkpoint(f"{models}/{variant}-{fold}/best.pt")
            tracks = sorted(checkpoint.select_tracks)
            result, table = evaluate(checkpoint, pairs, tracks, config, robot_config, progress=False, allow_select=True)
            mine = pairs[pairs["track"].isin(tracks)]
            beats = {t: beat_frames(b[:, 0]) for t, b in by_track(mine, ["beat"]).items()}
            yield (variant, fold, checkpoint, result, by_track(mine, list(ANGLE_COLUMNS)), beats,
                   by_track(table, list(ANGLE_COLUMNS)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", default="data/models")
    parser.add_argument("--pairs", default="data/pairs/synthetic.parquet")
    parser.add_argument("--folds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--variants", nargs="+", default=["transformer", "mamba"])
    parser.add_argument("--sigmas", type=float, nargs="+", default=[0, 1, 2, 3, 5, 8], help="frames")
    parser.add_argument("--chained", action="store_true",
                        help="widen and ease each smoothed version as evaluate does (default: neither)")
    args = parser.parse_args()
    project = ProjectConfig.load()
    config = dataclasses.replace(project.evaluate, generation=("crossfade",), smoothing_s=0.0, beat_easing=0.0,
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
            rows += reference_rows(variant, fold, result, "sigma_frames")
            eased_into = easing_beats(pairs, beats, checkpoint, project.evaluate)
            for sigma in args.sigmas:
                angles = {t: smooth(q, sigma) for t, q in generated.items()}
                if args.chained:
                    angles = {t: ease_into_beats(widen_slow_moves(q, spread, project.evaluate.widening, fps, limits),
                                                 eased_into[t], project.evaluate.beat_easing, limits)
                              for t, q in angles.items()}
                summary = summarised(angles, true, beats, fps, config, robot, wrists)
                rows.append(scored_row(variant, fold, {"sigma_frames": sigma}, summary))
            print(f"{variant} fold {fold}: scored on {', '.join(tracks)}", flush=True)
    print_table(rows, ["sigma_frames"])


if __name__ == "__main__":
    main()
