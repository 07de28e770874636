"""Training and inference loops: the only loop code in volt3d.

- :func:`train` (``volt3d train``): AdamW (β = 0.9, 0.999, Sec. 4.1 of the paper), linear warm-up then
  cosine decay, decoupled weight decay on matrices only, gradient clipping, bf16 autocast, optional
  channels_last and torch.compile, gradient accumulation, a fixed or random number of training views,
  validation IoU every epoch, best-by-val and last checkpoints, exact resume, DDP under ``torchrun``
  (processes and devices: :mod:`volt3d.distributed`).
- :func:`train_one_epoch` and :func:`predict`: the two loops everything else calls.
- Faults (``docs/reliability.md``): weights are checked finite before every checkpoint write and a
  non-finite model is never written; one training process per run directory (:mod:`volt3d.rundir`);
  Ctrl-C stops after the current step, saves ``checkpoints/last`` and raises :class:`TrainingInterrupted`;
  an unreadable sample is replaced by the next object, logged and counted, up to ``max_bad_samples``.
- The field's evaluation protocol (``volt3d evaluate``) is :mod:`volt3d.evaluation`, which calls
  :func:`predict`.

Shapes, once: B objects, M views, S input side; images (B, M, 3, S, S), voxels and logits (B, 32, 32, 32).
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import json
import logging
import math
import random
import shlex
import shutil
import signal
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.nn as nn
import yaml
from tqdm.auto import tqdm

from volt3d import metrics
from volt3d.checkpoint import (
    atomic_write_json,
    healthy_step,
    init_weights,
    load_meta,
    load_training_state,
    nonfinite,
    save_checkpoint,
)
from volt3d.config import COMPILE_MIN_STEPS, ConfigError, TrainConfig, apply_overrides, to_dict
from volt3d.data.r2n2 import ShapeNetR2N2, load_split, split_items
from volt3d.data.transforms import Preprocess, PreprocessConfig
from volt3d.distributed import DistInfo, all_reduce, setup_distributed
from volt3d.fast import bf16_supported, channels_last_views, to_channels_last
from volt3d.losses import get_loss
from volt3d.models import create_model
from volt3d.rundir import RunLock, remove_stale_temporaries
from volt3d.threads import ThreadGovernor, configure_threads, loader_worker_init

logger = logging.getLogger(__name__)


def _key_seed(*key: int) -> int:
    return int(np.random.SeedSequence([int(k) for k in key]).generate_state(1, dtype=np.uint64)[0] >> 1)


# ---- data ------------------------------------------------------------------------------------------------

MAX_REPLACEMENTS = 16  # unreadable objects in a row before a batch gives up


class _Keyed(torch.utils.data.Dataset):
    """Passes ``(index, M, epoch)`` keys (or plain indices) to a ShapeNetR2N2, so that its draws (view
    subsets, augmentations, keyed on (seed, epoch, index)) follow the epoch inside persistent workers too.

    A sample that cannot be read (a corrupt, truncated or missing render or voxel file, too few renders:
    the dataset's ValueError or OSError naming the file) is replaced by the next readable object of the
    split, the same one on every run and resume; the sample's ``skipped`` holds one line per object
    replaced ("" when none), which the training loop logs and counts against ``max_bad_samples``."""

    def __init__(self, dataset: ShapeNetR2N2):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: int | tuple[int, int, int]) -> dict:
        index, rest = (key[0], key[1:]) if isinstance(key, tuple) else (key, ())
        if rest:
            self.dataset.set_epoch(rest[1])
        skipped: list[str] = []
        for k in range(min(len(self.dataset), MAX_REPLACEMENTS)):
            i = (index + k) % len(self.dataset)
            try:
                sample = self.dataset[(i, rest[0]) if rest else i]
            except (ValueError, OSError) as e:
                named = isinstance(e, OSError) and e.filename and e.strerror
                skipped.append(f"{e.filename}: {e.strerror}" if named else " ".join(str(e).split()))
                continue
            sample["skipped"] = "\n".join(skipped)
            return sample
        raise BadDataError(f"{len(skipped)} objects in a row could not be read, the first: {skipped[0]}")


class TrainBatches(torch.utils.data.Sampler):
    """Batches of ``(index, M, epoch)`` keys for one rank.

    The order is DistributedSampler's (a permutation keyed on (seed, epoch); rank r takes positions
    r, r + W, ...; the tail that does not fill every rank's batches is dropped), so one process with
    batch W·b sees the same objects per step as W processes with batch b. M is one count per optimiser
    step, keyed on (seed, epoch, step), shared by ranks and accumulated micro-batches. ``set_epoch(e,
    skip)`` starts epoch e at batch ``skip``: how a resumed run continues in the middle of an epoch.
    """

    def __init__(self, n_items: int, batch_size: int, *, n_views: int, n_views_range: tuple[int, int] | None,
                 accum: int = 1, rank: int = 0, world: int = 1, seed: int = 0):
        self.n_items, self.batch_size, self.accum = n_items, batch_size, accum
        self.n_views, self.n_views_range = n_views, n_views_range
        self.rank, self.world, self.seed = rank, world, seed
        self.epoch, self.skip = 0, 0
        self.batches = (n_items // world) // batch_size // accum * accum
        if self.batches == 0:
            raise ValueError(f"{n_items} training objects cannot fill one step of batch_size {batch_size} × "
                             f"grad_accum {accum} × {world} processes; lower batch_size")

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        self.epoch, self.skip = int(epoch), int(skip)

    def view_count(self, step_in_epoch: int) -> int:
        if self.n_views_range is None:
            return self.n_views
        lo, hi = self.n_views_range
        g = torch.Generator().manual_seed(_key_seed(self.seed, self.epoch, step_in_epoch, 7))
        return int(torch.randint(lo, hi + 1, (), generator=g))

    def __len__(self) -> int:
        return max(0, self.batches - self.skip)

    def __iter__(self) -> Iterator[list[tuple[int, int, int]]]:
        g = torch.Generator().manual_seed(_key_seed(self.seed, self.epoch, 3))
        used = (self.n_items // self.world) * self.world
        order = torch.randperm(self.n_items, generator=g)[self.rank : used : self.world].tolist()
        for b in range(self.skip, self.batches):
            m = self.view_count(b // self.accum)
            yield [(i, m, self.epoch) for i in order[b * self.batch_size : (b + 1) * self.batch_size]]


def _loader(dataset, *, device: torch.device, num_workers: int, batch_sampler=None, batch_size: int = 1,
            indices: Sequence[int] | None = None, persistent: bool = True) -> torch.utils.data.DataLoader:
    kwargs = dict(num_workers=num_workers, pin_memory=device.type == "cuda",
                  worker_init_fn=loader_worker_init,  # idle priority: see volt3d.threads
                  generator=torch.Generator(),  # keep the loader from drawing on the global RNG
                  persistent_workers=persistent and num_workers > 0)
    if num_workers > 0:
        kwargs["prefetch_factor"] = 4
    if batch_sampler is not None:
        return torch.utils.data.DataLoader(dataset, batch_sampler=batch_sampler, **kwargs)
    sampler = list(indices) if indices is not None else None
    return torch.utils.data.DataLoader(dataset, batch_size=batch_size, sampler=sampler, **kwargs)


def _split_file(data_root: str | Path, split_file: str | Path | None) -> Path | None:
    """The split file of a root: ``split_file``, else ``ROOT/ShapeNet.json``, else the packaged split."""
    if split_file is not None:
        if not Path(split_file).is_file():
            raise FileNotFoundError(f"split file {split_file} not found")
        return Path(split_file)
    own = Path(data_root) / "ShapeNet.json"
    return own if own.is_file() else None


def _to_device(batch: dict, info: DistInfo, channels_last: bool) -> tuple[torch.Tensor, torch.Tensor]:
    images = batch["images"].to(info.device, non_blocking=True)
    if channels_last:
        images = channels_last_views(images)
    return images, batch["voxels"].to(info.device, non_blocking=True)


def channels_last_2d(model: nn.Module) -> nn.Module:
    """``model`` (in place) with every 4-D parameter and buffer (2-D conv kernels) in channels_last; 5-D ones
    (Conv3d kernels of Pix2Vox, 3D-R2N2, AttSets) are left as they are, where
    ``model.to(memory_format=torch.channels_last)`` would raise on them."""
    return to_channels_last(model, three_d=False)


# ---- optimisation -----------------------------------------------------------------------------------------

def build_optimizer(model: nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW with decoupled weight decay on weight matrices and kernels only (no decay on biases,
    norms and other vectors), β = (0.9, 0.999) as in the paper.

    The fused implementation (one kernel for every parameter, on CPU and CUDA) where all parameters
    are floating point on such a device: the same update as the per-parameter loop, in a tenth of its
    kernel launches (``benchmarks/README.md``).

    ``cfg.lr_scale`` maps parameter-name prefixes (``decoder``, ``head.proj``, ``embedding``) to LR
    multipliers, the longest matching prefix winning; each group keeps its ``lr_scale``, which the
    schedule multiplies in."""
    named = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    params = [p for _, p in named]

    def scale(name: str) -> float:
        hits = [k for k in cfg.lr_scale if name == k or name.startswith(k + ".")]
        return float(cfg.lr_scale[max(hits, key=len)]) if hits else 1.0

    keyed: dict[tuple[bool, float], list] = {}
    for decay in (True, False):  # weight matrices first, as before lr_scale existed (resume order)
        for n, p in named:
            if (p.ndim >= 2) == decay:
                keyed.setdefault((decay, scale(n)), []).append(p)
    groups = [{"params": ps, "weight_decay": cfg.weight_decay if decay else 0.0, "lr_scale": sc}
              for (decay, sc), ps in keyed.items()]
    fused = bool(params) and all(p.is_floating_point() and p.device.type in ("cpu", "cuda") for p in params)
    return torch.optim.AdamW([g for g in groups if g["params"]], lr=cfg.lr, betas=(0.9, 0.999),
                             fused=fused or None)


def should_compile(compile: bool | None, steps: int, device: torch.device) -> bool:
    """``compile`` if set; else (None) whether ``steps`` more steps pay for compiling, on a device
    inductor can compile for here (a C++ compiler for CPU, Triton for CUDA)."""
    if compile is not None:
        return compile
    if steps < COMPILE_MIN_STEPS:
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
class LoopState:
    """Where training stands; saved in the last checkpoint as JSON."""

    step: int = 0
    epoch: int = 0
    batch_in_epoch: int = 0
    elapsed: float = 0.0
    best_val: float = -1.0
    nonfinite_streak: int = 0
    bad_samples: list = dataclasses.field(default_factory=list)  # distinct unreadable samples, as messages


class NonFiniteLossError(RuntimeError):
    """Training stopped: the loss, gradient or weights stayed non-finite."""


class NonFiniteWeightsError(NonFiniteLossError):
    """The model's weights hold NaN or inf at a checkpoint: nothing was written."""


class BadDataError(ValueError):
    """More unreadable samples than ``max_bad_samples``."""


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C: training stopped after a step and saved ``checkpoints/last``; the message says where."""


def last_good_checkpoint(run: Path) -> str:
    """``RUN/checkpoints/last (step 12)``: the newest checkpoint of ``run`` that exists, matches its checksums
    and holds finite weights; or says that there is none."""
    found = [(step, d) for d in (run / "checkpoints" / n for n in ("last", "last.old", "best"))
             if (step := healthy_step(d)) is not None]
    if not found:
        return "none (no finite checkpoint has been written to this run)"
    step, d = max(found, key=lambda x: x[0])
    return f"{d} (step {step})"


class _CtrlC:
    """While training, the first SIGINT (Ctrl-C) asks the loop to stop after the current step (``hit``);
    a second one raises KeyboardInterrupt at once. Installed only in the main thread."""

    def __init__(self):
        self.hit, self.installed, self.old = False, False, None

    def __enter__(self) -> _CtrlC:
        if threading.current_thread() is threading.main_thread():
            self.old, self.installed = signal.signal(signal.SIGINT, self._handle), True
        return self

    def _handle(self, signum, frame) -> None:
        if self.hit:
            raise KeyboardInterrupt
        self.hit = True
        logger.warning("interrupted: stopping after this step to save checkpoints/last "
                       "(Ctrl-C again to stop at once, without saving)")

    def __exit__(self, *exc) -> None:
        if self.installed:
            signal.signal(signal.SIGINT, self.old if self.old is not None else signal.SIG_DFL)


def train_one_epoch(model: nn.Module, loader, optimizer: torch.optim.Optimizer, *, state: LoopState,
                    cfg: TrainConfig, info: DistInfo, loss_fn, lr_at: Callable[[LoopState], float],
                    should_stop: Callable[[LoopState], str | None],
                    on_step: Callable[[dict], None],
                    on_bad: Callable[[list[str]], None] | None = None) -> str | None:
    """One pass over ``loader`` (the rest of an epoch, when resumed); ``cfg.grad_accum`` micro-batches per
    optimiser step. A step whose loss or gradient is non-finite is skipped with a warning; after
    ``cfg.max_nonfinite`` in a row, :class:`NonFiniteLossError`. ``on_bad`` gets the messages of the samples
    a batch replaced (see ``_Keyed``). Returns why it stopped early, or None."""
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    autocast = torch.autocast(info.device.type, dtype=torch.bfloat16, enabled=cfg.bf16)
    optimizer.zero_grad(set_to_none=True)
    micro, finite, losses, objects, t = 0, True, [], 0, time.perf_counter()
    for batch in loader:
        _report_skipped(batch, on_bad)
        images, voxels = _to_device(batch, info, cfg.channels_last)
        micro += 1
        sync = micro % cfg.grad_accum == 0
        with model.no_sync() if info.world > 1 and not sync else contextlib.nullcontext():
            with autocast:
                logits = model(images)
            loss = loss_fn(logits.float(), voxels)
            ok = torch.isfinite(loss.detach()).float()
            ok = bool(all_reduce(info, ok, dist.ReduceOp.MIN) > 0)  # every rank skips together
            if ok:
                (loss / cfg.grad_accum).backward()
                losses.append(float(loss.detach()))
            finite = finite and ok
        objects += images.shape[0] * info.world
        state.batch_in_epoch += 1
        if not sync:
            continue
        lr = lr_at(state)
        for group in optimizer.param_groups:
            group["lr"] = lr * group.get("lr_scale", 1.0)
        norm = None
        if finite:
            norm = float(nn.utils.clip_grad_norm_(params, cfg.grad_clip if cfg.grad_clip else float("inf")))
            finite = math.isfinite(norm)
        if finite:
            optimizer.step()
            state.nonfinite_streak = 0
        else:
            state.nonfinite_streak += 1
            msg = (f"non-finite loss or gradient at step {state.step} (epoch {state.epoch}); step skipped "
                   f"({state.nonfinite_streak} in a row, abort after {cfg.max_nonfinite})")
            if info.main:
                warnings.warn(msg, RuntimeWarning, stacklevel=2)
            if state.nonfinite_streak >= cfg.max_nonfinite:
                raise NonFiniteLossError(
                    f"training aborted: the loss or gradient was non-finite for {state.nonfinite_streak} "
                    f"consecutive steps (last at step {state.step}, epoch {state.epoch}, lr {lr:.3g}). Check "
                    "the data for NaNs, lower lr, set grad_clip, or disable bf16; last good checkpoint: "
                    f"{last_good_checkpoint(Path(cfg.out_dir))}")
        optimizer.zero_grad(set_to_none=True)
        state.step += 1
        finite = True
        if state.step % cfg.log_every == 0 or state.step == 1:
            dt = time.perf_counter() - t
            on_step({"step": state.step, "epoch": state.epoch, "lr": lr, "grad_norm": norm,
                     "loss": float(np.mean(losses)) if losses else None,
                     "objects_per_s": objects / max(dt, 1e-9), "views": int(images.shape[1])})
            losses, objects, t = [], 0, time.perf_counter()
        else:
            on_step({})
        reason = should_stop(state)
        if reason:
            return reason
    return None


def _report_skipped(batch: dict, on_bad: Callable[[list[str]], None] | None) -> None:
    if on_bad is not None and any(batch.get("skipped", ())):
        on_bad([line for text in batch["skipped"] for line in text.splitlines() if line])


# ---- inference and validation ------------------------------------------------------------------------------

@torch.no_grad()
def predict(model: nn.Module, loader, *, info: DistInfo, bf16: bool = False, channels_last: bool = False,
            progress: str | None = None, on_bad: Callable[[list[str]], None] | None = None,
            ) -> Iterator[tuple[torch.Tensor, torch.Tensor, list[str]]]:
    """Occupancy probabilities of each batch: yields ``(probs (B, 32, 32, 32) float32, voxels, taxonomy ids)``
    on the CPU. The sigmoid lives here, at the edge; models return logits. ``on_bad``: see
    :func:`train_one_epoch`."""
    model.eval()
    autocast = torch.autocast(info.device.type, dtype=torch.bfloat16, enabled=bf16)
    for batch in tqdm(loader, desc=progress, disable=progress is None or not info.main, leave=False):
        _report_skipped(batch, on_bad)
        images, voxels = _to_device(batch, info, channels_last)
        with autocast:
            logits = model(images)
        yield torch.sigmoid(logits.float()).cpu(), voxels.cpu(), list(batch["taxonomy_id"])


def validate(model: nn.Module, loader, *, thresholds: Sequence[float], info: DistInfo, bf16: bool = False,
             channels_last: bool = False, on_bad: Callable[[list[str]], None] | None = None,
             ) -> dict[str, float]:
    """Sample-weighted mean IoU at each threshold over the (rank-sharded) loader: {"0.3": iou, ...}."""
    sums, n = torch.zeros(len(thresholds), dtype=torch.float64), torch.zeros((), dtype=torch.float64)
    for probs, voxels, _ in predict(model, loader, info=info, bf16=bf16, channels_last=channels_last,
                                    on_bad=on_bad):
        sums += torch.from_numpy(metrics.iou_batch(probs, voxels, thresholds).sum(0))
        n += len(probs)
    sums, n = all_reduce(info, sums), all_reduce(info, n)
    return {str(t): float(s / max(float(n), 1.0)) for t, s in zip(thresholds, sums, strict=True)}


# ---- training --------------------------------------------------------------------------------

def preprocess_config(cfg: TrainConfig, input_size: int) -> PreprocessConfig:
    """The data's PreprocessConfig for a model of side ``input_size`` with ``cfg.preprocess`` applied."""
    try:
        return apply_overrides(PreprocessConfig(input_size=input_size), cfg.preprocess)
    except ConfigError as e:
        raise ConfigError(f"preprocess.{e.key}", e.expected, e.found) from None


class _RunLog:
    """``metrics.jsonl`` (one JSON object per line) and TensorBoard scalars, written by rank 0 only."""

    def __init__(self, run: Path, *, tensorboard: bool):
        self.path = run / "metrics.jsonl"
        self.writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(run / "tensorboard"))

    def __call__(self, record: dict) -> None:
        try:
            with open(self.path, "a") as f:
                f.write(json.dumps({"time": time.time(), **record}) + "\n")
        except OSError as e:
            raise OSError(e.errno, f"cannot write {self.path}: {e.strerror or e}", str(self.path)) from e
        if self.writer is not None:
            for key, value in record.items():
                if isinstance(value, dict):
                    for k, v in value.items():
                        self.writer.add_scalar(f"{key}/{k}", v, record["step"])
                elif isinstance(value, float | int) and key not in ("step", "epoch"):
                    self.writer.add_scalar(key, value, record["step"])
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def _write_run_files(run: Path, cfg: TrainConfig, command: str | None, resumed: bool) -> None:
    d = to_dict(cfg)
    atomic_write_json(run / "config.json", d)
    (run / "config.yaml").write_text(yaml.safe_dump(json.loads(json.dumps(d)), sort_keys=False))
    if command:
        with open(run / "command.txt", "a") as f:
            f.write(("# resumed\n" if resumed else "") + command + "\n")


def _check_resume(last: Path, cfg: TrainConfig) -> None:
    """Refuse to resume ``last`` with a batch_size or grad_accum other than its own: the position in the
    data (``batch_in_epoch``) and the LR schedule count batches of that size."""
    try:
        saved = load_meta(last if last.is_dir() else last.with_name("last.old")).get("config") or {}
    except (OSError, ValueError):
        return  # load_training_state names what is wrong with it
    for key in ("batch_size", "grad_accum"):
        if key in saved and saved[key] != getattr(cfg, key):
            raise ValueError(f"cannot resume {last} with {key} {getattr(cfg, key)}: it was trained with "
                             f"{key} {saved[key]}, and its position in the data and its LR schedule count "
                             f"batches of that size; resume with {key}={saved[key]}, or train into a new "
                             "directory")


def train(cfg: TrainConfig, *, resume: bool = False, command: str | Sequence[str] | None = None) -> Path:
    """Train ``cfg.model`` on ``cfg.data_root``; returns the run directory ``cfg.out_dir``.

    The run directory describes itself: ``config.json``/``config.yaml`` (resolved), ``command.txt``,
    ``metrics.jsonl``, ``tensorboard/``, ``checkpoints/best`` (highest val IoU; its meta holds the val
    threshold) and ``checkpoints/last`` (with optimiser and RNG state). ``resume=True`` continues from
    ``checkpoints/last`` exactly where it stopped (same weights as an uninterrupted run, on CPU); without
    a last checkpoint it starts afresh; with another ``batch_size`` or ``grad_accum`` it refuses. Stops at
    ``epochs``, ``max_steps`` or the time budget, whichever comes first, then validates and checkpoints.
    Run under ``torchrun`` for DDP.

    Faults: the run directory is locked for the run (:class:`volt3d.rundir.RunLockedError` when another
    process trains into it) and temporaries of an interrupted write are removed; a checkpoint is never
    written from non-finite weights (:class:`NonFiniteWeightsError`, naming the last good checkpoint);
    Ctrl-C saves ``checkpoints/last`` after the current step and raises :class:`TrainingInterrupted`;
    unreadable samples are replaced and counted (:class:`BadDataError` past ``max_bad_samples``).
    """
    info = setup_distributed(cfg.device)
    if cfg.bf16 and not bf16_supported(info.device):
        if info.main:
            warnings.warn(f"bf16 is emulated on {info.device} (no native bf16 matmul): training in fp32",
                          RuntimeWarning, stacklevel=2)
        cfg = dataclasses.replace(cfg, bf16=False)
    run = Path(cfg.out_dir)
    if run.exists() and not run.is_dir():
        raise NotADirectoryError(20, f"the run directory {run} is a file: give a directory (--out, out_dir)",
                                 str(run))
    loss_fn = get_loss(cfg.loss)
    if isinstance(command, list | tuple):
        command = shlex.join(command)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed % 2**32)
    random.seed(cfg.seed)
    model = create_model(cfg.model, cfg.preset, **cfg.model_overrides)
    pre = preprocess_config(cfg, model.input_size)
    split_file = _split_file(cfg.data_root, cfg.split_file)
    common = dict(root=cfg.data_root, split_file=split_file, categories=cfg.categories, seed=cfg.seed,
                  cache_dir=cfg.cache_dir)
    train_views = cfg.n_views_range[1] if cfg.n_views_range else cfg.n_views
    train_set = ShapeNetR2N2(split="train", n_views=train_views, view_selection="random",
                             preprocess=Preprocess(pre, train=True), **common)
    val_set = None
    if split_items(load_split(split_file), "val", cfg.categories):
        val_set = ShapeNetR2N2(split="val", n_views=cfg.val_views, view_selection="first",
                               preprocess=Preprocess(pre, train=False), **common)
    elif info.main:
        warnings.warn(f"no val objects in {split_file or 'the packaged split'}: no validation, no best "
                      "checkpoint", RuntimeWarning, stacklevel=2)
    sampler = TrainBatches(len(train_set), cfg.batch_size, n_views=cfg.n_views,
                           n_views_range=cfg.n_views_range, accum=cfg.grad_accum, rank=info.rank,
                           world=info.world, seed=cfg.seed)
    last = run / "checkpoints" / "last"
    with contextlib.ExitStack() as stack:
        if info.main:  # from here on, this process alone writes the run directory
            stack.enter_context(RunLock(run))
            remove_stale_temporaries(run, run / "checkpoints")
        ctrl_c = stack.enter_context(_CtrlC())
        resumed = resume and (last.is_dir() or last.with_name("last.old").is_dir())
        if resumed:
            _check_resume(last, cfg)
        elif resume and info.main:
            logger.info(f"no checkpoint in {last}: starting afresh")
        return _train(cfg, info=info, run=run, model=model, pre=pre, loss_fn=loss_fn, train_set=train_set,
                      val_set=val_set, sampler=sampler, resumed=resumed, command=command, ctrl_c=ctrl_c)


def _train(cfg: TrainConfig, *, info: DistInfo, run: Path, model: nn.Module, pre: PreprocessConfig, loss_fn,
           train_set: ShapeNetR2N2, val_set: ShapeNetR2N2 | None, sampler: TrainBatches, resumed: bool,
           command: str | None, ctrl_c: _CtrlC) -> Path:
    """The body of :func:`train`, with the run directory locked and the data checked."""
    governor = None
    if info.device.type == "cpu" and (cfg.threads is not None or info.world == 1):
        # Under torchrun the launcher's OMP_NUM_THREADS (one per process by default) stands.
        configure_threads(cfg.threads)
        governor = ThreadGovernor() if cfg.threads is None else None
    model.to(info.device)
    if cfg.channels_last:
        channels_last_2d(model)
    optimizer = build_optimizer(model, cfg)
    state = LoopState()
    last, best = run / "checkpoints" / "last", run / "checkpoints" / "best"
    if resumed:
        state = LoopState(**load_training_state(last, model, optimizer, map_location=info.device))
    elif cfg.init_from:
        init_weights(model, cfg.init_from)
    if info.main:
        run.mkdir(parents=True, exist_ok=True)
        _write_run_files(run, cfg, command, resumed)
    net: nn.Module = model
    if info.world > 1:
        ids = [info.device] if info.device.type == "cuda" else None
        net = nn.parallel.DistributedDataParallel(model, device_ids=ids)

    loader = _loader(_Keyed(train_set), batch_sampler=sampler, device=info.device,
                     num_workers=cfg.num_workers)
    val_loader = None
    if val_set is not None:
        val_idx = list(range(len(val_set)))[: cfg.val_max_objects][info.rank :: info.world]
        val_loader = _loader(_Keyed(val_set), indices=val_idx, batch_size=cfg.batch_size, device=info.device,
                             num_workers=cfg.num_workers)
    steps_per_epoch = sampler.batches // cfg.grad_accum
    horizon = cfg.schedule_steps or cfg.max_steps or cfg.epochs * steps_per_epoch
    if should_compile(cfg.compile, horizon - state.step, info.device):
        net = torch.compile(net)
    budget = cfg.time_budget_minutes * 60 if cfg.time_budget_minutes else None
    start, elapsed0 = time.perf_counter(), state.elapsed
    log = _RunLog(run, tensorboard=cfg.tensorboard) if info.main else None
    total = cfg.max_steps or (None if budget else cfg.epochs * steps_per_epoch)
    bar = tqdm(total=total, initial=state.step, unit="step",
               disable=not (info.main and cfg.progress), dynamic_ncols=True)

    def clock(s: LoopState) -> None:
        s.elapsed = elapsed0 + time.perf_counter() - start

    def lr_at(s: LoopState) -> float:
        clock(s)
        frac = s.elapsed / budget if budget else 0.0
        return cfg.lr * lr_factor(s.step, horizon=horizon, warmup=cfg.warmup_steps, schedule=cfg.schedule,
                                  min_ratio=cfg.min_lr_ratio, time_fraction=frac)

    def interrupted() -> bool:
        if info.world == 1:
            return ctrl_c.hit
        return bool(all_reduce(info, torch.tensor(float(ctrl_c.hit)), dist.ReduceOp.MAX) > 0)

    def should_stop(s: LoopState) -> str | None:
        clock(s)
        if interrupted():
            return "interrupted"
        if cfg.max_steps is not None and s.step >= cfg.max_steps:
            return "max_steps"
        out_of_time = torch.tensor(float(budget is not None and s.elapsed >= budget))
        if budget is not None and all_reduce(info, out_of_time, dist.ReduceOp.MAX) > 0:
            return "time_budget"
        if cfg.val_every_steps and s.step % cfg.val_every_steps == 0 and s.step != validated[0]:
            validate_and_checkpoint(s)
            net.train()
        elif cfg.ckpt_every_steps and s.step % cfg.ckpt_every_steps == 0:
            checkpoint(s, None)
        return None

    def on_step(record: dict) -> None:
        bar.update(1)
        if governor is not None:
            governor.update()
        if record and log is not None:
            if state.bad_samples:
                record["bad_samples"] = len(state.bad_samples)
            log({"split": "train", **record})
            bar.set_postfix(loss=f"{record['loss']:.4f}" if record["loss"] is not None else "nan",
                            obj_s=f"{record['objects_per_s']:.1f}", M=record["views"])

    def on_bad(messages: list[str]) -> None:
        for message in messages:
            if message in state.bad_samples:
                continue
            state.bad_samples.append(message)
            n = len(state.bad_samples)
            if n > cfg.max_bad_samples:
                raise BadDataError(
                    f"training aborted: {n} unreadable samples, more than max_bad_samples="
                    f"{cfg.max_bad_samples} (the first: {state.bad_samples[0]}); check the data with "
                    f"`volt3d data check {cfg.data_root}`. Last good checkpoint: {last_good_checkpoint(run)}")
            if info.main:
                logger.warning(f"skipped an unreadable sample ({n} so far, at most max_bad_samples="
                               f"{cfg.max_bad_samples}), replaced by the next object: {message}")

    def checkpoint(s: LoopState, val: dict[str, float] | None) -> None:
        clock(s)
        bad = nonfinite(model.state_dict())  # every rank, so that all stop together
        if bad:
            raise NonFiniteWeightsError(
                f"training aborted at step {s.step}: the model's weights hold NaN or inf ({len(bad)} "
                f"tensors, e.g. {bad[0]!r}), so no checkpoint was written over a finite one. Last good "
                f"checkpoint: {last_good_checkpoint(run)}. Lower lr, set grad_clip, or disable bf16")
        if info.main:
            meta = dict(step=s.step, epoch=s.epoch, preprocess=to_dict(pre), config=to_dict(cfg), metrics={})
            if val:
                t = max(val, key=val.get)
                meta.update(threshold=float(t), threshold_source="val", metrics={"val_iou": val})
                if val[t] > s.best_val:
                    s.best_val = val[t]
                    save_checkpoint(best, model, meta)
            save_checkpoint(last, model, meta, optimizer=optimizer, train_state=dataclasses.asdict(s))
        if info.world > 1:
            dist.barrier()

    validated = [state.step]  # the step last validated: none again at a resumed run's first step

    def validate_and_checkpoint(s: LoopState) -> None:
        validated[0] = s.step
        val = validate(model, val_loader, thresholds=cfg.thresholds, info=info, bf16=cfg.bf16,
                       channels_last=cfg.channels_last, on_bad=on_bad) if val_loader is not None else None
        if log is not None and val:
            log({"split": "val", "step": s.step, "epoch": s.epoch, "val_iou": val,
                 "val_iou_best_threshold": max(val.values())})
            logger.info(f"epoch {s.epoch} step {s.step}: val IoU "
                        + " ".join(f"{t}:{v:.4f}" for t, v in val.items()))
        checkpoint(s, val)

    def done(s: LoopState) -> str | None:
        if s.epoch >= cfg.epochs:
            return "epochs"
        return should_stop(s) if (cfg.max_steps is not None or budget is not None) else None

    stop = done(state)
    try:
        while stop is None:
            sampler.set_epoch(state.epoch, skip=state.batch_in_epoch)
            stop = train_one_epoch(net, loader, optimizer, state=state, cfg=cfg, info=info, loss_fn=loss_fn,
                                   lr_at=lr_at, should_stop=should_stop, on_step=on_step, on_bad=on_bad)
            if stop is None:
                state.epoch, state.batch_in_epoch = state.epoch + 1, 0
                stop = done(state)
            if stop == "interrupted":
                checkpoint(state, None)
                raise TrainingInterrupted(f"interrupted at step {state.step}: saved {last}; continue with "
                                          "--resume (resume=True)")
            if stop is None and state.epoch % cfg.val_every:
                continue
            validate_and_checkpoint(state)
    finally:
        bar.close()
        if log is not None:
            if stop:
                record = {"split": "train", "step": state.step, "epoch": state.epoch, "stopped": stop,
                          "elapsed_s": state.elapsed}
                if state.bad_samples:
                    record.update(bad_samples=len(state.bad_samples), bad_sample_messages=state.bad_samples)
                log(record)
            log.close()
    return run
