"""DVC stage `evaluate@<variant>-<fold>`: score a fold's best checkpoint and the baselines (SPEC §6)."""

from __future__ import annotations

import argparse
from pathlib import Path

from mdlt.cli import stage_main
from mdlt.config import load_params, section
from mdlt.evaluate import EvalConfig, evaluate_files
from mdlt.robot import RobotConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--model", required=True, type=Path, help="the fold's best.pt")
    parser.add_argument("--pairs", required=True, type=Path)
    parser.add_argument("--folds", required=True, type=Path)
    parser.add_argument("--fold", required=True, type=int, help="index into the folds file")
    parser.add_argument("--out", required=True, type=Path, help="result JSON")
    parser.add_argument("--angles", required=True, type=Path, help="generated angles (parquet)")
    args = parser.parse_args()
    params = load_params()
    result = evaluate_files(args.model, args.pairs, folds_path=args.folds, fold=args.fold,
                            config=EvalConfig.from_params(section(params, "evaluate")),
                            robot_config=RobotConfig.from_params(params), out=args.out, angles_out=args.angles)
    print(f"{result['variant']} fold {result['fold']}: AJE {result['methods']['model']['all']['aje']:.3f} rad "
          f"on {len(result['tracks'])} tracks -> {args.out}")


if __name__ == "__main__":
    stage_main("evaluate", main)
