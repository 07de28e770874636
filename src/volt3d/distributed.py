"""Processes and devices: one process, or one of the ``torchrun`` processes of a DDP run.

:func:`setup_distributed` says where this process runs (:class:`DistInfo`); :func:`all_reduce` sums
(or takes the min or max of) a tensor over the processes, :func:`gather` collects one Python object
from each, :func:`shard` splits a list of items among them; each is the identity in a single process.
Devices: ``auto`` is ``cuda:LOCAL_RANK`` under torchrun on GPUs (``cuda:0`` in a single process), else
the CPU (:func:`pick_device`). This module is the one place that reads torchrun's ``LOCAL_RANK``.
"""

from __future__ import annotations

import dataclasses
import os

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


def pick_device(device: str, *, local_rank: int | None = None, cuda_count: int = 0) -> str:
    """The device a process uses: ``device`` is "auto", "cpu", "cuda", "cuda:K" (or another torch
    device type, kept as given); ``local_rank`` is the process's index on its machine (torchrun's
    LOCAL_RANK; None in a single process); ``cuda_count`` the GPUs it sees.

    "auto" is "cuda:LOCAL_RANK" where there are GPUs, else "cpu"; "cuda" is "cuda:LOCAL_RANK". A local
    rank without its GPU is an error (more processes than GPUs on the machine), as is "cuda:K" without
    GPU K, and a name torch does not know (ValueError listing the choices)."""
    given = device = str(device).strip().lower()
    if device == "auto":
        device = "cuda" if cuda_count > 0 else "cpu"
    if device == "cuda":
        if cuda_count < 1:
            raise RuntimeError("device 'cuda' asked for, but torch sees no CUDA device; use --device cpu "
                               "(or auto)")
        index = local_rank or 0
        if index >= cuda_count:
            raise RuntimeError(f"LOCAL_RANK {index} has no GPU of its own: {cuda_count} visible; start at "
                               f"most {cuda_count} processes per machine (torchrun --nproc_per_node)")
        return f"cuda:{index}"
    try:
        parsed = torch.device(device)
    except (RuntimeError, ValueError):
        raise ValueError(f"device {given!r}: expected auto, cpu, cuda or cuda:K (K a GPU index)") from None
    if parsed.type == "cuda":
        if cuda_count < 1:
            raise RuntimeError(f"device {given!r} asked for, but torch sees no CUDA device; use --device cpu "
                               "(or auto)")
        if parsed.index is not None and parsed.index >= cuda_count:
            raise RuntimeError(f"device {given!r}: there is no GPU {parsed.index}, torch sees {cuda_count} "
                               f"(cuda:0 .. cuda:{cuda_count - 1})")
    return device


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    """:func:`pick_device` for this process: LOCAL_RANK from torchrun's environment, the GPUs torch sees."""
    if isinstance(device, torch.device):
        return device
    local = os.environ.get("LOCAL_RANK")
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    return torch.device(pick_device(device, local_rank=int(local) if local else None, cuda_count=count))


def setup_distributed(device: str = "auto") -> DistInfo:
    """Join the process group started by ``torchrun`` (NCCL on GPUs, gloo on CPU), or use one the caller
    initialised; a single process otherwise. ``device``: see :func:`pick_device`."""
    dev = resolve_device(device)
    if not dist.is_initialized() and dist.is_torchelastic_launched():
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo")
    rank, world = (dist.get_rank(), dist.get_world_size()) if dist.is_initialized() else (0, 1)
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    return DistInfo(rank, world, dev)


def shard(n_items: int, rank: int, world: int) -> range:
    """The items ``rank`` of ``world`` processes takes of ``n_items``: a contiguous block, the blocks in
    rank order covering 0 .. n_items - 1 once, sizes differing by at most one (the first
    ``n_items % world`` ranks take one more), so concatenating the ranks' results in rank order gives
    them in item order."""
    if world < 1 or not 0 <= rank < world:
        raise ValueError(f"rank {rank} of {world} processes: expected 0 <= rank < world")
    if n_items < 0:
        raise ValueError(f"n_items must be >= 0, found {n_items}")
    size, extra = divmod(n_items, world)
    start = rank * size + min(rank, extra)
    return range(start, start + size + (rank < extra))


def gather(info: DistInfo, obj):
    """``[obj of rank 0, obj of rank 1, ...]`` on every process (picklable objects); ``[obj]`` in a single
    process."""
    if info.world == 1:
        return [obj]
    out = [None] * info.world
    dist.all_gather_object(out, obj)
    return out


def all_reduce(info: DistInfo, x: torch.Tensor, op=dist.ReduceOp.SUM) -> torch.Tensor:
    """``x`` reduced with ``op`` over the ``info.world`` processes, on ``x``'s device; ``x`` itself in a
    single process. NCCL reduces on the GPU, gloo on the CPU."""
    if info.world > 1:
        dev = info.device if dist.get_backend() == "nccl" else torch.device("cpu")
        y = x.to(dev)
        dist.all_reduce(y, op=op)
        return y.to(x.device)
    return x
