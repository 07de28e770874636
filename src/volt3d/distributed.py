"""Processes and devices: one process, or one of the ``torchrun`` processes of a DDP run.

:func:`setup_distributed` says where this process runs (:class:`DistInfo`); :func:`all_reduce` sums
(or takes the min or max of) a tensor over the processes, and is the identity in a single process.
"""

from __future__ import annotations

import dataclasses

import torch
import torch.distributed as dist


@dataclasses.dataclass(frozen=True)
class DistInfo:
    """Where this process runs: ``rank`` of ``world`` processes, on ``device``."""

    rank: int = 0
    world: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def main(self) -> bool:
        return self.rank == 0


def setup_distributed(device: str = "auto") -> DistInfo:
    """Join the process group started by ``torchrun`` (NCCL on GPUs, gloo on CPU), or use one the caller
    initialised; a single process otherwise. ``device``: "auto", "cpu", "cuda" or "cuda:K"."""
    cuda = torch.cuda.is_available() and device != "cpu"
    if not dist.is_initialized() and dist.is_torchelastic_launched():
        dist.init_process_group("nccl" if cuda else "gloo")
    rank, world = (dist.get_rank(), dist.get_world_size()) if dist.is_initialized() else (0, 1)
    dev = torch.device(("cuda" if cuda else "cpu") if device == "auto" else device)
    if dev.type == "cuda":
        dev = torch.device("cuda", dev.index if dev.index is not None else rank % torch.cuda.device_count())
        torch.cuda.set_device(dev)
    return DistInfo(rank, world, dev)


def all_reduce(info: DistInfo, x: torch.Tensor, op=dist.ReduceOp.SUM) -> torch.Tensor:
    """``x`` reduced with ``op`` over the ``info.world`` processes, on ``x``'s device; ``x`` itself in a
    single process. NCCL reduces on the GPU, gloo on the CPU."""
    if info.world > 1:
        dev = info.device if dist.get_backend() == "nccl" else torch.device("cpu")
        y = x.to(dev)
        dist.all_reduce(y, op=op)
        return y.to(x.device)
    return x
