"""Issue 12, item 4: real-object IoU of EVolT-small after each change to the data and the training.

    python experiments/sim_to_real.py        # resumable: finished rows are kept

Rows, each a model trained with the same recipe (``docs/recipe.md``) and the same ``--steps`` on 400
training objects per category (5,200), its checkpoint and threshold chosen on its own procedural val
subset (30 per category), scored on its own procedural test subset (100 per category) and on the seven
real objects of ``../shared/data/shapenet-r2n2-real`` (never trained on, never used to choose):

- ``generator v1``: the large set's first 400 training objects per category; this is the 5,200-object
  run of ``experiments/data_scaling.py`` (same split, recipe and steps), reused, not retrained;
- ``+ shapes``: ``volt3d data generate --shapes v2 --materials v1``;
- ``+ materials``: ``--generator v2`` (v2 shapes and v2 materials);
- ``+ colour``, ``+ backgrounds``, ``+ blur and noise``: the ``+ materials`` data with one group of the
  domain-randomisation options of ``PreprocessConfig`` on (``GROUPS``), so each is measured alone;
- ``+ augmentation``: the same data, with all of them (``AUGMENT``) on.

The v2 sets are generated here (``--train-per-category 400``, seed 0) under ``--work``. Writes
``runs/sim-to-real/sim_to_real.json`` and ``docs/sim-to-real.md``.
"""

from __future__ import annotations

import argparse
import subprocess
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

REAL = ROOT.parent / "shared" / "data" / "shapenet-r2n2-real"
AUGMENT = {
    "hue": 0.1,
    "greyscale_probability": 0.2,
    "background_styles": ["flat", "colour", "gradient", "noise"],
    "blur_sigma": 1.0,
    "pixel_noise_std": 0.02,
}
LABELS = {
    "generator v1": "generator v1",
    "+ shapes": "+ shapes (v2 shapes, v1 materials)",
    "+ materials": "+ materials (v2 shapes and v2 materials)",
    "+ colour": "+ colour jitter only (hue, greyscale)",
    "+ backgrounds": "+ random backgrounds only",
    "+ blur and noise": "+ blur and pixel noise only",
    "+ augmentation": "+ augmentation (v2 data, AUGMENT on)",
}
# the augmentation set measured one group at a time
GROUPS = {
    "+ colour": ("hue", "greyscale_probability"),
    "+ backgrounds": ("background_styles",),
    "+ blur and noise": ("blur_sigma", "pixel_noise_std"),
}
# name -> (generator flags of its data, None for the large v1 set; extra preprocess options)
ROWS = {
    "generator v1": (None, {}),
    "+ shapes": (["--shapes", "v2", "--materials", "v1"], {}),
    "+ materials": (["--generator", "v2"], {}),
    **{name: (["--generator", "v2"], {k: AUGMENT[k] for k in keys}) for name, keys in GROUPS.items()},
    "+ augmentation": (["--generator", "v2"], AUGMENT),
}


def dataset(flags: list[str] | None, work: Path, large: Path) -> Path:
    if flags is None:
        return large
    out = work / ("data-" + "-".join(f.lstrip("-") for f in flags))
    if not (out / "ShapeNet.json").is_file():
        cmd = [sys.executable, "-m", "volt3d.cli", "data", "generate", "--out", str(out)]
        cmd += ["--train-per-category", "400", "--seed", "0", "--workers", "2", "-q", *flags]
        print(f"[{time.strftime('%H:%M:%S')}] {' '.join(cmd[2:])}", flush=True)
        subprocess.run(cmd, check=True)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the large v1 set")
    p.add_argument("--work", type=Path, default=ROOT / "runs" / "sim-to-real")
    p.add_argument("--scaling", type=Path, default=ROOT / "runs" / "scaling", help="data_scaling.py's --out")
    p.add_argument("--real", type=Path, default=REAL)
    p.add_argument("--sweep", type=Path, default=SWEEP_RECORD)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--rows", nargs="+", default=list(ROWS), choices=list(ROWS))
    p.add_argument("--doc", type=Path, default=ROOT / "docs" / "sim-to-real.md")
    args = p.parse_args()

    from volt3d.engine import train
    from volt3d.evaluation import evaluate
    from volt3d.paper.priors import prior_baselines
    from volt3d.recipe import load_train_config

    recipe = chosen_recipe(args.sweep)
    path = args.work / "sim_to_real.json"
    record = load_record(path) or {"runs": {}}
    record.update(
        machine=machine(), recipe=recipe, steps=args.steps, augment=AUGMENT, command=" ".join(sys.argv)
    )
    for name in args.rows:
        if name in record["runs"]:
            continue
        flags, extra = ROWS[name]
        data = dataset(flags, args.work, args.data)
        if flags is None:  # the data-scaling run of the same split, recipe and steps
            run, split = args.scaling / "train400", args.scaling / "split-train400.json"
        else:
            slug = name.strip("+ ").replace(" ", "-")
            run = args.work / slug
            split = subset_split(data, args.work / f"split-{slug}.json", train=400, val=30, test=100)
        cfg = load_train_config(
            None,
            None,
            {
                **BASE,
                **recipe,
                "preprocess": extra,  # merged into the recipe's
                "model": "evolt",
                "data_root": str(data),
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
        train(cfg, resume=True, command=f"experiments/sim_to_real.py ({name})")
        minutes = (time.perf_counter() - t0) / 60
        best = run / "checkpoints" / "best"
        own = evaluate(
            best,
            data,
            split_file=split,
            views=(24,),
            out=run / "eval",
            bf16=True,
            progress=False,
            fscore_max_objects=390,
            store_threshold=True,  # the real sample has no val: its evaluation applies this threshold
        )
        real = evaluate(best, args.real, views=(1, 24), out=run / "eval-real", bf16=True, progress=False)
        pri = prior_baselines(data, split_file=split)
        real_pri = prior_baselines(data, split_file=split, eval_root=args.real)
        r24, q24, q1 = own["per_view"]["24"], real["per_view"]["24"], real["per_view"]["1"]
        record["runs"][name] = {
            "data": str(data),
            "generator_flags": flags,
            "preprocess": extra,
            "minutes": round(minutes, 2),
            "load_start": load0,
            "curve": val_curve(run),
            "objects_per_s": train_speed(run),
            "threshold": own["threshold"],
            "test_iou": r24["iou"],
            "test_fscore": r24["fscore"],
            "test_category_prior": pri["category"]["iou"],
            "real_iou_24": q24["iou"],
            "real_fscore_24": q24["fscore"],
            "real_iou_1": q1["iou"],
            "real_per_category_24": {d["name"]: d["iou"] for d in q24["per_category"].values()},
            "real_category_prior": real_pri["category"]["iou"],
        }
        save_record(path, record)
    write_doc(record, args)
    return 0


def write_doc(record: dict, args) -> None:
    runs = record["runs"]
    cats = sorted({c for r in runs.values() for c in r["real_per_category_24"]})
    rows = [
        [
            LABELS[name],
            r["test_iou"],
            r["test_category_prior"],
            r["real_iou_24"],
            r["real_fscore_24"],
            r["real_iou_1"],
            r["real_category_prior"],
            *[r["real_per_category_24"].get(c, "-") for c in cats],
        ]
        for name, r in ((n, runs[n]) for n in ROWS if n in runs)
    ]
    text = [
        "# From procedural to real: what each change buys",
        "",
        "Made by `python experiments/sim_to_real.py` (`runs/sim-to-real/sim_to_real.json`, copied to",
        "`results/sim-to-real/`, has each run's curve, data and command). Every row is EVolT-small trained",
        f"{args.steps:,} steps of batch 16 on 400 training objects per category (5,200), recipe "
        + ", ".join(f"{k}={v}" for k, v in record["recipe"].items() if k != "model")
        + "; its threshold and checkpoint chosen on its own procedural val subset (390 objects). "
        "`procedural test`: its own test subset (1,300 objects, 24 views). `real`: the seven objects of "
        "`../shared/data/shapenet-r2n2-real` (one per category, so a noisy figure), "
        "composited on the evaluation grey like every test image. The category mean shape is computed "
        "from each row's own training objects. Augmentation: "
        + ", ".join(f"{k}={v}" for k, v in record["augment"].items())
        + ".",
        "",
        md_table(
            [
                "row",
                "procedural test IoU",
                "its category prior",
                "real IoU 24 views",
                "real F-Score 24",
                "real IoU 1 view",
                "real category prior",
                *cats,
            ],
            rows,
        ),
        "",
        record.get("notes", ""),
    ]
    args.doc.write_text("\n".join(text) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
