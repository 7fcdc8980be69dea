"""Training of one MDLT variant on one cross-validation fold (SPEC §5): the `train` stage.

* Windows (`sample_windows`): random training pieces, an END frame t uniform in [0, T-1], the window
  frames [max(0, t-K+1), t] right-padded to K with a validity mask; the pose input is the true poses
  shifted right by one with a zero pose at frame 0 of the piece; `start` is the absolute frame of the
  window's first element. `mdlt.generate` re-reads exactly these windows frame by frame, so training
  and inference index frames identically. All pieces lie back to back in one tensor and a batch is
  one gather, with no per-sample Python loop.
* Targets are wrapped to [-π, π): the model's output tanh·π cannot leave (-π, π), and the retargeted
  q1/q2 are unwrapped for continuity, so an unwrapped target could be out of reach. The loss is plain
  L2 on the real (unpadded) frames, NOT the wrapped difference: the output cannot pass through ±π, so
  the "short way round" a wrapped loss points to is unreachable, and its gradient pushes an output
  near ±π further into tanh's saturation, where it sticks (seen: loss stuck at ~2 rad² for hundreds
  of steps). Within (-π, π) the two agree wherever prediction and target are less than π apart.
* Exposure bias: a model trained on true previous poses only (teacher forcing, the paper) learns to copy
  them, and when it runs free on its own poses it settles on a nearly still pose (measured on an
  earlier embedded data set: teacher-forced AJE 0.06 rad, free-running 0.44, the mean pose 0.30). Two
  options, off in the paper's setting, fight this. `pose_offset` adds one random offset per window
  to the pose input, as a free run drifts, so the model must pull back to what the music says; at
  about the arm's range of motion (0.7 rad) the past poses tell their shape, not where the arm is.
  `rollout_passes` n > 1 replaces the pose input by the model's own poses: n - 1 parallel passes
  without gradient, each feeding the previous pass's outputs (shifted right by one) back in, so that
  window positions 1..n - 1 see exactly what a free run from the window's first pose would feed them
  (a causal model reaches the sequential rollout in K passes); the window's first element keeps the
  true (or zero start) pose. The passes run in training mode, dropout included, as the step itself
  does; MDLT-T runs its encoder once for all passes. At n = 4 a step costs about 2.2 times a
  teacher-forced one for either variant (bench/train.py).
* Tempogram dropout (`tempogram_dropout`, off in the paper's setting): the tempogram is 384 of the
  438 features, and with few training pieces of constant tempo it is a fingerprint of the piece; a
  held-out piece at a tempo no training piece has gets a tempogram outside the fitted range. Replacing
  it by a constant in a share of the training windows makes the model predict from the other
  features as well (docs/pipeline.md).
* Velocity loss (`velocity_weight`, 0 in the paper's setting): adds the weighted squared error of the
  frame-to-frame changes against the true ones (wrapped), over pairs of real frames. A model that
  follows the frame features frame by frame jitters (docs/pipeline.md); this pulls it towards the
  dance's own smoothness within each training window.
* A fresh model starts at the training mean pose (`start_at_pose`, off in the paper's setting): small
  output weights and the output bias at atanh(mean / π), so its first validation is the mean-pose
  baseline, not a random pose.
* The feature normaliser is fitted on the fold's training tracks only and saved in every checkpoint.
* Validation every `eval_every` steps (and at the end): batched autoregressive generation (MDLT-T with
  `val_generation`) of the fold's `select` tracks, mean AJE and paper FID over them; `best.pt` keeps
  the best select AJE. Without a selection set (folds.select_per_genre: 0), best.pt is the latest
  checkpoint. The fold's `test` tracks are generated too, for one figure only: the paper's selection
  rule, the lowest test AJE over training (`paper_aje`, optimistic by construction, reported as such);
  they choose nothing.
* Resume: `last.pt` (weights, optimiser, normaliser, step, RNG states) is written at every validation;
  `run.json` records what the run is. A new run in the same folder continues from `last.pt` when
  run.json matches (same variant, model, training settings, fold tracks and training/model code;
  `steps`, `eval_every`, `device`, threads and logging may differ, so a finished run can be extended);
  otherwise it starts afresh and replaces the folder's checkpoints and curves.
* `summary.json`: the best step, its select AJE, and the paper's figure with its step.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch import nn
from tqdm import tqdm

from mdlt.audio import FeatureConfig, Normaliser
from mdlt.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from mdlt.config import read_section, section
from mdlt.data.schema import ANGLE_COLUMNS, read_table
from mdlt.fileio import atomic_path
from mdlt.folds import fold_sets
from mdlt.generate import generate, torch_threads
from mdlt.metrics import aje, fid_paper, mean_pose, wrap_angle
from mdlt.models import build_model, config_from_params, resolve_device
from mdlt.models.transformer import check_generation

# Settings that may change between a run and its continuation (they do not change what it learns).
_RESUMABLE_CHANGES = ("steps", "eval_every", "device", "threads", "val_threads", "log_every", "loss_smoothing")


@dataclass(frozen=True)
class TrainConfig:
    """`params.yaml: train` (less `folds`, which the pipeline fans out over); defaults = params.yaml."""

    steps: int = 250              # optimisation steps (the paper: 250 000)
    eval_every: int = 125         # validate (generate the select and test tracks) every this many steps
    batch_size: int = 16          # windows per step (the paper: 16)
    lr: float = 1e-4              # Adam learning rate (the paper: 1e-4)
    seed: int = 0                 # model initialisation, window draws and dropout
    device: str = "auto"          # auto (cuda if available), cpu, cuda or cuda:N
    threads: int = 0              # CPU threads for torch while training; 0 = all cores
    val_threads: int = 1          # CPU threads while generating for validation: its steps are small, and
                                  # more threads slow them down (5-50x when the machine is shared)
    rollout_passes: int = 4       # 1 = teacher forcing (the paper); n > 1: the pose input is the model's own
                                  # poses after n - 1 parallel rollout passes (see module docstring)
    pose_offset: float = 0.7      # std (rad) of one random offset per window added to the pose INPUT (the
                                  # drift of a free run): the model learns to pull back to the music
    tempogram_dropout: float = 0.0  # share of training windows whose tempogram is replaced by a constant
                                  # (see module docstring; 0 = the paper)
    velocity_weight: float = 100.0  # weight of the loss on frame-to-frame changes (module docstring; 0 = the paper)
    start_at_pose: bool = True    # a fresh model outputs the training mean pose (module docstring; False = the paper)
    val_generation: str = "crossfade"  # MDLT-T's generation in validation, which picks best.pt (the paper: sliding)
    log_every: int = 10           # steps between logged (smoothed) training losses
    loss_smoothing: float = 0.9   # exponential smoothing of the logged training loss

    def __post_init__(self) -> None:
        for key in ("steps", "eval_every", "batch_size", "log_every"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"params.yaml: train.{key} must be a positive integer, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"params.yaml: train.seed must be an integer >= 0, got {self.seed!r}")
        if not isinstance(self.lr, (int, float)) or not self.lr > 0:
            raise ValueError(f"params.yaml: train.lr must be positive, got {self.lr!r}")
        if not isinstance(self.rollout_passes, int) or self.rollout_passes < 1:
            raise ValueError(f"params.yaml: train.rollout_passes must be a positive integer, got {self.rollout_passes!r}")
        if not 0 <= self.pose_offset:
            raise ValueError(f"params.yaml: train.pose_offset must be >= 0, got {self.pose_offset!r}")
        if not isinstance(self.tempogram_dropout, (int, float)) or not 0 <= self.tempogram_dropout < 1:
            raise ValueError(f"params.yaml: train.tempogram_dropout must be in [0, 1), got {self.tempogram_dropout!r}")
        if not isinstance(self.velocity_weight, (int, float)) or not 0 <= self.velocity_weight:
            raise ValueError(f"params.yaml: train.velocity_weight must be >= 0, got {self.velocity_weight!r}")
        if not 0 <= self.loss_smoothing < 1:
            raise ValueError(f"params.yaml: train.loss_smoothing must be in [0, 1), got {self.loss_smoothing!r}")
        for key in ("threads", "val_threads"):
            if not isinstance(getattr(self, key), int) or getattr(self, key) < 0:
                raise ValueError(f"params.yaml: train.{key} must be an integer >= 0, got {getattr(self, key)!r}")
        if not isinstance(self.start_at_pose, bool):
            raise ValueError(f"params.yaml: train.start_at_pose must be true or false, got {self.start_at_pose!r}")
        check_generation(self.val_generation, 2, "params.yaml: train.val_generation")

    @classmethod
    def from_params(cls, values: dict[str, Any]) -> "TrainConfig":
        """From the `train` mapping (its `folds` is the pipeline's); ValueError names unknown keys and wrong types."""
        return read_section(cls, values, "train", ignore=("folds",))


@dataclass
class TrackSet:
    """Pieces back to back, for one-gather window sampling. F = total frames, P = pieces."""

    names: list[str]
    audio: torch.Tensor    # (F, 438) normalised features
    poses: torch.Tensor    # (F, 4) targets, wrapped to [-π, π)
    prev: torch.Tensor     # (F, 4) the previous frame's pose within the piece, zero at its frame 0
    offsets: torch.Tensor  # (P,) long, row of each piece's frame 0
    lengths: torch.Tensor  # (P,) long, frames per piece

    @classmethod
    def from_table(cls, table: pd.DataFrame, tracks: list[str], normaliser: Normaliser,
                   columns: tuple[str, ...]) -> "TrackSet":
        """The rows of `tracks` (in that order, frames sorted) of a pairs table, normalised."""
        pieces = [table[table["track"] == name].sort_values("frame") for name in tracks]
        audio = normaliser.transform(np.concatenate([p[list(columns)].to_numpy() for p in pieces]))
        poses = wrap_angle(np.concatenate([p[list(ANGLE_COLUMNS)].to_numpy() for p in pieces])).astype(np.float32)
        lengths = torch.tensor([len(p) for p in pieces])
        offsets = torch.cumsum(lengths, 0) - lengths
        prev = np.zeros_like(poses)
        prev[1:] = poses[:-1]
        prev[offsets.numpy()] = 0.0  # the zero start pose at every piece's frame 0
        return cls(list(tracks), torch.from_numpy(audio), torch.from_numpy(poses), torch.from_numpy(prev),
                   offsets, lengths)

    def piece(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Features (T, 438) and target poses (T, 4) of piece i."""
        rows = slice(int(self.offsets[i]), int(self.offsets[i] + self.lengths[i]))
        return self.audio[rows].numpy(), self.poses[rows].numpy()


@dataclass
class Windows:
    """A batch of training windows; B windows of K frames."""

    audio: torch.Tensor   # (B, K, 438), zero where padded
    prev: torch.Tensor    # (B, K, 4) pose input, zero where padded
    target: torch.Tensor  # (B, K, 4), zero where padded
    valid: torch.Tensor   # (B, K) bool, True at real frames (a prefix of each row)
    start: torch.Tensor   # (B,) long, absolute frame of element 0

    def to(self, device: torch.device) -> "Windows":
        return Windows(*(getattr(self, f.name).to(device) for f in dataclasses.fields(self)))


def draw_window_ends(lengths: torch.Tensor, batch: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Random pieces (uniform over pieces) and an end frame uniform in [0, T-1] of each: (B,), (B,)."""
    piece = torch.randint(len(lengths), (batch,), generator=generator)
    end = (torch.rand(batch, generator=generator, dtype=torch.float64) * lengths[piece]).long()
    return piece, torch.minimum(end, lengths[piece] - 1)


def gather_windows(tracks: TrackSet, piece: torch.Tensor, end: torch.Tensor, context: int) -> Windows:
    """The windows [max(0, end-K+1), end] of the given pieces, right-padded to K = context."""
    start = (end - context + 1).clamp(min=0)                                  # (B,)
    valid = torch.arange(context)[None, :] < (end - start + 1)[:, None]      # (B, K)
    rows = tracks.offsets[piece, None] + start[:, None] + torch.arange(context)  # (B, K)
    rows = torch.where(valid, rows, 0)
    mask = valid[..., None]

    def take(values: torch.Tensor) -> torch.Tensor:
        return values[rows] * mask

    return Windows(take(tracks.audio), take(tracks.prev), take(tracks.poses), valid, start)


def sample_windows(tracks: TrackSet, batch: int, context: int, generator: torch.Generator) -> Windows:
    """One training batch (SPEC §5 sampler): random pieces and end frames, gathered at once."""
    return gather_windows(tracks, *draw_window_ends(tracks.lengths, batch, generator), context)


def drop_tempogram(batch: Windows, columns: torch.Tensor, share: float, generator: torch.Generator) -> None:
    """Replace the tempogram (`columns`, (438,) bool) of a random `share` of the windows by the middle
    of the normalised range, 0.5, in place (module docstring)."""
    dropped = torch.rand(len(batch.audio), generator=generator) < share                 # (B,)
    batch.audio[dropped[:, None, None] & columns & batch.valid[..., None]] = 0.5


def start_at_pose(model: nn.Module, pose: np.ndarray) -> None:
    """Make `model`'s output layer start at `pose` (4,) rad: output weights / 10, bias atanh(pose / π)."""
    bias = torch.atanh(torch.as_tensor(pose, dtype=torch.float32).clamp(-3.0, 3.0) / math.pi)
    with torch.no_grad():
        model.head.weight.mul_(0.1)
        model.head.bias.copy_(bias.to(model.head.bias.device))


def rollout_inputs(model: nn.Module, batch: Windows, passes: int) -> torch.Tensor:
    """The pose input (B, K, 4) after `passes - 1` parallel rollout passes (module docstring); 1 = batch.prev."""
    prev = batch.prev
    if passes == 1:
        return prev
    with torch.no_grad():
        run = model.conditioned(batch.audio, batch.valid, batch.start)  # MDLT-T: the encoder once for all passes
        for _ in range(passes - 1):
            own = run(prev)                                                            # (B, K, 4)
            prev = torch.cat([prev[:, :1], own[:, :-1]], dim=1) * batch.valid[..., None]
    return prev


def window_loss(predicted: torch.Tensor, target: torch.Tensor, valid: torch.Tensor,
                velocity_weight: float = 0.0) -> torch.Tensor:
    """Mean squared error over the real frames and the 4 joints (targets already wrapped; see module),
    plus `velocity_weight` times that of the frame-to-frame changes over pairs of real frames."""
    joints = predicted.shape[-1]
    loss = ((predicted - target).square().sum(-1) * valid).sum() / (valid.sum() * joints)
    if velocity_weight:
        pairs = valid[:, 1:] & valid[:, :-1]                                                  # (B, K-1)
        true_change = torch.remainder(target.diff(dim=1) + math.pi, 2 * math.pi) - math.pi  # across ±π too
        error = ((predicted.diff(dim=1) - true_change).square().sum(-1) * pairs).sum()
        loss = loss + velocity_weight * error / (pairs.sum().clamp(min=1) * joints)
    return loss


def validate(model: nn.Module, tracks: TrackSet, device: torch.device, threads: int = 1,
             generation: str | None = None) -> dict[str, dict[str, float]]:
    """Free-running generation of every piece of `tracks` in one batch: AJE and paper FID per piece
    (rad, rad²), by track name."""
    pieces = [tracks.piece(i) for i in range(len(tracks.names))]
    with torch_threads(threads or os.cpu_count() or 1):
        generated = generate(model, [audio for audio, _ in pieces], device=device, progress=False,
                             generation=generation)
    return {name: {"aje": aje(g, true), "fid": fid_paper(g, true)}
            for name, g, (_, true) in zip(tracks.names, generated, pieces)}


def mean_scores(scores: dict[str, dict[str, float]], tracks: list[str]) -> dict[str, float]:
    """Mean AJE and paper FID of `validate`'s per-piece `scores` over `tracks`."""
    return {key: float(np.mean([scores[t][key] for t in tracks])) for key in ("aje", "fid")}


def load_fold(pairs_path: str | Path, folds_path: str | Path, fold: int) -> tuple[pd.DataFrame, dict]:
    """The pairs table and fold number `fold` of the folds file, with its tracks checked against the table."""
    chosen = fold_sets(folds_path, fold)
    table = read_table(pairs_path, "pairs")
    missing = sorted(set(chosen["train"] + chosen["select"] + chosen["test"]) - set(table["track"].unique()))
    if missing:
        raise ValueError(f"{folds_path}: fold {chosen['name']} names track(s) {missing} that {pairs_path} does not hold")
    return table, chosen


def _code_fingerprint() -> str:
    """SHA-256 over this module and the model sources: a change there starts a run afresh."""
    here = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in [here / "train.py", *sorted((here / "models").glob("*.py"))]:
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def _rng_state(generator: torch.Generator) -> dict[str, Any]:
    state = {"torch": torch.get_rng_state(), "sampler": generator.get_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any], generator: torch.Generator) -> None:
    torch.set_rng_state(state["torch"])
    generator.set_state(state["sampler"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _truncate_live(live_dir: Path, step: int) -> None:
    """Drop dvclive rows logged after `step` (by a run killed after its last checkpoint)."""
    for tsv in (live_dir / "plots" / "metrics").rglob("*.tsv"):
        rows = pd.read_csv(tsv, sep="\t")
        if "step" in rows and (rows["step"] > step).any():
            with atomic_path(tsv) as tmp:
                rows[rows["step"] <= step].to_csv(tmp, sep="\t", index=False)


def _fresh_folder(out: Path) -> None:
    """Remove this stage's own files from `out` (a previous, different run)."""
    import shutil

    for name in ("best.pt", "last.pt", "run.json", "summary.json"):
        (out / name).unlink(missing_ok=True)
    shutil.rmtree(out / "live", ignore_errors=True)


def train_fold(pairs_path: str | Path, folds_path: str | Path, fold: int, variant: str, out: str | Path,
               model_config: Any, feature_config: FeatureConfig, config: TrainConfig = TrainConfig(),
               progress: bool = True) -> dict[str, Any]:
    """Train `variant` on fold `fold`, writing `out`/best.pt, last.pt, run.json, live/; returns a summary.

    Continues from `out`/last.pt when the folder holds a matching earlier run (module docstring).
    """
    from dvclive import Live

    out = Path(out)
    table, chosen = load_fold(pairs_path, folds_path, fold)
    device = resolve_device(config.device)
    torch.set_num_threads(config.threads or os.cpu_count() or 1)
    columns = feature_config.columns
    tempogram = torch.tensor([c.startswith("tempo_") for c in columns])
    # The model scales its last tempogram_dim inputs as the tempogram (models/embedding.py).
    if not torch.equal(tempogram, torch.arange(model_config.audio_dim)
                       >= model_config.audio_dim - model_config.tempogram_dim):
        raise ValueError(f"model.{variant}: audio_dim {model_config.audio_dim} and tempogram_dim "
                         f"{model_config.tempogram_dim} do not match the features ({len(columns)} columns, "
                         f"the last {int(tempogram.sum())} the tempogram)")
    normaliser = Normaliser.fit_tracks(table, chosen["train"], columns)
    train_set = TrackSet.from_table(table, chosen["train"], normaliser, columns)
    # Selection and test pieces are generated in one batch: a step of the batch costs about 1.25 times
    # one of either alone (measured), against twice for two runs.
    validation_set = TrackSet.from_table(table, chosen["select"] + chosen["test"], normaliser, columns)
    del table

    torch.manual_seed(config.seed)
    generator = torch.Generator().manual_seed(config.seed)
    model = build_model(variant, model_config)
    if config.start_at_pose:
        start_at_pose(model, mean_pose([train_set.poses.numpy()]))  # all training frames, back to back
    model = model.to(device).train()
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr, fused=True)  # one kernel for all tensors
    run = {"variant": variant, "model_config": dataclasses.asdict(model_config),
           "train": {k: v for k, v in dataclasses.asdict(config).items() if k not in _RESUMABLE_CHANGES},
           "fold": chosen["name"], "train_tracks": chosen["train"], "select_tracks": chosen["select"],
           "test_tracks": chosen["test"], "normaliser": normaliser.to_dict(),
           "features": dataclasses.asdict(feature_config), "code": _code_fingerprint()}
    selection = "select" if chosen["select"] else "last"

    step, smoothed, best, metrics, resumed = 0, None, math.inf, {}, None
    paper = {"aje": math.inf, "step": None}  # the paper's rule: lowest test AJE over training
    last_path = out / "last.pt"
    previous = json.loads((out / "run.json").read_text()) if (out / "run.json").is_file() else None
    last = load_checkpoint(last_path, variant) if previous == run and last_path.is_file() else None
    if last is not None and last.step <= config.steps:
        model.load_state_dict(last.state_dict)
        optimiser.load_state_dict(last.optimizer)
        _set_rng_state(last.rng, generator)
        step, resumed = last.step, last.step
        smoothed, best = last.metrics.get("train_loss_ema"), last.metrics.get("best_aje", math.inf)
        metrics = {k: last.metrics[k] for k in ("aje", "fid") if k in last.metrics}
        paper = {"aje": last.metrics.get("paper_aje", math.inf), "step": last.metrics.get("paper_step")}
        _truncate_live(out / "live", step)
    else:
        _fresh_folder(out)
        out.mkdir(parents=True, exist_ok=True)
        with atomic_path(out / "run.json") as tmp:
            tmp.write_text(json.dumps(run, indent=1) + "\n")

    def checkpoint(path: Path, extra: dict[str, float]) -> None:
        save_checkpoint(Checkpoint(
            variant=variant, model_config=run["model_config"],
            state_dict={k: v.detach().cpu() for k, v in model.state_dict().items()},
            normaliser=run["normaliser"], features=run["features"], train_tracks=list(chosen["train"]),
            select_tracks=list(chosen["select"]), selection=selection, step=step, optimizer=optimiser.state_dict(), rng=_rng_state(generator), metrics={**metrics, **extra},
        ), path)

    # save_dvc_exp=False: outside `dvc exp run`, dvclive would otherwise commit an experiment to git.
    live = Live(str(out / "live"), dvcyaml=False, save_dvc_exp=False, resume=resumed is not None, report=None)
    context = model_config.context
    bar = tqdm(total=config.steps, initial=step, desc=f"train {variant} {chosen['name']}", unit="step",
               disable=not progress, dynamic_ncols=True)
    try:
        while step < config.steps:
            batch = sample_windows(train_set, config.batch_size, context, generator)
            if config.tempogram_dropout:
                drop_tempogram(batch, tempogram, config.tempogram_dropout, generator)
            batch = batch.to(device)
            if config.pose_offset:
                offset = config.pose_offset * torch.randn(len(batch.prev), 1, batch.prev.shape[-1], device=device)
                batch.prev = batch.prev + offset * batch.valid[..., None]
            prev = rollout_inputs(model, batch, config.rollout_passes)
            loss = window_loss(model(batch.audio, prev, batch.valid, batch.start), batch.target, batch.valid,
                               config.velocity_weight)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            step += 1
            value = loss.item()
            smoothed = value if smoothed is None else config.loss_smoothing * smoothed + (1 - config.loss_smoothing) * value
            bar.update(1)
            if step % config.log_every == 0:
                live.step = step
                live.log_metric("train/loss", smoothed)
                bar.set_postfix(loss=f"{smoothed:.4f}", **({"select_aje": f"{metrics['aje']:.3f}"} if metrics else {}))
            if step % config.eval_every == 0 or step == config.steps:
                scores = validate(model, validation_set, device, config.val_threads, config.val_generation)
                test = mean_scores(scores, chosen["test"])
                if test["aje"] < paper["aje"]:
                    paper = {"aje": test["aje"], "step": step}
                live.step = step
                live.log_metric("test/aje", test["aje"])  # the paper's selection figure only (module docstring)
                if chosen["select"]:
                    metrics = mean_scores(scores, chosen["select"])
                    live.log_metric("select/aje", metrics["aje"])
                    live.log_metric("select/fid", metrics["fid"])
                live.make_summary()
                if not chosen["select"] or metrics["aje"] < best:
                    best = metrics.get("aje", math.nan)
                    checkpoint(out / "best.pt", {"train_loss_ema": smoothed})
                checkpoint(last_path, {"train_loss_ema": smoothed, "best_aje": best,
                                       "paper_aje": paper["aje"], "paper_step": paper["step"]})
    finally:
        bar.close()
        live.end()
    best_ckpt = load_checkpoint(out / "best.pt", variant)
    summary = {"variant": variant, "fold": chosen["name"], "step": step, "resumed_from": resumed,
               "selection": selection, "best_step": best_ckpt.step, "best_select_aje": best_ckpt.metrics.get("aje"),
               "paper_aje": paper["aje"], "paper_step": paper["step"]}
    with atomic_path(out / "summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def train_from_params(params: dict[str, Any], pairs_path: str | Path, folds_path: str | Path, fold: int,
                      variant: str, out: str | Path, progress: bool = True) -> dict[str, Any]:
    """`train_fold` with the model, feature and training settings of a params.yaml mapping."""
    return train_fold(pairs_path, folds_path, fold, variant, out,
                      config_from_params(variant, section(params, f"model.{variant}")),
                      FeatureConfig.from_params(section(params, "features"), params["dataset"]),
                      TrainConfig.from_params(section(params, "train")), progress)
