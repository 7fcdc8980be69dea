"""The training loop of one variant on one fold: prepare, resume or start, step, validate, checkpoint."""

from __future__ import annotations

import ctypes
import dataclasses
import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from mdlt.audio import FeatureConfig, Normaliser
from mdlt.baselines import mean_pose
from mdlt.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from mdlt.deploy import dance_spread
from mdlt.fileio import atomic_path
from mdlt.generate import generate, torch_threads
from mdlt.metrics import aje, fid_paper
from mdlt.models import build_model, resolve_device
from mdlt.train.config import RESUMABLE_CHANGES, TrainConfig
from mdlt.train.data import TrackSet, Windows, drop_tempogram, load_fold, sample_windows
from mdlt.train.distributed import Ranks
from mdlt.train.objective import BatchTotals, precision, rollout_inputs, start_at_pose, window_loss
from mdlt.train.resume import Progress, code_fingerprint, resume, resume_or_start, rng_state


def keep_freed_memory(mmap_below: int = 32 << 20, keep: int = 1 << 30) -> None:
    """glibc: serve blocks under `mmap_below` bytes from the heap and keep up to `keep` freed bytes.

    A training step frees and reallocates the same megabyte-sized activations every step; by default
    glibc returns them to the kernel, and every reallocation then faults its pages in again (20 000
    faults per MDLT-T rollout pass; a fifth to a third of a step, bench/train.py). Set
    MALLOC_MMAP_THRESHOLD_ or MALLOC_TRIM_THRESHOLD_ to choose otherwise; elsewhere than glibc this
    does nothing.
    """
    if not sys.platform.startswith("linux") or any(
        k in os.environ for k in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")
    ):
        return
    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return
    mallopt(-3, mmap_below)  # M_MMAP_THRESHOLD (fixed: glibc stops adapting it)
    mallopt(-1, keep)  # M_TRIM_THRESHOLD


def validate(
    model: nn.Module, tracks: TrackSet, device: torch.device, threads: int = 1, generation: str | None = None
) -> dict[str, dict[str, float]]:
    """Free-running generation of every piece of `tracks` in one batch: AJE and paper FID per piece
    (rad, rad²), by track name."""
    pieces = [tracks.piece(i) for i in range(len(tracks.names))]
    with torch_threads(threads or os.cpu_count() or 1):
        generated = generate(
            model, [audio for audio, _ in pieces], device=device, progress=False, generation=generation
        )
    return {
        name: {"aje": aje(g, true), "fid": fid_paper(g, true)}
        for name, g, (_, true) in zip(tracks.names, generated, pieces)
    }


def mean_scores(scores: dict[str, dict[str, float]], tracks: list[str]) -> dict[str, float]:
    """Mean AJE and paper FID of `validate`'s per-piece `scores` over `tracks`."""
    return {key: float(np.mean([scores[t][key] for t in tracks])) for key in ("aje", "fid")}


@dataclass
class FoldData:
    """A fold's pieces, normalised with the normaliser fitted on its training pieces."""

    chosen: dict  # the fold: name, train, select and test tracks
    normaliser: Normaliser
    train_set: TrackSet
    validation_set: TrackSet  # the select pieces, then the test pieces
    tempogram: torch.Tensor  # (438,) bool, the tempogram's columns


def load_fold_data(
    pairs_path: str | Path,
    folds_path: str | Path,
    fold: int,
    variant: str,
    model_config: Any,
    feature_config: FeatureConfig,
) -> FoldData:
    """The fold's tables as tensors; ValueError if the model's input layout does not fit the features."""
    table, chosen = load_fold(pairs_path, folds_path, fold)
    columns = feature_config.columns
    tempogram = torch.tensor([c.startswith("tempo_") for c in columns])
    # The model scales its last tempogram_dim inputs as the tempogram (models/embedding.py).
    if not torch.equal(
        tempogram, torch.arange(model_config.audio_dim) >= model_config.audio_dim - model_config.tempogram_dim
    ):
        raise ValueError(
            f"model.{variant}: audio_dim {model_config.audio_dim} and tempogram_dim "
            f"{model_config.tempogram_dim} do not match the features ({len(columns)} columns, "
            f"the last {int(tempogram.sum())} the tempogram)"
        )
    normaliser = Normaliser.fit_tracks(table, chosen["train"], columns)
    train_set = TrackSet.from_table(table, chosen["train"], normaliser, columns)
    # Selection and test pieces are generated in one batch: a step of the batch costs about 1.25 times
    # one of either alone (measured), against twice for two runs.
    validation_set = TrackSet.from_table(table, chosen["select"] + chosen["test"], normaliser, columns)
    return FoldData(chosen, normaliser, train_set, validation_set, tempogram)


def train_step(
    model: nn.Module,
    variant: str,
    optimiser: torch.optim.Optimizer,
    data: FoldData,
    config: TrainConfig,
    generator: torch.Generator,
    device: torch.device,
    ranks: Ranks = Ranks(),
) -> float:
    """One optimisation step of `variant`'s `model` (under DistributedDataParallel: this rank's share
    of it, `mdlt.train.distributed`) on a batch of training windows; the batch's loss."""
    module = model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model
    batch: Windows = sample_windows(data.train_set, config.batch_size, module.context, generator)
    if config.tempogram_dropout:
        drop_tempogram(batch, data.tempogram, config.tempogram_dropout, generator)
    totals = BatchTotals.of(batch.valid.to(device))
    batch = ranks.share(batch).to(device)
    if config.pose_offset:  # drawn for the whole batch: every rank the same draws
        offset = config.pose_offset * torch.randn(config.batch_size, 1, batch.prev.shape[-1], device=device)
        batch.prev = batch.prev + ranks.share_rows(offset) * batch.valid[..., None]
    with precision(device, config.precision):
        prev = rollout_inputs(module, batch, config.rollout_passes, config.rollout_dropout)
        predicted = model(batch.audio, prev, batch.valid, batch.start)
    loss = window_loss(
        predicted.float(), batch.target, batch.valid, config.velocity_weight, config.swing_weight.of(variant), totals
    )
    optimiser.zero_grad(set_to_none=True)
    (loss * ranks.world if ranks.world > 1 else loss).backward()  # DDP averages the ranks' gradients
    optimiser.step()
    return ranks.total(loss)


def run_identity(
    variant: str, model_config: Any, feature_config: FeatureConfig, config: TrainConfig, data: FoldData
) -> dict[str, Any]:
    """What makes a run this run (run.json): a folder holding another is not continued (`resume`)."""
    chosen = data.chosen
    return {
        "variant": variant,
        "model_config": dataclasses.asdict(model_config),
        "train": {k: v for k, v in dataclasses.asdict(config).items() if k not in RESUMABLE_CHANGES},
        "fold": chosen["name"],
        "train_tracks": chosen["train"],
        "select_tracks": chosen["select"],
        "test_tracks": chosen["test"],
        "normaliser": data.normaliser.to_dict(),
        "features": dataclasses.asdict(feature_config),
        "code": code_fingerprint(),
    }


def train_fold(
    pairs_path: str | Path,
    folds_path: str | Path,
    fold: int,
    variant: str,
    out: str | Path,
    model_config: Any,
    feature_config: FeatureConfig,
    config: TrainConfig = TrainConfig(),
    progress: bool = True,
) -> dict[str, Any] | None:
    """Train `variant` on fold `fold`, writing `out`/best.pt, last.pt, run.json, live/; returns a summary.

    Continues from `out`/last.pt when the folder holds a matching earlier run (module docstring). Under
    torchrun, each process trains its share of every batch (`mdlt.train.distributed`); rank 0 validates
    and writes, and the others return None.
    """
    ranks = Ranks.from_environment()
    try:
        return _train_fold(
            pairs_path, folds_path, fold, variant, Path(out), model_config, feature_config, config, progress, ranks
        )
    finally:
        ranks.finish()


def _train_fold(
    pairs_path: str | Path,
    folds_path: str | Path,
    fold: int,
    variant: str,
    out: Path,
    model_config: Any,
    feature_config: FeatureConfig,
    config: TrainConfig,
    progress: bool,
    ranks: Ranks,
) -> dict[str, Any] | None:
    from dvclive import Live

    data = load_fold_data(pairs_path, folds_path, fold, variant, model_config, feature_config)
    chosen = data.chosen
    device = ranks.start(resolve_device(config.device), config.batch_size)
    torch.set_num_threads(config.threads or os.cpu_count() or 1)
    keep_freed_memory()
    torch.manual_seed(config.seed)
    generator = torch.Generator().manual_seed(config.seed)
    model = build_model(variant, model_config)
    if config.start_at_pose:
        start_at_pose(model, mean_pose([data.train_set.poses.numpy()]))  # all training frames, back to back
    model = model.to(device).train()
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr, fused=True)  # one kernel for all tensors
    run = run_identity(variant, model_config, feature_config, config, data)
    selection = "select" if chosen["select"] else "last"
    if ranks.main:
        state = resume_or_start(out, run, variant, model, optimiser, generator, config.steps)
    ranks.barrier()  # rank 0 has cleared or kept the folder: the others take the same start from it
    if not ranks.main:
        state = resume(out, run, variant, model, optimiser, generator, config.steps) or Progress()
    trained = ranks.wrap(model, device)

    spread = dance_spread([data.train_set.poses.numpy()]).tolist()  # what generation may widen to

    def checkpoint(path: Path, extra: dict[str, float]) -> None:
        save_checkpoint(
            Checkpoint(
                variant=variant,
                model_config=run["model_config"],
                state_dict={k: v.detach().cpu() for k, v in model.state_dict().items()},
                normaliser=run["normaliser"],
                features=run["features"],
                train_tracks=list(chosen["train"]),
                select_tracks=list(chosen["select"]),
                selection=selection,
                step=state.step,
                optimizer=optimiser.state_dict(),
                rng=rng_state(generator),
                seed=config.seed,
                metrics={**state.metrics, **extra},
                dance_spread=spread,
            ),
            path,
        )

    if not ranks.main:  # the other ranks train their shares; rank 0 validates and writes
        while state.step < config.steps:
            train_step(trained, variant, optimiser, data, config, generator, device, ranks)
            state.step += 1
        return None
    # save_dvc_exp=False: outside `dvc exp run`, dvclive would otherwise commit an experiment to git.
    live = Live(str(out / "live"), dvcyaml=False, save_dvc_exp=False, resume=state.resumed is not None, report=None)
    bar = tqdm(
        total=config.steps,
        initial=state.step,
        desc=f"train {variant} {chosen['name']}",
        unit="step",
        disable=not progress,
        dynamic_ncols=True,
    )
    try:
        while state.step < config.steps:
            value = train_step(trained, variant, optimiser, data, config, generator, device, ranks)
            state.step += 1
            state.smoothed = (
                value
                if state.smoothed is None
                else (config.loss_smoothing * state.smoothed + (1 - config.loss_smoothing) * value)
            )
            bar.update(1)
            if state.step % config.log_every == 0:
                live.step = state.step
                live.log_metric("train/loss", state.smoothed)
                bar.set_postfix(
                    loss=f"{state.smoothed:.4f}",
                    **({"select_aje": f"{state.metrics['aje']:.3f}"} if state.metrics else {}),
                )
            if state.step % config.eval_every == 0 or state.step == config.steps:
                validation_round(model, data, config, device, state, live)
                if not chosen["select"] or state.metrics["aje"] < state.best:
                    state.best = state.metrics.get("aje", math.nan)
                    checkpoint(out / "best.pt", {"train_loss_ema": state.smoothed})
                checkpoint(
                    out / "last.pt",
                    {
                        "train_loss_ema": state.smoothed,
                        "best_aje": state.best,
                        "paper_aje": state.paper["aje"],
                        "paper_step": state.paper["step"],
                    },
                )
    finally:
        bar.close()
        live.end()
    return write_summary(out, variant, chosen["name"], selection, state)


def validation_round(
    model: nn.Module, data: FoldData, config: TrainConfig, device: torch.device, state: Progress, live: Any
) -> None:
    """Generate the select and test pieces; log the select scores and the paper's test figure into `state`."""
    scores = validate(model, data.validation_set, device, config.val_threads, config.val_generation)
    test = mean_scores(scores, data.chosen["test"])
    if test["aje"] < state.paper["aje"]:
        state.paper = {"aje": test["aje"], "step": state.step}
    live.step = state.step
    live.log_metric("test/aje", test["aje"])  # the paper's selection figure only (module docstring)
    if data.chosen["select"]:
        state.metrics = mean_scores(scores, data.chosen["select"])
        live.log_metric("select/aje", state.metrics["aje"])
        live.log_metric("select/fid", state.metrics["fid"])
    live.make_summary()


def write_summary(out: Path, variant: str, fold_name: str, selection: str, state: Progress) -> dict[str, Any]:
    """`out`/summary.json: the run's end, its best.pt and the paper's figure; returned with
    `resumed_from`, the step this call continued from (None: from the start). That is left out of the
    file, so a finished run continued by `dvc repro` writes the bytes a fresh run writes."""
    best = load_checkpoint(out / "best.pt", variant)
    summary = {
        "variant": variant,
        "fold": fold_name,
        "step": state.step,
        "selection": selection,
        "best_step": best.step,
        "best_select_aje": best.metrics.get("aje"),
        "paper_aje": state.paper["aje"],
        "paper_step": state.paper["step"],
    }
    with atomic_path(out / "summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=1) + "\n")
    return {**summary, "resumed_from": state.resumed}
