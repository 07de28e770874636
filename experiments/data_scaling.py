"""Issue 11, item 1: in-domain test IoU of EVolT-small at equal steps against the number of training objects.

    python experiments/data_scaling.py --data DATA --out runs/scaling     # resumable

Three training sets drawn from the large procedural set (the first K ids of each category: 56, 400 and
2,000 per category, so 728, 5,200 and 26,000 objects), the same recipe (``docs/recipe.md``) and the same
``--steps`` each; the same val subset (30 per category) for the threshold and the same balanced test subset
(``--test-per-category``) at 24 views; the category mean shape of each training set beside it. Writes
``runs/scaling/scaling.json`` and ``docs/data-scaling.md``.
"""

from __future__ import annotations

import argparse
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
from long_run import chosen_recipe  # noqa: E402

PER_CATEGORY = (56, 400, 2000)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "scaling")
    p.add_argument("--sweep", type=Path, default=SWEEP_RECORD)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--test-per-category", type=int, default=100)
    p.add_argument("--sizes", type=int, nargs="+", default=list(PER_CATEGORY))
    p.add_argument("--doc", type=Path, default=ROOT / "docs" / "data-scaling.md")
    args = p.parse_args()

    from volt3d.engine import train
    from volt3d.evaluation import evaluate
    from volt3d.paper.priors import prior_baselines
    from volt3d.recipe import load_train_config

    recipe = chosen_recipe(args.sweep)
    path = args.out / "scaling.json"
    record = load_record(path) or {"runs": {}}
    record.update(machine=machine(), recipe=recipe, steps=args.steps, command=" ".join(sys.argv))
    for k in args.sizes:
        name = f"train{k}"
        if name in record["runs"]:
            continue
        split = subset_split(
            args.data, args.out / f"split-{name}.json", train=k, val=30, test=args.test_per_category
        )
        run = args.out / name
        cfg = load_train_config(
            None,
            None,
            {
                **BASE,
                **recipe,
                "model": "evolt",
                "data_root": str(args.data),
                "split_file": str(split),
                "out_dir": str(run),
                "max_steps": args.steps,
                "epochs": 10_000,
                "val_every": 10_000,
                "val_every_steps": 1000,
                "seed": 0,
            },
        )
        print(f"[{time.strftime('%H:%M:%S')}] {name}: {split_sizes(split)} (load {load_avg()})", flush=True)
        t0, load0 = time.perf_counter(), load_avg()
        train(cfg, resume=True, command=f"experiments/data_scaling.py ({name})")
        minutes = (time.perf_counter() - t0) / 60
        ev = evaluate(
            run / "checkpoints" / "best",
            args.data,
            split_file=split,
            views=(24,),
            out=run / "eval",
            bf16=True,
            progress=False,
            fscore_max_objects=390,
        )
        pri = prior_baselines(args.data, split_file=split)
        r24 = ev["per_view"]["24"]
        record["runs"][name] = {
            "train_objects": split_sizes(split)["train"],
            "per_category": k,
            "minutes": round(minutes, 2),
            "load_start": load0,
            "curve": val_curve(run),
            "objects_per_s": train_speed(run),
            "test_iou": r24["iou"],
            "test_iou_class_mean": r24["iou_class_mean"],
            "fscore": r24["fscore"],
            "fscore_n": r24["fscore_n"],
            "test_n": r24["n"],
            "category_prior": pri["category"]["iou"],
            "global_prior": pri["global"]["iou"],
        }
        save_record(path, record)
    rows = []
    for r in sorted(record["runs"].values(), key=lambda r: r["train_objects"]):
        epochs = args.steps * 16 / r["train_objects"]
        rows.append(
            [
                f"{r['train_objects']:,}",
                f"{epochs:.1f}",
                r["test_iou"],
                r["test_iou_class_mean"],
                r["fscore"],
                max(v for _, v in r["curve"]),
                r["category_prior"],
                r["global_prior"],
                r["load_start"].split()[0],
            ]
        )
    text = [
        "# Data scaling: EVolT-small at equal steps",
        "",
        "Made by `python experiments/data_scaling.py` (`runs/scaling/scaling.json`, copied to",
        "`results/data-scaling/`, has each run's curve and",
        f"command). {args.steps:,} steps of batch 16 each, recipe "
        + ", ".join(f"{k}={v}" for k, v in recipe.items() if k != "model")
        + " (docs/recipe.md). Test: a balanced subset of the large set's test split "
        f"({args.test_per_category} per category), 24 views, threshold chosen on 390 val objects. "
        "F-Score on the first 390 test objects. The priors are computed from each run's own training set.",
        "",
        md_table(
            [
                "training objects",
                "epochs",
                "test IoU",
                "class-mean IoU",
                "F-Score@1%",
                "best val IoU",
                "category prior",
                "global prior",
                "load",
            ],
            rows,
        ),
        "",
        record.get("notes", ""),
    ]
    args.doc.write_text("\n".join(text) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
