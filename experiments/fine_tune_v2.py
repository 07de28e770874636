"""The shipped EVolT-small, retrained on generator v2 (the default generator).

    python experiments/fine_tune_v2.py data     # the v2 objects below (resumable)
    python experiments/fine_tune_v2.py train    # resumable: rerun it after an interruption
    python experiments/fine_tune_v2.py report   # docs/fine-tune-v2.md, results/fine-tune-v2/fine_tune_v2.json

``data`` writes, with generator v2, some objects of the large set (``--per-category 2858 --seed 0``, the
split the shipped model was trained and chosen on): the first ``--train-per-category`` training objects
of each category (by sorted id, as ``common.subset_split`` takes them), the first 30 val objects and the
first ``--test-per-category`` test objects. They keep the large set's ids, views and split, so a test
object here is a test object of the v1 model's data too: its v1 version was never trained on.

``train`` starts from ``--init-from`` (the shipped v1 model by default: ``TrainConfig.init_from``) and
trains ``--steps`` steps with the one recipe (``docs/recipe.md``) on those v2 objects, validating every
1,000 steps on the 390 v2 val objects (the best of these is ``checkpoints/best``). ``--augment`` names
groups of ``sim_to_real.AUGMENT`` to switch on.

``report`` scores ``checkpoints/best`` (threshold chosen on v2 val) and the model it started from on the v2
test objects, on the same objects of the v1 large set (where they exist: ``--v1-data``), and on the seven
real objects of ``../shared/data/shapenet-r2n2-real`` (scored only, never trained on or chosen with), each
next to the category and global mean shapes of its training objects.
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
from long_run import chosen_recipe  # noqa: E402
from sim_to_real import AUGMENT, GROUPS, REAL  # noqa: E402

LARGE = (2858, 0)  # the large set: objects per category, seed
VAL_PER_CATEGORY = 30


def cmd_data(args) -> int:
    from volt3d.data.procedural.generate import DEFAULT, first_indices, generate_objects

    n, seed = LARGE
    counts = {"train": args.train_per_category, "val": VAL_PER_CATEGORY, "test": args.test_per_category}
    indices = first_indices(n, seed, counts)
    print(
        f"[{time.strftime('%H:%M:%S')}] {sum(map(len, indices.values()))} v2 objects -> {args.data}",
        flush=True,
    )
    generate_objects(args.data, indices, seed, DEFAULT, per_category=n, workers=args.workers, progress=False)
    print(f"[{time.strftime('%H:%M:%S')}] {split_sizes(args.data / 'ShapeNet.json')}", flush=True)
    return 0


def preprocess_of(groups: list[str]) -> dict:
    return {k: AUGMENT[k] for g in groups for k in GROUPS[g]}


def cmd_train(args) -> int:
    from volt3d.engine import train
    from volt3d.recipe import load_train_config

    recipe = chosen_recipe(args.sweep)
    extra = preprocess_of(args.augment)
    cfg = load_train_config(
        None,
        None,
        {
            **BASE,
            **recipe,
            "preprocess": extra,  # merged into the recipe's
            "model": "evolt",
            "data_root": str(args.data),
            "out_dir": str(args.run),
            "init_from": args.init_from,
            "max_steps": args.steps,
            "epochs": 10_000,
            "val_every": 10_000,
            "val_every_steps": 1000,
            "seed": args.seed,
            "progress": False,
            "log_every": 100,
        },
    )
    path = args.run / "fine_tune.json"
    record = load_record(path)
    record.setdefault("sessions", []).append(
        {"start": time.strftime("%Y-%m-%d %H:%M:%S"), "load": load_avg()}
    )
    record.update(
        recipe=recipe,
        steps=args.steps,
        init_from=args.init_from,
        augment=extra,
        machine=machine(),
        split=split_sizes(args.data / "ShapeNet.json"),
        command=" ".join(sys.argv),
    )
    save_record(path, record)
    train(cfg, resume=True, command="python " + " ".join(sys.argv))
    record["sessions"][-1]["end"] = time.strftime("%Y-%m-%d %H:%M:%S")
    save_record(path, record)
    return 0


TEST_VIEWS = (1, 2, 3, 4, 8, 24)


def _scores(ev: dict) -> dict:
    """Per view count: n, IoU, F-Score, and IoU per category name."""
    return {
        v: {
            "n": r["n"],
            "iou": r["iou"],
            "fscore": r["fscore"],
            "per_category": {d["name"]: d["iou"] for d in r["per_category"].values()},
        }
        for v, r in ev["per_view"].items()
    }


def _priors(data: Path, split: Path, eval_root: Path | None = None) -> dict:
    from volt3d.data.procedural.shapes import FAMILIES
    from volt3d.paper.priors import prior_baselines

    pri = prior_baselines(data, split_file=split, eval_root=eval_root)
    per_category = {FAMILIES[t][0]: v for t, v in pri["category"]["per_category"].items()}
    return {"category": pri["category"]["iou"], "global": pri["global"]["iou"], "per_category": per_category}


def cmd_report(args) -> int:
    """Every evaluation is kept in the record as it finishes, so an interrupted report resumes."""
    from volt3d.evaluation import evaluate

    run, best = args.run, args.run / "checkpoints" / "best"
    record = load_record(run / "fine_tune.json")
    ev, pri = record.setdefault("evaluations", {}), record.setdefault("priors", {})
    v2_split = args.data / "ShapeNet.json"
    v1_split = subset_split(args.v1_data, run.parent / "split-v1-test100.json", train=None, val=30, test=100)
    jobs = {  # name -> (checkpoint, data, split, views)
        "v2 test, fine-tuned": (best, args.data, v2_split, TEST_VIEWS),
        "v2 test, start": (record["init_from"], args.data, v2_split, (1, 24)),
        "v1 test, fine-tuned": (best, args.v1_data, v1_split, (1, 24)),
        "real, fine-tuned": (best, args.real, None, (1, 24)),
        "real, start": (record["init_from"], args.real, None, (1, 24)),
    }
    for name, (ckpt, data, split, views) in jobs.items():
        if name in ev or (name.startswith("v1") and not args.v1_data.is_dir()):
            continue
        out = run / "eval" / name.replace(", ", "-").replace(" ", "-")
        print(f"[{time.strftime('%H:%M:%S')}] evaluate: {name} (load {load_avg()})", flush=True)
        r = evaluate(
            ckpt,
            data,
            split_file=split,
            views=views,
            out=out,
            bf16=True,
            progress=False,
            fscore_max_objects=390,
        )
        ev[name] = {"threshold": r["threshold"], "views": _scores(r)}
        save_record(run / "fine_tune.json", record)
    for name, (data, split, eval_root) in {
        "v2 test": (args.data, v2_split, None),
        "v1 test": (args.v1_data, v1_split, None),
        "real (v2 training objects)": (args.data, v2_split, args.real),
    }.items():
        if name not in pri and data.is_dir():
            pri[name] = _priors(data, split, eval_root)
            save_record(run / "fine_tune.json", record)
    record["curve"] = val_curve(run)
    record["objects_per_s"] = train_speed(run)
    save_record(run / "fine_tune.json", record)
    real_figure(record["init_from"], best, args.real, args.figure)
    args.record.parent.mkdir(parents=True, exist_ok=True)
    save_record(
        args.record, {k: v for k, v in record.items() if k != "sessions"} | {"sessions": record["sessions"]}
    )
    write_doc(record, args.doc)
    return 0


def real_figure(start: str, best: Path, real: Path, path: Path) -> None:
    """The seven real objects: first view, ground truth, the start model's and the retrained model's
    reconstructions from 1 and 24 views (each at its own val threshold)."""
    from volt3d.checkpoint import load_model
    from volt3d.paper.figures import plot_reconstructions

    models = [(label, *load_model(ckpt)) for label, ckpt in (("v1 model", start), ("v2 fine-tuned", best))]
    path.parent.mkdir(parents=True, exist_ok=True)
    plot_reconstructions(models, real, path, views=(1, 24))


def write_doc(record: dict, doc: Path) -> None:
    ev, pri = record["evaluations"], record["priors"]
    ft = ev["v2 test, fine-tuned"]["views"]
    rows = [
        [
            name,
            r["views"]["24"]["n"],
            r["views"]["24"]["iou"],
            r["views"]["24"]["fscore"],
            r["views"]["1"]["iou"],
        ]
        for name, r in ev.items()
    ]
    lines = [
        "# The shipped model, retrained on generator v2",
        "",
        "Made by `python experiments/fine_tune_v2.py data`, `... train`, then `... report` "
        "(`results/fine-tune-v2/fine_tune_v2.json` holds the commands, the machine, the curve and every "
        "figure).",
        f"EVolT-small started from `{record['init_from']}` (the shipped model trained 30,000 steps on "
        f"generator v1) and trained {record['steps']:,} more steps of batch 16 on the v2 versions of "
        f"{record['split']['train']:,} training objects of the large set, recipe "
        + ", ".join(f"{k}={v}" for k, v in record["recipe"].items() if k != "model")
        + (f", augmentation {record['augment']}" if record["augment"] else ", no augmentation")
        + ". The checkpoint is the best of the validations every 1,000 steps on the 390 v2 val objects; "
        "its threshold is chosen on them. The real objects (`../shared/data/shapenet-r2n2-real`, one per "
        "category: a noisy figure) are scored only.",
        "",
        md_table(["evaluation", "objects", "IoU 24 views", "F-Score 24", "IoU 1 view"], rows),
        "",
        "Shape priors, scored on the same objects (the mean shapes of each set's own training objects):",
        "",
        md_table(
            ["objects", "category mean shape", "global mean shape"],
            [[k, v["category"], v["global"]] for k, v in pri.items()],
        ),
        "",
        "Per view count, v2 test objects, fine-tuned model:",
        "",
        md_table(
            ["views", *ft],
            [["IoU", *[r["iou"] for r in ft.values()]], ["F-Score@1%", *[r["fscore"] for r in ft.values()]]],
        ),
        "",
        "Real objects per category, 24 views:",
        "",
        md_table(
            ["model", *sorted(ev["real, fine-tuned"]["views"]["24"]["per_category"])],
            [
                [
                    n,
                    *[
                        ev[n]["views"]["24"]["per_category"][c]
                        for c in sorted(ev[n]["views"]["24"]["per_category"])
                    ],
                ]
                for n in ev
                if n.startswith("real")
            ],
        ),
        "",
        "![real objects: view, ground truth, the v1 model and the v2 fine-tuned model at 1 and 24 views]"
        "(img/real-objects.png)",
        "",
        "*The seven real objects: the first view, the ground truth, then the model it started from and the "
        "retrained model, from 1 and 24 views.*",
        "",
        "Learning curve (val IoU at 8 views, v2 val objects):",
        "",
        md_table(["step", "val IoU"], [[s, v] for s, v in record["curve"]]),
        "",
        record.get("notes", ""),
    ]
    doc.write_text("\n".join(lines) + "\n")


def started_from(shipped: dict, data_sha: str, step: int) -> dict:
    """What the model the fine-tune started from was, from the shipped model's ``pretrained`` record. Shipping
    the same run again finds this run's own model in the package (same data, same step): it keeps the
    ``started_from`` that model already names, instead of naming itself as its start."""
    if shipped.get("started_from") and shipped.get("step") == step and \
            (shipped.get("data") or {}).get("sha256") == data_sha:
        return shipped["started_from"]
    return {k: shipped[k] for k in ("name", "data", "recipe", "step") if k in shipped}


def cmd_ship(args) -> int:
    """Put ``checkpoints/best`` into the package as ``--name`` and write its card (docs/pretrained.md),
    from the report's record. The meta's ``pretrained.data`` names the set whose split the model was
    trained on (``volt3d.checkpoint.shipped_data`` reads it); ``started_from`` keeps the old model's."""
    import shutil

    from volt3d.checkpoint import load_meta, resolve
    from volt3d.paper.runner import dataset_checksum

    record = load_record(args.run / "fine_tune.json")
    if "real, fine-tuned" not in record.get("evaluations", {}):
        raise SystemExit(f"{args.run}: run `report` first")
    best = args.run / "checkpoints" / "best"
    meta = json.loads((best / "meta.json").read_text())
    data_sha = record.get("data_sha256") or dataset_checksum(args.data)
    start = started_from(load_meta(record["init_from"]).get("pretrained", {"name": record["init_from"]}),
                         data_sha, meta["step"])
    meta["config"].update(
        data_root="DATA",
        split_file=None,
        out_dir=f"runs/fine-tune-v2/{args.name}",
        # the name now means this model: say which one it was (its weights are in the git history)
        init_from=f"{start.get('name')} as shipped before, generator v1, step {start.get('step')}",
    )
    n, seed = LARGE
    meta["pretrained"] = {
        "name": args.name,
        "data": {
            "command": "python experiments/fine_tune_v2.py data --data DATA",
            "per_category": n,
            "seed": seed,
            "generator": {"shapes": "v2", "materials": "v2"},
            "sha256": data_sha,
            "split": record["split"],
        },
        "started_from": start,
        "recipe": record["recipe"],
        "step": meta["step"],
        "evaluations": record["evaluations"],
        "priors": record["priors"],
        "card": "docs/pretrained.md",
    }
    weights, _ = resolve(args.name)
    shutil.copyfile(best / "model.safetensors", weights)
    weights.with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")
    write_card(meta, record, args.card, weights)
    print(f"shipped {best} (step {meta['step']}) as {weights} ({weights.stat().st_size / 2**20:.1f} MiB)")
    return 0


def write_card(meta: dict, record: dict, path: Path, weights: Path) -> None:
    from ship import CARD_LICENCE, card_header

    pre, ev, pri = meta["pretrained"], record["evaluations"], record["priors"]
    old = pre["started_from"]
    ft, v1, real = ev["v2 test, fine-tuned"]["views"], ev.get("v1 test, fine-tuned"), ev["real, fine-tuned"]

    def row(label, r, prior=None):
        prior = prior or {}
        return [
            label,
            r["views"]["24"]["n"],
            r["views"]["24"]["iou"],
            r["views"]["24"]["fscore"],
            r["views"]["1"]["iou"],
            prior.get("category", "-"),
            prior.get("global", "-"),
        ]

    table = [row("v2 test objects (the default generator)", ev["v2 test, fine-tuned"], pri["v2 test"])]
    if v1:
        table.append(row("v1 test objects (the large set)", v1, pri.get("v1 test")))
    table.append(row("the seven real ShapeNet objects", real, pri["real (v2 training objects)"]))
    text = [
        *card_header(pre["name"], weights),
        "## Data and training",
        "",
        f"Two stages. **1.** {old.get('step', 0):,} steps on the large procedural set of generator v1 "
        f"(`{old.get('data', {}).get('command', '?')}`: 37,154 objects, 26,000 train; sha256 "
        f"`{old.get('data', {}).get('sha256', '?')}`; learning curve and figures of that model: "
        "`docs/long-run.md`). **2.** Started from those weights (`init_from`), "
        f"{record['steps']:,} more steps on generator v2, the default generator: the v2 versions of "
        f"{pre['data']['split']['train']:,} training objects of the same set "
        f"(`{pre['data']['command']}`, {sum(pre['data']['split'].values()):,} objects with the val and "
        f"test objects below; sha256 `{pre['data']['sha256']}`). They keep the large set's ids, views and "
        "split, so no test object below, in either version, was trained on.",
        "",
        "Recipe (both stages): "
        + ", ".join(f"{k}={v}" for k, v in record["recipe"].items() if k != "model")
        + "; batch 16, a view count drawn from [2, 8] each step, BCE + Dice, AdamW (wd 0.05), bf16 autocast, "
        "linear warm-up then cosine decay"
        + (f"; augmentation {record['augment']}" if record["augment"] else "")
        + f". The checkpoint is the best of the validations every 1,000 steps (val IoU at 8 views, 390 v2 "
        f"val objects): step {pre['step']:,}; its threshold {ev['v2 test, fine-tuned']['threshold']} is "
        "chosen on them. The objects are procedural, written in the ShapeNet-R2N2 layout and camera "
        "convention; no ShapeNet shape, texture or render is in the data or the weights.",
        "",
        "## Figures",
        "",
        "Made by `python experiments/fine_tune_v2.py report` (`results/fine-tune-v2/fine_tune_v2.json`; "
        "more in",
        "`docs/fine-tune-v2.md`). Test objects: the first 100 per category of the large set's test split, in",
        "each generator. The category mean shape (category given, from the training objects) is scored on",
        "the same objects.",
        "",
        md_table(
            [
                "objects",
                "n",
                "IoU 24 views",
                "F-Score@1% 24",
                "IoU 1 view",
                "category mean shape",
                "global mean shape",
            ],
            table,
        ),
        "",
        "Per view count, v2 test objects:",
        "",
        md_table(
            ["views", *ft],
            [["IoU", *[r["iou"] for r in ft.values()]], ["F-Score@1%", *[r["fscore"] for r in ft.values()]]],
        ),
        "",
        "Per category at 24 views (v2 test objects; the real objects are one per category):",
        "",
        md_table(
            ["category", "v2 test IoU", "category prior", "real object IoU"],
            [
                [
                    c,
                    ft["24"]["per_category"][c],
                    pri["v2 test"]["per_category"].get(c, "-"),
                    real["views"]["24"]["per_category"].get(c, "-"),
                ]
                for c in sorted(ft["24"]["per_category"])
            ],
        ),
        "",
        "## What it cannot do",
        "",
        "- **Real objects.** Trained on procedural shapes only. On the seven real ShapeNet objects of",
        "  `../shared/data/shapenet-r2n2-real` (`volt3d evaluate --checkpoint evolt-small --data",
        "  ../shared/data/shapenet-r2n2-real --views 1,24`): "
        f"IoU {real['views']['24']['iou']:.3f} at 24 views, {real['views']['1']['iou']:.3f} at 1 view, "
        f"F-Score {real['views']['24']['fscore']:.3f} / {real['views']['1']['fscore']:.3f}; "
        "the model it started from scores "
        f"{ev['real, start']['views']['24']['iou']:.3f} / {ev['real, start']['views']['24']['fscore']:.3f} "
        "there. Seven objects are a small sample (`docs/sim-to-real.md`).",
        "- **Photos.** Views must look like R2N2 renders: one object, centred, seen from 25-30° above, on a",
        "  plain or masked background (`volt3d reconstruct` frames and mattes them; see the README). No",
        "  camera poses are needed, but the model has seen no other elevations, no occlusion, no clutter.",
        "- **Categories.** Only the 13 ShapeNet-R2N2 categories, and only their procedural variety.",
        "- **Resolution.** 32³ occupancy, as the field's protocol; thin parts (chair legs, lamp arms) are",
        "  where it loses most.",
        "- **It is not the paper's model.** Small preset, 1.97M parameters, trained on 2 CPU cores; the",
        "  paper's VolT/EVolT have ~29M parameters and train at 224² on real ShapeNet.",
        "",
        record.get("card_notes", ""),
        *CARD_LICENCE,
    ]
    path.write_text("\n".join(text) + "\n")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("command", choices=("data", "train", "report", "ship"))
    p.add_argument("--data", type=Path, default=ROOT / "data" / "procedural-13-v2", help="the v2 objects")
    p.add_argument("--v1-data", type=Path, default=DEFAULT_DATA, help="report: the v1 large set")
    p.add_argument("--run", type=Path, default=ROOT / "runs" / "fine-tune-v2" / "evolt-small")
    p.add_argument("--sweep", type=Path, default=SWEEP_RECORD)
    p.add_argument("--init-from", default="evolt-small", help="train: the checkpoint to start from")
    p.add_argument(
        "--augment", nargs="*", default=[], choices=list(GROUPS), help="train: augmentation groups"
    )
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--train-per-category", type=int, default=1000)
    p.add_argument("--test-per-category", type=int, default=100)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--real", type=Path, default=REAL)
    p.add_argument("--doc", type=Path, default=ROOT / "docs" / "fine-tune-v2.md")
    p.add_argument("--figure", type=Path, default=ROOT / "docs" / "img" / "real-objects.png")
    p.add_argument("--name", default="evolt-small", help="ship: the shipped model's name")
    p.add_argument("--card", type=Path, default=ROOT / "docs" / "pretrained.md", help="ship: the model card")
    p.add_argument("--record", type=Path, default=ROOT / "results" / "fine-tune-v2" / "fine_tune_v2.json")
    args = p.parse_args()
    return {"data": cmd_data, "train": cmd_train, "report": cmd_report, "ship": cmd_ship}[args.command](args)


if __name__ == "__main__":
    raise SystemExit(main())
