"""Training: :func:`train` (``volt3d train``) runs a :class:`Trainer`, the only training loop in volt3d.

``Trainer.fit`` reads top to bottom: the set-up (``__init__``: model, data, optimiser, state, resume), then
a loop whose body is one :meth:`Trainer.training_step`, with :meth:`Trainer.validate` and
:meth:`Trainer.save` on their schedule and :meth:`Trainer.stop_reason` deciding when it ends. State lives in
one :class:`LoopState`, saved with ``checkpoints/last``; what a step computes is
:class:`volt3d.step.TrainingStep`, the same code the benchmarks time.

- Data (:mod:`volt3d.loaders`): from the pre-decoded store (:mod:`volt3d.data.store`, ``store=auto``, the
  default) batches are uint8 views gathered by the DataLoader workers and augmented on the device in one
  pass; ``store=off`` decodes PNGs per sample (:class:`volt3d.data.batching.KeyedSamples`).
- Schedule: validation (and the checkpoints with it) every ``val_every`` epochs and every
  ``val_every_steps`` steps, but a scheduled one is deferred while validations and saves would take more
  than ``eval_overhead`` of the run's time (which steps validate then depends on the machine's speed, the
  weights never do; ``eval_overhead=none`` validates by the schedule alone); always after the last step.
  ``ckpt_every_steps`` writes ``checkpoints/last`` on its own schedule.
- Faults (:mod:`volt3d.faults`, ``docs/reliability.md``): one process per run directory, non-finite steps
  skipped then fatal, non-finite weights never written, unreadable samples replaced and counted, Ctrl-C
  saves and stops. DDP under ``torchrun`` (:mod:`volt3d.distributed`).
- Where the time goes: each train record of ``metrics.jsonl`` carries ``data_wait_fraction`` (the share of
  its wall time spent waiting for the loader), and the last record ``profile`` (seconds in the steps,
  waiting for data, validating, saving, logging).
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import logging
import random
import shlex
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.nn as nn
from tqdm.auto import tqdm

from volt3d.checkpoint import init_weights, nonfinite, save_checkpoint
from volt3d.config import to_dict
from volt3d.distributed import DistInfo, all_reduce, setup_distributed
from volt3d.fast import bf16_supported, to_channels_last
from volt3d.faults import (
    BadDataError,
    CtrlC,
    NonFiniteLossError,
    NonFiniteWeightsError,
    TrainingInterrupted,
    last_good_checkpoint,
)
from volt3d.loaders import split_data, training_data
from volt3d.losses import get_loss
from volt3d.models import create_model
from volt3d.prediction import validate
from volt3d.recipe import TrainConfig, preprocess_config
from volt3d.rundir import (
    RunLock,
    RunLog,
    check_weights_fit,
    clear_run,
    remove_stale_temporaries,
    resume_source,
    resume_state,
    write_run_files,
)
from volt3d.step import StepResult, TrainingStep, build_optimizer, lr_factor, should_compile
from volt3d.threads import ThreadGovernor, configure_threads

logger = logging.getLogger(__name__)


@dataclasses.dataclass
class LoopState:
    """Where training stands; saved in the last checkpoint as JSON. ``overhead_s``: seconds spent in
    validations and checkpoints so far (of ``elapsed``)."""

    step: int = 0
    epoch: int = 0
    batch_in_epoch: int = 0
    elapsed: float = 0.0
    best_val: float = -1.0
    nonfinite_streak: int = 0
    bad_samples: list = dataclasses.field(default_factory=list)  # distinct unreadable samples, as messages
    overhead_s: float = 0.0


class Trainer:
    """One training run of ``cfg`` into ``cfg.out_dir`` (see :func:`train`); ``fit()`` runs it."""

    def __init__(self, cfg: TrainConfig, *, info: DistInfo, model: nn.Module, loss_fn, splits,
                 resume_from: Path | None, command: str | None, ctrl_c: CtrlC):
        self.cfg, self.info, self.ctrl_c, self.run = cfg, info, ctrl_c, Path(cfg.out_dir)
        self.last, self.best = self.run / "checkpoints" / "last", self.run / "checkpoints" / "best"
        self.governor = None
        if info.device.type == "cpu" and (cfg.threads is not None or info.world == 1):
            configure_threads(cfg.threads)  # under torchrun the launcher's OMP_NUM_THREADS stands
            self.governor = ThreadGovernor() if cfg.threads is None else None
        self.model = model.to(info.device)
        self.pre = preprocess_config(cfg, model.input_size)
        self.data = training_data(cfg, info, self.pre, splits, self.run)
        if cfg.channels_last:
            to_channels_last(self.model, three_d=False)
        self.step = TrainingStep(self.model, cfg, info, optimizer=build_optimizer(self.model, cfg),
                                 loss_fn=loss_fn, input_size=self.model.input_size)
        self.state = LoopState()
        if resume_from is not None:
            self.state = LoopState(**resume_state(resume_from, self.model, self.step.optimizer, info.device))
        elif cfg.init_from:
            init_weights(self.model, cfg.init_from, partial=cfg.init_partial)
        if info.main:
            self.run.mkdir(parents=True, exist_ok=True)
            write_run_files(self.run, to_dict(cfg), command, resume_from is not None)
        if info.world > 1:
            ids = [info.device] if info.device.type == "cuda" else None
            self.step.net = nn.parallel.DistributedDataParallel(self.model, device_ids=ids)
        steps_per_epoch = self.data.sampler.batches // cfg.grad_accum
        self.horizon = cfg.schedule_steps or cfg.max_steps or cfg.epochs * steps_per_epoch
        if should_compile(cfg.compile, self.horizon - self.state.step, info.device,
                          fixed_views=cfg.n_views_range is None):
            self.step.net = torch.compile(self.step.net)
        self.budget = cfg.time_budget_minutes * 60 if cfg.time_budget_minutes else None
        # No validation again at a resumed run's first step; resumed from best, last is rewritten at the end.
        self.validated = self.state.step if resume_from in (None, self.last) else -1
        self.last_overhead: float | None = None
        self.times = dict.fromkeys(("step", "data_wait", "validate", "save", "log"), 0.0)
        self._start, self._elapsed0 = time.perf_counter(), self.state.elapsed
        self.log = RunLog(self.run, tensorboard=cfg.tensorboard) if info.main else None
        total = cfg.max_steps or (None if self.budget else cfg.epochs * steps_per_epoch)
        self.bar = tqdm(total=total, initial=self.state.step, unit="step", dynamic_ncols=True,
                        disable=not (info.main and cfg.progress))
        self._window = {"objects": 0, "losses": [], "wait": 0.0, "t": time.perf_counter()}

    def fit(self) -> Path:
        """Train until a stop rule holds, validating and saving on schedule and after the last step."""
        stop = self.stop_reason()
        try:
            while stop is None:
                self.data.sampler.set_epoch(self.state.epoch, skip=self.state.batch_in_epoch)
                for micro in self._steps(iter(self.data.loader)):
                    self.training_step(micro)
                    stop = self.stop_reason()
                    if stop is not None:
                        break
                    self._on_step_schedule()
                else:
                    self.state.epoch, self.state.batch_in_epoch = self.state.epoch + 1, 0
                    stop = self.stop_reason()
                    if stop is None and self.state.epoch % self.cfg.val_every == 0 and self._affordable():
                        self.validate_and_save()
            if stop == "interrupted":
                self.save(None)
                raise TrainingInterrupted(f"interrupted at step {self.state.step}: saved {self.last}; "
                                          "continue with --resume (resume=True)")
            if self.validated != self.state.step or not self.last.is_dir():
                self.validate_and_save()
        finally:
            self._close(stop)
        return self.run

    def _steps(self, batches):
        """The loader's batches grouped into optimiser steps (``grad_accum`` each), timing the waits."""
        while True:
            t = time.perf_counter()
            micro = list(itertools.islice(batches, self.cfg.grad_accum))
            wait = time.perf_counter() - t
            self.times["data_wait"] += wait
            self._window["wait"] += wait
            if len(micro) < self.cfg.grad_accum:
                return
            self.state.batch_in_epoch += len(micro)
            for batch in micro:
                self._count_bad(batch.get("skipped", ()))
            yield micro

    def training_step(self, micro_batches: list[dict]) -> StepResult:
        """One optimiser step (:class:`volt3d.step.TrainingStep`), then its bookkeeping: the non-finite
        streak, the step count, the log."""
        t = time.perf_counter()
        result = self.step(micro_batches, self.lr())
        self.times["step"] += time.perf_counter() - t
        s = self.state
        if result.finite:
            s.nonfinite_streak = 0
        else:
            s.nonfinite_streak += 1
            if self.info.main:
                warnings.warn(f"non-finite loss or gradient at step {s.step} (epoch {s.epoch}); step skipped "
                              f"({s.nonfinite_streak} in a row, abort after {self.cfg.max_nonfinite})",
                              RuntimeWarning, stacklevel=2)
            if s.nonfinite_streak >= self.cfg.max_nonfinite:
                raise NonFiniteLossError(
                    f"training aborted: the loss or gradient was non-finite for {s.nonfinite_streak} "
                    f"consecutive steps (last at step {s.step}, epoch {s.epoch}, lr {self.lr():.3g}). Check "
                    "the data for NaNs, lower lr, set grad_clip, or disable bf16; last good checkpoint: "
                    f"{last_good_checkpoint(self.run)}")
        s.step += 1
        self._record(result)
        return result

    def lr(self) -> float:
        """This step's LR: the schedule at the step, or at the elapsed share of a time budget if further."""
        frac = self._clock() / self.budget if self.budget else 0.0
        return self.cfg.lr * lr_factor(self.state.step, horizon=self.horizon, warmup=self.cfg.warmup_steps,
                                       schedule=self.cfg.schedule, min_ratio=self.cfg.min_lr_ratio,
                                       time_fraction=frac)

    def stop_reason(self) -> str | None:
        """Why training stops now ("interrupted", "epochs", "max_steps", "time_budget"), or None."""
        cfg, s = self.cfg, self.state
        hit = self.ctrl_c.hit if self.info.world == 1 else bool(
            all_reduce(self.info, torch.tensor(float(self.ctrl_c.hit)), dist.ReduceOp.MAX) > 0)
        if hit:
            return "interrupted"
        if s.epoch >= cfg.epochs:
            return "epochs"
        if cfg.max_steps is not None and s.step >= cfg.max_steps:
            return "max_steps"
        out_of_time = torch.tensor(float(self.budget is not None and self._clock() >= self.budget))
        if self.budget is not None and all_reduce(self.info, out_of_time, dist.ReduceOp.MAX) > 0:
            return "time_budget"
        return None

    def _on_step_schedule(self) -> None:
        cfg, s = self.cfg, self.state
        if cfg.val_every_steps and s.step % cfg.val_every_steps == 0 and s.step != self.validated:
            if self._affordable():
                self.validate_and_save()
        elif cfg.ckpt_every_steps and s.step % cfg.ckpt_every_steps == 0:
            self.save(None)

    def _affordable(self) -> bool:
        """Whether a scheduled validation keeps validations and saves within ``eval_overhead`` of the run's
        time, with room left for the one after the last step (the first one always runs: it measures the
        cost)."""
        share, cost = self.cfg.eval_overhead, self.last_overhead
        if share is None or cost is None:
            return True
        return self.state.overhead_s + 2 * cost <= share * (self._clock() + 2 * cost)

    def validate_and_save(self) -> None:
        t = time.perf_counter()
        self.save(self.validate())
        self.last_overhead = time.perf_counter() - t
        self.state.overhead_s += self.last_overhead

    def validate(self) -> dict[str, float] | None:
        """Val IoU at each threshold (``{"0.3": iou, ...}``), logged; None without val objects."""
        s, t = self.state, time.perf_counter()
        self.validated = s.step
        if self.data.val_loader is None:
            return None
        val = validate(self.model, self.data.val_loader, thresholds=self.cfg.thresholds, info=self.info,
                       bf16=self.cfg.bf16, inputs=self.step.inputs, on_bad=self._count_bad)
        self.step.net.train()
        self.times["validate"] += time.perf_counter() - t
        if self.log is not None:
            self.log({"split": "val", "step": s.step, "epoch": s.epoch, "val_iou": val,
                      "val_iou_best_threshold": max(val.values())})
            logger.info(f"epoch {s.epoch} step {s.step}: val IoU "
                        + " ".join(f"{k}:{v:.4f}" for k, v in val.items()))
        return val

    def save(self, val: dict[str, float] | None) -> None:
        """``checkpoints/last`` and, when ``val`` is the best so far, ``checkpoints/best`` with its val
        threshold, both with optimiser and loop state (either can be resumed); never from non-finite
        weights."""
        s, t = self.state, time.perf_counter()
        self._clock()
        bad = nonfinite(self.model.state_dict())  # every rank, so that all stop together
        if bad:
            raise NonFiniteWeightsError(
                f"training aborted at step {s.step}: the model's weights hold NaN or inf ({len(bad)} "
                f"tensors, e.g. {bad[0]!r}), so no checkpoint was written over a finite one. Last good "
                f"checkpoint: {last_good_checkpoint(self.run)}. Lower lr, set grad_clip, or disable bf16")
        if self.info.main:
            meta = dict(step=s.step, epoch=s.epoch, preprocess=to_dict(self.pre), config=to_dict(self.cfg),
                        metrics={})
            if val:
                threshold = max(val, key=val.get)
                meta.update(threshold=float(threshold), threshold_source="val", metrics={"val_iou": val})
                if val[threshold] > s.best_val:
                    s.best_val = val[threshold]
                    save_checkpoint(self.best, self.model, meta, optimizer=self.step.optimizer,
                                    train_state=dataclasses.asdict(s))
            save_checkpoint(self.last, self.model, meta, optimizer=self.step.optimizer,
                            train_state=dataclasses.asdict(s))
        if self.info.world > 1:
            dist.barrier()
        self.times["save"] += time.perf_counter() - t

    def _clock(self) -> float:
        self.state.elapsed = self._elapsed0 + time.perf_counter() - self._start
        return self.state.elapsed

    def _count_bad(self, skipped: Sequence[str]) -> None:
        for message in (line for text in skipped for line in text.splitlines() if line):
            if message in self.state.bad_samples:
                continue
            self.state.bad_samples.append(message)
            n, limit = len(self.state.bad_samples), self.cfg.max_bad_samples
            if n > limit:
                raise BadDataError(
                    f"training aborted: {n} unreadable samples, more than max_bad_samples={limit} (the "
                    f"first: {self.state.bad_samples[0]}); check the data with "
                    f"`volt3d data check {self.cfg.data_root}`. "
                    f"Last good checkpoint: {last_good_checkpoint(self.run)}")
            if self.info.main:
                logger.warning(f"skipped an unreadable sample ({n} so far, at most max_bad_samples={limit}), "
                               f"replaced by the next object: {message}")

    def _record(self, result: StepResult) -> None:
        t, w, s = time.perf_counter(), self._window, self.state
        self.bar.update(1)
        if self.governor is not None:
            self.governor.update()
        w["objects"] += result.objects
        if result.loss is not None:
            w["losses"].append(result.loss)
        if (s.step % self.cfg.log_every == 0 or s.step == 1) and self.log is not None:
            dt = max(t - w["t"], 1e-9)
            record = {"split": "train", "step": s.step, "epoch": s.epoch, "lr": self.lr(),
                      "grad_norm": result.grad_norm,
                      "loss": float(np.mean(w["losses"])) if w["losses"] else None,
                      "objects_per_s": w["objects"] / dt, "views": result.views,
                      "data_wait_fraction": w["wait"] / dt}
            if s.bad_samples:
                record["bad_samples"] = len(s.bad_samples)
            self.log(record)
            self.bar.set_postfix(loss=f"{record['loss']:.4f}" if record["loss"] is not None else "nan",
                                 obj_s=f"{record['objects_per_s']:.1f}", M=record["views"])
            self._window = {"objects": 0, "losses": [], "wait": 0.0, "t": time.perf_counter()}
        self.times["log"] += time.perf_counter() - t

    def _close(self, stop: str | None) -> None:
        self.bar.close()
        if self.log is None:
            return
        if stop:
            record = {"split": "train", "step": self.state.step, "epoch": self.state.epoch, "stopped": stop,
                      "elapsed_s": self.state.elapsed,
                      "profile": {k: round(v, 3) for k, v in self.times.items()}}
            if self.state.bad_samples:
                bad = self.state.bad_samples
                record.update(bad_samples=len(bad), bad_sample_messages=bad)
            self.log(record)
        self.log.close()


def train(cfg: TrainConfig, *, resume: bool = False, resume_from: str = "last", overwrite: bool = False,
          command: str | Sequence[str] | None = None) -> Path:
    """Train ``cfg.model`` on ``cfg.data_root``; returns the run directory ``cfg.out_dir``.

    The run directory describes itself: ``config.json``/``config.yaml`` (resolved), ``command.txt``,
    ``metrics.jsonl``, ``tensorboard/``, ``checkpoints/best`` (highest val IoU; its meta holds the val
    threshold) and ``checkpoints/last``, both with optimiser and RNG state. A directory holding a run is
    refused unless ``resume=True`` continues it from ``checkpoints/RESUME_FROM`` ("last" or "best") exactly
    (same weights as an uninterrupted run, on CPU; no checkpoint: it starts afresh) or ``overwrite=True``
    deletes it first; a resume that cannot continue (another model, batch_size, a max_steps passed) is
    refused before anything is written (:func:`volt3d.rundir.resume_source`). Stops at ``epochs``,
    ``max_steps`` or the time budget, whichever comes first, then validates and checkpoints. Run under
    ``torchrun`` for DDP. Faults: see :mod:`volt3d.faults` (the run directory is locked, and temporaries of
    an interrupted write are removed, first).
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
    if isinstance(command, list | tuple):
        command = shlex.join(command)
    source = resume_source(run, cfg, resume=resume, resume_from=resume_from, overwrite=overwrite,
                           log=info.main)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed % 2**32)
    random.seed(cfg.seed)
    loss_fn = get_loss(cfg.loss)
    model = create_model(cfg.model, cfg.preset, **cfg.model_overrides)
    if source is not None:
        check_weights_fit(source, model)
    splits = split_data(cfg, info, preprocess_config(cfg, model.input_size))
    with contextlib.ExitStack() as stack:
        if info.main:  # from here on, this process alone writes the run directory
            stack.enter_context(RunLock(run))
            remove_stale_temporaries(run, run / "checkpoints")
            if overwrite:
                clear_run(run)
        ctrl_c = stack.enter_context(CtrlC())
        return Trainer(cfg, info=info, model=model, loss_fn=loss_fn, splits=splits, resume_from=source,
                       command=command, ctrl_c=ctrl_c).fit()
