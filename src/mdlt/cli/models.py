"""Subcommands on the models: training, evaluation, the report, and making a trained model dance."""

from __future__ import annotations

import argparse
from pathlib import Path


def _add_model_info(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("model-info", help="parameter counts of the model configurations in params.yaml")
    p.add_argument("--variant", choices=("transformer", "mamba"), help="only this variant (default: both)")
    p.add_argument("--params", type=Path, default=Path("params.yaml"), help="read its model.<variant> sections")

    def run(args: argparse.Namespace) -> None:
        from mdlt.models import build_model, count_parameters
        from mdlt.project import ProjectConfig

        models = ProjectConfig.load(args.params).models
        for variant in [args.variant] if args.variant else ["transformer", "mamba"]:
            config = models[variant]
            model = build_model(variant, config)
            print(f"{variant}: {count_parameters(model):,} parameters  ({config})")

    p.set_defaults(func=run)


def _train_line(summary: dict, out: Path) -> str:
    """One line on a finished training run (`mdlt.train.train_fold`'s summary)."""
    chosen = (
        f"best select AJE {summary['best_select_aje']:.4f} rad at step {summary['best_step']}"
        if summary["selection"] == "select"
        else f"no selection set: the last checkpoint (step {summary['best_step']})"
    )
    resumed = f" (continued from step {summary['resumed_from']})" if summary.get("resumed_from") is not None else ""
    return f"{summary['variant']} {summary['fold']}: step {summary['step']}{resumed}, {chosen} -> {out}/best.pt"


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train one variant on one cross-validation fold (the train stage)")
    p.add_argument("--pairs", required=True, type=Path, help="the pairs parquet")
    p.add_argument("--folds", required=True, type=Path, help="a folds JSON file (the folds stage)")
    p.add_argument("--fold", required=True, type=int, help="index of the fold in the folds file")
    p.add_argument("--variant", required=True, choices=("transformer", "mamba"))
    p.add_argument(
        "--out",
        required=True,
        type=Path,
        help="model folder: best.pt, last.pt, run.json, live/ (a matching earlier run there is continued)",
    )
    p.add_argument("--seed", type=int, help="the run's seed (default: the first of train.seeds)")
    p.add_argument("--params", type=Path, default=Path("params.yaml"), help="model, features and train sections")

    def run(args: argparse.Namespace) -> None:
        import dataclasses

        from mdlt.project import ProjectConfig
        from mdlt.train import train_fold

        config = ProjectConfig.load(args.params)
        seed = config.train_seeds[0] if args.seed is None else args.seed
        summary = train_fold(
            args.pairs,
            args.folds,
            args.fold,
            args.variant,
            args.out,
            config.models[args.variant],
            config.features,
            dataclasses.replace(config.train, seed=seed),
        )
        if summary is not None:  # None: a torchrun rank other than 0, which writes nothing
            print(_train_line(summary, args.out))

    p.set_defaults(func=run)


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="score a checkpoint and the three baselines on held-out tracks (SPEC §6)")
    p.add_argument("--model", required=True, type=Path, help="a checkpoint (best.pt)")
    p.add_argument(
        "--pairs",
        required=True,
        type=Path,
        help="the pairs parquet holding the tracks and the checkpoint's training tracks",
    )
    p.add_argument(
        "--tracks",
        nargs="+",
        metavar="TRACK",
        help="tracks to evaluate (default: a fold's test tracks with --folds/--fold, else every pairs "
        "track the checkpoint neither trained nor was selected on)",
    )
    p.add_argument("--folds", type=Path, help="a folds file: with --fold, score that fold's test tracks")
    p.add_argument("--fold", type=int, help="index of the checkpoint's fold in --folds")
    p.add_argument(
        "--generation",
        nargs="+",
        choices=("crossfade", "sliding"),
        help="MDLT-T's generation mode(s), each scored from the same checkpoint; the first is the "
        "headline (default: params.yaml evaluate.generation)",
    )
    p.add_argument(
        "--select-pieces",
        action="store_true",
        help="allow scoring the checkpoint's own selection tracks (for tuning decisions, not results)",
    )
    p.add_argument("--out", type=Path, help="write the full result as JSON")
    p.add_argument("--angles", type=Path, help="write the model's own angles (angles parquet)")
    p.add_argument("--deployed", type=Path, help="write the model's angles after the deployment chain (angles parquet)")
    p.add_argument(
        "--dancers",
        type=Path,
        help="the dancers table (sync's <dataset>.dancers.parquet): scores the second dancer of each track",
    )
    p.add_argument(
        "--params",
        type=Path,
        default=Path("params.yaml"),
        help="evaluate, deploy and robot sections, if the file exists (default: params.yaml)",
    )

    def run(args: argparse.Namespace) -> None:
        import dataclasses

        from mdlt.evaluate import evaluate_files, format_table
        from mdlt.project import ProjectConfig

        project = ProjectConfig.load(args.params, required=False)
        config = project.evaluate
        if args.generation:
            config = dataclasses.replace(config, generation=tuple(args.generation))
        result = evaluate_files(
            args.model,
            args.pairs,
            tracks=args.tracks,
            folds_path=args.folds,
            fold=args.fold,
            config=config,
            robot_config=project.robot,
            out=args.out,
            angles_out=args.angles,
            allow_select=args.select_pieces,
            chain=project.deploy,
            dancers_path=args.dancers,
            deployed_out=args.deployed,
        )
        print(f"{result['variant']} checkpoint at step {result['step']}, {len(result['tracks'])} track(s):")
        print(format_table(result))

    p.set_defaults(func=run)


def _add_report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="the evaluation report (metrics.json, index.md/html, media) from evaluations")
    p.add_argument(
        "--evals",
        type=Path,
        default=Path("data/eval"),
        help="folder of <run>.json/.parquet (run: <variant>-<fold>-s<seed>)",
    )
    p.add_argument("--models", type=Path, default=Path("data/models"), help="folder of <run>/live/, <run>/summary.json")
    p.add_argument("--pairs", type=Path, help="the pairs parquet (default: data/pairs/<dataset>.parquet)")
    p.add_argument("--audio", type=Path, help="the music folder (default: data/raw/<dataset>/audio)")
    p.add_argument(
        "--dance-range",
        type=Path,
        help="folder of the dance_range results <run>.json (default: none, section omitted)",
    )
    p.add_argument("--out", type=Path, default=Path("reports"))
    p.add_argument(
        "--params", type=Path, default=Path("params.yaml"), help="dataset, protocol, train.folds and .seeds, report"
    )

    def run(args: argparse.Namespace) -> None:
        from mdlt.project import ProjectConfig
        from mdlt.report import summary_text, write_report

        config = ProjectConfig.load(args.params)
        metrics = write_report(
            args.evals,
            args.models,
            args.pairs or Path(f"data/pairs/{config.dataset}.parquet"),
            args.audio or Path(f"data/raw/{config.dataset}/audio"),
            args.out,
            config.dataset,
            config.protocol,
            list(config.train_folds),
            list(config.train_seeds),
            config.report,
            config.robot,
            dance_range_dir=args.dance_range,
        )
        print(summary_text(metrics, args.out))

    p.set_defaults(func=run)


def _add_dance_range(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dance-range", help="how far a checkpoint's dance moves on other music, and the filter's share")
    p.add_argument("--model", required=True, type=Path, help="a trained checkpoint (best.pt)")
    p.add_argument("--clips", required=True, type=Path, help="a folder of .wav clips (mdlt synth-other)")
    p.add_argument("--pairs", required=True, type=Path, help="the pairs parquet the checkpoint was trained on")
    p.add_argument(
        "--generated",
        required=True,
        type=Path,
        help="the checkpoint's deployed test pieces (the parquet of mdlt evaluate --deployed)",
    )
    p.add_argument("--out", required=True, type=Path, help="the figures, as JSON")
    p.add_argument(
        "--params",
        type=Path,
        default=Path("params.yaml"),
        help="dance, deploy, robot and other_music sections, if the file exists (default: params.yaml)",
    )

    def run(args: argparse.Namespace) -> None:
        from mdlt.dance_range import dance_range_files, format_rows
        from mdlt.project import ProjectConfig

        project = ProjectConfig.load(args.params, required=False)
        result = dance_range_files(
            args.model,
            args.clips,
            args.pairs,
            args.generated,
            args.out,
            project.dance,
            project.robot,
            project.other_music,
            chain=project.deploy,
        )
        print(format_rows(result["rows"]))

    p.set_defaults(func=run)


def _add_dance(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dance", help="a song to a safe UR3 trajectory (CSV/parquet), video and URScript")
    p.add_argument("song", type=Path, metavar="SONG", help="any audio file librosa reads (any length, rate, channels)")
    p.add_argument("--model", required=True, type=Path, help="a trained checkpoint (best.pt)")
    p.add_argument("--out", required=True, type=Path, help="trajectory file: .csv or .parquet")
    p.add_argument("--video", type=Path, help="also render the simulated UR3 dancing, with the music (.mp4)")
    p.add_argument("--urscript", type=Path, help="also write a URScript program (servoj per frame)")
    p.add_argument("--variant", choices=("transformer", "mamba"), help="refuse a checkpoint of the other variant")
    p.add_argument("--stream", action="store_true", help="generate live from audio read in chunks; report latency")
    p.add_argument("--device", help="auto, cpu or cuda (default: params.yaml dance.device)")
    p.add_argument(
        "--generation",
        choices=("crossfade", "sliding"),
        help="MDLT-T's generation (default: params.yaml dance.generation)",
    )
    p.add_argument(
        "--params",
        type=Path,
        default=Path("params.yaml"),
        help="dance, deploy and robot sections, if the file exists (default: params.yaml)",
    )

    def run(args: argparse.Namespace) -> None:
        import dataclasses

        from mdlt.dance import run_dance
        from mdlt.project import ProjectConfig

        project = ProjectConfig.load(args.params, required=False)
        config = project.dance
        if args.device:
            config = dataclasses.replace(config, device=args.device)
        if args.generation:
            config = dataclasses.replace(config, generation=args.generation)
        result = run_dance(
            args.song,
            args.model,
            args.out,
            config,
            project.robot,
            video=args.video,
            urscript=args.urscript,
            variant=args.variant,
            stream=args.stream,
            chunk_seconds=project.feature_chunk_seconds,
            chain=project.deploy,
        )
        print(result.summary())
        print("wrote " + ", ".join(str(p) for p in (args.out, args.video, args.urscript) if p is not None))

    p.set_defaults(func=run)


COMMANDS = (_add_model_info, _add_train, _add_evaluate, _add_report, _add_dance_range, _add_dance)
