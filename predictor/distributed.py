"""Distributed training plumbing: this process's place in a torchrun run (RANK, WORLD_SIZE,
LOCAL_RANK; nccl on cuda, gloo on cpu) and the reductions the training loop needs."""

from __future__ import annotations

import dataclasses
import os

import torch

from predictor.train_config import TrainError

__all__ = ["Dist", "setup_distributed", "mean_over_ranks"]


@dataclasses.dataclass(frozen=True)
class Dist:
    """This process's place in a (possibly 1-process) run."""

    rank: int = 0
    world_size: int = 1
    device: str = "cpu"

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def setup_distributed(device: str | None = None) -> Dist:
    """Read torchrun's env (RANK, WORLD_SIZE, LOCAL_RANK); init the process group when world > 1
    (nccl on cuda, gloo on cpu). device None = cuda if available, else cpu."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise TrainError("--device cuda: no CUDA device available")
    if device == "cuda":
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        device = f"cuda:{local}"
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    return Dist(rank, world, device)


def mean_over_ranks(x: torch.Tensor, dist: Dist) -> float:
    """The mean of a scalar tensor over every rank (itself in a 1-process run)."""
    if dist.world_size > 1:
        x = x.clone()
        torch.distributed.all_reduce(x)
        x /= dist.world_size
    return float(x)
