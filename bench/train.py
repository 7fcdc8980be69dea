"""Training steps of MDLT-T and MDLT-M against what a user would otherwise run, sides interleaved.

A step is `mdlt.train`'s own `train_step` for every side (sample 16 windows of K frames, forward, loss,
backward, Adam), with the baselines' models in place of mdlt's.
* MDLT-T at the paper configuration (bidirectional encoder, full cross-attention, K 20) against the
  published architecture typed with torch's layers: the same embeddings around nn.TransformerEncoder /
  nn.TransformerDecoder (pre-norm, nn.Dropout), plain Adam.
* MDLT-M at the paper configuration (K 120) against `mambapy` 1.2.0's Mamba (a maintained pure-PyTorch
  Mamba with a parallel scan; `pip install -e ".[bench]"`) with the same embedding and head, plain Adam.
* The default's step (params.yaml's `model` and `train`: rollout passes, pose offset, velocity loss)
  against the paper-configuration step of the same variant, and the default with dropout in its
  rollout passes (`train.rollout_dropout: true`, the earlier default).
* Allocator: mdlt.train keeps glibc from returning freed activations (`keep_freed_memory`). Each
  baseline runs twice, as a user runs it (glibc's initial settings) and with mdlt.train's settings,
  switched round by round in this process (glibc on Linux only); the second isolates the model code.
* `--load`: the project's step alone and with one busy single-core process beside it.
* `--runs-at-once` (only this): the default's MDLT-T and MDLT-M steps one after the other on all
  threads, as one run at a time with `train.threads: 0` trains, against both at once in two
  one-thread processes, as `make repro` trains them (`train.threads: 1`, Makefile).
* `train.precision: bfloat16` (matrix products in bfloat16 under torch.autocast): each variant's paper
  step against its baseline as a user runs it (float32), and against the baseline under autocast too;
  and the default's step in bfloat16 in the default-against-paper comparison. bfloat16 pays on CPUs
  with bfloat16 instructions (AVX512-BF16, AMX; the header says whether this one has them).
* On CUDA, when present: the same, and MDLT-M with mamba_ssm's kernel against the PyTorch scan.
Run: `.venv/bin/python bench/train.py [--seconds S] [--threads N] [--load | --runs-at-once]`.
"""

from __future__ import annotations

import argparse
import ctypes
import dataclasses
import math
import multiprocessing
import os
import statistics
import sys
import time
from unittest import mock

from mdlt.workers import configure_process

configure_process()  # as the `mdlt` command does, before torch loads: OpenMP reads its wait policy then

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402

import mdlt.models.scan as scan  # noqa: E402
from mdlt.models import MambaConfig, TransformerConfig, build_model  # noqa: E402
from mdlt.project import ProjectConfig  # noqa: E402
from mdlt.train import TrackSet, TrainConfig, VariantWeights, keep_freed_memory  # noqa: E402
from mdlt.train.loop import FoldData, train_step  # noqa: E402

BATCH = 16
PAPER_T = TransformerConfig(
    max_positions=1800, causal_encoder=False, causal_cross_attention=False, position_init_std=1.0
)
PAPER_M = MambaConfig()


def synthetic_tracks(pieces: int = 15, frames: int = 1500, seed: int = 0) -> FoldData:
    """Random pieces as a fold's training set, which `train_step` samples its windows from."""
    rng = np.random.default_rng(seed)
    lengths = torch.full((pieces,), frames)
    poses = torch.from_numpy(rng.uniform(-1, 1, (pieces * frames, 4)).astype(np.float32))
    prev = torch.cat([torch.zeros(1, 4), poses[:-1]])
    offsets = torch.arange(pieces) * frames
    prev[offsets] = 0
    audio = torch.from_numpy(rng.uniform(0.1, 0.9, (pieces * frames, 438)).astype(np.float32))
    tracks = TrackSet([f"p{i}" for i in range(pieces)], audio, poses, prev, offsets, lengths)
    tempogram = torch.arange(438) >= 438 - TransformerConfig().tempogram_dim
    return FoldData({}, None, tracks, tracks, tempogram)


class TorchLayersTransformer(nn.Module):
    """The published MDLT-T architecture typed with torch's layers: what a user would write."""

    def __init__(self, c: TransformerConfig) -> None:
        super().__init__()
        self.context = c.context
        self.audio, self.pose = nn.Linear(c.audio_dim, c.d_model), nn.Linear(c.pose_dim, c.d_model)
        self.positions = nn.Embedding(c.max_positions, c.d_model)
        self.dropout = nn.Dropout(c.dropout)
        layer = dict(
            d_model=c.d_model,
            nhead=c.heads,
            dim_feedforward=c.feedforward,
            dropout=c.dropout,
            batch_first=True,
            norm_first=True,
        )
        self.encoder = nn.TransformerEncoder(
            nn.TransformerEncoderLayer(**layer),
            c.encoder_layers,
            norm=nn.LayerNorm(c.d_model),
            enable_nested_tensor=False,
        )
        self.decoder = nn.TransformerDecoder(
            nn.TransformerDecoderLayer(**layer), c.decoder_layers, norm=nn.LayerNorm(c.d_model)
        )
        self.head = nn.Linear(c.d_model, c.pose_dim)

    def forward(self, audio, prev, valid, start) -> torch.Tensor:
        t = audio.shape[1]
        pos = self.positions(start[:, None] + torch.arange(t, device=audio.device))
        causal = nn.Transformer.generate_square_subsequent_mask(t, device=audio.device)
        memory = self.encoder(self.dropout(self.audio(audio) + pos), src_key_padding_mask=~valid)
        x = self.decoder(
            self.dropout(self.pose(prev) + pos),
            memory,
            tgt_mask=causal,
            tgt_key_padding_mask=~valid,
            memory_key_padding_mask=~valid,
        )
        return torch.tanh(self.head(x)) * math.pi


class MambapyModel(nn.Module):
    """MDLT-M's embedding and head around mambapy's Mamba (same sizes)."""

    def __init__(self, c: MambaConfig) -> None:
        super().__init__()
        self.context = c.context
        from mambapy.mamba import Mamba
        from mambapy.mamba import MambaConfig as MambapyConfig

        shell = build_model("mamba", c)
        self.audio_embed, self.pose_embed, self.norm, self.head = (
            shell.audio_embed,
            shell.pose_embed,
            shell.norm,
            shell.head,
        )
        self.core = Mamba(
            MambapyConfig(
                d_model=c.d_model, n_layers=c.layers, d_state=c.d_state, expand_factor=c.expand, d_conv=c.d_conv
            )
        )

    def forward(self, audio, prev, valid=None, start=None) -> torch.Tensor:
        h = self.core(self.audio_embed(audio) + self.pose_embed(prev))
        return torch.tanh(self.head(self.norm(h))) * math.pi


def set_allocator(glibc_defaults: bool) -> None:
    """mdlt.train's allocator settings (`keep_freed_memory`), or glibc's initial ones (128 KiB mmap and
    trim thresholds, freed memory returned at once), switched between the rounds of one process."""
    if not glibc_defaults:
        keep_freed_memory()
        return
    keep_freed_memory(mmap_below=128 << 10, keep=128 << 10)  # glibc's initial thresholds, held fixed
    ctypes.CDLL("libc.so.6").malloc_trim(0)  # and what the heap kept, handed back now


# The paper's step: no rollout passes, pose offset, velocity, swing or tempogram-dropout terms.
PAPER_STEP = TrainConfig(
    batch_size=BATCH,
    rollout_passes=1,
    pose_offset=0.0,
    velocity_weight=0.0,
    tempogram_dropout=0.0,
    swing_weight=VariantWeights(transformer=0.0, mamba=0.0),
)


@dataclasses.dataclass
class Side:
    """One side of a comparison: a model, its optimiser and the training options of its step, which is
    `mdlt.train`'s own `train_step` for every side (the baselines' models in place of mdlt's)."""

    label: str
    model: nn.Module  # has `context`, the window length K, as mdlt's models do
    optimiser: torch.optim.Optimizer
    variant: str  # whose train.swing_weight the step uses
    train: TrainConfig = PAPER_STEP
    glibc_defaults: bool = False  # step under glibc's initial allocator settings, not mdlt.train's

    def step(self, tracks: FoldData, generator: torch.Generator, device: torch.device) -> None:
        set_allocator(self.glibc_defaults)
        train_step(self.model, self.variant, self.optimiser, tracks, self.train, generator, device)


def project_side(
    label: str, variant: str, config, device: torch.device, train: TrainConfig = PAPER_STEP, precision: str = "float32"
) -> Side:
    torch.manual_seed(0)
    model = build_model(variant, config).to(device).train()
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-4, fused=True)  # as mdlt.train
    return Side(label, model, optimiser, variant, dataclasses.replace(train, precision=precision))


def baseline_side(label: str, model: nn.Module, variant: str, device: torch.device, precision: str = "float32") -> Side:
    model = model.to(device).train()
    return Side(
        label,
        model,
        torch.optim.Adam(model.parameters(), lr=1e-4),
        variant,
        dataclasses.replace(PAPER_STEP, precision=precision),
    )


def baseline_sides(label: str, make_model, variant: str, device: torch.device) -> list[Side]:
    """The baseline as a user runs it (glibc's allocator settings; on a Linux CPU) and with mdlt.train's."""
    sides = [baseline_side(f"{label} (mdlt's allocator)", make_model(), variant, device)]
    if device.type == "cpu" and sys.platform.startswith("linux"):
        as_run = baseline_side(f"{label} (as run: glibc's allocator)", make_model(), variant, device)
        as_run.glibc_defaults = True
        sides.insert(0, as_run)
    return sides


def timed_steps(step, seconds: float) -> float:
    """Seconds per call of `step()`, calling it for about `seconds` (at least twice)."""
    n, began = 0, time.perf_counter()
    while n < 2 or time.perf_counter() - began < seconds:
        step()
        n += 1
    return (time.perf_counter() - began) / n


def seconds_per_step(
    sides: list[Side], tracks: FoldData, device: torch.device, seconds: float, rounds: int = 5
) -> list[float]:
    """Median seconds per step of each side over `rounds` interleaved rounds (after one warm-up step)."""
    generator = torch.Generator().manual_seed(0)
    for side in sides:
        side.step(tracks, generator, device)
    times: list[list[float]] = [[] for _ in sides]
    for _ in range(rounds):
        for side, record in zip(sides, times):

            def step(side=side):
                side.step(tracks, generator, device)
                if device.type == "cuda":
                    torch.cuda.synchronize()

            record.append(timed_steps(step, seconds / rounds))
    return [statistics.median(record) for record in times]


def compare(title: str, sides: list[Side], tracks: FoldData, device: torch.device, seconds: float) -> None:
    """Print each side's step time and the first side's speed-up over each other side."""
    times = seconds_per_step(sides, tracks, device, seconds)
    cells = "  vs  ".join(f"{side.label} {t * 1000:.0f} ms" for side, t in zip(sides, times))
    ratios = ", ".join(f"{t / times[0]:.2f}x" for t in times[1:])
    print(f"[{device}] {title}: {cells}  ->  {ratios}")


def busy(stop) -> None:
    """A competing single-core process."""
    x = 0
    while not stop.is_set():
        for _ in range(100_000):
            x += 1


def under_load(side: Side, tracks: FoldData, device: torch.device, seconds: float, rounds: int = 4) -> None:
    generator = torch.Generator().manual_seed(0)
    side.step(tracks, generator, device)
    times: dict[str, list[float]] = {"alone": [], "loaded": []}
    for _ in range(rounds):
        for mode in times:
            stop, process = multiprocessing.Event(), None
            if mode == "loaded":
                process = multiprocessing.Process(target=busy, args=(stop,), daemon=True)
                process.start()
                time.sleep(0.3)
            times[mode].append(timed_steps(lambda: side.step(tracks, generator, device), seconds / rounds))
            if process is not None:
                stop.set()
                process.join()
    alone, loaded = (statistics.median(v) for v in times.values())
    print(
        f"[{device}] {side.label} under load: alone {alone * 1000:.0f} ms, beside one busy process "
        f"{loaded * 1000:.0f} ms  ->  {loaded / alone:.2f}x slower (OMP_WAIT_POLICY="
        f"{os.environ.get('OMP_WAIT_POLICY')}, {torch.get_num_threads()} threads)"
    )


def _one_thread_runner(variant: str, conn) -> None:
    """A child process: the default step of `variant` on one thread, timed for each duration it is sent."""
    torch.set_num_threads(1)
    project = ProjectConfig.load()
    device = torch.device("cpu")
    side = project_side(variant, variant, project.models[variant], device, project.train)
    tracks, generator = synthetic_tracks(), torch.Generator().manual_seed(0)
    side.step(tracks, generator, device)
    conn.send("ready")
    while (seconds := conn.recv()) is not None:
        conn.send(timed_steps(lambda: side.step(tracks, generator, device), seconds))


def runs_at_once(project: ProjectConfig, tracks: FoldData, seconds: float, rounds: int = 4) -> None:
    """The default's MDLT-T and MDLT-M steps one after the other on all threads (`train.threads: 0`),
    against both at once in two processes on one thread each (`make repro`), rounds interleaved."""
    device, variants = torch.device("cpu"), ("transformer", "mamba")
    context = multiprocessing.get_context("spawn")  # not fork: the parent's OpenMP threads exist
    pipes, processes = [], []
    for variant in variants:
        parent, child = context.Pipe()
        process = context.Process(target=_one_thread_runner, args=(variant, child), daemon=True)
        process.start()
        pipes.append(parent)
        processes.append(process)
    for pipe in pipes:
        pipe.recv()
    sides = [project_side(v, v, project.models[v], device, project.train) for v in variants]
    generator = torch.Generator().manual_seed(0)
    for side in sides:
        side.step(tracks, generator, device)
    alone: list[list[float]] = [[], []]
    beside: list[list[float]] = [[], []]
    for _ in range(rounds):
        for side, record in zip(sides, alone):
            record.append(timed_steps(lambda side=side: side.step(tracks, generator, device), seconds / rounds))
        for pipe in pipes:
            pipe.send(seconds / rounds)
        for pipe, record in zip(pipes, beside):
            record.append(pipe.recv())
    for pipe, process in zip(pipes, processes):
        pipe.send(None)
        process.join()
    (t_seq, m_seq), (t_par, m_par) = ([statistics.median(r) for r in rs] for rs in (alone, beside))
    print(
        f"[cpu] the default's runs: a step of each one after the other on {torch.get_num_threads()} threads "
        f"{t_seq * 1000:.0f} + {m_seq * 1000:.0f} ms  vs  both at once, one thread each: MDLT-T "
        f"{t_par * 1000:.0f} ms beside MDLT-M {m_par * 1000:.0f} ms  ->  "
        f"{(t_seq + m_seq) / max(t_par, m_par):.2f}x as fast"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0, help="timing per side and comparison")
    parser.add_argument("--threads", type=int, default=os.cpu_count(), help="torch CPU threads")
    parser.add_argument("--load", action="store_true", help="also measure beside a busy process")
    parser.add_argument(
        "--runs-at-once",
        action="store_true",
        help="only: the default's two runs one after the other against both at once",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    tracks = synthetic_tracks()
    project = ProjectConfig.load()
    default_train = project.train
    devices = [torch.device("cpu")] + ([torch.device("cuda")] if torch.cuda.is_available() else [])
    print(
        f"torch {torch.__version__}, {args.threads} CPU threads, batch {BATCH}; median of interleaved rounds; "
        f"bfloat16 in the CPU's instructions (AVX512-BF16): {torch.cpu._is_avx512_bf16_supported()}"
    )
    if args.runs_at_once:
        runs_at_once(project, tracks, args.seconds)
        return
    for device in devices:
        compare(
            f"MDLT-T paper step (K {PAPER_T.context})",
            [project_side("mdlt", "transformer", PAPER_T, device)]
            + baseline_sides("torch layers", lambda: TorchLayersTransformer(PAPER_T), "transformer", device),
            tracks,
            device,
            args.seconds,
        )
        try:
            mambapy_sides = baseline_sides("mambapy", lambda: MambapyModel(PAPER_M), "mamba", device)
        except ImportError:
            mambapy_sides = []
            print("mambapy is not installed (pip install -e '.[bench]'): MDLT-M is timed alone")
        compare(
            f"MDLT-M paper step (K {PAPER_M.context})",
            [project_side("mdlt", "mamba", PAPER_M, device)] + mambapy_sides,
            tracks,
            device,
            args.seconds,
        )
        # train.precision bfloat16: against the baselines as they are run (float32), and under autocast too.
        compare(
            f"MDLT-T paper step (K {PAPER_T.context}), train.precision bfloat16",
            [project_side("mdlt bfloat16", "transformer", PAPER_T, device, precision="bfloat16")]
            + baseline_sides("torch layers float32", lambda: TorchLayersTransformer(PAPER_T), "transformer", device)
            + [
                baseline_side(
                    "torch layers bfloat16 (mdlt's allocator)",
                    TorchLayersTransformer(PAPER_T),
                    "transformer",
                    device,
                    precision="bfloat16",
                )
            ],
            tracks,
            device,
            args.seconds,
        )
        compare(
            f"MDLT-M paper step (K {PAPER_M.context}), train.precision bfloat16",
            [project_side("mdlt bfloat16", "mamba", PAPER_M, device, precision="bfloat16")]
            + (
                baseline_sides("mambapy float32", lambda: MambapyModel(PAPER_M), "mamba", device)
                + [
                    baseline_side(
                        "mambapy bfloat16 (mdlt's allocator)",
                        MambapyModel(PAPER_M),
                        "mamba",
                        device,
                        precision="bfloat16",
                    )
                ]
                if mambapy_sides
                else []
            ),
            tracks,
            device,
            args.seconds,
        )
        if device.type == "cuda" and scan.selective_scan_fn is not None:
            with mock.patch.object(scan, "selective_scan_fn", None):
                reference = project_side("PyTorch scan", "mamba", PAPER_M, device)
                kernel = project_side("mamba_ssm", "mamba", PAPER_M, device)
                times = seconds_per_step([reference], tracks, device, args.seconds / 2)
            kernel_time = seconds_per_step([kernel], tracks, device, args.seconds / 2)
            print(
                f"[{device}] MDLT-M: mamba_ssm kernel {kernel_time[0] * 1000:.0f} ms vs PyTorch scan "
                f"{times[0] * 1000:.0f} ms  ->  {times[0] / kernel_time[0]:.2f}x"
            )
        for variant in ("transformer", "mamba"):
            config = project.models[variant]
            paper = PAPER_T if variant == "transformer" else PAPER_M
            compare(
                f"{variant} default step (params.yaml: rollout {default_train.rollout_passes}, "
                f"K {config.context}) / paper step",
                [
                    project_side("paper", variant, paper, device),
                    project_side("default", variant, config, device, default_train),
                    project_side(
                        "default with rollout dropout",
                        variant,
                        config,
                        device,
                        dataclasses.replace(default_train, rollout_dropout=True),
                    ),
                    project_side("default, bfloat16", variant, config, device, default_train, "bfloat16"),
                ],
                tracks,
                device,
                args.seconds,
            )
        if args.load and device.type == "cpu":
            for variant, paper in (("transformer", PAPER_T), ("mamba", PAPER_M)):
                under_load(project_side(f"{variant} paper step", variant, paper, device), tracks, device, args.seconds)


if __name__ == "__main__":
    main()
