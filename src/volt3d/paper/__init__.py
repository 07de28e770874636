"""The paper's evidence regenerated on the procedural benchmark (``volt3d paper``, ``make paper``).

A plan of runs, executed in order and resumable: generate ``procedural-13`` (13 categories × N objects,
70/10/20, seed 0; the sha256 of its bytes is recorded); train VolT, VolT+, EVolT, Pix2Vox-A,
Pix2Vox++/A, 3D-R2N2 and AttSets (small presets) under one budget; evaluate each at 1, 2, 3, 4, 5, 8,
12, 16, 20, 24 views with the val-chosen threshold (IoU, F-Score@1 %); the depth ablation (VolT and
EVolT with L ∈ {2, 4, 6, 8} encoder blocks); one EVolT repeat with another seed (run-to-run noise);
every model on the real R2N2 sample; the divergence analysis VolT vs EVolT (Fig. 4, Fig. 5, the
supplement's KDE); the qualitative figure. Then Tables 1-3, the figures, the verdict on each claim
C1-C5 computed from the measured numbers (:func:`verdicts`), and ``docs/paper-results.md``.

The budget is the same for every run: the same number of optimiser steps with the same recipe (the
one chosen on val, ``volt3d.recipe``), training views drawn from 1..24 per step (:data:`TRAIN`: how the
plan departs from that recipe). The number of steps follows from ``budget_minutes``
through the cost table :data:`TRAIN_CPU_S`, so one budget gives the same runs on any machine. A time
cap per run (1.5× its planned time) stops a run on a machine much slower than planned; the
results then say so.

:mod:`~volt3d.paper.plan` holds the plan, the recipe and the cost table; :mod:`~volt3d.paper.runner` executes
it; :mod:`~volt3d.paper.claims` turns the measured numbers into verdicts; :mod:`~volt3d.paper.tables`,
:mod:`~volt3d.paper.figures` and :mod:`~volt3d.paper.document` write the tables, the figures and the
document, :mod:`~volt3d.paper.environment` records where they were measured;
:mod:`~volt3d.paper.priors` scores the shape priors that ignore the images (the floor a system must clear).
Every public name is re-exported here (``from volt3d.paper import X``).
"""

from volt3d.paper.claims import (
    ASSUMED_TOL,
    CLAIMS,
    MIN_TOL,
    PAPER_RANKING,
    changes,
    count_params,
    ranking,
    summarize,
    tolerance,
    verdicts,
)
from volt3d.paper.document import compare_previous, document
from volt3d.paper.environment import changed_outside, environment
from volt3d.paper.figures import figures, plot_bars, plot_depth, plot_reconstructions
from volt3d.paper.plan import (
    DATA_FOUND_S,
    DEPTHS,
    FSCORE_CPU_S,
    GENERATE_CPU_S,
    INFER_CPU_S,
    LOAD_CPU_S,
    PAPER_MODELS,
    PAPER_PARAMS_M,
    PAPER_T2,
    PAPER_T2_MODELS,
    PAPER_T3,
    PAPER_T3_VIEWS,
    REPORT_WALL_S,
    SMALL_ENC_LAYERS,
    TRAIN,
    TRAIN_CPU_S,
    WALL_PER_CPU_S,
    PaperPlan,
    RunSpec,
    estimate,
    label,
    measure_costs,
    paper_plan,
    paper_table2,
    paper_table3,
    plan_runs,
    plan_sizes,
    quick_plan,
    split_sizes,
    steps_for_budget,
    train_recipe,
)
from volt3d.paper.runner import (
    Progress,
    dataset_checksum,
    evaluate_run,
    prepare_data,
    run_config,
    run_plan,
    train_run,
    write_results,
)
from volt3d.paper.tables import markdown_table, tables

__all__ = ["ASSUMED_TOL", "CLAIMS", "DATA_FOUND_S", "DEPTHS", "FSCORE_CPU_S", "GENERATE_CPU_S", "INFER_CPU_S",
           "LOAD_CPU_S", "MIN_TOL", "PAPER_MODELS", "PAPER_PARAMS_M", "PAPER_RANKING", "PAPER_T2",
           "PAPER_T2_MODELS", "PAPER_T3", "PAPER_T3_VIEWS", "PaperPlan", "Progress", "REPORT_WALL_S",
           "RunSpec", "SMALL_ENC_LAYERS", "TRAIN", "TRAIN_CPU_S", "WALL_PER_CPU_S", "changed_outside",
           "changes", "compare_previous", "count_params", "dataset_checksum", "document", "environment",
           "estimate", "evaluate_run", "figures", "label", "markdown_table", "measure_costs", "paper_plan",
           "paper_table2", "paper_table3", "plan_runs", "plan_sizes", "plot_bars", "plot_depth",
           "plot_reconstructions", "prepare_data", "quick_plan", "ranking", "run_config", "run_plan",
           "split_sizes", "steps_for_budget", "summarize", "tables", "tolerance", "train_recipe", "train_run",
           "verdicts", "write_results"]
