"""DVC stage `report`: aggregate every fold's evaluation into reports/ (SPEC §6)."""

from __future__ import annotations

import argparse
from pathlib import Path

from mdlt.cli import stage_main
from mdlt.config import load_params
from mdlt.report import report_from_params, summary_text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--evals", required=True, type=Path, help="folder of <variant>-<fold>.json/.parquet")
    parser.add_argument("--models", required=True, type=Path, help="folder of <variant>-<fold>/live/ (dvclive)")
    parser.add_argument("--pairs", required=True, type=Path)
    parser.add_argument("--audio", required=True, type=Path, help="the raw data set's audio folder")
    parser.add_argument("--out", required=True, type=Path)
    args = parser.parse_args()
    metrics = report_from_params(load_params(), args.evals, args.models, args.pairs, args.audio, args.out)
    print(summary_text(metrics, args.out))


if __name__ == "__main__":
    stage_main("report", main)
