"""Subcommands that bring the data in: the params check, the data sets (downloaded, fetched, generated)."""

from __future__ import annotations

import argparse
from pathlib import Path


def _add_check_params(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check-params", help="check every section of params.yaml (the params stage)")
    p.add_argument("--params", type=Path, default=Path("params.yaml"))

    def run(args: argparse.Namespace) -> None:
        from mdlt.project import ProjectConfig

        config = ProjectConfig.load(args.params)
        print(
            f"{args.params}: every section checked (dataset {config.dataset}, protocol {config.protocol}, "
            f"folds {list(config.train_folds)})"
        )

    p.set_defaults(func=run)


def _add_download(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("download", help="bring params.yaml's data set into a raw folder (the download stage)")
    p.add_argument("--params", type=Path, default=Path("params.yaml"))
    p.add_argument("--out", type=Path, help="default: data/raw/<dataset>")

    def run(args: argparse.Namespace) -> None:
        from mdlt.data.dataset import list_tracks
        from mdlt.data.download import acquire
        from mdlt.project import ProjectConfig

        config = ProjectConfig.load(args.params)
        out = acquire(config.data, args.out or Path(f"data/raw/{config.dataset}"))
        print(f"{config.dataset}: {len(list_tracks(config.dataset, out))} pairs in {out}")

    p.set_defaults(func=run)


def _add_synth(sub: argparse._SubParsersAction) -> None:
    from mdlt.data.synthetic import SynthConfig

    p = sub.add_parser("synth", help="generate the synthetic data set (AIST++ layout)")
    p.add_argument("--out", required=True, type=Path, help="output folder (replaced whole)")
    p.add_argument("--seed", type=int, default=SynthConfig.seed)
    p.add_argument(
        "--genres", nargs="+", default=list(SynthConfig.genres), metavar="GG", help="AIST++ genre codes, e.g. BR HO JS"
    )
    p.add_argument("--pieces", type=int, default=SynthConfig.pieces, help="pieces per genre (1-6)")
    p.add_argument(
        "--seconds",
        type=float,
        nargs="+",
        default=list(SynthConfig.seconds),
        metavar="S",
        help="piece duration: S, or a range MIN MAX",
    )
    p.add_argument("--sample-rate", type=int, default=SynthConfig.sample_rate)
    p.add_argument(
        "--plain", action="store_true", help="one production for every piece (params.yaml data.synthetic.varied: false)"
    )

    def run(args: argparse.Namespace) -> None:
        from mdlt.data.synthetic import generate

        if len(args.seconds) not in (1, 2):
            raise ValueError("--seconds takes one duration or a range MIN MAX")
        low, high = args.seconds[0], args.seconds[-1]
        config = SynthConfig(
            args.seed, tuple(args.genres), args.pieces, (low, high), args.sample_rate, varied=not args.plain
        )
        out = generate(args.out, config)
        print(f"wrote {len(config.genres) * config.pieces} synthetic pieces to {out}")

    p.set_defaults(func=run)


def _add_synth_other(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("synth-other", help="synthesise five clips unlike the embedded generator's music (WAV)")
    p.add_argument("--out", required=True, type=Path, help="output folder (replaced whole)")
    p.add_argument(
        "--params",
        type=Path,
        default=Path("params.yaml"),
        help="its other_music section, if the file exists (default: params.yaml)",
    )

    def run(args: argparse.Namespace) -> None:
        from mdlt.data.other_music import write_other_music
        from mdlt.project import ProjectConfig

        paths = write_other_music(args.out, ProjectConfig.load(args.params, required=False).other_music)
        print(f"wrote {len(paths)} clips to {args.out}: {', '.join(paths)}")

    p.set_defaults(func=run)


def _add_fetch(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fetch", help="bring AIST++ or PhantomDance into a raw data folder (as the download stage does)")
    p.add_argument("dataset", choices=("aistpp", "phantomdance"))
    source = p.add_mutually_exclusive_group()
    source.add_argument("--root", type=Path, help="an unpacked copy of the data set (default for aistpp: download)")
    source.add_argument("--archive", type=Path, help="phantomdance: the zip downloaded from its page")
    p.add_argument("--out", required=True, type=Path, help="output folder (replaced whole)")
    p.add_argument(
        "--params",
        type=Path,
        default=Path("params.yaml"),
        help="mirrors, genres, download folder from its data.<dataset> section, if the file exists",
    )

    def run(args: argparse.Namespace) -> None:
        import dataclasses

        from mdlt.data.dataset import list_tracks
        from mdlt.data.download import acquire
        from mdlt.project import ProjectConfig

        if args.archive is not None and args.dataset == "aistpp":
            raise ValueError(
                "--archive is for phantomdance; for aistpp use --root, or put the archives in the "
                "download folder (docs/data.md)"
            )
        source = ProjectConfig.load(args.params, required=False).sources[args.dataset]
        if args.root is not None or args.archive is not None:  # instead of the params file's
            given = {"root": args.root, **({"archive": args.archive} if args.dataset == "phantomdance" else {})}
            source = dataclasses.replace(source, **given)
        out = acquire(source, args.out)
        print(f"{args.dataset}: {len(list_tracks(args.dataset, out))} pairs in {out}")

    p.set_defaults(func=run)


COMMANDS = (_add_check_params, _add_download, _add_synth, _add_synth_other, _add_fetch)
