"""Model checkpoints: everything needed to resume training or to make a trained model dance.

A checkpoint is one `torch.save` file holding plain data only (tensors, numbers, strings, lists,
dicts), so it loads with `torch.load(weights_only=True)`: a downloaded checkpoint cannot run code.

    variant       "transformer" | "mamba"
    model_config  the variant's config dataclass as a dict
    state_dict    the model weights
    normaliser    `mdlt.audio.Normaliser.to_dict()`, fitted on the fold's training tracks only
    features      the feature recipe (`FeatureConfig` as a dict, including fps) the model was trained on
    train_tracks  the tracks the normaliser and the model were fitted on
    select_tracks the tracks `best.pt` was chosen on (the fold's selection set; empty: none)
    selection     how this checkpoint was chosen: "select" (best AJE on select_tracks), "last" (no
                  selection set: the end of training) or "unknown" (a file from before selection sets)
    step          optimisation steps done
    optimizer     optimiser state (None in exported checkpoints)
    rng           random generator states {"torch", "numpy", "python"} for an exact resume (or None)
    metrics       validation metrics at this step, e.g. {"aje": 0.41}
    dance_spread  each joint's spread over the training dances (rad, `mdlt.deploy.dance_spread`): what
                  `mdlt.deploy.widen_slow_moves` widens to (empty in files from before it)
    seed          the training run's seed (0 in files from before it)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from mdlt.audio import FeatureConfig, Normaliser
from mdlt.fileio import atomic_path
from mdlt.models import build_model, read_model_config

FORMAT_VERSION = 1
# Fields newer files have and older files of the same format lack (they take the defaults).
_ADDED_LATER = {"select_tracks", "selection", "dance_spread", "seed"}


@dataclass
class Checkpoint:
    """The contents of a checkpoint file (see the module docstring)."""

    variant: str
    model_config: dict[str, Any]
    state_dict: dict[str, torch.Tensor]
    normaliser: dict[str, Any]
    features: dict[str, Any]
    train_tracks: list[str] = field(default_factory=list)
    select_tracks: list[str] = field(default_factory=list)
    selection: str = "unknown"
    step: int = 0
    optimizer: dict[str, Any] | None = None
    rng: dict[str, Any] | None = None
    metrics: dict[str, float] = field(default_factory=dict)
    dance_spread: list[float] = field(default_factory=list)
    seed: int = 0  # the training run's seed (train.seeds)

    def build_model(self, device: str | torch.device = "cpu") -> nn.Module:
        """The model with these weights, in eval mode, on `device`."""
        model = build_model(self.variant, read_model_config(self.variant, self.model_config))
        model.load_state_dict(self.state_dict)
        return model.to(device).eval()

    def build_normaliser(self):
        """The feature normaliser the model was trained with."""
        return Normaliser.from_dict(self.normaliser)

    def feature_recipe(self, where: str | Path = "the checkpoint"):
        """The feature recipe (`FeatureConfig`) the model was trained on, checked against the normaliser and
        the model's input width; ValueError naming `where` otherwise."""
        try:
            recipe = FeatureConfig(**self.features)
            width = len(self.build_normaliser().low)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{where}: bad feature recipe or normaliser in the checkpoint ({err})") from err
        audio_dim = self.model_config.get("audio_dim", width)
        if not len(recipe.columns) == width == audio_dim:
            raise ValueError(
                f"{where}: the checkpoint's recipe gives {len(recipe.columns)} features, its normaliser "
                f"has {width} and its model reads {audio_dim}"
            )
        return recipe


def save_checkpoint(checkpoint: Checkpoint, path: str | Path) -> Path:
    """Write `checkpoint` to `path` atomically (a killed writer never leaves a partial file). The same
    checkpoint gives the same bytes: torch.save names its archive after a path it is given (here a
    random temporary name), but `archive` when given an open file, so DVC sees a re-run as unchanged."""
    data = {"format_version": FORMAT_VERSION, **dataclasses.asdict(checkpoint)}
    with atomic_path(path) as tmp, open(tmp, "wb") as file:
        torch.save(data, file)
    return Path(path)


def load_checkpoint(path: str | Path, variant: str | None = None) -> Checkpoint:
    """Read a checkpoint; FileNotFoundError/ValueError name the file and the problem.

    With `variant`, a checkpoint of the other variant is refused.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for truncated or foreign files
        first_line = str(err).strip().splitlines()[0][:160] if str(err).strip() else ""
        raise ValueError(f"{path}: not a readable mdlt checkpoint ({type(err).__name__}: {first_line})") from err
    if not isinstance(data, dict) or data.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: not an mdlt checkpoint of format {FORMAT_VERSION}")
    names = {f.name for f in dataclasses.fields(Checkpoint)}
    missing = sorted(n for n in names - _ADDED_LATER if n not in data)
    if missing:
        raise ValueError(f"{path}: checkpoint lacks {missing}")
    for key in ("model_config", "state_dict", "normaliser", "features"):
        if not isinstance(data[key], dict):
            raise ValueError(f"{path}: the checkpoint's {key} must be a mapping, got {type(data[key]).__name__}")
    weights = data["state_dict"]
    if not all(isinstance(t, torch.Tensor) for t in weights.values()):
        raise ValueError(f"{path}: the checkpoint's state_dict must hold tensors only")
    if not all(torch.isfinite(t).all() for t in weights.values() if t.is_floating_point()):
        raise ValueError(f"{path}: the checkpoint's weights hold NaN or infinite values")
    spread = data.get("dance_spread", [])
    joints = data["model_config"].get("pose_dim", 4)
    if not (
        isinstance(spread, list)
        and all(isinstance(x, (int, float)) and math.isfinite(x) and x >= 0 for x in spread)
        and len(spread) in (0, joints)
    ):
        raise ValueError(f"{path}: the checkpoint's dance_spread must be {joints} finite numbers >= 0, got {spread!r}")
    checkpoint = Checkpoint(**{n: data[n] for n in names if n in data})
    # Generation became an inference setting: older files name it in the model config; drop it.
    checkpoint.model_config = {k: v for k, v in checkpoint.model_config.items() if k != "generation"}
    if variant is not None and checkpoint.variant != variant:
        raise ValueError(f"{path}: a {checkpoint.variant} checkpoint, expected {variant}")
    try:  # the weights must fit the model the config describes (a tampered or mixed-up file may not)
        checkpoint.build_model()
    except (RuntimeError, TypeError, KeyError) as err:
        lines = [line.strip() for line in str(err).strip().splitlines() if line.strip()] or [type(err).__name__]
        detail = lines[1] if len(lines) > 1 and lines[0].startswith("Error(s) in loading") else lines[0]
        raise ValueError(f"{path}: the checkpoint's weights do not fit its model config ({detail[:160]})") from err
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from err
    return checkpoint
