"""Continuing a training run: what identifies it, where it stands, and the states and files it continues from."""

from __future__ import annotations

import hashlib
import json
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
import torch
from torch import nn

from mdlt.checkpoint import Checkpoint, load_checkpoint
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


@dataclass
class Progress:
    """Where a run stands: what a resumed run takes over from last.pt."""

    step: int = 0
    smoothed: float | None = None  # the smoothed training loss
    best: float = math.inf  # the best select AJE so far
    metrics: dict = field(default_factory=dict)  # the latest select AJE and FID
    paper: dict = field(default_factory=lambda: {"aje": math.inf, "step": None})  # lowest test AJE over training
    resumed: int | None = None  # the step the run continued from

    @classmethod
    def from_checkpoint(cls, last: Checkpoint) -> Progress:
        return cls(
            last.step,
            last.metrics.get("train_loss_ema"),
            last.metrics.get("best_aje", math.inf),
            {k: last.metrics[k] for k in ("aje", "fid") if k in last.metrics},
            {"aje": last.metrics.get("paper_aje", math.inf), "step": last.metrics.get("paper_step")},
            last.step,
        )


def resume(
    out: Path,
    run: dict,
    variant: str,
    model: nn.Module,
    optimiser: torch.optim.Optimizer,
    generator: torch.Generator,
    steps: int,
) -> Progress | None:
    """Load `out`/last.pt into the model, optimiser and generator when run.json there is `run` and the
    run has not gone past `steps`; its progress, or None (nothing is written either way)."""
    last_path = out / "last.pt"
    previous = json.loads((out / "run.json").read_text()) if (out / "run.json").is_file() else None
    last = load_checkpoint(last_path, variant) if previous == run and last_path.is_file() else None
    if last is None or last.step > steps:
        return None
    model.load_state_dict(last.state_dict)
    optimiser.load_state_dict(last.optimizer)
    set_rng_state(last.rng, generator)
    return Progress.from_checkpoint(last)


def resume_or_start(
    out: Path,
    run: dict,
    variant: str,
    model: nn.Module,
    optimiser: torch.optim.Optimizer,
    generator: torch.Generator,
    steps: int,
) -> Progress:
    """Continue from `out`/last.pt when run.json there is `run` (module docstring), else start afresh."""
    resumed = resume(out, run, variant, model, optimiser, generator, steps)
    if resumed is not None:
        truncate_live(out / "live", resumed.step)
        return resumed
    fresh_folder(out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "run.json") as tmp:
        tmp.write_text(json.dumps(run, indent=1) + "\n")
    return Progress()
