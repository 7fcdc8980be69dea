"""Re-decide the tuned training defaults on selection pieces only (docs/experiments.md, "Defaults").

For each arm (the defaults, and one switch set back to the paper's value), train each variant on a
fold's `train` pieces and score its best.pt on the fold's `select` pieces: AJE, the share of frames
over the UR3 acceleration limit, mean jerk, BAS and FID_k, with the baselines on the same pieces.
The fold's `test` pieces are never scored here (training logs their AJE for the paper's figure only;
this script does not read it).

    python experiments/defaults_on_select.py --fold 0 [--arms gains velocity ...] [--reuse-default data/models]

`--reuse-default DIR` takes the default arm's runs from the pipeline (`DIR/<variant>-<fold>-s0/best.pt`)
instead of training them again: the same settings, the same seed. Every arm trains the first seed of
train.seeds (the `seed*` arms: another).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from mdlt.workers import configure_process

configure_process()  # as the `mdlt` command does, before torch and numba load

from mdlt.evaluate import evaluate_files, summary  # noqa: E402
from mdlt.folds import fold_sets  # noqa: E402
from mdlt.project import ProjectConfig, load_params  # noqa: E402
from mdlt.train import train_fold  # noqa: E402

# One switch back to the paper's value per arm (params.yaml keys and values).
ARMS = {
    "default": {},
    "gains": {
        "model.transformer.frame_gain": 1.0,
        "model.transformer.tempogram_gain": 1.0,
        "model.mamba.frame_gain": 1.0,
        "model.mamba.tempogram_gain": 1.0,
    },
    "velocity": {"train.velocity_weight": 0.0},
    # Not the paper's: a heavier velocity loss, for a smoother own output (issue 47):
    "velocity300": {"train.velocity_weight": 300.0},
    "velocity1000": {"train.velocity_weight": 1000.0},
    "offset": {"train.pose_offset": 0.0},
    "rollout2": {"train.rollout_passes": 2},
    "rollout3": {"train.rollout_passes": 3},
    "rollout1": {"train.rollout_passes": 1},
    "rollout_dropout": {"train.rollout_dropout": True},  # not the paper's: the earlier default
    "bfloat16": {"train.precision": "bfloat16"},  # not the paper's: matrix products in bfloat16 (faster)
    "swing": {"train.swing_weight.mamba": 3.0},  # not the paper's: the earlier default
    # Trials of the swing loss's weight (docs/pipeline.md), not the paper's values:
    "swing10": {"train.swing_weight.transformer": 10.0, "train.swing_weight.mamba": 10.0},
    "swing_t30": {"train.swing_weight.transformer": 30.0},
    "swing_m6": {"train.swing_weight.mamba": 6.0},
    # Longer training than `make repro` affords (docs/pipeline.md, "Longer training"):
    "steps1000": {"train.steps": 1000, "train.eval_every": 250},
    # MDLT-T hearing 1 s of music per window instead of 1/3 s (docs/pipeline.md, "MDLT-T hearing a second"):
    "context60": {"model.transformer.context": 60},
    # The four early defaults, each back to the paper's value (docs/experiments.md, "Defaults"):
    "bidirectional": {"model.transformer.causal_encoder": False, "model.transformer.causal_cross_attention": False},
    "bidirectional_encoder": {"model.transformer.causal_encoder": False},
    "full_cross_attention": {"model.transformer.causal_cross_attention": False},
    "position_init_std": {"model.transformer.position_init_std": 1.0},
    "start_at_pose": {"train.start_at_pose": False},
    # The default with other seeds: what chance alone moves:
    "seed1": {"train.seeds": [1]},
    "seed2": {"train.seeds": [2]},
}
COLUMNS = ("aje", "over_acceleration", "jerk", "bas_music", "beat_lock", "fid_k")


def with_overrides(params: dict, overrides: dict) -> dict:
    params = json.loads(json.dumps(params))  # a deep copy
    for key, value in overrides.items():
        *parents, leaf = key.split(".")
        node = params
        for name in parents:
            node = node[name]
        if leaf not in node:
            raise ValueError(f"{key}: no such params.yaml key")
        node[leaf] = value
    return params


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fold", type=int, default=0)
    parser.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS))
    parser.add_argument("--variants", nargs="+", default=["transformer", "mamba"])
    parser.add_argument("--pairs", type=Path, default=Path("data/pairs/synthetic.parquet"))
    parser.add_argument("--folds", type=Path, default=Path("data/folds/aistpp-all.json"))
    parser.add_argument("--out", type=Path, default=Path("data/experiments"))
    parser.add_argument("--reuse-default", type=Path, help="the pipeline's data/models, for the default arm")
    parser.add_argument("--threads", type=int, help="train.threads for the runs (1: two sweeps side by side)")
    args = parser.parse_args()
    params = load_params()
    project = ProjectConfig.from_params(params)
    if args.threads is not None:
        params["train"]["threads"] = args.threads
    select = fold_sets(args.folds, args.fold)["select"]
    if not select:
        raise SystemExit(f"{args.folds}: fold {args.fold} has no selection pieces")
    eval_config = dataclasses.replace(project.evaluate, generation=("crossfade",))
    rows = []
    for arm in args.arms:
        arm_params = with_overrides(params, ARMS[arm])
        for variant in args.variants:
            config = ProjectConfig.from_params(arm_params)
            seed = config.train_seeds[0]
            run = args.out / f"{arm}-{variant}-{args.fold}"
            if arm == "default" and args.reuse_default:
                run = args.reuse_default / f"{variant}-{args.fold}-s{seed}"
            else:
                train_fold(
                    args.pairs,
                    args.folds,
                    args.fold,
                    variant,
                    run,
                    config.models[variant],
                    config.features,
                    dataclasses.replace(config.train, seed=seed),
                )
            result = evaluate_files(
                run / "best.pt",
                args.pairs,
                tracks=select,
                config=eval_config,
                robot_config=project.robot,
                allow_select=True,
                progress=False,
            )
            own = summary(result, "own")  # the models' own output: what a default of theirs changes
            scores = own["model"]
            rows.append(
                {
                    "arm": arm,
                    "variant": variant,
                    "fold": args.fold,
                    "best_step": result["step"],
                    **{c: scores[c] for c in COLUMNS},
                    "mean_pose_aje": own["mean_pose"]["aje"],
                    "truth_over_acceleration": own["ground_truth"]["over_acceleration"],
                }
            )
            print(json.dumps(rows[-1]), flush=True)
            args.out.mkdir(parents=True, exist_ok=True)  # after every run: a stopped sweep keeps its rows
            (args.out / f"select-fold{args.fold}-{'-'.join(args.variants)}.json").write_text(
                json.dumps(rows, indent=1) + "\n"
            )
    print(f"| arm | variant | best step | {' | '.join(COLUMNS)} |")
    print("|---|---|---|" + "---|" * len(COLUMNS))
    for r in rows:
        print(
            f"| {r['arm']} | {r['variant']} | {r['best_step']} | "
            + " | ".join(f"{r[c]:.3g}" if r[c] is not None else "n/a" for c in COLUMNS)
            + " |"
        )


if __name__ == "__main__":
    main()
