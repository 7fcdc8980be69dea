"""The `mdlt` command: one subcommand per pipeline stage, and more for files outside the pipeline.

The DVC stages in `stages/` are shims over the same subcommands (`stage`): one argument definition,
one library call, whether a stage runs under `dvc repro` or a user runs `mdlt <command>` by hand.

    data.py     check-params, download, synth, synth-other, fetch
    tables.py   features, retarget, show-pose, sync, folds, inspect
    models.py   model-info, train, evaluate, dance-range, report, dance
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable

from mdlt import __version__
from mdlt.cli import data, models, tables
from mdlt.workers import configure_process, terminate_cleanly

# The errors a user's input can cause: reported in one line (a traceback only with MDLT_DEBUG=1).
USER_ERRORS = (
    ValueError,
    FileNotFoundError,
    NotImplementedError,
    IsADirectoryError,
    NotADirectoryError,
    PermissionError,
)
# The subcommand each DVC stage runs.
STAGE_COMMANDS = {
    "params": "check-params",
    "download": "download",
    "features": "features",
    "retarget": "retarget",
    "sync": "sync",
    "folds": "folds",
    "train": "train",
    "evaluate": "evaluate",
    "other_music": "synth-other",
    "dance_range": "dance-range",
    "report": "report",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mdlt", description="Music to Dance as Language Translation, for a UR3 robot arm."
    )
    parser.add_argument("--version", action="version", version=f"mdlt {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in (*data.COMMANDS, *tables.COMMANDS, *models.COMMANDS):
        add(sub)
    return parser


def report_errors(where: str, run: Callable[[], object]) -> int:
    """Run `run`; a user error becomes one line on stderr naming `where`, and exit status 2.

    Set MDLT_DEBUG=1 for the traceback instead. SIGTERM ends it as SystemExit(143), after the cleanups
    (temporary files, worker processes) have run.
    """
    try:
        with terminate_cleanly():
            run()
    except USER_ERRORS as err:
        if os.environ.get("MDLT_DEBUG") == "1":
            raise
        print(f"{where}: error: {err}", file=sys.stderr)
        return 2
    return 0


def stage(name: str, argv: list[str] | None = None) -> None:
    """Entry point of the `stages/<name>.py` shim: its subcommand on the script's arguments, with
    one-line errors naming the stage; exits non-zero on an error."""
    configure_process()
    args = build_parser().parse_args([STAGE_COMMANDS[name], *(sys.argv[1:] if argv is None else argv)])
    code = report_errors(f"stage {name}", lambda: args.func(args))
    if code:
        sys.exit(code)


def main(argv: list[str] | None = None) -> int:
    """The `mdlt` command on `argv` (default: the command line); its exit status."""
    configure_process()
    args = build_parser().parse_args(argv)
    return report_errors(f"mdlt {args.command}", lambda: args.func(args))
