"""Issue 11, item 3: EVolT-small trained for an hour or more on the large procedural set, and its report.

    python experiments/long_run.py train  --data DATA --run runs/long/evolt-small   # resumable: rerun it
    python experiments/long_run.py report --data DATA --run runs/long/evolt-small   # docs/long-run.md

``train`` uses the recipe of ``docs/recipe.md`` (stored in ``runs/sweep/sweep.json``; ``--lr`` etc.
override) for ``--steps`` optimiser steps, validating every ``--val-every`` steps on the balanced val subset
(the learning curve; the best of these validations is ``checkpoints/best``). A session that ends kills the
run; the same command continues it from ``checkpoints/last`` bit for bit.

``report`` evaluates ``checkpoints/best`` by the protocol (threshold on val; the test split is read here
only): the whole test split at 1 and 24 views, a balanced test subset (``--test-per-category``) at every view
count, each next to the global and category mean shapes scored on the same objects, and writes the learning
curve and these tables to ``docs/long-run.md`` and ``docs/img/long-run-curve.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import (  # noqa: E402
    BASE,
    DEFAULT_DATA,
    ROOT,
    SWEEP_RECORD,
    load_avg,
    load_record,
    machine,
    md_table,
    save_record,
    split_sizes,
    subset_split,
    train_speed,
    val_curve,
)

VIEWS = (1, 2, 3, 4, 5, 8, 12, 16, 20, 24)


def chosen_recipe(sweep_json: Path) -> dict:
    """The overrides of EVolT's best paper-architecture run in the sweep (by val IoU): the one recipe
    every system here trains under."""
    runs = [
        r
        for r in load_record(sweep_json).get("runs", {}).values()
        if r["overrides"]["model"] == "evolt" and not r.get("ablation")
    ]
    if not runs:
        raise SystemExit(f"{sweep_json}: no sweep runs of evolt; run experiments/recipe_sweep.py first")
    return dict(max(runs, key=lambda r: r["val_iou"])["overrides"])


def cmd_train(args) -> int:
    from volt3d.engine import train
    from volt3d.recipe import load_train_config

    split = subset_split(args.data, args.run.parent / "split-val30.json", train=None, val=30, test=0)
    recipe = {
        **chosen_recipe(args.sweep),  # the one recipe, for VolT too
        **{k: v for k, v in (("lr", args.lr),) if v is not None},
    }
    cfg = load_train_config(
        None,
        None,
        {
            **BASE,
            **recipe,
            "model": args.model,
            "data_root": str(args.data),
            "split_file": str(split),
            "out_dir": str(args.run),
            "max_steps": args.steps,
            "epochs": 10_000,
            "val_every": 10_000,
            "val_every_steps": args.val_every,
            "seed": args.seed,
            "progress": False,
            "log_every": 100,
        },
    )
    record_path = args.run / "long_run.json"
    record = load_record(record_path)
    record.setdefault("sessions", []).append(
        {"start": time.strftime("%Y-%m-%d %H:%M:%S"), "load": load_avg()}
    )
    record.update(
        recipe=recipe,
        steps=args.steps,
        machine=machine(),
        split=split_sizes(split),
        command=" ".join(sys.argv),
    )
    save_record(record_path, record)
    train(cfg, resume=True, command="python " + " ".join(sys.argv))
    record["sessions"][-1]["end"] = time.strftime("%Y-%m-%d %H:%M:%S")
    save_record(record_path, record)
    return 0


def _priors(data: Path, split: Path) -> dict:
    from volt3d.paper.priors import prior_baselines

    return prior_baselines(data, split_file=split)


def cmd_report(args) -> int:
    from volt3d.evaluation import evaluate

    run, data = args.run, args.data
    best = run / "checkpoints" / "best"
    out = run / "eval"
    full = subset_split(data, run.parent / "split-full-test.json", train=None, val=30, test=None)
    sub = subset_split(
        data, run.parent / "split-test100.json", train=None, val=30, test=args.test_per_category
    )
    record = load_record(run / "long_run.json")
    ev = record.setdefault("evaluations", {})
    if "subset" not in ev:
        ev["subset"] = evaluate(
            best, data, split_file=sub, views=VIEWS, out=out / "test-subset", bf16=True, progress=False
        )
        save_record(run / "long_run.json", record)
    if "full" not in ev and not args.subset_only:
        ev["full"] = evaluate(
            best, data, split_file=full, views=(1, 24), out=out / "test-full", bf16=True, progress=False
        )
        save_record(run / "long_run.json", record)
    pri = record.setdefault("priors", {})
    for key, split in (("subset", sub), ("full", full)):
        if key not in pri and key in ev:
            pri[key] = _priors(data, split)
            save_record(run / "long_run.json", record)
    record["curve"] = val_curve(run)
    record["objects_per_s"] = train_speed(run)
    metrics = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    record["train_seconds"] = max((m.get("elapsed_s", 0) for m in metrics), default=None)
    save_record(run / "long_run.json", record)
    write_doc(record, run, args.doc, args.curve_png)
    return 0


def cmd_full_test(args) -> int:
    """The whole test split at 1 and 24 views, of ``--checkpoint`` (default: the shipped model, which is
    the long run's best checkpoint in bf16), with both priors; written into ``--record``. For when the
    run directory is gone (a new machine) but its record and the shipped weights remain."""
    from volt3d.evaluation import evaluate

    full = subset_split(args.data, args.run.parent / "split-full-test.json", train=None, val=30, test=None)
    record = load_record(args.record)
    ev = evaluate(
        args.checkpoint,
        args.data,
        split_file=full,
        views=(1, 24),
        out=args.run.parent / "full-test" / "eval",
        bf16=True,
        progress=False,
    )
    ev["command"] = "python " + " ".join(sys.argv)
    ev["load_end"] = load_avg()
    record.setdefault("evaluations", {})["full"] = ev
    record.setdefault("priors", {})["full"] = _priors(args.data, full)
    save_record(args.record, record)
    for v in ("24", "1"):
        r = ev["per_view"][v]
        print(
            f"{v:>2} views: n {r['n']} IoU {r['iou']:.4f} class-mean {r['iou_class_mean']:.4f}",
            f"F {r['fscore']}",
        )
    pri = record["priors"]["full"]
    print(f"priors: category {pri['category']['iou']:.4f} global {pri['global']['iou']:.4f}")
    return 0


def _curve_png(curve: list, path: Path, refs: dict[str, float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot(
        [s for s, _ in curve], [v for _, v in curve], marker="o", ms=3, label="EVolT-small, val IoU @8 views"
    )
    for (name, v), ls in zip(refs.items(), (":", "--"), strict=False):
        ax.axhline(v, color="grey", ls=ls, label=name)
    ax.set_xlabel("optimiser step (batch 16)")
    ax.set_ylabel("IoU")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _rel(path: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def write_doc(record: dict, run: Path, doc: Path, png: Path) -> None:
    ev, pri = record["evaluations"], record["priors"]
    sub = ev["subset"]
    refs = {
        "category mean shape (test subset)": pri["subset"]["category"]["iou"],
        "global mean shape (test subset)": pri["subset"]["global"]["iou"],
    }
    _curve_png(record["curve"], png, refs)
    names = {c: d["name"] for c, d in sub["per_view"]["24"]["per_category"].items()}
    lines = ["# The long run: EVolT-small on the large procedural set", ""]
    lines += [
        f"Made by `python experiments/long_run.py train` then `... report` (`{_rel(run)}/long_run.json`,",
        "copied to `results/long-run/`, holds",
        "the commands, the machine and every figure below). Recipe: "
        + ", ".join(f"{k}={v}" for k, v in record["recipe"].items() if k != "model")
        + "; the rest as `volt3d.recipe`, with `experiments/common.py` BASE. "
        f"{record['steps']:,} steps of batch 16, validation every 1,000 steps on 390 val objects (30 per "
        "category).",
        "",
    ]
    if record.get("train_seconds"):
        lines += [
            f"Training time: {record['train_seconds'] / 60:.0f} min on this 2-core machine "
            f"(median {record['objects_per_s']:.0f} objects/s).",
            "",
        ]
    lines += [
        "## Learning curve (val IoU at 8 views, best threshold of 0.2-0.5)",
        "",
        f"![learning curve]({Path('img') / png.name})",
        "",
        md_table(["step", "val IoU"], [[s, v] for s, v in record["curve"]]),
        "",
    ]
    if "full" in ev:
        f1, f24 = ev["full"]["per_view"]["1"], ev["full"]["per_view"]["24"]
        lines += [
            "## Whole test split",
            "",
            md_table(
                ["", "objects", "IoU", "class-mean IoU", "F-Score@1%"],
                [
                    ["EVolT-small, 24 views", f24["n"], f24["iou"], f24["iou_class_mean"], f24["fscore"]],
                    ["EVolT-small, 1 view", f1["n"], f1["iou"], f1["iou_class_mean"], f1["fscore"]],
                    [
                        "category mean shape",
                        f24["n"],
                        pri["full"]["category"]["iou"],
                        pri["full"]["category"]["iou_class_mean"],
                        "-",
                    ],
                    [
                        "global mean shape",
                        f24["n"],
                        pri["full"]["global"]["iou"],
                        pri["full"]["global"]["iou_class_mean"],
                        "-",
                    ],
                ],
            ),
            "",
        ]
    rows = [[v, sub["per_view"][str(v)]["iou"], sub["per_view"][str(v)]["fscore"]] for v in VIEWS]
    lines += [
        f"## Per view count (balanced test subset, {sub['per_view']['24']['n']} objects)",
        "",
        f"Threshold {sub['threshold']} chosen on val. Category mean shape on these objects: IoU "
        f"{pri['subset']['category']['iou']:.4f}; global mean shape {pri['subset']['global']['iou']:.4f}.",
        "",
        md_table(["views", "IoU", "F-Score@1%"], rows),
        "",
        "## Per category (test subset, 24 and 1 views, next to the category mean shape)",
        "",
    ]
    rows = []
    for c, d in sub["per_view"]["24"]["per_category"].items():
        one = sub["per_view"]["1"]["per_category"][c]
        prior = pri["subset"]["category"]["per_category"][c]
        rows.append([names[c], d["n"], d["iou"], one["iou"], prior, d["iou"] - prior, d["fscore"]])
    lines += [
        md_table(
            [
                "category",
                "objects",
                "IoU 24 views",
                "IoU 1 view",
                "category prior",
                "24 views − prior",
                "F-Score 24 views",
            ],
            rows,
        ),
        "",
    ]
    lines.append(record.get("notes", ""))
    doc.write_text("\n".join(lines) + "\n")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("command", choices=("train", "report", "full-test"))
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--run", type=Path, default=ROOT / "runs" / "long" / "evolt-small")
    p.add_argument("--sweep", type=Path, default=SWEEP_RECORD)
    p.add_argument(
        "--model", default="evolt", choices=("evolt", "volt"), help="train: the model (recipe: its own)"
    )
    p.add_argument("--steps", type=int, default=30_000)
    p.add_argument("--val-every", type=int, default=1000)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--test-per-category", type=int, default=100)
    p.add_argument("--subset-only", action="store_true", help="report: skip the whole-test evaluation")
    p.add_argument("--doc", type=Path, default=ROOT / "docs" / "long-run.md")
    p.add_argument("--curve-png", type=Path, default=ROOT / "docs" / "img" / "long-run-curve.png")
    p.add_argument("--checkpoint", default="evolt-small", help="full-test: the checkpoint (path or name)")
    p.add_argument("--record", type=Path, default=ROOT / "results" / "long-run" / "long_run.json")
    args = p.parse_args()
    return {"train": cmd_train, "report": cmd_report, "full-test": cmd_full_test}[args.command](args)


if __name__ == "__main__":
    raise SystemExit(main())
