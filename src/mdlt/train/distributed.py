"""Data-parallel training with torch's own tools: `torchrun --nproc_per_node N -m mdlt.cli train ...`.

torchrun starts N processes and sets RANK, LOCAL_RANK and WORLD_SIZE; `Ranks.from_environment` reads
them (one process without them). Every rank draws the same global batch of `train.batch_size` windows
from the same seeded generator and trains on its contiguous share of it under DistributedDataParallel
(gloo on CPU, nccl on CUDA), so N processes take the optimisation steps one process takes with the same
batch: the loss is normalised by the whole batch's frame counts (`objective.BatchTotals`), and DDP's gradient
average is undone by scaling each rank's part by N. Rank 0 alone validates and writes checkpoints,
curves and the summary.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn

from mdlt.train.data import Windows


@dataclass(frozen=True)
class Ranks:
    """This process's place among the training processes."""

    rank: int = 0  # 0 writes the outputs
    world: int = 1  # processes in all
    local_rank: int = 0  # the GPU of this process on its machine

    @classmethod
    def from_environment(cls) -> Ranks:
        """torchrun's RANK / WORLD_SIZE / LOCAL_RANK, or one process without them."""
        world = int(os.environ.get("WORLD_SIZE", "1"))
        return cls(int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0")))

    @property
    def main(self) -> bool:
        return self.rank == 0

    def start(self, device: torch.device, batch_size: int) -> torch.device:
        """Join the process group (a no-op alone); the device this rank trains on."""
        if self.world == 1:
            return device
        if batch_size % self.world:
            raise ValueError(f"train.batch_size {batch_size} is not divisible by the {self.world} processes")
        if device.type == "cuda":
            device = torch.device("cuda", self.local_rank)
            torch.cuda.set_device(device)
        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        return device

    def wrap(self, model: nn.Module, device: torch.device) -> nn.Module:
        """`model` under DistributedDataParallel (its parameters broadcast from rank 0), or itself alone."""
        if self.world == 1:
            return model
        return nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)

    def share(self, batch: Windows) -> Windows:
        """This rank's contiguous share of the global batch."""
        if self.world == 1:
            return batch
        size = len(batch.valid) // self.world
        rows = slice(self.rank * size, (self.rank + 1) * size)
        return Windows(*(getattr(batch, f.name)[rows] for f in dataclasses.fields(batch)))

    def share_rows(self, values: torch.Tensor) -> torch.Tensor:
        """This rank's rows of a (B, ...) tensor drawn for the global batch."""
        if self.world == 1:
            return values
        size = len(values) // self.world
        return values[self.rank * size : (self.rank + 1) * size]

    def total(self, value: torch.Tensor) -> float:
        """The sum of `value` (a scalar) over the ranks."""
        if self.world > 1:
            value = value.detach().clone()
            dist.all_reduce(value)
        return value.item()

    def barrier(self) -> None:
        if self.world > 1:
            dist.barrier()

    def finish(self) -> None:
        """Leave the process group."""
        if self.world > 1 and dist.is_initialized():
            dist.destroy_process_group()
