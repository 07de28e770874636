"""What the reproduction runs and how long it takes: the paper's models and numbers, how every run departs
from the training recipe (:data:`TRAIN`), the cost table, the plan of runs and its sizing for a budget."""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from volt3d.evaluation import EVAL_VIEWS

PAPER_MODELS = ("volt", "volt_plus", "evolt", "pix2vox_a", "pix2vox_pp_a", "r2n2", "attsets")
DEPTHS = (2, 4, 6, 8)
# The data: some objects of the large set (``--per-category 2858 --seed 0``, ShapeNet's size) drawn with
# generator v2, per category the first 1,000 training, 30 val and 100 test objects by sorted id
# (``generate.first_indices``). These are the bytes of the shipped model's fine-tuning set
# (experiments/fine_tune_v2.py data; sha256 7cebcef6...), 13,000 training objects: past the size where more
# data stopped paying at 3,000 steps (docs/data-scaling.md: 0.538 at 5,200 objects, 0.542 at 26,000).
SUBSET = {"train": 1000, "val": 30, "test": 100}
SMALL_ENC_LAYERS = 4  # L of the small VolT/EVolT preset (volt3d.models.volt.small): that run is reused

# Every model is offered the same recipe, nothing tuned for one of them: the one chosen on val
# (volt3d.recipe.TrainConfig's defaults, docs/recipe.md), also the recipe of the shipped model and of the
# data-scaling and sim-to-real tables. How the plan's runs depart from it:
TRAIN = {
    "n_views_range": [1, 24],  # the 8 -> 24-view question (C3) is asked of models that saw as many views
    "compile": False,  # view counts that change every step would recompile it
    "epochs": 10**6,  # a cap that never binds: every run is budgeted by the plan's steps
    "ckpt_every_steps": 100,  # a run stopped by its time cap, or killed, resumes at most 100 steps back
    "tensorboard": False,  # the plan's records are metrics.jsonl and paper.json
}

# Cost table (docs/paper-results.md, "Sizing"), measured by `volt3d paper --measure-costs` on the 2-core
# Xeon this was written on (2026-12-16, idle, load 0.6): single-thread CPU seconds of one training step of
# TRAIN (batch 16 at 8 and 16 views, interpolated to the mean of 12.5, bf16, channels-last, decoding
# included) and of one fp32 inference view. Wall seconds on two idle cores ≈ CPU seconds × WALL_PER_CPU_S
# (2 threads at 70 % efficiency; a 60-step EVolT run on the real loader took 0.35 s a step, the table 0.36).
TRAIN_CPU_S = {"volt": 0.53, "evolt": 0.51, "volt_plus": 1.30, "pix2vox_a": 2.78, "pix2vox_pp_a": 3.89,
               "r2n2": 0.67, "attsets": 0.62}
INFER_CPU_S = {"volt": 0.0009, "evolt": 0.0010, "volt_plus": 0.0030, "pix2vox_a": 0.0056,
               "pix2vox_pp_a": 0.0082, "r2n2": 0.0014, "attsets": 0.0013}
FSCORE_CPU_S, LOAD_CPU_S, GENERATE_CPU_S, WALL_PER_CPU_S = 0.034, 0.001, 0.25, 0.7
# A dataset at ``data_root`` is shared with other work (the shipped model was fine-tuned on it) and made once:
# the budget counts checking it and its sha256 (2.5 GB), not generating it (about 35 min on two cores).
DATA_FOUND_S = 60.0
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
    previous: str | None = "results/paper-v1"  # the first run's results: each verdict is compared with it
    # data checksums (or prefixes) whose run records count as made on this plan's data (records.restore)
    accept_data: tuple[str, ...] = ()
    real_root: str | None = None
    data_root: str | None = "data/procedural-13-v2"  # the dataset (made there if absent); None: OUT/data
    per_category: int = 2858  # objects per category of the set the data is drawn from (the large set's size)
    subset: dict[str, int] | None = field(default_factory=lambda: dict(SUBSET))  # per category; None: all
    test_per_category: int | None = 20  # test objects per category the runs are scored on; None: all
    categories: tuple[str, ...] | None = None
    data_seed: int = 0
    models: tuple[str, ...] = PAPER_MODELS
    views: tuple[int, ...] = EVAL_VIEWS
    depth_models: tuple[str, ...] = ("volt", "evolt")
    depths: tuple[int, ...] = DEPTHS
    repeat: tuple[str, int] | None = ("evolt", 1)
    steps: int = 2000  # = paper_plan(360).steps (tested); the budget sets it in paper_plan
    train: dict[str, Any] = field(default_factory=lambda: dict(TRAIN))
    budget_minutes: float = 360.0
    time_cap: float | None = 1.5
    analysis_objects: int = 100
    qualitative_views: tuple[int, ...] = (12, 18, 24)
    eval_batch: int = 8
    fscore_workers: int = 2
    workers: int = 2
    progress: bool = True

    @property
    def recipe(self) -> dict[str, Any]:
        """The training config every run shares, resolved (:func:`train_recipe` of :attr:`train`)."""
        return train_recipe(self.train)

    @property
    def data(self) -> Path:
        return Path(self.data_root) if self.data_root else Path(self.out) / "data"

    @property
    def split_file(self) -> Path:
        """The split every run trains, validates and is tested on: the dataset's, with the first
        ``test_per_category`` test objects of each category (written by ``runner.prepare_data``)."""
        return Path(self.out) / "split.json"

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


def plan_sizes(plan: PaperPlan) -> dict[str, int]:
    """Objects per split the runs see: the subset's counts (or the whole set's split), test capped at
    ``test_per_category``."""
    k = len(plan.categories or range(13))
    n = _generated(plan)
    if plan.test_per_category is not None:
        n["test"] = min(n["test"], k * plan.test_per_category)
    return n


def split_sizes(per_category: int, n_categories: int = 13) -> dict[str, int]:
    """Objects per split under the generator's 70/10/20 rounding (``split_ids``)."""
    test = max(round(0.2 * per_category), 1 if per_category >= 2 else 0)
    val = max(round(0.1 * per_category), 1 if per_category >= 3 else 0)
    return {"train": n_categories * (per_category - test - val), "val": n_categories * val,
            "test": n_categories * test}


def estimate(plan: PaperPlan, steps: int | None = None) -> dict[str, float]:
    """Estimated wall seconds of each stage on two idle cores, from the cost table:
    ``data``, ``train NAME`` and ``eval NAME`` per run, ``report``. The same on every machine: a shared
    ``data_root`` counts as found (:data:`DATA_FOUND_S`), a plan's own data as generated."""
    steps = plan.steps if steps is None else steps
    n = plan_sizes(plan)
    out = {"data": DATA_FOUND_S if plan.data_root else GENERATE_CPU_S * sum(_generated(plan).values()) *
           WALL_PER_CPU_S}
    for run in plan_runs(plan):
        inf = INFER_CPU_S.get(run.model, 0.005) + LOAD_CPU_S
        out[f"train {run.name}"] = steps * TRAIN_CPU_S.get(run.model, 1.0) * WALL_PER_CPU_S
        test = n["test"] * (sum(run.views) * inf + len(run.views) * FSCORE_CPU_S)
        out[f"eval {run.name}"] = (test + n["val"] * max(run.views) * inf) * WALL_PER_CPU_S
    out["report"] = REPORT_WALL_S
    return out


def _generated(plan: PaperPlan) -> dict[str, int]:
    """Objects per split the data stage generates (the whole subset, test objects not scored included)."""
    k = len(plan.categories or range(13))
    n = split_sizes(plan.per_category, 1)
    if plan.subset is not None:
        n = {s: min(n[s], plan.subset.get(s, n[s])) for s in n}
    return {s: k * v for s, v in n.items()}


def steps_for_budget(plan: PaperPlan) -> int:
    """The most steps per run (a multiple of 50, at least 50) whose estimate fits ``budget_minutes``."""
    fixed = sum(estimate(plan, steps=0).values())
    per_step = sum(estimate(plan, steps=1).values()) - fixed
    return max(50, int((plan.budget_minutes * 60 - fixed) / per_step) // 50 * 50)


def train_recipe(train: dict[str, Any]) -> dict[str, Any]:
    """The recipe (``volt3d.recipe``, small preset) with ``train`` applied, resolved, as JSON values (lists,
    not tuples): what the runs share, what the summary records and the document states."""
    from volt3d.config import to_dict
    from volt3d.recipe import load_train_config

    return json.loads(json.dumps(to_dict(load_train_config(None, None, {**train, "preset": "small"}))))


def paper_plan(budget_minutes: float = 360.0, per_category: int = 2858, steps: int | None = None,
               **fields) -> PaperPlan:
    """The reproduction sized for ``budget_minutes`` on two cores (steps from :func:`steps_for_budget`
    unless given)."""
    plan = PaperPlan(budget_minutes=budget_minutes, per_category=per_category, **fields)
    return dataclasses.replace(plan, steps=steps or steps_for_budget(plan))


def quick_plan(**fields) -> PaperPlan:
    """A plan that runs in seconds: 2 categories × 5 objects, EVolT and VolT, 3 steps, 2 view counts."""
    train = {**TRAIN, "batch_size": 2, "warmup_steps": 1, "n_views_range": [1, 2], "val_views": 2,
             "num_workers": 0, "ckpt_every_steps": None, "log_every": 1}
    base = dict(previous=None, data_root=None, per_category=5, subset=None, test_per_category=None,
                categories=("03001627", "04379243"), models=("evolt", "volt"), views=(1, 3),
                depths=(SMALL_ENC_LAYERS,), repeat=None, steps=3, train=train, time_cap=None,
                analysis_objects=4, qualitative_views=(1, 3), eval_batch=2, fscore_workers=1, workers=1,
                progress=False, budget_minutes=1.0)
    return PaperPlan(**{**base, **fields})


def measure_costs(models: Sequence[str] = PAPER_MODELS, views: tuple[int, int] = (8, 16),
                  repeats: int = 3, bf16: bool | None = None) -> dict[str, dict[str, float]]:
    """Measure the cost table: per model, CPU seconds (``time.process_time``, so other jobs' load does not
    count; the caller chooses the thread count, ``volt3d paper --measure-costs`` uses one) of a training
    step of the runs' batch (:func:`train_recipe` of :data:`TRAIN`) at ``views``, interpolated to their
    mean training view count, plus decoding (``LOAD_CPU_S`` a view); and of fp32 inference per view (batch
    4 × 24 views). The step runs under bf16 autocast where ``bf16`` (default: where
    :func:`volt3d.fast.bf16_supported`, as training does), else in fp32: emulated bf16 is many times
    slower than the fp32 the engine falls back to.
    Synthetic inputs; the median of ``repeats`` after one warm-up."""
    if bf16 is None:
        from volt3d.fast import bf16_supported

        bf16 = bf16_supported()
    return {name: _model_costs(name, views, repeats, bf16) for name in models}


def _model_costs(name: str, views: tuple[int, int], repeats: int, bf16: bool) -> dict[str, float]:
    """The training step is :class:`volt3d.step.TrainingStep`, the one the runs take (augmentation, loss,
    clipping, weight-decay groups, fused AdamW), on :func:`volt3d.step.synthetic_batch` batches."""
    import torch

    from volt3d.distributed import DistInfo
    from volt3d.fast import to_channels_last
    from volt3d.models import create_model
    from volt3d.recipe import load_train_config, preprocess_config
    from volt3d.step import TrainingStep, synthetic_batch

    def cpu(fn, *args) -> float:
        fn(*args)
        times = []
        for _ in range(repeats):
            t = time.process_time()
            fn(*args)
            times.append(time.process_time() - t)
        return float(np.median(times))

    torch.manual_seed(0)
    cfg = load_train_config(None, None, {**TRAIN, "preset": "small", "model": name, "bf16": bf16})
    b, mean_m = cfg.batch_size, sum(cfg.n_views_range) / 2
    model = create_model(name, "small").train()
    if cfg.channels_last:
        to_channels_last(model, three_d=False)
    step = TrainingStep.build(model, cfg, DistInfo(), input_size=model.input_size)
    pre = preprocess_config(cfg, model.input_size)
    c = [cpu(step, [synthetic_batch(b, m, pre.crop_size, preprocess=pre)], cfg.lr) for m in views]
    train = c[0] + (c[1] - c[0]) * (mean_m - views[0]) / (views[1] - views[0]) + LOAD_CPU_S * b * mean_m
    model.eval()
    side = model.input_size
    with torch.inference_mode():
        infer = cpu(model, torch.randn(4, 24, 3, side, side)) / 96
    return {"train_cpu_s": train, "infer_cpu_s": infer}
