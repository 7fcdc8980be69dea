"""Autoregressive generation of joint angles from audio features, batched over pieces (SPEC §5).

Frame t of a piece is predicted from the audio up to frame t and the poses generated before it (the
zero pose before frame 0), then fed back. All pieces of a batch start together at frame 0, so the
windows of every piece still running have the same length and need no padding; pieces are sorted by
length and the batch shrinks to those still running.

Both models advance a generation state by one frame (`model.step`), so the cost per frame does not
depend on t:
* MDLT-T blends the outputs at frame t of the windows [s, t] of `model.generation_windows(t)`
  (`sliding`, the paper's: the last K frames, re-run every frame; `crossfade`: two windows, each
  extended by one frame from its cached keys and values; see mdlt.models.transformer), each with the
  same absolute positions a training window from frame s gets.
* MDLT-M advances its recurrent state.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from mdlt.models import MDLTMamba, MDLTTransformer, resolve_device
from mdlt.models.transformer import check_generation


@contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """Run the block with `threads` torch CPU threads (0: leave as is), then restore the number.

    Generation runs many tiny frame-by-frame steps, which more threads make slower, not faster.
    """
    before = torch.get_num_threads()
    if threads > 0:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def first_rows(state: Any, n: int) -> Any:
    """A generation state cut to its first n pieces (every tensor in it sliced on dim 0)."""
    if isinstance(state, torch.Tensor):
        return state[:n]
    if isinstance(state, dict):
        return {key: first_rows(value, n) for key, value in state.items()}
    if isinstance(state, (list, tuple)):
        return type(state)(first_rows(value, n) for value in state)
    return state


def _checked(arrays: Sequence[np.ndarray], width: int, what: str) -> list[np.ndarray]:
    """The arrays as numpy, each (T > 0, width) and finite; ValueError names the offending one."""
    arrays = [np.asarray(a) for a in arrays]
    for i, array in enumerate(arrays):
        if array.ndim != 2 or array.shape[1] != width or len(array) == 0:
            raise ValueError(f"{what}[{i}]: expected shape (T>0, {width}), got {array.shape}")
        if not np.isfinite(array).all():
            raise ValueError(f"{what}[{i}]: contains NaN or infinite values")
    return arrays


def _padded(arrays: list[np.ndarray], order: np.ndarray, device: torch.device) -> torch.Tensor:
    """(B, T_max, width) float32 tensor of the arrays in `order`, zero-padded on the right."""
    out = np.zeros((len(arrays), max(len(a) for a in arrays), arrays[0].shape[1]), dtype=np.float32)
    for row, i in enumerate(order):
        out[row, : len(arrays[i])] = arrays[i]
    return torch.from_numpy(out).to(device)


def variant_of(model: nn.Module) -> str:
    """The variant name (`transformer` or `mamba`) of a built model."""
    for name, model_cls in (("transformer", MDLTTransformer), ("mamba", MDLTMamba)):
        if isinstance(model, model_cls):
            return name
    raise ValueError(f"{type(model).__name__} is not an MDLT variant")


def set_generation(model: nn.Module, generation: str | None) -> None:
    """Set MDLT-T's generation mode (`crossfade` or `sliding`; None leaves it); MDLT-M has one mode."""
    if generation is not None and isinstance(model, MDLTTransformer):
        model.generation = check_generation(generation, model.config.context)


@contextmanager
def generation_mode(model: nn.Module, generation: str | None) -> Iterator[None]:
    """Run the block with MDLT-T generating as `generation` (None: as it is), then put its mode back."""
    was = getattr(model, "generation", None)
    set_generation(model, generation)
    try:
        yield
    finally:
        set_generation(model, was)


@torch.no_grad()
def generate(
    model: nn.Module,
    features: Sequence[np.ndarray],
    device: str | torch.device = "auto",
    teacher_poses: Sequence[np.ndarray] | None = None,
    progress: bool = True,
    generation: str | None = None,
) -> list[np.ndarray]:
    """Joint angles (T_i, 4) in radians for each piece's normalised audio features (T_i, 438).

    teacher_poses: if given, the true poses (T_i, 4) are fed back instead of the model's own outputs
    (teacher forcing: the outputs then equal a training-time forward of the same frames).
    generation: MDLT-T's mode for this call (None: the model's own `generation`).
    The result is the model's own output (the evaluation's `own` layer): nothing runs after it here;
    what the robot's side does to it is `mdlt.deploy`.
    The model runs in eval mode on `device` (`auto` = cuda if available) and is put back as it was.
    """
    if len(features) == 0:
        return []
    if not isinstance(model, (MDLTTransformer, MDLTMamba)):
        raise ValueError(f"generate: expected an MDLT model, got {type(model).__name__}")
    device = resolve_device(device)
    config = model.config
    features = _checked(features, config.audio_dim, "features")
    lengths = np.array([len(f) for f in features])
    order = np.argsort(-lengths, kind="stable")  # longest first: running pieces are a prefix
    audio = _padded(features, order, device)  # (B, T_max, 438)
    teacher = None
    if teacher_poses is not None:
        teacher_poses = _checked(teacher_poses, config.pose_dim, "teacher_poses")
        if [len(p) for p in teacher_poses] != lengths.tolist():
            raise ValueError("generate: teacher_poses must match features in number and lengths")
        teacher = _padded(teacher_poses, order, device)  # (B, T_max, 4)
    batch, t_max = audio.shape[:2]
    running = (lengths[order][None, :] > np.arange(t_max)[:, None]).sum(axis=1)  # (T_max,) pieces at frame t
    prev = torch.zeros(batch, t_max, config.pose_dim, device=device)  # pose fed in at frame t
    if teacher is not None:
        prev[:, 1:] = teacher[:, :-1]
    poses = torch.zeros_like(prev)

    was_training = model.training
    model.to(device).eval()
    try:
        with generation_mode(model, generation):
            state = model.initial_state(batch, device, audio)  # offline: the whole audio, for what can use it
            for t in tqdm(
                range(t_max), desc=f"generating {batch} piece(s)", unit="frame", disable=not progress, leave=False
            ):
                n = int(running[t])
                pose, state = model.step(audio[:n, t], prev[:n, t], first_rows(state, n))  # (n, 4)
                poses[:n, t] = pose
                if teacher is None and t + 1 < t_max:
                    prev[:n, t + 1] = pose
    finally:
        model.train(was_training)

    out = poses.cpu().numpy()
    result: list[np.ndarray] = [np.empty(0)] * batch
    for row, i in enumerate(order):
        result[i] = out[row, : lengths[i]].copy()
    return result
