"""``volt3d paper``: the paper's tables, figures and claims on the procedural benchmark (argument parsing
only; the plan is ``volt3d.paper``)."""

from __future__ import annotations

import argparse
import shlex

DESCRIPTION = """\
Reproduce the paper on the procedural benchmark, resumably: read (or first generate) the procedural
data at --data (generator v2; per category the first 1,000 training, 30 val and 100 test objects of the
set of --per-category objects, seed 0; its sha256 is recorded); train VolT, VolT+, EVolT,
Pix2Vox-A, Pix2Vox++/A, 3D-R2N2 and AttSets (small presets) for the same number of steps with the same
recipe; evaluate each on 20 test objects per category at 1,2,3,4,5,8,12,16,20,24 views (threshold
chosen on val; IoU, F-Score@1%);
the depth ablation (VolT and EVolT with 2, 4, 6, 8 encoder blocks), one EVolT repeat with seed 1
(run-to-run noise), every model on the real ShapeNet objects (sim-to-real), the divergence analysis VolT vs
EVolT, the qualitative figure. Writes Tables 1-3, the figures, paper.json and the verdict on claims
C1-C5 into --results, and --doc. A finished run is skipped, an interrupted one resumes: rerun the
same command after a stop."""

EPILOG = """\
runs (for --only): volt volt_plus evolt pix2vox_a pix2vox_pp_a r2n2 attsets volt-L2 volt-L6 volt-L8
evolt-L2 evolt-L6 evolt-L8 evolt-seed1 (the L4 ablation runs are the main VolT and EVolT runs);
--only executes them in the order given.

The budget sets the steps per run from the cost table in volt3d.paper (measured on a 2-core Xeon), so
one budget gives the same runs on any machine; each run also stops at 1.5x its planned time, which
the results then report. Examples:
  volt3d paper --out runs/paper --results results/paper            # what `make paper` runs
  volt3d paper --budget-minutes 60 --out runs/paper60 --results results/paper60 --doc ''
  volt3d paper --steps 3000 --out runs/paper3k --results results/paper3k --doc ''
  volt3d paper --quick --out /tmp/p --results /tmp/p/results --doc /tmp/p/paper-results.md
"""


def _command(args: argparse.Namespace) -> str:
    """The command line that reproduces ``args`` (recorded in the results)."""
    parts = ["volt3d", "paper"]
    keys = ("out", "results", "doc", "steps", "real_data") + (() if args.quick else
                                                               ("data", "budget_minutes", "per_category",
                                                                "workers", "time_cap", "accept_data"))
    for key in keys:
        value = getattr(args, key)
        if value is not None:
            parts += ["--" + key.replace("_", "-"), *map(str, value if isinstance(value, list) else [value])]
    parts += [f"--{k}" for k in ("quick",) if getattr(args, k)]
    return shlex.join(parts)  # not --only or --report: the results are the plan's, whichever session ran what


def cmd_paper(args: argparse.Namespace) -> int:
    from volt3d.paper import PaperPlan, paper_plan, plan_runs, quick_plan, run_plan

    for key in ("data_root", "budget_minutes", "per_category"):
        arg = "data" if key == "data_root" else key
        if getattr(args, arg) is None:
            setattr(args, arg, getattr(PaperPlan, key))
    from volt3d.cli import check_paths

    check_paths(args, out="output directory", results="output directory")
    fields = dict(out=args.out, results=args.results, doc=args.doc or None, real_root=args.real_data,
                  progress=not args.quiet)  # its stage lines are a log: kept when not a terminal
    if args.quick:
        plan = quick_plan(**fields, **({"steps": args.steps} if args.steps else {}))
    else:
        cap = {} if args.time_cap is None else {"time_cap": args.time_cap or None}
        cap |= {"accept_data": tuple(args.accept_data)} if args.accept_data else {}
        plan = paper_plan(budget_minutes=args.budget_minutes, per_category=args.per_category,
                          steps=args.steps, workers=args.workers, data_root=args.data, **cap, **fields)
    if args.measure_costs:
        import torch

        from volt3d.fast import bf16_supported
        from volt3d.paper import INFER_CPU_S, TRAIN_CPU_S, measure_costs

        torch.set_num_threads(1)  # CPU seconds of one thread: what the cost table holds
        bf16 = bf16_supported()
        print(f"training steps in {'bf16 autocast' if bf16 else 'fp32 (no native bf16 on this CPU)'}; the "
              "table in parentheses was measured in bf16 autocast", flush=True)
        print("| model | train CPU-s / step (table) | inference CPU-s / view (table) |\n|---|---|---|")
        for name, c in measure_costs(plan.models, bf16=bf16).items():
            print(f"| {name} | {c['train_cpu_s']:.3f} ({TRAIN_CPU_S.get(name)}) | {c['infer_cpu_s']:.4f} "
                  f"({INFER_CPU_S.get(name)}) |", flush=True)
        return 0
    if args.dry_run:
        from volt3d.paper import estimate

        est = estimate(plan)
        total = sum(est.values()) / 60
        print(f"{len(plan_runs(plan))} runs of {plan.steps} steps; about {total:.1f} min on two idle cores")
        for stage, seconds in est.items():
            print(f"  {stage:<24} {seconds / 60:6.1f} min")
        return 0
    run_plan(plan, only=[] if args.report else args.only, command=_command(args))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``volt3d paper``."""
    p = subparsers.add_parser("paper", help="reproduce the paper's tables, figures and claims (make paper)",
                              description=DESCRIPTION, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/paper", metavar="DIR",
                   help="runs and the generated dataset (default runs/paper)")
    p.add_argument("--results", default="results/paper", metavar="DIR",
                   help="tables, figures, paper.json, claims.md (default results/paper; committed)")
    p.add_argument("--doc", default="docs/paper-results.md", metavar="FILE.md",
                   help="the document with our numbers beside the paper's (default docs/paper-results.md; "
                        "'' for none)")
    # Defaults None: the plan's own (volt3d.paper.PaperPlan), read when the command runs, so that building
    # the parser imports nothing heavy.
    p.add_argument("--data", default=None, metavar="ROOT",
                   help="the procedural data (default data/procedural-13-v2; generated there if absent, "
                        "about 35 min on two cores, outside the budget)")
    p.add_argument("--budget-minutes", type=float, default=None, metavar="M",
                   help="time for the whole reproduction on two idle cores, over as many sessions as it "
                        "takes; sets the steps per run (default 360: 2,000 steps)")
    p.add_argument("--per-category", type=int, default=None, metavar="N",
                   help="objects per category of the set the data is drawn from (default 2858, ShapeNet's "
                        "size; its split places each object)")
    p.add_argument("--steps", type=int, default=None, metavar="S",
                   help="optimiser steps per run instead of the budget's")
    p.add_argument("--time-cap", type=float, default=None, metavar="X",
                   help="stop a run after X times its planned time (default 1.5); 0: no cap. The plan is "
                        "timed by a cost table measured with native bf16: on a machine without it (training "
                        "falls back to fp32, about 2x slower) use 0, or the cap stops runs early and, since "
                        "the LR schedule follows the elapsed fraction of the cap, changes their schedule")
    p.add_argument("--accept-data", nargs="+", default=None, metavar="SHA256",
                   help="count run records made on data with these checksums (or prefixes) as made on this "
                        "data, e.g. the same generator on another CPU; without it such a record is refused. "
                        "The document names the runs and both checksums")
    p.add_argument("--only", nargs="+", default=None, metavar="NAME",
                   help="execute only these runs now, in this order (see below); finished others still "
                        "enter the tables")
    p.add_argument("--report", action="store_true",
                   help="train and evaluate nothing: write the results and the document from the runs "
                        "finished so far (the document says which are missing)")
    p.add_argument("--real-data", default="../shared/data/shapenet-r2n2-real", metavar="ROOT",
                   help="real ShapeNet objects in the R2N2 layout, scored only (default "
                        "../shared/data/shapenet-r2n2-real, beside the checkout; skipped if absent)")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="processes for data generation (default 2)")
    p.add_argument("--quick", action="store_true",
                   help="a tiny plan for tests: 2 categories x 5 objects, EVolT and VolT, 3 steps, 1 and 3 "
                        "views")
    p.add_argument("--dry-run", action="store_true",
                   help="print the plan's stages and their estimated times; run nothing")
    p.add_argument("--measure-costs", action="store_true",
                   help="measure the cost table (single-thread CPU seconds per training step and per "
                        "inference view of each model, synthetic inputs; about 3 min) and print it beside "
                        "the table in volt3d.paper; run nothing else")
    p.set_defaults(func=cmd_paper)
