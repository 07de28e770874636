"""``volt3d train | evaluate | analyze | report | demo``: argument parsing only; each calls the library."""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import time
from pathlib import Path

from volt3d import DEFAULT_MODEL

logger = logging.getLogger("volt3d.cli")

# volt3d.evaluation.EVAL_VIEWS, repeated so that building the parser does not import torch.
EVAL_VIEWS = (1, 2, 3, 4, 5, 8, 12, 16, 20, 24)

TRAIN_EPILOG = """\
Configuration, in order: the training preset named by --preset (small | paper), the run's saved
config.json when resuming, --config FILE.yaml, the flags above, then KEY=VALUE overrides. Each value
takes the type of its key (volt3d config keys lists them all, with their types, defaults and
meanings): out_dir=0123 stays the text '0123'; lists as [1,8]; none for an optional key.
Dotted keys reach into mappings: model_overrides.enc_layers=6, preprocess.horizontal_flip=false.
--print-config prints the resolved configuration (as config.yaml) and exits.
Under torchrun (torchrun --nproc_per_node N -m volt3d.cli train ...) the run uses DDP, each process on
the GPU of its LOCAL_RANK (with --device auto).
"""


def _views(text: str) -> list[int]:
    try:
        views = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected view counts like 1,2,24, found {text!r}") from None
    if not views or min(views) < 1:
        raise argparse.ArgumentTypeError(f"view counts must be >= 1, found {text!r}")
    return views


def _train_config(args: argparse.Namespace):
    from volt3d.config import apply_overrides, parse_pairs, read_config_file
    from volt3d.domains import ConfigError
    from volt3d.recipe import TrainConfig, load_train_config, train_config

    flags = {"model": args.model, "preset": args.preset, "data_root": args.data, "out_dir": args.out,
             "split_file": args.split_file, "epochs": args.epochs, "max_steps": args.max_steps,
             "time_budget_minutes": args.time_budget, "device": args.device, "threads": args.threads,
             "num_workers": args.workers}
    flags = {k: v for k, v in flags.items() if v is not None}
    if not args.progress:
        flags["progress"] = False
    pairs = parse_pairs(args.overrides)
    in_file = read_config_file(args.config) if args.config else {}
    out = args.out or pairs.get("out_dir") or in_file.get("out_dir")
    if out is None and not args.print_config:
        raise ValueError("no run directory: pass --out RUN (e.g. --out runs/evolt)")
    saved = Path(out) / "config.json" if out else None
    if args.resume and saved is not None and saved.is_file():
        base = _saved_config(saved, TrainConfig, apply_overrides)
    else:
        base = None
        if args.preset is not None:
            base = train_config(args.preset)
    try:
        cfg = load_train_config(base, args.config, {**flags, **pairs})
    except ConfigError as e:
        if e.key in flags and e.key not in pairs and e.where_text is None:
            raise e.where(FLAGS[e.key]) from None
        raise
    if not cfg.data_root and not args.print_config:
        raise ValueError("no data root: pass --data ROOT (a ShapeNet-R2N2 layout, e.g. written by "
                         "volt3d data generate)")
    return cfg


# The TrainConfig keys that `volt3d train` flags set: an error in one names the flag.
FLAGS = {"model": "--model", "preset": "--preset", "data_root": "--data", "out_dir": "--out",
         "split_file": "--split-file", "epochs": "--epochs", "max_steps": "--max-steps",
         "time_budget_minutes": "--time-budget", "device": "--device", "threads": "--threads",
         "num_workers": "--workers"}


def _saved_config(path: Path, config_class, apply_overrides):
    """The configuration a run saved (``RUN/config.json``), the base of ``--resume``; errors name the file."""
    from volt3d.domains import ConfigError

    try:
        saved = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path} is not valid JSON ({e}): the run's saved configuration is damaged; restore "
                         "it (its config.yaml holds the same) or train into a new --out") from None
    if not isinstance(saved, dict):
        raise ValueError(f"{path}: expected a mapping of config keys, found {type(saved).__name__}")
    try:
        return apply_overrides(config_class(), saved)
    except ConfigError as e:
        raise e.where(f"{path}: key {e.key!r}") from None
    except KeyError as e:
        raise KeyError(f"{path}: {e.args[0]}") from None


_NOT_RECORDED = ("func", "command", "debug", "verbose", "quiet", "progress", "print_config")


def _command(name: str, args: argparse.Namespace, positional: tuple[str, ...] = ()) -> str:
    """The command line that reproduces ``args`` (written to the run's command.txt)."""
    parts = ["volt3d", name]
    for key, value in vars(args).items():
        if key in _NOT_RECORDED or key.startswith("_") or value is None or value is False:
            continue
        if key in positional:
            parts += [str(v) for v in (value if isinstance(value, list) else [value])]
            continue
        flag = "--" + key.replace("_", "-")
        if value is True:
            parts.append(flag)
        elif isinstance(value, list):
            parts += [flag, ",".join(str(v) for v in value)]
        else:
            parts += [flag, str(value)]
    return shlex.join(parts)


def _threads(args: argparse.Namespace) -> None:
    from volt3d.threads import configure_threads

    configure_threads(getattr(args, "threads", None))


def cmd_train(args: argparse.Namespace) -> int:
    args.resume = args.resume or args.resume_from is not None
    cfg = _train_config(args)
    if args.print_config:
        import yaml

        from volt3d.config import to_dict

        print(yaml.safe_dump(json.loads(json.dumps(to_dict(cfg))), sort_keys=False), end="")
        return 0
    from volt3d.engine import train

    command = _command("train", args, positional=("overrides",))
    run = train(cfg, resume=args.resume, resume_from=args.resume_from or "last", overwrite=args.overwrite,
                command=command)
    print(f"run directory: {run}")
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from volt3d.cli import check_counts, check_paths
    from volt3d.evaluation import eval_dir, evaluate

    check_counts(args, "val_views", "batch_size", "fscore_max_objects")
    check_paths(args, data="directory", split_file="file")
    _threads(args)
    results = evaluate(args.checkpoint, args.data, split_file=args.split_file, views=args.views, out=args.out,
                       val_views=args.val_views, batch_size=args.batch_size, num_workers=args.workers,
                       device=args.device, bf16=args.bf16, fscore_max_objects=args.fscore_max_objects,
                       fscore_workers=args.fscore_workers, progress=args.progress,
                       store_threshold=args.store_threshold)
    out = args.out or eval_dir(args.checkpoint)
    print(f"{args.checkpoint}: threshold {results['threshold']} (chosen on {results['threshold_source']}); "
          f"wrote {out}/results.json and results.md")
    return 0


def cmd_analyze(args: argparse.Namespace) -> int:
    from volt3d.analysis import analysis_dir, analyze_checkpoints

    if args.legacy_checkpoints:
        from volt3d.cli import logger

        logger.warning("a checkpoint given without --checkpoint is deprecated and will be an error in the "
                       "next release: use volt3d analyze --checkpoint CKPT [CKPT ...]")
    checkpoints = [*(args.checkpoint or []), *args.legacy_checkpoints] or [DEFAULT_MODEL]
    from volt3d.cli import check_counts, check_paths

    check_counts(args, "objects", "views", "batch_size")
    check_paths(args, data="directory", split_file="file", out="output directory")
    _threads(args)
    out = Path(args.out) if args.out else analysis_dir(checkpoints)
    result = analyze_checkpoints(checkpoints, args.data, out, device=args.device, split_file=args.split_file,
                                 n_objects=args.objects, n_views=args.views, batch_size=args.batch_size,
                                 progress=args.progress)
    for lab, entry in result["models"].items():
        if "divergence" in entry and entry["divergence"] is None:  # e.g. the default, VTT with pooled mixing
            print(f"{lab}: no view-to-view attention (its views are fused without it): no divergence or "
                  "attention figure for it")
    print(f"wrote {len(result['figures'])} figures and analysis.json to {out}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from volt3d.cli import check_paths
    from volt3d.report import write_report

    check_paths(args, out="output directory")
    out = Path(args.out) if args.out else (Path(args.runs[0]) if len(args.runs) == 1 else Path("report"))
    print(f"report: {write_report([Path(r) for r in args.runs], out)}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from volt3d.cli import check_paths
    from volt3d.demo import run_demo

    check_paths(args, out="output directory")
    _threads(args)
    t = time.perf_counter()
    report = run_demo(Path(args.out), per_category=args.per_category, steps=args.steps, minutes=args.minutes,
                      workers=args.workers, seed=args.seed, views=args.views, threads=args.threads,
                      device=args.device, unseen_per_category=args.unseen, progress=args.progress)
    results = json.loads((Path(args.out) / "evolt-small" / "eval" / "results.json").read_text())
    m = str(max(args.views))
    print(f"EVolT-small, test IoU at {m} views: {results['per_view'][m]['iou']:.4f} (threshold "
          f"{results['threshold']} chosen on val), F-Score@1%: {results['per_view'][m]['fscore']:.4f}")
    for name, what in (("demo-evolt-small", "the demo's model"),
                       ("pretrained-evolt-small", "the shipped evolt-small (docs/pretrained.md)")):
        path = Path(args.out) / "compare" / name / "eval" / "results.json"
        if path.is_file():
            r = json.loads(path.read_text())["per_view"][m]
            print(f"{what} on {r['n']} objects unseen by both: IoU {r['iou']:.4f}, "
                  f"F-Score@1% {r['fscore']:.4f}")
    print(f"demo finished in {(time.perf_counter() - t) / 60:.1f} min; report: {report}")
    return 0


DESCRIPTIONS = {
    "train": ("train a registered model on a ShapeNet-R2N2-layout root",
              "Train a model (volt, evolt, volt_plus, pix2vox_*, r2n2, attsets). Writes RUN/config.json, "
              "config.yaml, command.txt, metrics.jsonl, tensorboard/, checkpoints/best (by val IoU) and "
              "checkpoints/last, both with optimiser and RNG state (for --resume, --resume-from best). A "
              "RUN that holds a run is refused unless --resume or --overwrite says what to do with it."),
    "evaluate": ("the field's protocol: threshold on val, IoU and F-Score@1%% on test",
                 "Choose the threshold on val (the argmax of mean val IoU over 0.2, 0.3, 0.4, 0.5), apply "
                 "it to test with the first M renderings of each object for each M in --views: IoU "
                 "(sample-weighted and class mean), the max over thresholds (labelled: it peeks at test), "
                 "F-Score@1%, per category. Writes results.json and results.md; the checkpoint is left "
                 "as it is (--store-threshold writes the val threshold into its meta.json)."),
    "analyze": ("view divergence, attention maps, IoU vs views, qualitative figure",
                "For one or more checkpoints (e.g. VolT and EVolT side by side): divergence D per encoder "
                "layer over random test objects (Fig. 5), its KDE (supplement), attention heatmaps (Fig. 4), "
                "IoU and F-score vs views (from each run's evaluation), a qualitative figure; PNGs and "
                "analysis.json."),
    "report": ("report.html and report.md of one or more runs",
               "Tables (from each run's evaluation), figures (RUN/analysis), training curves, the configs "
               "and the commands of the runs, in one self-contained HTML file and a Markdown file."),
    "demo": ("the whole job on a procedural dataset (what `make demo` runs)",
             "Generate a procedural ShapeNet (13 categories), check it, train EVolT-small for a fixed "
             "number of steps, evaluate at 1..24 views, analyze, export one test reconstruction, write the "
             "report. Steps already done are skipped, so a rerun resumes."),
}


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``train``, ``evaluate``, ``analyze``, ``report`` and ``demo``."""
    _add_train(subparsers)
    _add_evaluate(subparsers)
    _add_analyze(subparsers)
    _add_report(subparsers)
    _add_demo(subparsers)


def _parser(subparsers: argparse._SubParsersAction, name: str, func, **kw) -> argparse.ArgumentParser:
    """The subcommand ``name`` (help from :data:`DESCRIPTIONS`, ``--threads`` but for ``report``)."""
    from volt3d.cli import THREADS_HELP

    short, long = DESCRIPTIONS[name]
    p = subparsers.add_parser(name, help=short, description=long, **kw)
    if name != "report":
        p.add_argument("--threads", type=int, default=None, metavar="N", help=THREADS_HELP)
    p.set_defaults(func=func)
    return p


def _add_train(subparsers: argparse._SubParsersAction) -> None:
    from volt3d.cli import DATA_HELP, DEVICE_HELP

    p = _parser(subparsers, "train", cmd_train, epilog=TRAIN_EPILOG,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default=None, help="registered model name (default evolt)")
    p.add_argument("--preset", default=None, choices=("small", "paper"),
                   help="model and training preset (default small)")
    p.add_argument("--data", default=None, metavar="ROOT", help=DATA_HELP)
    p.add_argument("--split-file", default=None, metavar="JSON",
                   help="ShapeNet.json-format split (default ROOT/ShapeNet.json, else the standard split)")
    p.add_argument("--out", default=None, metavar="RUN", help="run directory, e.g. runs/evolt (required)")
    p.add_argument("--epochs", type=int, default=None, metavar="E")
    p.add_argument("--max-steps", type=int, default=None, metavar="S", help="stop after S optimiser steps")
    p.add_argument("--time-budget", type=float, default=None, metavar="MINUTES",
                   help="stop cleanly after MINUTES (the LR schedule follows the budget), then validate")
    p.add_argument("--config", default=None, metavar="FILE.yaml", help="YAML mapping of TrainConfig keys")
    p.add_argument("--resume", action="store_true", help="continue exactly from RUN/checkpoints/last")
    p.add_argument("--resume-from", default=None, choices=("last", "best"),
                   help="continue exactly from RUN/checkpoints/last or best (implies --resume; best is "
                        "the way on when last is damaged; the run goes on from best's step)")
    p.add_argument("--overwrite", action="store_true",
                   help="RUN holds a run: delete it (checkpoints, metrics, config, eval, analysis) and start "
                        "afresh; without --resume or --overwrite, a RUN holding a run is refused")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="DataLoader worker processes (default 2; the num_workers key)")
    p.add_argument("--device", default=None, help=DEVICE_HELP)
    p.add_argument("--print-config", action="store_true",
                   help="print the resolved configuration (YAML, as RUN/config.yaml) and exit")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="TrainConfig overrides (see below)")


def _add_evaluate(subparsers: argparse._SubParsersAction) -> None:
    from volt3d.cli import CHECKPOINT_HELP, DATA_HELP, DEVICE_HELP, WORKERS_HELP, deprecated_alias

    p = _parser(subparsers, "evaluate", cmd_evaluate)
    p.add_argument("--checkpoint", default=DEFAULT_MODEL, metavar="CKPT", help=CHECKPOINT_HELP)
    p.add_argument("--data", required=True, metavar="ROOT", help=DATA_HELP)
    p.add_argument("--split-file", default=None, metavar="JSON", help="default ROOT/ShapeNet.json")
    p.add_argument("--views", type=_views, default=list(EVAL_VIEWS), metavar="1,2,...",
                   help=f"view counts (default {','.join(map(str, EVAL_VIEWS))})")
    p.add_argument("--val-views", type=int, default=None, help="views for the val threshold (default max)")
    p.add_argument("--out", default=None, metavar="DIR", help="output directory (default RUN/eval)")
    p.add_argument("--batch-size", type=int, default=8, help="objects per forward pass (default 8)")
    p.add_argument("--workers", type=int, default=2, metavar="N", help=WORKERS_HELP)
    deprecated_alias(p, "--num-workers", "--workers", type=int)
    p.add_argument("--fscore-workers", type=int, default=2, help="processes computing F-scores (default 2)")
    p.add_argument("--fscore-max-objects", type=int, default=None, metavar="N",
                   help="F-score on the first N test objects only (recorded as fscore_n)")
    p.add_argument("--device", default="auto", help=DEVICE_HELP)
    p.add_argument("--bf16", action="store_true", help="bf16 autocast")
    p.add_argument("--store-threshold", action="store_true",
                   help="write the threshold chosen on val into the checkpoint's meta.json (what "
                        "reconstruct and the app use); by default the checkpoint is left as it is")


def _add_analyze(subparsers: argparse._SubParsersAction) -> None:
    from volt3d.cli import DATA_HELP, DEVICE_HELP

    p = _parser(subparsers, "analyze", cmd_analyze)
    p.add_argument("--checkpoint", nargs="+", default=None, metavar="CKPT",
                   help="one or more checkpoints, run directories or shipped model names, compared side by "
                        "side (default the shipped default model)")
    p.add_argument("legacy_checkpoints", nargs="*", metavar="CKPT", help=argparse.SUPPRESS)
    p.add_argument("--data", required=True, metavar="ROOT", help=DATA_HELP)
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output directory for the PNGs and JSON (default RUN/analysis for one checkpoint, "
                        "./analysis for several)")
    p.add_argument("--split-file", default=None, metavar="JSON", help="default ROOT/ShapeNet.json")
    p.add_argument("--objects", type=int, default=100, help="random test objects for D (default 100)")
    p.add_argument("--views", type=int, default=24, help="views per object (default 24)")
    p.add_argument("--batch-size", type=int, default=4, help="objects per forward pass (default 4)")
    p.add_argument("--device", default="auto", help=DEVICE_HELP)


def _add_report(subparsers: argparse._SubParsersAction) -> None:
    p = _parser(subparsers, "report", cmd_report)
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run directories")
    p.add_argument("--out", default=None, metavar="DIR", help="default: the run (one run), else ./report")


def _add_demo(subparsers: argparse._SubParsersAction) -> None:
    from volt3d.cli import DEVICE_HELP
    from volt3d.demo import DEMO_CAP_MINUTES, DEMO_STEPS, UNSEEN_PER_CATEGORY

    p = _parser(subparsers, "demo", cmd_demo)
    p.add_argument("--out", default="runs/demo", metavar="DIR", help="default runs/demo")
    p.add_argument("--per-category", type=int, default=40, help="objects per category (default 40)")
    p.add_argument("--steps", type=int, default=DEMO_STEPS,
                   help=f"training steps (default {DEMO_STEPS}): the result does not depend on the load")
    p.add_argument("--minutes", type=float, default=DEMO_CAP_MINUTES,
                   help=f"cap on the training minutes, a safety net on a busy machine "
                        f"(default {DEMO_CAP_MINUTES:g})")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="processes for generation and loading (default 2)")
    p.add_argument("--views", type=_views, default=list(EVAL_VIEWS), metavar="1,2,...",
                   help="evaluation view counts")
    p.add_argument("--unseen", type=int, default=UNSEEN_PER_CATEGORY, metavar="N",
                   help=f"objects per category on which the demo's model is compared with the shipped "
                        f"evolt-small (default {UNSEEN_PER_CATEGORY}; 0: no comparison)")
    p.add_argument("--device", default="auto", help=DEVICE_HELP)
    p.add_argument("--seed", type=int, default=0)
