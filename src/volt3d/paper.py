"""The paper's evidence regenerated on the procedural benchmark (``volt3d paper``, ``make paper``).

A plan of runs, executed in order and resumable: generate ``procedural-13`` (13 categories × N objects,
70/10/20, seed 0; the sha256 of its bytes is recorded); train VolT, VolT+, EVolT, Pix2Vox-A,
Pix2Vox++/A, 3D-R2N2 and AttSets (small presets) under one budget; evaluate each at 1, 2, 3, 4, 5, 8,
12, 16, 20, 24 views with the val-chosen threshold (IoU, F-Score@1 %); the depth ablation (VolT and
EVolT with L ∈ {2, 4, 6, 8} encoder blocks); one EVolT repeat with another seed (run-to-run noise);
every model on the real R2N2 sample; the divergence analysis VolT vs EVolT (Fig. 4, Fig. 5, the
supplement's KDE); the qualitative figure. Then Tables 1-3, the figures, the verdict on each claim
C1-C5 computed from the measured numbers (:func:`verdicts`), and ``docs/paper-results.md``.

The budget is the same for every run: the same number of optimiser steps with the same recipe
(:data:`TRAIN`: batch 16, 1..8 training views drawn per step, AdamW lr 1e-3, warm-up then cosine,
bf16). The number of steps follows from ``budget_minutes`` through the cost table
:data:`TRAIN_CPU_S`, so one budget gives the same runs on any machine. A time cap per run (1.5× its
planned time) stops a run on a machine much slower than planned; the results then say so.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import platform
import subprocess
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from volt3d.checkpoint import atomic_write_json
from volt3d.engine import EVAL_VIEWS

PAPER_MODELS = ("volt", "volt_plus", "evolt", "pix2vox_a", "pix2vox_pp_a", "r2n2", "attsets")
DEPTHS = (2, 4, 6, 8)
SMALL_ENC_LAYERS = 4  # L of the small VolT/EVolT preset (volt3d.models.volt.small): that run is reused

# The recipe offered to every model alike; nothing is tuned for one of them. channels_last stays off: the
# engine's conversion also reaches 5-D Conv3d weights and fails for Pix2Vox, 3D-R2N2 and AttSets.
TRAIN = {"batch_size": 16, "lr": 1e-3, "weight_decay": 0.05, "warmup_steps": 50, "schedule": "cosine",
         "min_lr_ratio": 0.01, "grad_clip": 1.0, "n_views_range": [1, 8], "val_views": 8, "bf16": True,
         "channels_last": False, "num_workers": 2, "tensorboard": False, "log_every": 10, "epochs": 10**6,
         "ckpt_every_steps": 100}

# Cost table (docs/paper-results.md, "Sizing"), measured by `volt3d paper --measure-costs` on the 2-core
# Xeon this was written on: single-thread CPU seconds of one training step of TRAIN (4.5 views on average,
# decoding included) and of one fp32 inference view. Wall seconds on two idle cores ≈ CPU seconds ×
# WALL_PER_CPU_S (assumed: 2 threads at 70 % efficiency).
TRAIN_CPU_S = {"volt": 0.43, "evolt": 0.42, "volt_plus": 0.49, "pix2vox_a": 1.14, "pix2vox_pp_a": 1.51,
               "r2n2": 0.48, "attsets": 0.49}
INFER_CPU_S = {"volt": 0.0024, "evolt": 0.0023, "volt_plus": 0.0035, "pix2vox_a": 0.0062,
               "pix2vox_pp_a": 0.0077, "r2n2": 0.0019, "attsets": 0.0017}
FSCORE_CPU_S, LOAD_CPU_S, GENERATE_CPU_S, WALL_PER_CPU_S = 0.034, 0.001, 0.25, 0.7
REPORT_WALL_S = 240.0  # real sample, analysis, qualitative figure, tables

# The paper's numbers: Table "para" (M parameters), Table "24" (per category: IoU then F-Score@1 % of
# Pix2Vox-A, Pix2Vox++/A, VolT, VolT+, EVolT), Table "multi" (overall per number of views).
PAPER_PARAMS_M = {"pix2vox_a": 114.24, "pix2vox_pp_a": 96.31, "volt": 28.63, "volt_plus": 96.76,
                  "evolt": 29.03}
PAPER_T2_MODELS = ("pix2vox_a", "pix2vox_pp_a", "volt", "volt_plus", "evolt")
PAPER_T2 = """02691156 .731 .729 .719 .725 .741 .635 .614 .604 .618 .636
02828884 .679 .686 .678 .682 .707 .525 .522 .513 .525 .548
02933112 .822 .829 .825 .825 .832 .448 .456 .452 .455 .464
02958343 .880 .883 .884 .885 .894 .598 .598 .604 .609 .624
03001627 .620 .647 .645 .641 .681 .318 .341 .339 .340 .373
03211117 .599 .613 .635 .613 .674 .320 .335 .366 .339 .403
03636649 .475 .493 .478 .481 .520 .335 .351 .320 .338 .366
03691459 .751 .762 .762 .753 .772 .309 .326 .327 .317 .339
04090263 .676 .686 .663 .693 .711 .615 .624 .597 .634 .653
04256520 .764 .782 .781 .776 .800 .427 .454 .449 .448 .478
04379243 .644 .666 .649 .658 .675 .398 .419 .407 .418 .431
04401088 .837 .849 .857 .850 .867 .659 .666 .678 .675 .687
04530566 .655 .668 .670 .670 .693 .441 .460 .456 .470 .494
overall .706 .720 .714 .716 .738 .462 .473 .468 .475 .497"""
PAPER_T3_VIEWS = (24, 23, 22, 21, 20, 18, 16, 14, 12, 8, 6, 4)
PAPER_T3 = """fscore r2n2 - - - - .383 - .382 - .382 .383 - .378
fscore attsets - - - - .448 - .447 - .445 .444 - .430
fscore pix2vox_a .462 .462 .462 .462 .462 .461 .461 .461 .460 .458 .456 .452
fscore pix2vox_pp_a .473 - - - .462 - .461 - .460 .459 - .457
fscore volt .468 .467 .467 .465 .464 .461 .459 .456 .450 .430 .410 .356
fscore volt_plus .475 .475 .474 .474 .474 .473 .472 .471 .469 .464 .460 .451
fscore evolt .497 .496 .495 .494 .492 .489 .486 .481 .475 .448 .423 .358
iou r2n2 - - - - .636 - .636 - .636 .635 - .625
iou attsets .694 - - - .693 - .692 - .688 .685 - .675
iou pix2vox_a .706 .706 .706 .706 .706 .705 .705 .705 .704 .702 .700 .697
iou pix2vox_pp_a .720 - - - .719 - .718 - .717 .715 - .708
iou volt .714 .713 .712 .711 .711 .708 .706 .703 .699 .681 .662 .605
iou volt_plus .716 .716 .716 .715 .715 .714 .714 .713 .711 .707 .704 .695
iou evolt .738 .738 .737 .735 .735 .732 .729 .726 .720 .698 .675 .609"""


def paper_table2() -> dict[str, dict[str, tuple[float, float]]]:
    """``{taxonomy_id | "overall": {model: (IoU, F-Score)}}`` of the paper's Table 2 (24 views)."""
    out = {}
    for line in PAPER_T2.splitlines():
        key, *vals = line.split()
        k = len(PAPER_T2_MODELS)
        out[key] = {m: (float(vals[i]), float(vals[i + k])) for i, m in enumerate(PAPER_T2_MODELS)}
    return out


def paper_table3() -> dict[str, dict[str, dict[int, float]]]:
    """``{"iou" | "fscore": {model: {views: value}}}`` of the paper's Table 3 ("-" entries left out)."""
    out: dict[str, dict[str, dict[int, float]]] = {"iou": {}, "fscore": {}}
    for line in PAPER_T3.splitlines():
        metric, model, *vals = line.split()
        out[metric][model] = {v: float(x) for v, x in zip(PAPER_T3_VIEWS, vals, strict=True) if x != "-"}
    return out


def label(model: str) -> str:
    from volt3d.report import display_name

    return display_name({"name": model})


# ---- the plan --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class RunSpec:
    """One training run of the plan and the view counts it is evaluated at."""

    name: str
    model: str
    overrides: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    views: tuple[int, ...] = EVAL_VIEWS
    role: str = "main"  # main | depth | repeat


@dataclass(frozen=True)
class PaperPlan:
    """Everything the reproduction reads; :func:`paper_plan` sizes it for a budget, :func:`quick_plan`
    is the tiny plan of the tests. ``time_cap``: a run stops after this multiple of its planned time (the
    engine's time budget; at the planned pace it only touches the LR schedule where the cosine is flat,
    before step ~140, by less than 2 %)."""

    out: str = "runs/paper"
    results: str = "results/paper"
    doc: str | None = "docs/paper-results.md"
    real_root: str | None = None
    per_category: int = 80
    categories: tuple[str, ...] | None = None
    data_seed: int = 0
    models: tuple[str, ...] = PAPER_MODELS
    views: tuple[int, ...] = EVAL_VIEWS
    depth_models: tuple[str, ...] = ("volt", "evolt")
    depths: tuple[int, ...] = DEPTHS
    repeat: tuple[str, int] | None = ("evolt", 1)
    steps: int = 1000  # = paper_plan(120).steps (tested); the budget sets it in paper_plan
    train: dict[str, Any] = field(default_factory=lambda: dict(TRAIN))
    budget_minutes: float = 120.0
    time_cap: float | None = 1.5
    analysis_objects: int = 100
    qualitative_views: tuple[int, ...] = (12, 18, 24)
    eval_batch: int = 8
    fscore_workers: int = 2
    workers: int = 2
    progress: bool = True

    @property
    def data(self) -> Path:
        return Path(self.out) / "data"

    def run_dir(self, name: str) -> Path:
        return Path(self.out) / name


def plan_runs(plan: PaperPlan) -> list[RunSpec]:
    """The runs in order: the systems, the depth ablation (the small preset's L reuses the main run;
    24-view evaluation only), the seed repeat."""
    runs = [RunSpec(m, m, views=plan.views) for m in plan.models]
    for m in plan.depth_models:
        for depth in plan.depths:
            if depth != SMALL_ENC_LAYERS or m not in plan.models:
                runs.append(RunSpec(f"{m}-L{depth}", m, {"enc_layers": depth}, views=(max(plan.views),),
                                    role="depth"))
    if plan.repeat is not None:
        m, seed = plan.repeat
        runs.append(RunSpec(f"{m}-seed{seed}", m, seed=seed, views=plan.views, role="repeat"))
    return runs


def split_sizes(per_category: int, n_categories: int = 13) -> dict[str, int]:
    """Objects per split under the generator's 70/10/20 rounding (``split_ids``)."""
    test = max(round(0.2 * per_category), 1 if per_category >= 2 else 0)
    val = max(round(0.1 * per_category), 1 if per_category >= 3 else 0)
    return {"train": n_categories * (per_category - test - val), "val": n_categories * val,
            "test": n_categories * test}


def estimate(plan: PaperPlan, steps: int | None = None) -> dict[str, float]:
    """Estimated wall seconds of each stage on two idle cores, from the cost table:
    ``data``, ``train NAME`` and ``eval NAME`` per run, ``report``."""
    steps = plan.steps if steps is None else steps
    n = split_sizes(plan.per_category, len(plan.categories or range(13)))
    out = {"data": GENERATE_CPU_S * sum(n.values()) * WALL_PER_CPU_S}
    for run in plan_runs(plan):
        inf = INFER_CPU_S.get(run.model, 0.005) + LOAD_CPU_S
        out[f"train {run.name}"] = steps * TRAIN_CPU_S.get(run.model, 1.0) * WALL_PER_CPU_S
        test = n["test"] * (sum(run.views) * inf + len(run.views) * FSCORE_CPU_S)
        out[f"eval {run.name}"] = (test + n["val"] * max(run.views) * inf) * WALL_PER_CPU_S
    out["report"] = REPORT_WALL_S
    return out


def steps_for_budget(plan: PaperPlan) -> int:
    """The most steps per run (a multiple of 50, at least 50) whose estimate fits ``budget_minutes``."""
    fixed = sum(estimate(plan, steps=0).values())
    per_step = sum(estimate(plan, steps=1).values()) - fixed
    return max(50, int((plan.budget_minutes * 60 - fixed) / per_step) // 50 * 50)


def paper_plan(budget_minutes: float = 120.0, per_category: int = 80, steps: int | None = None,
               **fields) -> PaperPlan:
    """The reproduction sized for ``budget_minutes`` on two cores (steps from :func:`steps_for_budget`
    unless given)."""
    plan = PaperPlan(budget_minutes=budget_minutes, per_category=per_category, **fields)
    return dataclasses.replace(plan, steps=steps or steps_for_budget(plan))


def quick_plan(**fields) -> PaperPlan:
    """A plan that runs in seconds: 2 categories × 5 objects, EVolT and VolT, 3 steps, 2 view counts."""
    train = {**TRAIN, "batch_size": 2, "warmup_steps": 1, "n_views_range": [1, 2], "val_views": 2,
             "num_workers": 0, "ckpt_every_steps": None, "log_every": 1}
    base = dict(per_category=5, categories=("03001627", "04379243"), models=("evolt", "volt"), views=(1, 3),
                depths=(SMALL_ENC_LAYERS,), repeat=None, steps=3, train=train, time_cap=None,
                analysis_objects=4, qualitative_views=(1, 3), eval_batch=2, fscore_workers=1, workers=1,
                progress=False, budget_minutes=1.0)
    return PaperPlan(**{**base, **fields})


def measure_costs(models: Sequence[str] = PAPER_MODELS, views: tuple[int, int] = (4, 8),
                  repeats: int = 3) -> dict[str, dict[str, float]]:
    """Measure the cost table: per model, CPU seconds (``time.process_time``, so other jobs' load does not
    count; the caller chooses the thread count, ``volt3d paper --measure-costs`` uses one) of a bf16
    training step of batch ``TRAIN["batch_size"]`` at ``views``, interpolated to the mean training view
    count, plus decoding (``LOAD_CPU_S`` a view); and of fp32 inference per view (batch 4 × 24 views).
    Synthetic inputs; the median of ``repeats`` after one warm-up."""
    return {name: _model_costs(name, views, repeats) for name in models}


def _model_costs(name: str, views: tuple[int, int], repeats: int) -> dict[str, float]:
    import torch
    import torch.nn.functional as F

    from volt3d.models import create_model

    def cpu(fn, *args) -> float:
        fn(*args)
        times = []
        for _ in range(repeats):
            t = time.process_time()
            fn(*args)
            times.append(time.process_time() - t)
        return float(np.median(times))

    torch.manual_seed(0)
    b, mean_m = TRAIN["batch_size"], sum(TRAIN["n_views_range"]) / 2
    model = create_model(name, "small").train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    y = (torch.rand(b, 32, 32, 32) < 0.05).float()
    side = model.input_size

    def step(x):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            loss = F.binary_cross_entropy_with_logits(model(x).float(), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    c = [cpu(step, torch.randn(b, m, 3, side, side)) for m in views]
    train = c[0] + (c[1] - c[0]) * (mean_m - views[0]) / (views[1] - views[0]) + LOAD_CPU_S * b * mean_m
    model.eval()
    with torch.inference_mode():
        infer = cpu(model, torch.randn(4, 24, 3, side, side)) / 96
    return {"train_cpu_s": train, "infer_cpu_s": infer}


# ---- the dataset -----------------------------------------------------------------------------------

def dataset_checksum(root: str | Path) -> str:
    """sha256 over the sorted relative paths and the bytes of every (non-hidden) file under ``root``."""
    root, h = Path(root), hashlib.sha256()
    for p in sorted(q for q in root.rglob("*") if q.is_file() and not q.name.startswith(".")):
        h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


def prepare_data(plan: PaperPlan) -> dict[str, Any]:
    """Generate (or complete) the dataset and describe it: preset, root, sizes, sha256."""
    from volt3d.data.procedural.generate import generate_dataset

    generate_dataset(plan.data, per_category=plan.per_category, seed=plan.data_seed, workers=plan.workers,
                     categories=list(plan.categories) if plan.categories else None, progress=plan.progress)
    split = json.loads((plan.data / "ShapeNet.json").read_text())
    sizes = {s: sum(len(e[s]) for e in split) for s in ("train", "val", "test")}
    return {"preset": f"procedural-{len(split)}", "root": str(plan.data), "per_category": plan.per_category,
            "seed": plan.data_seed, "split": sizes, "sha256": dataset_checksum(plan.data)}


# ---- the runs --------------------------------------------------------------------------------------

def run_config(plan: PaperPlan, run: RunSpec, cap_minutes: float | None = None):
    """The TrainConfig of one run: the shared recipe, the run's model, overrides and seed."""
    from volt3d.config import load_train_config

    n_train = split_sizes(plan.per_category, len(plan.categories or range(13)))["train"]
    epochs = math.ceil(plan.steps / max(1, n_train // plan.train["batch_size"]))
    return load_train_config(None, None, {
        **plan.train, "model": run.model, "preset": "small", "model_overrides": dict(run.overrides),
        "data_root": str(plan.data), "out_dir": str(plan.run_dir(run.name)), "max_steps": plan.steps,
        "seed": run.seed, "time_budget_minutes": cap_minutes, "progress": plan.progress,
        "val_every": max(1, epochs // 4)})  # about four validations, and one after the last step


def train_run(plan: PaperPlan, run: RunSpec, cap_minutes: float | None = None) -> dict:
    """Train or resume one run; ``RUN/paper-train.json`` marks it finished (steps, why it stopped)."""
    from volt3d.engine import train
    from volt3d.report import read_metrics

    d = plan.run_dir(run.name)
    marker = d / "paper-train.json"
    if marker.is_file():
        done = json.loads(marker.read_text())
        if done.get("steps_planned") != plan.steps:
            raise ValueError(f"{marker}: run {run.name!r} was trained for {done.get('steps_planned')} steps "
                             f"but this plan asks {plan.steps}; choose another --out or delete {d}")
        return done
    t0 = time.perf_counter()
    train(run_config(plan, run, cap_minutes), resume=True,
          command=f"volt3d paper --out {plan.out} --only {run.name}")
    stops = [r for r in read_metrics(d / "metrics.jsonl") if "stopped" in r]
    last = stops[-1] if stops else {}
    info = {"steps_planned": plan.steps, "steps": last.get("step"), "stopped": last.get("stopped"),
            "train_s": last.get("elapsed_s"), "session_wall_s": time.perf_counter() - t0,
            "time_cap_minutes": cap_minutes}
    atomic_write_json(marker, info)
    return info


def evaluate_run(plan: PaperPlan, run: RunSpec, root: str | Path | None = None,
                 sub: str = "eval") -> dict | None:
    """The protocol on the test split of ``root`` (default: the plan's data) into ``RUN/sub``; skipped when
    its results.json exists. On the real sample (no val there) the threshold chosen on procedural val
    is used."""
    from volt3d.engine import evaluate

    d = plan.run_dir(run.name)
    path = d / sub / "results.json"
    if path.is_file():
        return json.loads(path.read_text())
    if not (d / "checkpoints" / "best").is_dir():
        return None
    real = root is not None
    with warnings.catch_warnings():
        if real:
            warnings.simplefilter("ignore", RuntimeWarning)  # "no val objects": expected there
        return evaluate(d / "checkpoints" / "best", root or plan.data, out=d / sub,
                        views=sorted({1, 8, max(plan.views)} & set(plan.views)) if real else run.views,
                        batch_size=plan.eval_batch, num_workers=0 if real else plan.train["num_workers"],
                        fscore_workers=1 if real else plan.fscore_workers,
                        progress=plan.progress and not real)


class Progress:
    """Prints the stage (run k of n), the time so far and the ETA: the cost-table estimate of what is
    left, scaled by the pace measured on the stages done in this session."""

    def __init__(self, plan: PaperPlan, estimates: dict[str, float], n_runs: int):
        self.plan, self.left, self.n_runs = plan, dict(estimates), n_runs
        self.start, self.est_done, self.act_done = time.perf_counter(), 0.0, 0.0

    def eta_s(self) -> float:
        pace = self.act_done / self.est_done if self.est_done > 0 else 1.0
        return sum(self.left.values()) * pace

    def begin(self, stage: str, k: int | None = None, note: str = "") -> float:
        if self.plan.progress:
            run = f"run {k}/{self.n_runs}: " if k else ""
            so_far = (time.perf_counter() - self.start) / 60
            print(f"[volt3d paper] {run}{stage}{note} | {so_far:.1f} min so far | "
                  f"ETA {self.eta_s() / 60:.1f} min (budget {self.plan.budget_minutes:g} min)", flush=True)
        return time.perf_counter()

    def end(self, stage: str, t0: float, skipped: bool = False) -> float:
        dt, est = time.perf_counter() - t0, self.left.pop(stage, 0.0)
        if not skipped:
            self.est_done, self.act_done = self.est_done + est, self.act_done + dt
        return dt


def run_plan(plan: PaperPlan, only: Sequence[str] | None = None, command: str = "volt3d paper") -> dict:
    """Execute ``plan`` (finished stages are skipped, an interrupted run resumes), then write the results
    and the document. ``only``: the runs to execute now; finished others still enter the tables.
    Returns the summary written to ``RESULTS/paper.json``."""
    runs = plan_runs(plan)
    unknown = sorted(set(only or ()) - {r.name for r in runs})
    if unknown:
        raise ValueError(f"--only: unknown runs {unknown}; this plan has {', '.join(r.name for r in runs)}")
    todo = [r for r in runs if not only or r.name in only]
    est = estimate(plan)
    progress = Progress(plan, {k: v for k, v in est.items() if " " not in k or k.split(" ", 1)[1]
                               in {r.name for r in todo}}, len(todo))
    state_path = Path(plan.out) / "paper-state.json"
    state = json.loads(state_path.read_text()) if state_path.is_file() else {"stages": {}}

    def stage(name: str, fn, k: int | None = None, done: bool = False):
        t0 = progress.begin(name, k, " (finished: skipped)" if done else "")
        value = fn()
        dt = progress.end(name, t0, skipped=done)
        if not done:
            state["stages"][name] = state["stages"].get(name, 0.0) + dt
            atomic_write_json(state_path, state)
        return value

    Path(plan.out).mkdir(parents=True, exist_ok=True)
    data = stage("data", lambda: prepare_data(plan))
    for k, run in enumerate(todo, 1):
        d = plan.run_dir(run.name)
        cap = est[f"train {run.name}"] / 60 * plan.time_cap if plan.time_cap else None
        stage(f"train {run.name}", lambda run=run, cap=cap: train_run(plan, run, cap), k,
              done=(d / "paper-train.json").is_file())
        stage(f"eval {run.name}", lambda run=run: evaluate_run(plan, run), k,
              done=(d / "eval" / "results.json").is_file())
    summary = stage("report", lambda: write_results(plan, runs, data, command=command, stages=state["stages"],
                                                    started=time.perf_counter()))
    if plan.progress:
        doc = f", document {plan.doc}" if plan.doc else ""
        print(f"[volt3d paper] finished; {sum(state['stages'].values()) / 60:.1f} min of work in all "
              f"sessions; results in {plan.results}{doc}", flush=True)
    return summary


# ---- numbers -------------------------------------------------------------------------------------

def _read(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def count_params(model: str, preset: str, **overrides) -> int:
    """Parameters of a registered model, built on the meta device (no memory, no time)."""
    import torch

    from volt3d.models import create_model

    with torch.device("meta"):
        return sum(p.numel() for p in create_model(model, preset, **overrides).parameters())


def summarize(plan: PaperPlan, runs: Sequence[RunSpec]) -> dict[str, Any]:
    """The measured numbers of every finished run: ``iou``/``fscore`` {model: {views: x}}, ``per_category``
    (largest view count), ``depth`` {model: {L: {iou, fscore}}}, ``noise`` (seed repeat), ``real``,
    ``params``, ``training``; the analysis adds ``divergence``."""
    evals = {r.name: _read(plan.run_dir(r.name) / "eval" / "results.json") for r in runs}
    s: dict[str, Any] = {"iou": {}, "fscore": {}, "per_category": {}, "depth": {}, "real": {}, "training": {},
                         "thresholds": {}, "noise": None, "views": list(plan.views)}
    v_max = max(plan.views)
    for r in runs:
        ev = evals[r.name]
        s["training"][r.name] = _read(plan.run_dir(r.name) / "paper-train.json")
        if ev is None:
            continue
        pv = {int(v): x for v, x in ev["per_view"].items()}
        if r.role == "main":
            s["iou"][r.model] = {v: x["iou"] for v, x in sorted(pv.items())}
            s["fscore"][r.model] = {v: x["fscore"] for v, x in sorted(pv.items())}
            s["per_category"][r.model] = pv[v_max]["per_category"]
            s["thresholds"][r.model] = ev["threshold"]
            real = _read(plan.run_dir(r.name) / "real" / "results.json")
            if real is not None:
                s["real"][r.model] = {int(v): {"iou": x["iou"], "fscore": x["fscore"],
                                               "per_category": x["per_category"]}
                                      for v, x in real["per_view"].items()}
        depth = r.overrides.get("enc_layers", SMALL_ENC_LAYERS)
        if r.model in plan.depth_models and r.role in ("main", "depth") and depth in plan.depths:
            s["depth"].setdefault(r.model, {})[depth] = {k: pv[v_max][k] for k in ("iou", "fscore")}
    if plan.repeat is not None:
        m, seed = plan.repeat
        a, b = evals.get(m), evals.get(f"{m}-seed{seed}")
        if a is not None and b is not None:
            common = sorted(set(a["per_view"]) & set(b["per_view"]), key=int)
            s["noise"] = {"model": m, "seeds": [0, seed],
                          **{k: {int(v): [a["per_view"][v][k], b["per_view"][v][k]] for v in common}
                             for k in ("iou", "fscore")}}
    s["depth"] = {m: dict(sorted(d.items())) for m, d in s["depth"].items()}
    s["params"] = {m: {"paper": count_params(m, "paper"), "small": count_params(m, "small")}
                   for m in dict.fromkeys([*plan.models, "evolt", "pix2vox_a", "pix2vox_pp_a"])}
    return s


# ---- claims --------------------------------------------------------------------------------------

MIN_TOL, ASSUMED_TOL = 0.005, 0.01
CLAIMS = {"C1": "EVolT beats VolT at 24 views (IoU and F-Score@1%)",
          "C2": "EVolT's view divergence D stays above VolT's at every encoder layer after the first",
          "C3": "the transformers keep improving from 8 to 24 views while Pix2Vox-A flattens",
          "C4": "EVolT has about 30 % of the parameters of Pix2Vox-A (and Pix2Vox++/A)",
          "C5": "VolT degrades with encoder depth and EVolT does not"}


def tolerance(summary: dict) -> tuple[float, str]:
    """Run-to-run noise ε: the largest |ΔIoU| between the two seeds at ≥ 8 views (at least 0.005), or
    0.01, said to be assumed, without a repeat."""
    n = summary.get("noise")
    if n and n.get("iou"):
        d = {int(v): abs(a - b) for v, (a, b) in n["iou"].items()}
        big = [x for v, x in d.items() if v >= 8] or list(d.values())
        return max(max(big), MIN_TOL), f"measured (two seeds of {label(n['model'])}, max |ΔIoU| at ≥ 8 views)"
    return ASSUMED_TOL, "assumed (no seed repeat finished)"


def _verdict(claim: str, verdict: str, text: str, numbers: dict) -> dict:
    return {"claim": claim, "statement": CLAIMS[claim], "verdict": verdict, "text": text, "numbers": numbers}


def verdicts(summary: dict) -> list[dict]:
    """The verdict on each claim C1-C5 from the measured numbers: ``holds``, ``does not hold``, ``partly``,
    ``not shown (within noise)`` or ``not measured``, with the numbers and a sentence saying why."""
    iou, fs, eps = summary.get("iou", {}), summary.get("fscore", {}), tolerance(summary)[0]
    views = sorted(set.intersection(*(set(map(int, v)) for v in iou.values()))) if iou else []
    hi = max(views) if views else None
    out = []

    if hi is not None and {"volt", "evolt"} <= set(iou):
        d, df = iou["evolt"][hi] - iou["volt"][hi], fs["evolt"][hi] - fs["volt"][hi]
        nums = {"views": hi, "iou_evolt": iou["evolt"][hi], "iou_volt": iou["volt"][hi], "d_iou": d,
                "d_fscore": df, "noise": eps, "paper_d_iou": 0.738 - 0.714}
        v = "holds" if d > eps and df > 0 else "does not hold" if d < -eps else "not shown (within noise)"
        why = "" if v == "holds" else (
            " DiView changes one projection per block; the paper's margin (+0.024) is of the order of the "
            "noise of short runs of small models, which may not yet use the extra path (see training steps).")
        out.append(_verdict("C1", v, f"{hi}-view IoU EVolT {iou['evolt'][hi]:.3f} vs VolT "
                                     f"{iou['volt'][hi]:.3f} (Δ {d:+.3f}, F Δ {df:+.3f}; noise ±{eps:.3f})."
                                     f"{why}",
                            nums))
    else:
        out.append(_verdict("C1", "not measured", "VolT or EVolT has no evaluation.", {}))

    dv = summary.get("divergence") or {}
    if {"volt", "evolt"} <= set(dv) and len(dv["volt"]) > 1:
        e, b = dv["evolt"][1:], dv["volt"][1:]
        above = [x > y for x, y in zip(e, b, strict=False)]
        v = "holds" if all(above) else "does not hold" if not any(above) else "partly"
        why = "" if v == "holds" else (" Over a short run the attention may stay near uniform in both models "
                                       "(D near 0), so DiView has little to preserve.")
        out.append(_verdict("C2", v, f"D above VolT's at {sum(above)} of {len(above)} layers after the first "
                                     f"(EVolT {', '.join(f'{x:.3g}' for x in dv['evolt'])}; VolT "
                                     f"{', '.join(f'{x:.3g}' for x in dv['volt'])}).{why}",
                            {"evolt": dv["evolt"], "volt": dv["volt"], "above": above}))
    else:
        out.append(_verdict("C2", "not measured", "No divergence analysis of VolT and EVolT.", {}))

    lo = 8 if 8 in views[:-1] else (min(views) if views else None)
    if lo is not None and lo < hi and {"volt", "evolt", "pix2vox_a"} <= set(iou):
        g = {m: iou[m][hi] - iou[m][lo] for m in iou}
        t = min(g["volt"], g["evolt"])
        v = ("holds" if t > g["pix2vox_a"] + eps and t > eps else
             "does not hold" if max(g["volt"], g["evolt"]) <= g["pix2vox_a"] else "not shown (within noise)")
        why = "" if v == "holds" else (" Training used at most 8 views; a model that has not learned to fuse "
                                       "many views gains little beyond them.")
        out.append(_verdict("C3", v, f"IoU gain {lo}→{hi} views: " + ", ".join(
            f"{label(m)} {x:+.3f}" for m, x in g.items()) + f" (noise ±{eps:.3f}; paper: EVolT +0.040, "
            f"Pix2Vox-A +0.004).{why}", {"from": lo, "to": hi, "gain": g, "noise": eps}))
    else:
        out.append(_verdict("C3", "not measured", "Needs VolT, EVolT and Pix2Vox-A at two view counts.", {}))

    p = summary.get("params", {})
    if {"evolt", "pix2vox_a", "pix2vox_pp_a"} <= set(p):
        r = {m: p["evolt"]["paper"] / p[m]["paper"] for m in ("pix2vox_a", "pix2vox_pp_a")}
        small = p["evolt"]["small"] / p["pix2vox_a"]["small"]
        v = "holds" if all(0.24 <= x <= 0.36 for x in r.values()) else "does not hold"
        out.append(_verdict("C4", v, f"paper presets: EVolT / Pix2Vox-A = {r['pix2vox_a']:.1%}, EVolT / "
                                     f"Pix2Vox++/A = {r['pix2vox_pp_a']:.1%} (paper: 25.4 %, 30.1 %). The "
                                     f"small presets trained here are not sized by this rule ({small:.0%}).",
                            {"ratio": r, "ratio_small": small}))
    else:
        out.append(_verdict("C4", "not measured", "Parameter counts missing.", {}))

    dep = summary.get("depth", {})
    if {"volt", "evolt"} <= set(dep) and min(len(dep["volt"]), len(dep["evolt"])) > 1:
        def drop(m):
            d = {int(k): x["iou"] for k, x in dep[m].items()}
            return max(d.values()) - d[max(d)], d
        (dv_, iv), (de_, ie) = drop("volt"), drop("evolt")
        v = ("holds" if dv_ > eps and de_ <= eps else "does not hold" if dv_ <= eps or de_ > dv_
             else "partly")
        why = "" if v == "holds" else (" With a fixed step budget deeper encoders are also less trained; the "
                                       "paper's degradation concerns converged models.")
        out.append(_verdict("C5", v, f"IoU by L: VolT {_fmt_curve(iv)}, EVolT {_fmt_curve(ie)}; drop from "
                                     f"best to deepest VolT {dv_:.3f}, EVolT {de_:.3f} (noise ±{eps:.3f})."
                                     f"{why}",
                            {"volt": iv, "evolt": ie, "drop_volt": dv_, "drop_evolt": de_, "noise": eps}))
    else:
        out.append(_verdict("C5", "not measured", "The depth ablation has fewer than two depths.", {}))
    return out


def _fmt_curve(d: dict[int, float]) -> str:
    return ", ".join(f"L{k} {x:.3f}" for k, x in sorted(d.items()))


# ---- tables, figures, document -------------------------------------------------------------------

def _md(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    def cell(x):
        return "–" if x is None else f"{x:.3f}" if isinstance(x, float) else str(x)

    return "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
                      *("| " + " | ".join(cell(x) for x in row) + " |" for row in rows)])


def _pair(ours: float | None, paper: float | None) -> str:
    return f"{'–' if ours is None else f'{ours:.3f}'} / {'–' if paper is None else f'{paper:.3f}'}"


def tables(plan: PaperPlan, s: dict, evals: dict[str, dict]) -> dict[str, str]:
    """Markdown tables: ``table1``, ``ours`` (Tables 2 and 3 in the paper's layout), ``table2_vs_paper``,
    ``table3_vs_paper``, ``depth``, ``real``, ``noise``, ``training``."""
    from volt3d.report import results_tables

    t: dict[str, str] = {}
    p = s["params"]
    t["table1"] = _md(["System", "paper (M)", "paper preset here (M)", "Δ", "small preset used (M)"], [
        [label(m), f"{PAPER_PARAMS_M[m]:.2f}" if m in PAPER_PARAMS_M else "–", f"{p[m]['paper'] / 1e6:.2f}",
         f"{100 * (p[m]['paper'] / 1e6 / PAPER_PARAMS_M[m] - 1):+.1f} %" if m in PAPER_PARAMS_M else "–",
         f"{p[m]['small'] / 1e6:.2f}"] for m in p])
    t["ours"] = results_tables({label(m): ev for m, ev in evals.items()}) if evals else "(no evaluation yet)"
    ref2, v_max = paper_table2(), max(plan.views)
    models = list(s["per_category"])
    cats = sorted({c for m in models for c in s["per_category"][m]})
    for key, i in (("iou", 0), ("fscore", 1)):
        rows = [[s["per_category"][models[0]].get(c, {}).get("name", c),
                 *[_pair(s["per_category"][m].get(c, {}).get(key), ref2.get(c, {}).get(m, (None, None))[i])
                   for m in models]] for c in cats]
        rows.append(["**Overall**", *[_pair(s[key][m].get(v_max), ref2["overall"].get(m, (None, None))[i])
                                      for m in models]])
        t[f"table2_{key}_vs_paper"] = _md(["Category", *[label(m) for m in models]], rows)
    ref3 = paper_table3()
    common = [v for v in sorted(plan.views, reverse=True) if v in PAPER_T3_VIEWS]
    rows = [[f"{label(m)} {name}", *[_pair(s[key][m].get(v), ref3[key].get(m, {}).get(v)) for v in common]]
            for key, name in (("iou", "IoU"), ("fscore", "F-Score")) for m in models]
    t["table3_vs_paper"] = _md(["System", *map(str, common)], rows)
    dep = s["depth"]
    depths = sorted({int(k) for d in dep.values() for k in d})
    t["depth"] = _md(["L", *[f"{label(m)} {k}" for m in dep for k in ("IoU", "F")]],
                     [[d, *[dep[m].get(d, {}).get(k) for m in dep for k in ("iou", "fscore")]]
                      for d in depths])
    if s["real"]:
        v = max(next(iter(s["real"].values())))
        cats = sorted({c for r in s["real"].values() for c in r[v]["per_category"]})
        names = {c: x["name"] for r in s["real"].values() for c, x in r[v]["per_category"].items()}
        t["real"] = _md(["System", *[f"IoU {names[c]}" for c in cats], "IoU mean", "F-Score mean"], [
            [label(m), *[r[v]["per_category"].get(c, {}).get("iou") for c in cats], r[v]["iou"],
             r[v]["fscore"]] for m, r in s["real"].items()])
        t["real"] += f"\n\n{v} views of each real object; threshold chosen on procedural val."
    if s["noise"]:
        n = s["noise"]
        t["noise"] = _md(["views", "IoU seed 0", f"IoU seed {n['seeds'][1]}", "|ΔIoU|", "F seed 0",
                          f"F seed {n['seeds'][1]}", "|ΔF|"],
                         [[v, *n["iou"][v], abs(n["iou"][v][0] - n["iou"][v][1]), *n["fscore"][v],
                           abs(n["fscore"][v][0] - n["fscore"][v][1])] for v in n["iou"]])
    t["training"] = _md(["run", "steps", "stopped by", "training min", "time cap min"], [
        [name, (i or {}).get("steps"), (i or {}).get("stopped"),
         round(i["train_s"] / 60, 1) if i and i.get("train_s") else None,
         round(i["time_cap_minutes"], 1) if i and i.get("time_cap_minutes") else None]
        for name, i in s["training"].items()])
    return t


def plot_bars(s: dict, path: Path, models: Sequence[str] = ("evolt", "volt", "pix2vox_a")) -> bool:
    """Fig. 3 style: per-category and overall 24-view IoU and F-Score, one bar per model."""
    from matplotlib.figure import Figure

    models = [m for m in models if m in s["per_category"]]
    if not models:
        return False
    cats = sorted(s["per_category"][models[0]], key=lambda c: s["per_category"][models[0]][c]["name"])
    names = [s["per_category"][models[0]][c]["name"] for c in cats] + ["overall"]
    v = max(s["views"])
    fig = Figure(figsize=(max(8.0, 0.9 * len(names)), 6.5))
    for ax, key, title in zip(fig.subplots(2, 1), ("iou", "fscore"), ("IoU", "F-Score@1%"), strict=True):
        w = 0.8 / len(models)
        for i, m in enumerate(models):
            vals = [s["per_category"][m].get(c, {}).get(key) or 0.0 for c in cats] + [s[key][m][v] or 0.0]
            ax.bar(np.arange(len(names)) + (i - (len(models) - 1) / 2) * w, vals, w, label=label(m))
        ax.set_xticks(np.arange(len(names)), names, rotation=30, ha="right", fontsize=8)
        ax.set_ylabel(f"{v}-view {title}")
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return True


def plot_depth(s: dict, path: Path) -> bool:
    """Depth ablation: IoU and F-Score at the largest view count against encoder blocks L."""
    from matplotlib.figure import Figure

    if not s["depth"]:
        return False
    fig = Figure(figsize=(9, 3.4))
    for ax, key, title in zip(fig.subplots(1, 2), ("iou", "fscore"), ("IoU", "F-Score@1%"), strict=True):
        for m, d in s["depth"].items():
            ax.plot(list(d), [x[key] for x in d.values()], marker="o", label=label(m))
        ax.set_xlabel("encoder blocks L")
        ax.set_ylabel(f"{max(s['views'])}-view {title}")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return True


def _input_view(root: Path, taxonomy_id: str, model_id: str) -> np.ndarray:
    from volt3d.data.r2n2 import read_png_rgba, rendering_dir, rendering_names

    d = rendering_dir(root, taxonomy_id, model_id)
    rgba = read_png_rgba(d / rendering_names(d)[0], size=None).astype(np.float64) / 255
    return rgba[..., :3] * rgba[..., 3:] + (1 - rgba[..., 3:])


def plot_reconstructions(models: list[tuple[str, Any, dict]], root: Path, path: Path,
                         views: Sequence[int]) -> bool:
    """One test object per category (every object when there are fewer than two per category): the
    first view, the ground truth, each model's prediction from the first v views for each v."""
    from volt3d.analysis import model_dataset, plot_qualitative, predict

    views = [v for v in views if v <= 24]
    if not models or not views:
        return False
    sets = {lab: model_dataset(root, m, meta, n_views=max(views)) for lab, m, meta in models}
    first = next(iter(sets.values()))
    names = {e["taxonomy_id"]: e["taxonomy_name"] for e in json.loads((root / "ShapeNet.json").read_text())}
    picks = list({t: i for i, (t, _) in reversed(list(enumerate(first.items)))}.values())[::-1]
    rows = []
    for i in sorted(picks):
        t, mid = first.items[i]
        pred = {lab: {v: p >= float(meta.get("threshold", 0.3))
                      for v, p in predict(m, sets[lab], i, views).items()} for lab, m, meta in models}
        rows.append({"name": f"{names.get(t, t)} {mid[:8]}", "input": _input_view(root, t, mid),
                     "gt": first[(i, 1)]["voxels"].numpy(), "pred": pred})
    plot_qualitative(rows, path, views)
    return True


def _fresh(out: Path, deps: Sequence[Path]) -> bool:
    return out.is_file() and all(d.is_file() and d.stat().st_mtime < out.stat().st_mtime for d in deps)


def figures(plan: PaperPlan, s: dict, evals: dict[str, dict]) -> list[str]:
    """Write the PNGs into the results directory; the divergence analysis also sets ``s["divergence"]``."""
    from volt3d.analysis import analyze, plot_views, view_curves
    from volt3d.checkpoint import load_model

    res = Path(plan.results)
    made = []
    if evals:
        plot_views({label(m): view_curves(ev) for m, ev in evals.items()}, res / "views.png")
        made.append("views.png")
    if plot_bars(s, res / "bars.png"):
        made.append("bars.png")
    if plot_depth(s, res / "depth.png"):
        made.append("depth.png")
    ckpt = {m: plan.run_dir(m) / "checkpoints" / "best" for m in evals}
    weights = {m: c / "model.safetensors" for m, c in ckpt.items()}
    loaded = {m: (label(m), *load_model(c)) for m, c in ckpt.items()}
    pair = [m for m in ("volt", "evolt") if m in loaded]
    if pair:
        aj = res / "analysis.json"
        if not _fresh(aj, [weights[m] for m in pair]):
            analyze([loaded[m] for m in pair], plan.data, res, n_objects=plan.analysis_objects,
                    n_views=max(plan.views), qualitative_objects=0)
        a = json.loads(aj.read_text())
        s["divergence"] = {m: a["models"][label(m)]["divergence"]["mean"] for m in pair
                           if (a["models"].get(label(m)) or {}).get("divergence")}
        made += [f for f in ("divergence.png", "divergence_kde.png", "attention.png") if (res / f).is_file()]
    for name, root, views in (("qualitative.png", plan.data, plan.qualitative_views),
                              ("sim2real.png", Path(plan.real_root) if plan.real_root else None,
                               (min(24, max(plan.views)),))):
        if root is None or not (root / "ShapeNet.json").is_file():
            continue
        if _fresh(res / name, list(weights.values())) or plot_reconstructions(
                list(loaded.values()), root, res / name, views):
            made.append(name)
    return made


def environment(command: str) -> dict[str, Any]:
    """Commit (and whether the tree differs from it), machine, software, load, the command."""
    import torch

    def git(*args):
        try:
            return subprocess.run(["git", *args], cwd=Path(__file__).parent, capture_output=True, text=True,
                                  timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    info = Path("/proc/cpuinfo")
    lines = info.read_text().splitlines() if info.is_file() else []
    cpu = next((x.split(":", 1)[1].strip() for x in lines if x.startswith("model name")),
               platform.processor())
    return {"commit": git("rev-parse", "HEAD") or "unknown",
            "tree_modified": bool(git("status", "--porcelain", "--untracked-files=no")),
            "machine": f"{cpu or platform.machine()}, {os.cpu_count()} CPUs", "torch": torch.__version__,
            "python": platform.python_version(), "load_average": os.getloadavg() if hasattr(os, "getloadavg")
            else None, "command": command, "date": time.strftime("%Y-%m-%d %H:%M %Z")}


def write_results(plan: PaperPlan, runs: Sequence[RunSpec], data: dict, *, command: str = "volt3d paper",
                  stages: dict[str, float] | None = None, started: float | None = None) -> dict:
    """Real-sample scores, the summary, figures, claims, ``RESULTS/{paper.json, tables.md, claims.md}``
    and the document; returns the summary (with ``claims``)."""
    res = Path(plan.results)
    res.mkdir(parents=True, exist_ok=True)
    real_note = None
    if plan.real_root and (Path(plan.real_root) / "ShapeNet.json").is_file():
        for r in runs:
            if r.role == "main":
                evaluate_run(plan, r, root=plan.real_root, sub="real")
    else:
        real_note = f"real R2N2 sample not found at {plan.real_root}: sim-to-real skipped"
    s = summarize(plan, runs)
    evals = {r.model: _read(plan.run_dir(r.name) / "eval" / "results.json") for r in runs if r.role == "main"}
    evals = {m: ev for m, ev in evals.items() if ev is not None}
    s["figures"] = figures(plan, s, evals)
    s["claims"] = verdicts(s)
    s["noise_tolerance"] = dict(zip(("value", "source"), tolerance(s), strict=True))
    stages = dict(stages or {})
    est = estimate(plan)
    if started is not None:
        stages["report"] = stages.get("report", 0.0) + time.perf_counter() - started
    s["timing"] = {"measured_wall_s": sum(stages.values()), "stages_s": stages, "estimate_s": est,
                   "estimate_total_s": sum(est.values())}
    s["dataset"], s["environment"] = data, environment(command)
    s["notes"] = [real_note] if real_note else []
    s["notes"] += compare_previous(s, _read(res / "paper.json"))
    s["plan"] = {k: v for k, v in dataclasses.asdict(plan).items() if k != "progress"}
    t = tables(plan, s, evals)
    claims_md = _md(["claim", "statement", "verdict", "numbers"],
                    [[c["claim"], c["statement"], f"**{c['verdict']}**", c["text"]] for c in s["claims"]])
    (res / "claims.md").write_text(claims_md + "\n")
    (res / "tables.md").write_text("\n\n".join(f"## {k}\n\n{v}" for k, v in t.items()) + "\n")
    atomic_write_json(res / "paper.json", s)
    if plan.doc:
        Path(plan.doc).parent.mkdir(parents=True, exist_ok=True)
        Path(plan.doc).write_text(document(plan, s, t, claims_md))
    return s


def compare_previous(s: dict, previous: dict | None) -> list[str]:
    """Notes on what may make these results differ from a previous ``paper.json`` (other dataset bytes,
    runs stopped by their time cap) and how far its numbers moved, against the run-to-run noise."""
    notes = [f"run {name} stopped by its time cap at step {i['steps']} of {i['steps_planned']}: the runs "
             "did not all get the same budget" for name, i in s["training"].items()
             if i and i.get("stopped") == "time_budget"]
    if not previous:
        return notes
    old_sha = (previous.get("dataset") or {}).get("sha256")
    if old_sha and old_sha != s["dataset"]["sha256"]:
        return [*notes, f"the dataset bytes differ from the previous results' (sha256 {old_sha[:12]}… vs "
                        f"{s['dataset']['sha256'][:12]}…): the comparison below mixes datasets"]
    v = str(max(s["views"]))
    moved = {m: abs(x[int(v)] - previous["iou"][m][v]) for m, x in s["iou"].items()
             if v in (previous.get("iou") or {}).get(m, {}) and int(v) in x}
    if moved:
        m = max(moved, key=moved.get)
        eps = s["noise_tolerance"]["value"]
        within = "within" if moved[m] <= eps else "beyond"
        notes.append(f"against the previous results the {v}-view IoU moved by at most {moved[m]:.3f} "
                     f"({label(m)}; run-to-run noise {eps:.3f}): {within} the noise")
    return notes


def document(plan: PaperPlan, s: dict, t: dict[str, str], claims_md: str) -> str:
    """``docs/paper-results.md``: our numbers beside the paper's, how the run was sized, the verdicts."""
    env, d, tim, tr = s["environment"], s["dataset"], s["timing"], plan.train
    rel = os.path.relpath(Path(plan.results), Path(plan.doc).parent) if plan.doc else plan.results
    eps, eps_src = s["noise_tolerance"]["value"], s["noise_tolerance"]["source"]
    n, v_max = split_sizes(plan.per_category, len(plan.categories or range(13))), max(plan.views)
    est = tim["estimate_s"]
    cost = _md(["run", "train CPU-s / step", "inference CPU-s / view", "est. train min", "est. eval min"],
               [[r.name, TRAIN_CPU_S.get(r.model), INFER_CPU_S.get(r.model),
                 f"{est.get(f'train {r.name}', 0) / 60:.1f}", f"{est.get(f'eval {r.name}', 0) / 60:.1f}"]
                for r in plan_runs(plan)])
    cap = f"{plan.time_cap}× its planned time" if plan.time_cap else "no limit"
    load = ", ".join(f"{x:.1f}" for x in env["load_average"] or [])
    modified = " (working tree modified)" if env["tree_modified"] else ""
    figs = "\n\n".join(f"![{f[:-4]}]({rel}/{f})" for f in s["figures"])
    notes = "\n".join(f"- {x}" for x in s["notes"]) or "None."
    return f"""# The paper on the procedural benchmark

Generated by `{env['command']}` (`volt3d.paper`): every number here is measured by that command and
every verdict is computed from these numbers. Commit `{env['commit']}`{modified}, {env['date']};
{env['machine']}; torch {env['torch']}; load average at the end {load}.
Measured work time **{tim['measured_wall_s'] / 60:.1f} min** over all sessions (estimate
{tim['estimate_total_s'] / 60:.1f} min; budget {plan.budget_minutes:g} min). Everything is in
`{plan.results}/paper.json`.

## Verdicts

{claims_md}

Run-to-run noise ε = {eps:.3f} IoU, {eps_src}. "Not shown" means that the difference lies within ±ε.

## Set-up

- Data `{d['preset']}`: {d['per_category']} objects per category, seed {d['seed']}, {d['split']['train']} /
  {d['split']['val']} / {d['split']['test']} train / val / test objects; sha256 of the files
  `{d['sha256']}` (a rerun with another checksum scores on other bytes).
- Every run: the small preset and the same recipe (`volt3d.paper.TRAIN`), **{plan.steps} optimiser steps**:
  batch {tr['batch_size']}, training views drawn uniformly from {tr['n_views_range']} per step, AdamW lr
  {tr['lr']} (β 0.9 / 0.999, weight decay {tr['weight_decay']}), {tr['warmup_steps']} warm-up steps then
  cosine, gradient clip {tr['grad_clip']}, bf16 autocast; best checkpoint by val IoU at {tr['val_views']}
  views. The budget is the same number of steps, not of minutes: every model sees the same data and a
  rerun trains the same runs on any machine. Time cap per run: {cap} ("stopped by" `time_budget` below
  would mean a run ended early).
- Evaluation: threshold chosen on val at {v_max} views among 0.2 / 0.3 / 0.4 / 0.5 and applied to test
  with the first M renderings; IoU as the sample-weighted mean, F-Score@1 % by the what3d recipe
  (`volt3d.metrics`).

### Sizing

Single-thread CPU seconds per training step (batch 16, at 4 and 8 views, interpolated to the mean of
4.5; bf16; data loading added) and per fp32 inference view were measured for each small preset on this
machine with `torch.set_num_threads(1)`: the CPU was shared by other jobs, under which two threads ran
3-5× slower, so single-thread CPU time was the stable measure. One F-score costs {FSCORE_CPU_S} CPU-s,
decoding a view {LOAD_CPU_S} CPU-s. Two idle cores are assumed to deliver {WALL_PER_CPU_S} wall-s per
CPU-s. {plan.per_category} objects per category give {n['test']} test objects (the divergence analysis takes
{plan.analysis_objects}) at 1.5-4 min of evaluation per system; the steps per run are then the most that
fit the budget (`volt3d.paper.steps_for_budget`):

{cost}

## Table 1: parameters (M)

{t['table1']}

## Table 2: {v_max}-view IoU and F-Score@1 % per category, ours / paper (24 views)

{t['table2_iou_vs_paper']}

{t['table2_fscore_vs_paper']}

## Table 3: overall IoU and F-Score per number of views, ours / paper

{t['table3_vs_paper']}

## Our Tables 2 and 3 in the paper's layout

{t['ours']}

## Depth ablation ({v_max} views)

{t['depth']}

## Sim-to-real: the two real ShapeNet objects

{t.get('real', 'Not measured: ' + '; '.join(s['notes']))}

## Run-to-run noise

{t.get('noise', 'No seed repeat finished.')}

## Runs

{t['training']}

## Notes

{notes}

## Figures

{figs}

## What differs from the paper

Small presets (VolT family: d = 128, 4 encoder and 2 decoder blocks, 128² input, about 2 M parameters)
trained for minutes on procedural shapes on a CPU, without pretrained weights and without Pix2Vox's
refiner, where the paper trains its models to convergence on ShapeNet. Absolute numbers are therefore
not comparable with the paper's; the claims concern differences, which is what the verdicts test.
"""
