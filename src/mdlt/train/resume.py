"""Continuing a training run: what identifies it, and the random states and files it continues from."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path
from typing import Any

import pandas as pd
import torch

from mdlt.fileio import atomic_path


def code_fingerprint() -> str:
    """SHA-256 over the training and model sources: a change there starts a run afresh."""
    package = Path(__file__).resolve().parent.parent
    digest = hashlib.sha256()
    for path in [*sorted((package / "train").glob("*.py")), *sorted((package / "models").glob("*.py"))]:
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def rng_state(generator: torch.Generator) -> dict[str, Any]:
    state = {"torch": torch.get_rng_state(), "sampler": generator.get_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any], generator: torch.Generator) -> None:
    torch.set_rng_state(state["torch"])
    generator.set_state(state["sampler"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def truncate_live(live_dir: Path, step: int) -> None:
    """Drop dvclive rows logged after `step` (by a run killed after its last checkpoint)."""
    for tsv in (live_dir / "plots" / "metrics").rglob("*.tsv"):
        rows = pd.read_csv(tsv, sep="\t")
        if "step" in rows and (rows["step"] > step).any():
            with atomic_path(tsv) as tmp:
                rows[rows["step"] <= step].to_csv(tmp, sep="\t", index=False)


def fresh_folder(out: Path) -> None:
    """Remove this stage's own files from `out` (a previous, different run)."""
    for name in ("best.pt", "last.pt", "run.json", "summary.json"):
        (out / name).unlink(missing_ok=True)
    shutil.rmtree(out / "live", ignore_errors=True)
