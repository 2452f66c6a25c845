"""Processes and data order: ``torchrun`` multi-process training, the device, and the epoch sampler.

Distributed: started by ``torchrun`` (``WORLD_SIZE`` > 1 in the environment, :func:`init_distributed`), each process
trains on ``batch / world_size`` samples of a ``DistributedSampler`` shard (:class:`EpochSampler`) with both
networks in ``DistributedDataParallel`` (NCCL on GPUs, gloo on CPUs); rank 0 alone validates, logs and writes
checkpoints; all ranks stop at the same step (:class:`~dlnet_cli.train.trainer.Trainer`).

The order of the data is a function of (seed, epoch) only (the ``DistributedSampler`` permutation), and a resumed
epoch skips the batches already done (``EpochSampler.start_batch``): part of what makes a resume exact.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch.utils.data import DistributedSampler

from dlnet_cli.errors import DlnetError
from dlnet_cli.train.dataset import SnippetDataset


@dataclass(frozen=True)
class DistInfo:
    """Process layout: ``rank`` of ``world_size`` processes; ``local_rank`` picks the GPU."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def init_distributed() -> DistInfo:
    """Join the process group when started by torchrun (``WORLD_SIZE`` > 1), else a single process."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    if not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend=backend)
    return DistInfo(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def pick_device(name: str, info: DistInfo) -> torch.device:
    """``auto`` -> ``cuda:LOCAL_RANK`` when a GPU is present, else CPU."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise DlnetError("--device cuda: no CUDA GPU is available")
        dev = torch.device(f"cuda:{info.local_rank}") if name == "cuda" else torch.device(name)
        torch.cuda.set_device(dev)
        return dev
    if name != "cpu":
        raise DlnetError(f"unknown device {name!r} (choose auto, cpu or cuda)")
    return torch.device("cpu")


class EpochSampler(DistributedSampler):
    """``DistributedSampler`` (permutation seeded by seed + epoch, padded, ``rank::world_size``) that yields
    ``(epoch, index)`` and can start ``start_batch`` batches into the epoch (exact resume)."""

    def __init__(self, dataset: SnippetDataset, info: DistInfo, seed: int, batch: int):
        super().__init__(dataset, num_replicas=info.world_size, rank=info.rank, shuffle=True, seed=seed)
        self.batch = batch
        self.start_batch = 0

    @property
    def batches_per_epoch(self) -> int:
        return self.num_samples // self.batch

    def __iter__(self):
        idx = list(super().__iter__())[self.start_batch * self.batch : self.batches_per_epoch * self.batch]
        return iter([(self.epoch, i) for i in idx])

    def __len__(self) -> int:
        return (self.batches_per_epoch - self.start_batch) * self.batch

