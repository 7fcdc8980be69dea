"""Subcommands on the tables: features, angles, pairs and folds from raw files, and looking at them."""

from __future__ import annotations

import argparse
from pathlib import Path

from mdlt.fileio import check_outputs, check_suffix


def _check_files_or_raw(files: list[Path], name: str, raw: Path | None, params: Path) -> None:
    """Files by hand or a data set's raw folder, not both; the folder needs the params file naming the data set."""
    if bool(files) == (raw is not None):
        raise ValueError(f"give either {name} files or --raw FOLDER (a data set's raw folder)")
    if raw is not None and not params.is_file():
        raise FileNotFoundError(f"{params}: --raw needs the params file that names the data set")


def _add_features(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("features", help="the 438 audio features of audio files or of a data set (the features stage)")
    p.add_argument(
        "audio",
        nargs="*",
        type=Path,
        metavar="AUDIO",
        help="audio files librosa can read (wav, flac, ogg, mp3; any rate and channels)",
    )
    p.add_argument(
        "--raw",
        type=Path,
        help="instead of AUDIO: every track of this raw folder of params.yaml's data set (the features stage)",
    )
    p.add_argument("--out", required=True, type=Path, help="output parquet file (track = file name stem)")
    p.add_argument("--report", type=Path, help="also a JSON report: frames per piece, pieces skipped")
    p.add_argument(
        "--fps",
        type=float,
        default=None,
        help="feature frames per second (default: params.yaml features.fps of its data set, else 60)",
    )
    p.add_argument(
        "--params",
        type=Path,
        default=Path("params.yaml"),
        help="recipe from its features section, if the file exists (default: params.yaml)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="worker processes (0: all cores; default: params.yaml features.jobs, else 0)",
    )
    p.add_argument("--skip-bad", action="store_true", help="leave unreadable or bad files out with a warning")

    def run(args: argparse.Namespace) -> None:
        import dataclasses

        from mdlt.audio import write_features
        from mdlt.data.dataset import list_tracks
        from mdlt.project import ProjectConfig

        _check_files_or_raw(args.audio, "AUDIO", args.raw, args.params)
        project = ProjectConfig.load(args.params, required=False)
        config = project.features
        changes = {"skip_bad": True} if args.skip_bad else {}
        if args.fps is not None:
            changes["fps"] = args.fps
        config = dataclasses.replace(config, **changes)
        tracks = (
            [(t.track, t.audio_path) for t in list_tracks(project.dataset, args.raw)]
            if args.raw is not None
            else [(path.stem, path) for path in args.audio]
        )
        table = write_features(
            tracks,
            config,
            args.out,
            args.report,
            jobs=args.jobs if args.jobs is not None else project.feature_jobs,
            chunk_seconds=project.feature_chunk_seconds,
        )
        skipped = len(table.attrs["skipped"])
        print(
            f"wrote {len(table)} frames of {table['track'].nunique()} pieces at {config.fps:g} fps to {args.out}"
            + (f" ({skipped} bad files skipped)" if skipped else "")
        )

    p.set_defaults(func=run)


def _add_retarget(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("retarget", help="UR3 arm angles q1..q4 of dance motions or of a data set (the retarget stage)")
    p.add_argument(
        "motions",
        nargs="*",
        type=Path,
        metavar="MOTION",
        help="AIST++ motion pickles (annotations/motions/<seq>.pkl; timestamps from the "
        "sibling keypoints2d/ folder when present) or PhantomDance motion .json files",
    )
    p.add_argument(
        "--raw",
        type=Path,
        help="instead of MOTION: every track of this raw folder of params.yaml's "
        "data set (the retarget stage; tracks are music ids)",
    )
    p.add_argument("--out", required=True, type=Path, help="output parquet file (track = file name stem)")
    p.add_argument(
        "--dancers-out",
        type=Path,
        help="with --raw: also the other dances of each music piece, a "
        "dancers table (the retarget stage's <dataset>.dancers.parquet)",
    )
    p.add_argument(
        "--params",
        type=Path,
        default=Path("params.yaml"),
        help="settings from its retarget section, if the file exists (default: params.yaml)",
    )

    def run(args: argparse.Namespace) -> None:
        from mdlt.data.schema import write_table
        from mdlt.project import ProjectConfig
        from mdlt.retarget import retarget_dataset, retarget_files, retarget_with_dancers

        _check_files_or_raw(args.motions, "MOTION", args.raw, args.params)
        if args.dancers_out is not None and args.raw is None:
            raise ValueError("--dancers-out needs --raw: motion files by hand have no other dances")
        project = ProjectConfig.load(args.params, required=False)
        config = project.retarget
        dancers = None
        if args.raw is not None:
            check_outputs({"--raw": args.raw}, {"--out": args.out, "--dancers-out": args.dancers_out})
            if args.dancers_out is not None:
                table, dancers = retarget_with_dancers(project.dataset, args.raw, config)
            else:
                table = retarget_dataset(project.dataset, args.raw, config)
        else:
            check_outputs({f"the motion {m}": m for m in args.motions}, {"--out": args.out})
            table = retarget_files(args.motions, config)
        write_table(table, args.out, "angles")
        print(f"wrote {len(table)} frames of {table['track'].nunique()} tracks to {args.out}")
        if dancers is not None:
            write_table(dancers, args.dancers_out, "dancers")
            print(
                f"wrote {len(dancers)} frames of {dancers.groupby(['track', 'dancer']).ngroups} other dances "
                f"to {args.dancers_out}"
            )

    p.set_defaults(func=run)


def _add_show_pose(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("show-pose", help="PNG of a dance's skeleton beside the UR3 in the retargeted pose")
    p.add_argument("motion", type=Path, metavar="MOTION", help="an AIST++ motion pickle or PhantomDance .json")
    p.add_argument(
        "--frames",
        type=int,
        nargs="+",
        default=None,
        metavar="F",
        help="motion frame indices to show (default: 5 spread over the motion)",
    )
    p.add_argument("--out", required=True, type=Path, help="output PNG file")
    p.add_argument(
        "--params",
        type=Path,
        default=Path("params.yaml"),
        help="retarget and robot sections, if the file exists (default: params.yaml)",
    )

    def run(args: argparse.Namespace) -> None:
        import numpy as np

        from mdlt.pose_figure import write_pose_figure
        from mdlt.project import ProjectConfig
        from mdlt.retarget import load_motion_file

        check_suffix(args.out, (".png",), "the figure")  # it is written as PNG whatever the name says
        project = ProjectConfig.load(args.params, required=False)
        motion = load_motion_file(args.motion, project.retarget)
        frames = args.frames or np.linspace(0, motion.n_frames - 1, 5).round().astype(int).tolist()
        write_pose_figure(motion, frames, args.out, project.retarget, project.robot)
        print(f"wrote {args.out} ({motion.name}, frames {', '.join(map(str, frames))})")

    p.set_defaults(func=run)


def _add_sync(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sync", help="pair a features table with an angles table (nearest timestamp)")
    p.add_argument("--features", required=True, type=Path, help="features parquet")
    p.add_argument("--angles", required=True, type=Path, help="angles parquet")
    p.add_argument(
        "--dataset",
        choices=("synthetic", "aistpp", "phantomdance"),
        default=None,
        help="decides the genre column and, for aistpp, maps sequence names to music ids "
        "(default: params.yaml's dataset)",
    )
    p.add_argument(
        "--fps",
        type=float,
        help="feature frame rate, recorded in the sidecar (default: params.yaml's features.fps of the data set)",
    )
    p.add_argument("--params", type=Path, default=Path("params.yaml"), help="where the defaults come from")
    p.add_argument("--out", required=True, type=Path, help="pairs parquet")
    p.add_argument("--sidecar", type=Path, help="JSON summary (default: OUT with .json)")
    p.add_argument("--dancers", type=Path, help="also pair this dancers table of retarget (the other dances) ...")
    p.add_argument("--dancers-out", type=Path, help="... into this dancers table on the audio frames")

    def run(args: argparse.Namespace) -> None:
        from mdlt.project import ProjectConfig
        from mdlt.sync import write_dancer_pairs, write_pairs

        if (args.dancers is None) != (args.dancers_out is None):
            raise ValueError("give both --dancers and --dancers-out, or neither")
        sidecar = args.sidecar or args.out.with_suffix(".json")
        check_outputs(
            {"--features": args.features, "--angles": args.angles, "--dancers": args.dancers},
            {"--out": args.out, "--sidecar": sidecar, "--dancers-out": args.dancers_out},
        )

        if args.dataset is None or args.fps is None:
            if not args.params.is_file():
                raise FileNotFoundError(
                    f"{args.params}: no params file to take --dataset and --fps from; "
                    "give both, e.g. --dataset aistpp --fps 60"
                )
            project = ProjectConfig.load(args.params)
            dataset = args.dataset or project.dataset
            fps = args.fps if args.fps is not None else project.recipes[dataset].fps
        else:
            dataset, fps = args.dataset, args.fps
        pairs = write_pairs(args.features, args.angles, dataset, fps, args.out, sidecar)
        print(f"wrote {len(pairs)} frames of {pairs['track'].nunique()} tracks to {args.out}")
        if args.dancers is not None:
            dancers = write_dancer_pairs(args.features, args.dancers, args.dancers_out)
            print(
                f"wrote {len(dancers)} frames of {dancers.groupby(['track', 'dancer']).ngroups} other dances "
                f"to {args.dancers_out}"
            )

    p.set_defaults(func=run)


def _add_folds(sub: argparse._SubParsersAction) -> None:
    from mdlt.folds import PROTOCOLS

    p = sub.add_parser("folds", help="the cross-validation folds of a protocol over some tracks (the folds stage)")
    p.add_argument("--protocol", choices=PROTOCOLS, help="default: params.yaml's protocol")
    tracks = p.add_mutually_exclusive_group(required=True)
    tracks.add_argument("--pairs", type=Path, help="a pairs parquet (its tracks are used)")
    tracks.add_argument("--pairs-info", type=Path, help="or the sync stage's JSON sidecar of one")
    p.add_argument("--n-folds", type=int, help="phantomdance protocol: number of folds")
    p.add_argument(
        "--select-pieces",
        type=int,
        nargs="*",
        metavar="N",
        help="AIST++ protocols: piece numbers (0-5) held aside in every genre as every fold's selection "
        "set (none given: no selection set)",
    )
    p.add_argument(
        "--phantomdance-select",
        type=int,
        help="phantomdance protocol: ids held aside as every fold's selection set (0: none)",
    )
    p.add_argument("--select-seed", type=int, help="seed of the draw of the phantomdance selection ids")
    p.add_argument(
        "--params",
        type=Path,
        default=Path("params.yaml"),
        help="protocol and the folds section's defaults, if the file exists (default: params.yaml)",
    )
    p.add_argument("--out", required=True, type=Path)

    def run(args: argparse.Namespace) -> None:
        import dataclasses
        import json

        from mdlt.data.schema import read_table
        from mdlt.folds import write_folds
        from mdlt.project import ProjectConfig

        source = args.pairs or args.pairs_info
        check_outputs({"the pairs": source}, {"--out": args.out})
        if args.protocol is None and not args.params.is_file():
            raise ValueError(f"give --protocol ({', '.join(PROTOCOLS)}): there is no {args.params} to name one")
        project = ProjectConfig.load(args.params, required=False)
        protocol = args.protocol or project.protocol
        config = project.folds
        overrides = {
            "phantomdance_folds": args.n_folds,
            "select_pieces": args.select_pieces,
            "phantomdance_select": args.phantomdance_select,
            "select_seed": args.select_seed,
        }
        config = dataclasses.replace(config, **{k: v for k, v in overrides.items() if v is not None})
        if args.pairs is not None:
            tracks = sorted(set(read_table(args.pairs, "pairs")["track"]))
        else:
            if not args.pairs_info.is_file():
                raise FileNotFoundError(f"{args.pairs_info}: no such file (the sync stage's JSON sidecar)")
            try:
                tracks = sorted(json.loads(args.pairs_info.read_text())["per_track"])
            except (ValueError, KeyError, TypeError, RecursionError) as err:
                raise ValueError(f"{args.pairs_info}: not a pairs sidecar with per_track ({err})") from err
        folds = write_folds(tracks, protocol, args.out, config)
        print(f"wrote {len(folds)} folds of {protocol} to {args.out}")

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


COMMANDS = (_add_features, _add_retarget, _add_show_pose, _add_sync, _add_folds, _add_inspect)
