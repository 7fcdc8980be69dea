"""Generation speed of MDLT-T and MDLT-M at the paper configuration (`mdlt.generate.generate`).

* frames/s at batch 1 and batched over 10 pieces, against generating the 10 pieces one at a time;
* against re-running the whole window / sequence per frame: MDLT-T's paper (`sliding`) generation
  re-runs the last K frames per frame, which is what `generate` does already, so its baseline is
  the unbatched loop; its `crossfade` generation (params.yaml's) extends two windows by one frame
  from their cached keys and values, against re-running both windows per frame from scratch, and
  offline (`generate`: each window encoded whole when it opens, the decoder alone stepping) against
  the same steps without the audio ahead, encoder included; and live, the audio heard in 1-s chunks
  (`MDLTTransformer.hear`, as `mdlt dance --stream` runs: windows encoded from the known frames)
  against stepping the encoder too, as the stream did before;
  MDLT-M's recurrent step against `mambapy`'s (the same embedding and head around mambapy 1.2.0's
  Mamba and its `step`, feeding back its own poses; `pip install -e ".[bench]"`), and against
  re-running the parallel forward over the whole prefix for every new frame (cost grows with t);
* MDLT-M's cost per frame around minute 1 and minute 10 of one piece (recurrent steps from frame 0).
Run: `.venv/bin/python bench/generate.py [--seconds S] [--minutes M] [--threads N]`.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from mdlt.generate import generate, set_generation
from mdlt.models import MambaConfig, TransformerConfig, build_model

FPS = 60


def pieces(count: int, frames: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(0.1, 0.9, (frames, 438)).astype(np.float32) for _ in range(count)]


def frames_per_second(model: torch.nn.Module, features: list[np.ndarray]) -> float:
    began = time.perf_counter()
    generate(model, features, device="cpu", progress=False)
    return sum(len(f) for f in features) / (time.perf_counter() - began)


@torch.no_grad()
def transformer_window_rerun_fps(model: torch.nn.Module, audio: np.ndarray) -> float:
    """The straightforward crossfade generation: every window of `generation_windows(t)` re-run from
    its first frame for every frame t (the full forward; nothing cached)."""
    x = torch.from_numpy(audio)[None]
    prev = torch.zeros(1, len(audio), 4)
    began = time.perf_counter()
    for t in range(len(audio)):
        pose = 0
        for lo, weight in model.generation_windows(t):
            n = t - lo + 1
            pose = (
                pose
                + weight
                * model(x[:, lo : t + 1], prev[:, lo : t + 1], torch.ones(1, n, dtype=torch.bool), torch.tensor([lo]))[
                    :, -1
                ]
            )
        if t + 1 < len(audio):
            prev[:, t + 1] = pose
    return len(audio) / (time.perf_counter() - began)


@torch.no_grad()
def streamed_fps(model: torch.nn.Module, features: list[np.ndarray], chunk: int = 0) -> float:
    """`generate`'s frame steps without the pieces' audio ahead (equal lengths; own poses fed back), or
    with each `chunk` frames' audio heard before they are stepped (`model.hear`, as the stream does)."""
    audio = torch.from_numpy(np.stack(features))
    state, pose = model.initial_state(len(features)), torch.zeros(len(features), 4)
    began = time.perf_counter()
    for t in range(audio.shape[1]):
        if chunk and t % chunk == 0:
            state = model.hear(state, audio[:, t : t + chunk])
        pose, state = model.step(audio[:, t], pose, state)
    return audio.numel() / audio.shape[-1] / (time.perf_counter() - began)


@torch.no_grad()
def mambapy_step_fps(config: MambaConfig, audio: np.ndarray) -> float:
    """Frame-by-frame generation through mambapy's recurrent `step`, MDLT-M's embedding and head around it."""
    from mambapy.mamba import Mamba
    from mambapy.mamba import MambaConfig as MambapyConfig

    shell = build_model("mamba", config).eval()
    core = Mamba(
        MambapyConfig(
            d_model=config.d_model,
            n_layers=config.layers,
            d_state=config.d_state,
            expand_factor=config.expand,
            d_conv=config.d_conv,
        )
    ).eval()
    caches = [
        (torch.zeros(1, config.d_inner, config.d_state), torch.zeros(1, config.d_inner, config.d_conv - 1))
        for _ in range(config.layers)
    ]
    x = torch.from_numpy(audio)
    pose = torch.zeros(1, config.pose_dim)
    began = time.perf_counter()
    for t in range(len(audio)):
        h, caches = core.step(shell.audio_embed(x[t : t + 1]) + shell.pose_embed(pose), caches)
        pose = shell._out(h)
    return len(audio) / (time.perf_counter() - began)


@torch.no_grad()
def mamba_prefix_rerun_fps(model: torch.nn.Module, audio: np.ndarray) -> float:
    """The straightforward MDLT-M generation: the parallel forward over frames 0..t for every frame t."""
    x = torch.from_numpy(audio)[None]
    prev = torch.zeros(1, len(audio), 4)
    began = time.perf_counter()
    for t in range(len(audio)):
        pose = model(x[:, : t + 1], prev[:, : t + 1])[:, -1]
        if t + 1 < len(audio):
            prev[:, t + 1] = pose
    return len(audio) / (time.perf_counter() - began)


@torch.no_grad()
def mamba_cost_per_frame(model: torch.nn.Module, minutes: int, probe: int = 300) -> dict[int, float]:
    """Milliseconds per recurrent step, averaged over `probe` frames from minute 1 and minute `minutes`."""
    audio = torch.from_numpy(pieces(1, 1, seed=3)[0])
    state, pose = model.initial_state(1), torch.zeros(1, 4)
    marks = {1: FPS * 60, minutes: FPS * 60 * minutes}
    cost, began = {}, None
    for t in range(max(marks.values()) + probe):
        if t in marks.values():
            began = time.perf_counter()
        pose, state = model.step(audio, pose, state)
        for minute, start in marks.items():
            if t == start + probe - 1:
                cost[minute] = (time.perf_counter() - began) / probe * 1e3
    return cost


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each generated piece")
    parser.add_argument("--minutes", type=int, default=10, help="MDLT-M cost per frame at minute 1 and this one")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (1: generation's steps are small)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    frames = int(args.seconds * FPS)
    ten = pieces(10, frames)
    print(f"torch {torch.__version__}, {args.threads} CPU thread(s), paper configurations, {frames}-frame pieces")
    runs = (
        ("transformer", "sliding", TransformerConfig(max_positions=1800)),
        ("transformer", "crossfade", TransformerConfig(max_positions=1800)),
        ("mamba", "", MambaConfig()),
    )
    for variant, generation, config in runs:
        torch.manual_seed(0)
        model = build_model(variant, config).eval()
        set_generation(model, generation or None)
        single = frames_per_second(model, ten[:1])
        batched = frames_per_second(model, ten)
        print(
            f"{variant:11s} {generation:9s}: batch 1 {single:8.0f} frames/s ({single / FPS:5.1f}x real time); "
            f"batch 10 {batched:8.0f} frames/s -> {batched / single:.1f}x the 10 pieces one at a time"
        )
        if generation == "crossfade":
            naive = transformer_window_rerun_fps(model, ten[0])
            print(
                f"{'':21s}  re-running both windows per frame: {naive:8.0f} frames/s -> cached windows "
                f"{single / naive:.1f}x faster"
            )
            streamed = streamed_fps(model, ten[:1]), streamed_fps(model, ten)
            print(
                f"{'':21s}  stepping the encoder too: batch 1 {streamed[0]:8.0f}, batch 10 "
                f"{streamed[1]:8.0f} frames/s -> offline {single / streamed[0]:.2f}x, "
                f"{batched / streamed[1]:.2f}x faster"
            )
            heard = streamed_fps(model, ten[:1], chunk=FPS)
            print(
                f"{'':21s}  heard in 1-s chunks (as --stream): batch 1 {heard:8.0f} frames/s -> "
                f"{heard / streamed[0]:.2f}x stepping the encoder too"
            )
        if variant == "mamba":
            try:
                peer = mambapy_step_fps(config, ten[0])
                print(f"{'':21s}  mambapy's recurrent step: {peer:8.0f} frames/s -> MDLT-M's step {single / peer:.2f}x")
            except ImportError:
                print(f"{'':21s}  mambapy is not installed (pip install -e '.[bench]'): no peer for the step")
            naive = mamba_prefix_rerun_fps(model, ten[0][: min(frames, 300)])
            print(
                f"{'':21s}  re-running the whole prefix per frame (first {min(frames, 300)} frames): "
                f"{naive:8.0f} frames/s -> recurrent step {single / naive:.1f}x faster (and it grows with t)"
            )
            cost = mamba_cost_per_frame(model, args.minutes)
            print(
                f"{'':21s}  recurrent step at minute 1: {cost[1]:.3f} ms/frame; at minute {args.minutes}: "
                f"{cost[args.minutes]:.3f} ms/frame (ratio {cost[args.minutes] / cost[1]:.2f})"
            )


if __name__ == "__main__":
    main()
