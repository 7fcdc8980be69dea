"""Where FID_k's distance comes from, on selection pieces only (docs/pipeline.md, "Smoothing").

Generates each fold's `select` pieces as `evaluate` does (the pipeline's best.pt of each variant, every
inference setting of params.yaml) and prints, per kinetic feature of the 2-s clips (each joint's mean
squared velocity, then acceleration, then the flange's mean speed), the generated clips' mean and
spread in units of the true clips' (z-scored by them, as FID_k is): 0 and 1 where they match. The
`test` pieces are not touched.

    python experiments/fid_terms_on_select.py [--models data/models] [--folds 0 1 2] [--smoothing-s 0.083]
"""

from __future__ import annotations

import argparse
import dataclasses

from mdlt import metrics
from mdlt.data.schema import read_table
from mdlt.project import ProjectConfig
from smoothing_on_select import generated_on_select

TERMS = [f"v²{j}" for j in range(1, 5)] + [f"a²{j}" for j in range(1, 5)] + ["flange"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", default="data/models")
    parser.add_argument("--pairs", default="data/pairs/synthetic.parquet")
    parser.add_argument("--folds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--smoothing-s", type=float, help="σ (s) for both variants instead of params.yaml's")
    args = parser.parse_args()
    project = ProjectConfig.load()
    config = dataclasses.replace(project.evaluate, generation=project.evaluate.generation[:1])
    if args.smoothing_s is not None:
        config = dataclasses.replace(config, smoothing_s=args.smoothing_s)
    wrists = (project.robot.wrist_2, project.robot.wrist_3)
    pairs = read_table(args.pairs, "pairs")
    print(f"{'run':16} {'':6} " + " ".join(f"{t:>6}" for t in TERMS) + "   FID_k")
    for variant, fold, _, result, true, _, generated in generated_on_select(args.models, pairs, args.folds, config,
                                                                              project.robot):
        tracks, fps = sorted(true), result["fps"]
        clip = max(3, int(round(config.clip_seconds * fps)))
        reference = metrics.clip_features([true[t] for t in tracks], fps, clip, wrists)
        made = metrics.clip_features([generated[t] for t in tracks], fps, clip, wrists)
        z = (made - reference.mean(axis=0)) / reference.std(axis=0)
        fid = metrics.fid_k(made, reference)
        for what, values in (("mean", z.mean(axis=0)), ("spread", z.std(axis=0))):
            print(f"{variant + ' ' + str(fold):16} {what:6} " + " ".join(f"{v:6.2f}" for v in values)
                  + (f"   {fid:.1f}" if what == "mean" else ""))


if __name__ == "__main__":
    main()
