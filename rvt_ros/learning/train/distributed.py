"""Several processes under torchrun: rank, world size, the process group (gloo on CPU, nccl on
GPU)."""
from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import timedelta

import torch


@dataclass
class Distributed:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls) -> "Distributed":
        """torchrun's RANK / WORLD_SIZE / LOCAL_RANK (absent: one process)."""
        return cls(int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("LOCAL_RANK", 0)))

    def init(self, device: torch.device) -> None:
        if self.enabled and not torch.distributed.is_initialized():
            # long timeout: rank 0 may be building the sample cache while the others wait
            torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo", rank=self.rank,
                                                 world_size=self.world_size, timeout=timedelta(hours=3))

    def close(self) -> None:
        if self.enabled and torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()
