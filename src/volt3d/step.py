"""One optimiser step, its optimiser and its learning rate: what :class:`volt3d.engine.Trainer` calls every
step, and what the benchmarks and the paper plan's cost table time (they call this same code).

- :func:`build_optimizer`: AdamW (β = 0.9, 0.999, Sec. 4.1 of the paper), decoupled weight decay on
  matrices and kernels only, per-prefix LR multipliers, the fused kernel where it applies.
- :func:`lr_factor`: linear warm-up, then constant or cosine decay (by steps, or by time under a budget).
- :class:`TrainingStep`: the batch's augmentation on the device (:mod:`volt3d.data.augment`), forward under
  bf16 autocast, the loss, backward over ``grad_accum`` micro-batches, clipping, the update; a step whose
  loss or gradient is non-finite is skipped (every rank together).

Shapes, once: B objects, M views, S side; views uint8 (B, M, 4, S, S), images (B, M, 3, S, S), voxels and
logits (B, 32, 32, 32).
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import math
import shutil

import torch
import torch.distributed as dist
import torch.nn as nn

from volt3d.data.augment import Augment, collate, draw
from volt3d.data.transforms import PreprocessConfig
from volt3d.distributed import DistInfo, all_reduce
from volt3d.fast import channels_last_views
from volt3d.losses import get_loss
from volt3d.recipe import COMPILE_MIN_STEPS, TrainConfig


def build_optimizer(model: nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW with decoupled weight decay on weight matrices and kernels only (no decay on biases,
    norms and other vectors), β = (0.9, 0.999) as in the paper.

    The fused implementation (one kernel for every parameter, on CPU and CUDA) where all parameters
    are floating point on such a device: the same update as the per-parameter loop, in a tenth of its
    kernel launches (``benchmarks/README.md``).

    ``cfg.lr_scale`` maps parameter-name prefixes (``decoder``, ``head.proj``, ``embedding``) to LR
    multipliers, the longest matching prefix winning; each group keeps its ``lr_scale``, which the
    schedule multiplies in. Groups are ordered decayed first, then by first appearance: the order a
    checkpoint's optimiser state is saved and restored in."""
    named = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    params = [p for _, p in named]

    def scale(name: str) -> float:
        hits = [k for k in cfg.lr_scale if name == k or name.startswith(k + ".")]
        return float(cfg.lr_scale[max(hits, key=len)]) if hits else 1.0

    keyed: dict[tuple[bool, float], list] = {}
    for decay in (True, False):
        for n, p in named:
            if (p.ndim >= 2) == decay:
                keyed.setdefault((decay, scale(n)), []).append(p)
    groups = [{"params": ps, "weight_decay": cfg.weight_decay if decay else 0.0, "lr_scale": sc}
              for (decay, sc), ps in keyed.items()]
    fused = bool(params) and all(p.is_floating_point() and p.device.type in ("cpu", "cuda") for p in params)
    return torch.optim.AdamW([g for g in groups if g["params"]], lr=cfg.lr, betas=(0.9, 0.999),
                             fused=fused or None)


def should_compile(compile: bool | None, steps: int, device: torch.device, *,
                   fixed_views: bool = True) -> bool:
    """``compile`` if set; else (None) whether ``steps`` more steps pay for compiling, on a device
    inductor can compile for here (a C++ compiler for CPU, Triton for CUDA), with a view count that stays
    the same (``fixed_views``): a count drawn per step recompiles the model for each new M, and the demo's
    run (M in [2, 8], 2-core Xeon without AMX) spent its first 4 minutes compiling."""
    if compile is not None:
        return compile
    if steps < COMPILE_MIN_STEPS or not fixed_views:
        return False
    if device.type == "cpu":
        return any(shutil.which(c) for c in ("g++", "clang++", "c++"))
    return device.type == "cuda" and importlib.util.find_spec("triton") is not None


def lr_factor(step: int, *, horizon: int, warmup: int, schedule: str = "cosine", min_ratio: float = 0.01,
              time_fraction: float = 0.0) -> float:
    """LR multiplier at optimiser ``step``: linear warm-up over ``warmup`` steps, then constant or
    cosine from 1 to ``min_ratio`` at progress max((step − warmup) / (horizon − warmup), time_fraction)."""
    if step < warmup:
        return (step + 1) / warmup
    if schedule == "constant":
        return 1.0
    progress = min(1.0, max((step - warmup) / max(1, horizon - warmup), time_fraction))
    return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


@dataclasses.dataclass
class StepResult:
    """What one optimiser step did: its mean loss over the finite micro-batches (None if none was finite),
    the gradient norm before clipping (None when skipped), whether it updated, objects (over all ranks)
    and views per object."""

    loss: float | None
    grad_norm: float | None
    finite: bool
    objects: int
    views: int


class TrainingStep:
    """``step(micro_batches, lr)``: one optimiser step over ``cfg.grad_accum`` micro-batches (loader
    batches: ``views`` + ``params`` from the store, or ready ``images``), for ``net`` (``model`` itself,
    or its DDP / compiled wrapper, set by the caller) with ``optimizer`` and ``loss_fn`` (logits, voxels ->
    scalar). :meth:`build` makes both from ``cfg``."""

    def __init__(self, model: nn.Module, cfg: TrainConfig, info: DistInfo, *,
                 optimizer: torch.optim.Optimizer, loss_fn, input_size: int):
        self.model, self.net, self.cfg, self.info = model, model, cfg, info
        self.optimizer, self.loss_fn = optimizer, loss_fn
        self.params = [p for p in model.parameters() if p.requires_grad]
        self.augment = Augment(input_size, torch.bfloat16 if cfg.bf16 else torch.float32)

    @classmethod
    def build(cls, model: nn.Module, cfg: TrainConfig, info: DistInfo, *, input_size: int) -> TrainingStep:
        """The step of ``cfg``: :func:`build_optimizer` and the loss ``cfg.loss``."""
        return cls(model, cfg, info, optimizer=build_optimizer(model, cfg), loss_fn=get_loss(cfg.loss),
                   input_size=input_size)

    def inputs(self, batch: dict, augment: Augment | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(images (B, M, 3, S, S), voxels float (B, 32, 32, 32)) of a loader batch, on the device."""
        device = self.info.device
        if "views" in batch:
            views = batch["views"].to(device, non_blocking=True)
            images = (augment or self.augment)(views, batch["params"])
        else:
            images = batch["images"].to(device, non_blocking=True)
        if self.cfg.channels_last:
            images = channels_last_views(images)
        return images, batch["voxels"].to(device, non_blocking=True).float()

    def __call__(self, micro_batches: list[dict], lr: float) -> StepResult:
        cfg, info = self.cfg, self.info
        self.net.train()
        autocast = torch.autocast(info.device.type, dtype=torch.bfloat16, enabled=cfg.bf16)
        losses, finite, objects, views = [], True, 0, 0
        for k, batch in enumerate(micro_batches):
            images, voxels = self.inputs(batch)
            sync = k == len(micro_batches) - 1
            with self.net.no_sync() if info.world > 1 and not sync else contextlib.nullcontext():
                with autocast:
                    logits = self.net(images)
                loss = self.loss_fn(logits.float(), voxels)
                ok = bool(all_reduce(info, torch.isfinite(loss.detach()).float(), dist.ReduceOp.MIN) > 0)
                if ok:  # every rank skips together
                    (loss / len(micro_batches)).backward()
                    losses.append(float(loss.detach()))
                finite = finite and ok
            objects += images.shape[0] * info.world
            views = int(images.shape[1])
        for group in self.optimizer.param_groups:
            group["lr"] = lr * group.get("lr_scale", 1.0)
        norm = None
        if finite:
            clip = cfg.grad_clip if cfg.grad_clip else float("inf")
            norm = float(nn.utils.clip_grad_norm_(self.params, clip))
            finite = math.isfinite(norm)
        if finite:
            self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        return StepResult(loss=sum(losses) / len(losses) if losses else None, grad_norm=norm, finite=finite,
                          objects=objects, views=views)


def synthetic_batch(batch_size: int, views: int, size: int, *, seed: int = 0,
                    preprocess: PreprocessConfig | None = None) -> dict:
    """A loader batch of random uint8 views and boxes with the training draws of ``preprocess``: what the
    benchmarks and the paper plan's cost table feed :class:`TrainingStep` to time it without data."""
    g = torch.Generator().manual_seed(seed)
    cfg = preprocess or PreprocessConfig(input_size=size, crop_size=size)
    v = torch.randint(0, 256, (batch_size, views, 4, size, size), dtype=torch.uint8, generator=g)
    means = (v.float().mean(dim=(3, 4)) / 255.0).numpy()
    voxels = torch.zeros(batch_size, 32, 32, 32, dtype=torch.uint8)
    voxels[:, 8:24, 8:24, 8:24] = 1
    return {"views": v, "params": collate(cfg, [draw(cfg, True, size, g) for _ in range(batch_size)], means),
            "voxels": voxels, "skipped": [""] * batch_size}
