"""The demo (``volt3d demo``, ``make demo``): the whole job on a procedural dataset.

Generate a procedural ShapeNet (13 categories) and check it, train EVolT-small for a fixed number of
optimiser steps under the small preset's recipe (:data:`DEMO_TRAIN` holds its departures), evaluate at
1..24 views, score the demo's model and the shipped ``evolt-small`` on objects unseen by both, analyse,
export one test reconstruction and write the report. Each step is skipped when its output exists, so a
rerun resumes. The library is imported inside the functions: the CLI's parser reads this module's
defaults without importing torch.
"""

from __future__ import annotations

import logging
import shlex
import time
from collections.abc import Sequence
from pathlib import Path

logger = logging.getLogger(__name__)

# The demo trains under the small preset's recipe (volt3d.recipe.TrainConfig); its departures:
DEMO_TRAIN = {
    "epochs": 10_000,  # a cap that never binds: the run is budgeted by max_steps and its minutes
}


DEMO_STEPS = 3000
# The training's time cap, so that `make demo` ends within about 12 minutes on each 2-core CPU kind seen here;
# where the 3,000 steps do not fit in it the cap binds and the LR schedule follows its elapsed share (README,
# "Measured demo result", states the steps reached and the time per CPU kind).
DEMO_CAP_MINUTES = 6.0
UNSEEN_PER_CATEGORY = 8


def run_demo(out: Path, *, per_category: int = 40, steps: int = DEMO_STEPS, minutes: float = DEMO_CAP_MINUTES,
             workers: int = 2, seed: int = 0, views: Sequence[int] | None = None, progress: bool = True,
             device: str = "auto", unseen_per_category: int | None = None, **train_overrides) -> Path:
    """The demo's steps, each skipped when its output exists (so a rerun resumes): returns report.html.

    Training is budgeted by optimiser ``steps`` and capped at ``minutes``: on a CPU with native bf16 matmul
    the steps end first and fix the result; on a slower one the cap does, and the LR schedule follows
    the elapsed share of it (``TrainConfig.time_budget_minutes``).
    ``unseen_per_category``: objects per category of the comparison with the shipped model (default
    UNSEEN_PER_CATEGORY; 0: no comparison). ``views``: the evaluation's view counts (default
    ``volt3d.evaluation.EVAL_VIEWS``)."""
    from volt3d.data.check import check_dataset
    from volt3d.data.procedural.generate import generate_dataset
    from volt3d.engine import train
    from volt3d.evaluation import EVAL_VIEWS, eval_dir, evaluate
    from volt3d.recipe import load_train_config

    views = tuple(EVAL_VIEWS if views is None else views)
    out.mkdir(parents=True, exist_ok=True)
    data, run = out / "data", out / "evolt-small"
    step = _stepper()
    step(f"1/6 procedural ShapeNet: 13 categories × {per_category} objects in {data}")
    generate_dataset(data, per_category=per_category, seed=seed, workers=workers, progress=progress)
    problems = check_dataset(data)
    if problems:
        raise RuntimeError(f"generated dataset {data} has {len(problems)} problems, e.g. "
                           + "; ".join(problems[:5]))
    step(f"2/6 train EVolT-small for {steps} steps (at most {minutes:g} min) -> {run}")
    cfg = load_train_config(None, None, {"model": "evolt", "preset": "small", "data_root": str(data),
                                         "out_dir": str(run), "max_steps": steps,
                                         "time_budget_minutes": minutes, "seed": seed,
                                         "num_workers": workers, "progress": progress, "device": device,
                                         **DEMO_TRAIN, **train_overrides})
    train(cfg, resume=True, command=f"volt3d demo --out {shlex.quote(str(out))}")
    best = run / "checkpoints" / "best"
    results = eval_dir(best) / "results.json"
    step(f"3/6 evaluate at {','.join(map(str, views))} views -> {results}")
    if not results.is_file():
        evaluate(best, data, views=views, num_workers=workers, fscore_workers=workers, device=device,
                 progress=progress, store_threshold=True)  # the threshold the comparison and export apply
    unseen = UNSEEN_PER_CATEGORY if unseen_per_category is None else unseen_per_category
    compare = _compare_with_shipped(out, best, per_category, views, workers, progress, step, device=device,
                                    unseen=unseen) if unseen > 0 else []
    step(f"4/6 analyze -> {run / 'analysis'}")
    if not (run / "analysis" / "analysis.json").is_file():
        from volt3d.analysis import analyze_checkpoints

        analyze_checkpoints([best], data, run / "analysis", n_views=max(views), device=device,
                            progress=progress)
    step("5/6 export one test reconstruction")
    _export_example(best, data, run, max(views), device=device)
    step("6/6 report")
    from volt3d.report import write_report

    return write_report([run, *compare], out)


def _compare_with_shipped(out: Path, best: Path, per_category: int, views, workers: int, progress: bool,
                          step, *, device: str = "auto", unseen: int = UNSEEN_PER_CATEGORY) -> list[Path]:
    """Score the demo's model and the shipped ``evolt-small`` on the same objects, unseen by both: the first
    ``unseen`` objects of each category of the shipped model's test split whose index is at least
    ``per_category`` (the demo's objects are indices 0 .. per_category - 1 of the same generator, so with
    the same seed most of them are in the shipped model's training split), at the fewest and the most of
    ``views``. Each model keeps its own val threshold. Returns the two run-like directories
    (``eval/results.json``, ``command.txt``) for the report; none without a shipped model."""
    import warnings

    from volt3d.checkpoint import resolve, shipped_data
    from volt3d.data.procedural.generate import generate_objects, split_indices
    from volt3d.data.procedural.shapes import FAMILIES
    from volt3d.evaluation import evaluate

    try:
        resolve("evolt-small")
    except FileNotFoundError as e:
        logger.warning(f"no shipped model to compare with: {e}")
        return []
    data, (n, seed, generator) = out / "unseen", shipped_data()
    dirs = {"demo-evolt-small": best, "pretrained-evolt-small": "evolt-small"}
    step(f"3/6 the demo's model and the shipped evolt-small on {unseen} unseen objects per category")
    if not (data / "ShapeNet.json").is_file():
        generate_objects(data, {t: [i for i in split_indices(n, seed, t, "test") if i >= per_category]
                                [:unseen] for t in FAMILIES}, seed, generator)
    views = sorted({min(views), max(views)})  # 1 and 24: the figures quoted; all ten took 3.2 of 12.9 min
    for name, ckpt in dirs.items():
        d = out / "compare" / name
        if not (d / "eval" / "results.json").is_file():
            with warnings.catch_warnings():  # no val objects here: each model keeps its own val threshold
                warnings.simplefilter("ignore", RuntimeWarning)
                evaluate(ckpt, data, views=views, out=d / "eval", num_workers=workers, fscore_workers=workers,
                         device=device, progress=progress)
            (d / "command.txt").write_text(f"volt3d evaluate --checkpoint {ckpt} --data {data} "
                                           f"--views {','.join(map(str, views))}\n")
    return [out / "compare" / name for name in dirs]


def _stepper():
    start = time.perf_counter()

    def step(msg: str) -> None:
        logger.info(f"[{(time.perf_counter() - start) / 60:5.1f} min] {msg}")
    return step


def _export_example(checkpoint: Path, data: Path, run: Path, n_views: int, *, device: str = "auto") -> Path:
    """The first test object's reconstruction from its first ``n_views`` renders: a .glb mesh (via
    ``volt3d.inference``) and the probabilities as .npy."""
    import numpy as np

    from volt3d.data.r2n2 import load_split, rendering_dir, rendering_names, split_items

    t, m = split_items(load_split(data / "ShapeNet.json"), "test")[0]
    d = rendering_dir(data, t, m)
    images = [d / n for n in rendering_names(d)[:n_views]]
    from volt3d import inference

    model = inference.load(checkpoint, device=device)
    grid = model.reconstruct(images)
    np.save(run / f"reconstruction_{t}_{m}.npy", grid)
    path = run / f"reconstruction_{t}_{m}.glb"
    try:
        inference.save(grid, path, threshold=model.threshold)
    except ValueError as e:  # e.g. nothing above the threshold: keep the probabilities only
        logger.warning(f"no mesh for test object {t}/{m}: {e}")
        return path.with_suffix(".npy")
    logger.info(f"reconstruction of test object {t}/{m} from {len(images)} views: {path}")
    return path
