"""The `mdlt` command: one subcommand per pipeline stage, each with explicit input and output paths.

Each `_add_<name>` function below declares one subcommand and the library call it makes; the DVC
stages in `stages/` call the same library functions with paths and params from `params.yaml`.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path

from mdlt import __version__
from mdlt.fileio import check_outputs, check_suffix

# The errors a user's input can cause: reported in one line (a traceback only with MDLT_DEBUG=1).
USER_ERRORS = (ValueError, FileNotFoundError, NotImplementedError, IsADirectoryError, NotADirectoryError,
               PermissionError)


def _add_synth(sub: argparse._SubParsersAction) -> None:
    from mdlt.data.synthetic import SynthConfig

    p = sub.add_parser("synth", help="generate the synthetic data set (AIST++ layout)")
    p.add_argument("--out", required=True, type=Path, help="output folder (replaced whole)")
    p.add_argument("--seed", type=int, default=SynthConfig.seed)
    p.add_argument("--genres", nargs="+", default=list(SynthConfig.genres), metavar="GG",
                   help="AIST++ genre codes, e.g. BR HO JS")
    p.add_argument("--pieces", type=int, default=SynthConfig.pieces, help="pieces per genre (1-6)")
    p.add_argument("--seconds", type=float, nargs="+", default=list(SynthConfig.seconds),
                   metavar="S", help="piece duration: S, or a range MIN MAX")
    p.add_argument("--sample-rate", type=int, default=SynthConfig.sample_rate)

    def run(args: argparse.Namespace) -> None:
        from mdlt.data.synthetic import generate

        if len(args.seconds) not in (1, 2):
            raise ValueError("--seconds takes one duration or a range MIN MAX")
        low, high = args.seconds[0], args.seconds[-1]
        config = SynthConfig(args.seed, tuple(args.genres), args.pieces, (low, high), args.sample_rate)
        out = generate(args.out, config)
        print(f"wrote {len(config.genres) * config.pieces} synthetic pieces to {out}")

    p.set_defaults(func=run)


def _add_fetch(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fetch", help="bring AIST++ or PhantomDance into a raw data folder (the download stage)")
    p.add_argument("dataset", choices=("aistpp", "phantomdance"))
    source = p.add_mutually_exclusive_group()
    source.add_argument("--root", type=Path, help="an unpacked copy of the data set (default for aistpp: download)")
    source.add_argument("--archive", type=Path, help="phantomdance: the zip downloaded from its page")
    p.add_argument("--out", required=True, type=Path, help="output folder (replaced whole)")
    p.add_argument("--params", type=Path, default=Path("params.yaml"),
                   help="mirrors, genres, download folder from its data.<dataset> section, if the file exists")

    def run(args: argparse.Namespace) -> None:
        from mdlt.config import load_params, section
        from mdlt.data.dataset import list_tracks
        from mdlt.data.download import acquire

        if args.archive is not None and args.dataset == "aistpp":
            raise ValueError("--archive is for phantomdance; for aistpp use --root, or put the archives in the "
                             "download folder (docs/data.md)")
        params = dict(section(load_params(args.params), f"data.{args.dataset}")) if args.params.is_file() else {}
        for key in ("root", "archive", "download_dir", "manifest"):  # relative to the project, as in `dvc repro`
            if params.get(key) and not Path(params[key]).expanduser().is_absolute():
                params[key] = args.params.parent / params[key]
        if args.root is not None or args.archive is not None:
            params["root"] = args.root
            if args.dataset == "phantomdance":
                params["archive"] = args.archive
        out = acquire(args.dataset, params, args.out)
        print(f"{args.dataset}: {len(list_tracks(args.dataset, out))} pairs in {out}")

    p.set_defaults(func=run)


def _add_features(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("features", help="the 438 audio features of any audio files, as a parquet table")
    p.add_argument("audio", nargs="+", type=Path, metavar="AUDIO",
                   help="audio files librosa can read (wav, flac, ogg, mp3; any rate and channels)")
    p.add_argument("--out", required=True, type=Path, help="output parquet file (track = file name stem)")
    p.add_argument("--fps", type=float, default=None,
                   help="feature frames per second (default: params.yaml features.fps of its data set, else 60)")
    p.add_argument("--params", type=Path, default=Path("params.yaml"),
                   help="recipe from its features section, if the file exists (default: params.yaml)")
    p.add_argument("--jobs", type=int, default=0, help="worker processes (0: all cores)")
    p.add_argument("--skip-bad", action="store_true", help="leave unreadable or bad files out with a warning")

    def run(args: argparse.Namespace) -> None:
        import dataclasses

        from mdlt.audio import CHUNK_SECONDS, FeatureConfig, write_features
        from mdlt.config import load_params, section

        config, chunk_seconds = FeatureConfig(), CHUNK_SECONDS
        if args.params.is_file():
            params = load_params(args.params)
            config = FeatureConfig.from_params(section(params, "features"), params["dataset"])
            chunk_seconds = section(params, "features").get("chunk_seconds", CHUNK_SECONDS)
        changes = {"skip_bad": True} if args.skip_bad else {}
        if args.fps is not None:
            changes["fps"] = args.fps
        config = dataclasses.replace(config, **changes)
        table = write_features([(path.stem, path) for path in args.audio], config, args.out, jobs=args.jobs,
                               chunk_seconds=chunk_seconds)
        skipped = len(table.attrs["skipped"])
        print(f"wrote {len(table)} frames of {table['track'].nunique()} pieces at {config.fps:g} fps to {args.out}"
              + (f" ({skipped} bad files skipped)" if skipped else ""))

    p.set_defaults(func=run)


def _retarget_params(path: Path) -> dict:
    """params.yaml as a dict if it exists (else {}), with retarget.smpl_model_dir relative to it."""
    from mdlt.config import load_params

    if not path.is_file():
        return {}
    params = load_params(path)
    retarget = dict(params.get("retarget") or {})
    if retarget.get("smpl_model_dir") and not Path(retarget["smpl_model_dir"]).expanduser().is_absolute():
        retarget["smpl_model_dir"] = str(path.parent / retarget["smpl_model_dir"])
    return {**params, "retarget": retarget}


def _add_retarget(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("retarget", help="UR3 arm angles q1..q4 of dance motions, as a parquet table")
    p.add_argument("motions", nargs="+", type=Path, metavar="MOTION",
                   help="AIST++ motion pickles (annotations/motions/<seq>.pkl; timestamps from the "
                        "sibling keypoints2d/ folder when present) or PhantomDance motion .json files")
    p.add_argument("--out", required=True, type=Path, help="output parquet file (track = file name stem)")
    p.add_argument("--params", type=Path, default=Path("params.yaml"),
                   help="settings from its retarget section, if the file exists (default: params.yaml)")

    def run(args: argparse.Namespace) -> None:
        from mdlt.data.schema import write_table
        from mdlt.retarget import RetargetConfig, retarget_files

        check_outputs({f"the motion {m}": m for m in args.motions}, {"--out": args.out})
        table = retarget_files(args.motions, RetargetConfig.from_params(_retarget_params(args.params)))
        write_table(table, args.out, "angles")
        print(f"wrote {len(table)} frames of {table['track'].nunique()} motions to {args.out}")

    p.set_defaults(func=run)


def _add_show_pose(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("show-pose", help="PNG of a dance's skeleton beside the UR3 in the retargeted pose")
    p.add_argument("motion", type=Path, metavar="MOTION", help="an AIST++ motion pickle or PhantomDance .json")
    p.add_argument("--frames", type=int, nargs="+", default=None, metavar="F",
                   help="motion frame indices to show (default: 5 spread over the motion)")
    p.add_argument("--out", required=True, type=Path, help="output PNG file")
    p.add_argument("--params", type=Path, default=Path("params.yaml"),
                   help="retarget and robot sections, if the file exists (default: params.yaml)")

    def run(args: argparse.Namespace) -> None:
        import numpy as np

        from mdlt.retarget import RetargetConfig, load_motion_file, write_pose_figure
        from mdlt.robot import RobotConfig

        check_suffix(args.out, (".png",), "the figure")  # it is written as PNG whatever the name says
        params = _retarget_params(args.params)
        config = RetargetConfig.from_params(params)
        motion = load_motion_file(args.motion, config)
        frames = args.frames or np.linspace(0, motion.n_frames - 1, 5).round().astype(int).tolist()
        write_pose_figure(motion, frames, args.out, config, RobotConfig.from_params(params))
        print(f"wrote {args.out} ({motion.name}, frames {', '.join(map(str, frames))})")

    p.set_defaults(func=run)


def _add_sync(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sync", help="pair a features table with an angles table (nearest timestamp)")
    p.add_argument("--features", required=True, type=Path, help="features parquet")
    p.add_argument("--angles", required=True, type=Path, help="angles parquet")
    p.add_argument("--dataset", choices=("synthetic", "aistpp", "phantomdance"), default=None,
                   help="decides the genre column and, for aistpp, maps sequence names to music ids "
                        "(default: params.yaml's dataset)")
    p.add_argument("--fps", type=float, help="feature frame rate, recorded in the sidecar "
                                             "(default: params.yaml's features.fps of the data set)")
    p.add_argument("--params", type=Path, default=Path("params.yaml"), help="where the defaults come from")
    p.add_argument("--out", required=True, type=Path, help="pairs parquet")
    p.add_argument("--sidecar", type=Path, help="JSON summary (default: OUT with .json)")

    def run(args: argparse.Namespace) -> None:
        from mdlt.config import load_params
        from mdlt.sync import write_pairs

        if args.dataset is None or args.fps is None:
            if not args.params.is_file():
                raise FileNotFoundError(f"{args.params}: no params file to take --dataset and --fps from; "
                                        "give both, e.g. --dataset aistpp --fps 60")
            params = load_params(args.params)
            dataset = args.dataset or params["dataset"]
            fps = args.fps if args.fps is not None else float(params["features"]["fps"][dataset])
        else:
            dataset, fps = args.dataset, args.fps
        pairs = write_pairs(args.features, args.angles, dataset, fps, args.out,
                            args.sidecar or args.out.with_suffix(".json"))
        print(f"wrote {len(pairs)} frames of {pairs['track'].nunique()} tracks to {args.out}")

    p.set_defaults(func=run)


def _add_folds(sub: argparse._SubParsersAction) -> None:
    from mdlt.folds import PROTOCOLS, FoldsConfig

    p = sub.add_parser("folds", help="write the cross-validation folds of a protocol over some tracks")
    p.add_argument("--protocol", required=True, choices=PROTOCOLS)
    p.add_argument("--pairs", required=True, type=Path, help="a pairs parquet (its tracks are used)")
    p.add_argument("--n-folds", type=int, default=FoldsConfig.phantomdance_folds,
                   help="phantomdance protocol: number of folds")
    p.add_argument("--select-per-genre", type=int, default=FoldsConfig.select_per_genre,
                   help="AIST++ protocols: selection pieces per genre (0: no selection set)")
    p.add_argument("--phantomdance-select", type=int, default=FoldsConfig.phantomdance_select,
                   help="phantomdance protocol: selection ids per fold (0: no selection set)")
    p.add_argument("--select-seed", type=int, default=FoldsConfig.select_seed,
                   help="seed of the draw of the selection pieces")
    p.add_argument("--out", required=True, type=Path)

    def run(args: argparse.Namespace) -> None:
        from mdlt.data.schema import read_table
        from mdlt.folds import write_folds

        check_outputs({"--pairs": args.pairs}, {"--out": args.out})
        tracks = sorted(set(read_table(args.pairs, "pairs")["track"]))
        config = FoldsConfig(args.n_folds, args.select_per_genre, args.phantomdance_select, args.select_seed)
        folds = write_folds(tracks, args.protocol, args.out, config)
        print(f"wrote {len(folds)} folds to {args.out}")

    p.set_defaults(func=run)


def _add_inspect(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("inspect", help="summarise a features/angles/pairs table or a folds file")
    p.add_argument("path", type=Path)
    p.add_argument("--track", help="only this track")
    p.add_argument("--plot", type=Path, metavar="OUT.png", help="draw one track (default: the first)")

    def run(args: argparse.Namespace) -> None:
        from mdlt.inspection import plot_track, summarise

        print(summarise(args.path, args.track))
        if args.plot:
            print(f"plot: {plot_track(args.path, args.plot, args.track)}")

    p.set_defaults(func=run)


def _add_model_info(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("model-info", help="parameter counts of the model configurations in params.yaml")
    p.add_argument("--variant", choices=("transformer", "mamba"), help="only this variant (default: both)")
    p.add_argument("--params", type=Path, default=Path("params.yaml"), help="read its model.<variant> sections")

    def run(args: argparse.Namespace) -> None:
        from mdlt.config import load_params, section
        from mdlt.models import build_model, config_from_params, count_parameters

        params = load_params(args.params)
        for variant in [args.variant] if args.variant else ["transformer", "mamba"]:
            config = config_from_params(variant, section(params, f"model.{variant}"))
            model = build_model(variant, config)
            print(f"{variant}: {count_parameters(model):,} parameters  ({config})")

    p.set_defaults(func=run)


def _train_line(summary: dict, out: Path) -> str:
    """One line on a finished training run (`mdlt.train.train_fold`'s summary)."""
    chosen = (f"best select AJE {summary['best_select_aje']:.4f} rad at step {summary['best_step']}"
              if summary["selection"] == "select" else f"no selection set: the last checkpoint (step {summary['best_step']})")
    return f"{summary['variant']} {summary['fold']}: step {summary['step']}, {chosen} -> {out}/best.pt"


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train one variant on one cross-validation fold (the train stage)")
    p.add_argument("--pairs", required=True, type=Path, help="the pairs parquet")
    p.add_argument("--folds", required=True, type=Path, help="a folds JSON file (the folds stage)")
    p.add_argument("--fold", required=True, type=int, help="index of the fold in the folds file")
    p.add_argument("--variant", required=True, choices=("transformer", "mamba"))
    p.add_argument("--out", required=True, type=Path, help="model folder: best.pt, last.pt, run.json, live/ "
                   "(a matching earlier run there is continued)")
    p.add_argument("--params", type=Path, default=Path("params.yaml"), help="model, features and train sections")

    def run(args: argparse.Namespace) -> None:
        from mdlt.config import load_params
        from mdlt.train import train_from_params

        summary = train_from_params(load_params(args.params), args.pairs, args.folds, args.fold, args.variant, args.out)
        print(_train_line(summary, args.out))

    p.set_defaults(func=run)


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="score a checkpoint and the three baselines on held-out tracks (SPEC §6)")
    p.add_argument("--model", required=True, type=Path, help="a checkpoint (best.pt)")
    p.add_argument("--pairs", required=True, type=Path, help="the pairs parquet holding the tracks and the "
                   "checkpoint's training tracks")
    p.add_argument("--tracks", nargs="+", metavar="TRACK",
                   help="tracks to evaluate (default: a fold's test tracks with --folds/--fold, else every pairs "
                        "track the checkpoint neither trained nor was selected on)")
    p.add_argument("--folds", type=Path, help="a folds file: with --fold, score that fold's test tracks")
    p.add_argument("--fold", type=int, help="index of the checkpoint's fold in --folds")
    p.add_argument("--generation", nargs="+", choices=("crossfade", "sliding"),
                   help="MDLT-T's generation mode(s), each scored from the same checkpoint; the first is the "
                        "headline (default: params.yaml evaluate.generation)")
    p.add_argument("--select-pieces", action="store_true",
                   help="allow scoring the checkpoint's own selection tracks (for tuning decisions, not results)")
    p.add_argument("--out", type=Path, help="write the full result as JSON")
    p.add_argument("--angles", type=Path, help="write the generated angles (angles parquet)")
    p.add_argument("--params", type=Path, default=Path("params.yaml"),
                   help="evaluate and robot sections, if the file exists (default: params.yaml)")

    def run(args: argparse.Namespace) -> None:
        import dataclasses

        from mdlt.config import load_params
        from mdlt.evaluate import EvalConfig, evaluate_files, format_table
        from mdlt.robot import RobotConfig

        params = load_params(args.params) if args.params.is_file() else {}
        config = EvalConfig.from_params(params.get("evaluate") or {})
        if args.generation:
            config = dataclasses.replace(config, generation=tuple(args.generation))
        result = evaluate_files(args.model, args.pairs, tracks=args.tracks, folds_path=args.folds, fold=args.fold,
                                config=config, robot_config=RobotConfig.from_params(params), out=args.out,
                                angles_out=args.angles, allow_select=args.select_pieces)
        print(f"{result['variant']} checkpoint at step {result['step']}, {len(result['tracks'])} track(s):")
        print(format_table(result))

    p.set_defaults(func=run)


def _add_report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="the evaluation report (metrics.json, index.md/html, media) from evaluations")
    p.add_argument("--evals", type=Path, default=Path("data/eval"), help="folder of <variant>-<fold>.json/.parquet")
    p.add_argument("--models", type=Path, default=Path("data/models"), help="folder of <variant>-<fold>/live/")
    p.add_argument("--pairs", type=Path, help="the pairs parquet (default: data/pairs/<dataset>.parquet)")
    p.add_argument("--audio", type=Path, help="the music folder (default: data/raw/<dataset>/audio)")
    p.add_argument("--out", type=Path, default=Path("reports"))
    p.add_argument("--params", type=Path, default=Path("params.yaml"), help="dataset, protocol, train.folds, report")

    def run(args: argparse.Namespace) -> None:
        from mdlt.config import load_params
        from mdlt.report import report_from_params, summary_text

        params = load_params(args.params)
        dataset = params["dataset"]
        metrics = report_from_params(params, args.evals, args.models, args.pairs or Path(f"data/pairs/{dataset}.parquet"),
                                     args.audio or Path(f"data/raw/{dataset}/audio"), args.out)
        print(summary_text(metrics, args.out))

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
    p.add_argument("--generation", choices=("crossfade", "sliding"),
                   help="MDLT-T's generation (default: params.yaml dance.generation)")
    p.add_argument("--params", type=Path, default=Path("params.yaml"),
                   help="dance and robot sections, if the file exists (default: params.yaml)")

    def run(args: argparse.Namespace) -> None:
        import dataclasses

        from mdlt.config import load_params
        from mdlt.dance import DanceConfig, run_dance
        from mdlt.robot import RobotConfig

        params = load_params(args.params) if args.params.is_file() else {}
        config = DanceConfig.from_params(params)
        if args.device:
            config = dataclasses.replace(config, device=args.device)
        if args.generation:
            config = dataclasses.replace(config, generation=args.generation)
        result = run_dance(args.song, args.model, args.out, config, RobotConfig.from_params(params),
                           video=args.video, urscript=args.urscript, variant=args.variant, stream=args.stream)
        print(result.summary())
        print("wrote " + ", ".join(str(p) for p in (args.out, args.video, args.urscript) if p is not None))

    p.set_defaults(func=run)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mdlt", description="Music to Dance as Language Translation, for a UR3 robot arm."
    )
    parser.add_argument("--version", action="version", version=f"mdlt {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in (_add_synth, _add_fetch, _add_features, _add_retarget, _add_show_pose,
                _add_sync, _add_folds, _add_inspect, _add_model_info, _add_train, _add_evaluate, _add_report,
                _add_dance):
        add(sub)
    return parser


def report_errors(where: str, run: Callable[[], object]) -> int:
    """Run `run`; a user error becomes one line on stderr naming `where`, and exit status 2.

    Set MDLT_DEBUG=1 for the traceback instead. SIGTERM ends it as SystemExit(143), after the cleanups
    (temporary files, worker processes) have run.
    """
    from mdlt.workers import terminate_cleanly

    try:
        with terminate_cleanly():
            run()
    except USER_ERRORS as err:
        if os.environ.get("MDLT_DEBUG") == "1":
            raise
        print(f"{where}: error: {err}", file=sys.stderr)
        return 2
    return 0


def stage_main(name: str, run: Callable[[], object]) -> None:
    """Entry point of a `stages/` script: `run` with one-line errors, exiting non-zero on one."""
    code = report_errors(f"stage {name}", run)
    if code:
        sys.exit(code)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return report_errors(f"mdlt {args.command}", lambda: args.func(args))


if __name__ == "__main__":
    sys.exit(main())
