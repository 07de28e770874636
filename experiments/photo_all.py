"""Photo cameras for every v2 training object: the photo-camera fine-tune of evolt-small on 13,000
objects seen both ways, rather than ``photos.py train``'s 2,600 (docs/photos.md, "Photo cameras for all
13,000 training objects").

    python experiments/fine_tune_v2.py data          # data/procedural-13-v2 (R2N2 cameras, 13,000 train)
    python experiments/photo_all.py data             # runs/photos/data-photo-all, runs/photos/data-all
    python experiments/photo_all.py train            # runs/photos/evolt-small-photo-all (resumable)
    python experiments/photo_all.py train --mask-noise 0.5 --run runs/photos/evolt-small-photo-all-noise
    python experiments/photo_all.py priors           # results/photos/priors-v2.json: its data's priors
    python experiments/soup.py --photo-run runs/photos/evolt-small-photo-all/checkpoints/best \
        --prefix soup-all --alphas 0.25 0.5 0.75 1 --out results/photos/soup-all.json

``data`` writes, with generator v2 and photo cameras (elevation 0-60°, lenses 25-65°, framed as
``reconstruct`` frames a photo; photos in clutter for the val objects), the first ``--train-per-category``
training objects and 10 val objects of each category of the large set (``--per-category 2858 --seed 0``):
the same objects as ``data/procedural-13-v2``'s training split (its first 1,000 a category) and as
``runs/photos/data-photo``'s val objects, so that no v2 or photo-split test object is among them. It then
links both under one split, ``runs/photos/data-all`` (the photo-camera ones as ``p-<id>``): 26,000
training views-sets of 13,000 shapes, 390 + 130 val objects.

``train`` starts from the shipped ``evolt-small`` and trains on ``data-all`` with the recipe at LR 1e-4 (the
fine-tune of ``photos.py train``), validated every ``--val-every`` steps at 8 views on both cameras' val
objects; the best validation is its checkpoint. Nothing here reads a test object or the reserved real
objects and photographs.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import ROOT  # noqa: E402
from photos import LARGE, fine_tune_config, link_roots, ship_photo_model  # noqa: E402

V2 = ROOT / "data" / "procedural-13-v2"
RUNS = ROOT / "runs" / "photos"
PHOTO_ALL = RUNS / "data-photo-all"
DATA_ALL = RUNS / "data-all"
VAL_PER_CATEGORY = 10  # the photo split's val objects (photos.py data)


def cmd_data(args) -> int:
    from volt3d.data.procedural.generate import GeneratorConfig, first_indices, generate_objects

    if not (V2 / "ShapeNet.json").is_file():
        raise SystemExit(f"{V2}: no ShapeNet.json; make it first: python experiments/fine_tune_v2.py data")
    n, seed = LARGE
    indices = first_indices(n, seed, {"train": args.train_per_category, "val": VAL_PER_CATEGORY, "test": 0})
    print(f"{sum(map(len, indices.values()))} objects -> {PHOTO_ALL}", flush=True)
    generate_objects(PHOTO_ALL, indices, seed, GeneratorConfig(cameras="photo"), per_category=n,
                     workers=args.workers, overwrite=args.overwrite)
    link_roots(DATA_ALL, {"": V2, "p-": PHOTO_ALL})
    print(f"linked {V2} and {PHOTO_ALL} (p-) into {DATA_ALL}", flush=True)
    return 0


def cmd_train(args) -> int:
    from volt3d.engine import train
    from volt3d.recipe import load_train_config

    if not (DATA_ALL / "ShapeNet.json").is_file():
        raise SystemExit(f"{DATA_ALL}: not linked yet; run: python experiments/photo_all.py data")
    cfg = load_train_config(None, None, fine_tune_config(
        DATA_ALL, args.run, steps=args.steps, minutes=args.minutes, lr=args.lr, val_every=args.val_every,
        preprocess={"horizontal_flip": False, "mask_noise_probability": args.mask_noise}))
    train(cfg, resume=True, command="python " + " ".join(sys.argv))
    return 0


def cmd_priors(args) -> int:
    """The shape priors of the fine-tune's training data (v2's 13,000 training objects; the photo-camera
    views are the same shapes) on the objects of ``photos.py report``'s three sets, into ``--out``."""
    import json

    from common import load_avg, machine
    from photos import REAL, _split_priors

    from volt3d.paper.priors import prior_baselines
    from volt3d.photos import photo_split_objects

    sets = {"v2 test": prior_baselines(V2, eval_root=RUNS / "data-r2n2"),
            "real objects": prior_baselines(V2, eval_root=REAL)}
    record = {k: {p: round(v[p]["iou"], 4) for p in ("global", "category")} for k, v in sets.items()}
    objects = photo_split_objects(RUNS / "data-photo", RUNS / "data-r2n2", per_category=args.per_category)
    record["procedural photo split"] = {k: round(v, 4) for k, v in _split_priors(objects, V2).items()}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"training objects": "data/procedural-13-v2 (13,000)",
                                    "command": "python " + " ".join(sys.argv), "machine": machine(),
                                    "load": load_avg(), "priors": record}, indent=1) + "\n")
    print(json.dumps(record, indent=1))
    return 0


def cmd_ship(args) -> int:
    """Copy the fine-tune's best checkpoint into the package as ``evolt-small-photo``
    (``photos.ship_photo_model``), with the test figures of ``--record`` and the priors of its data."""
    import json

    best = args.run / "checkpoints" / "best"
    record = json.loads(args.record.read_text())
    ship_photo_model(best, data_command="python experiments/fine_tune_v2.py data && "
                                        "python experiments/photo_all.py data",
                     split_root=DATA_ALL, out_dir=os.path.relpath(args.run.resolve(), ROOT),
                     evaluations=record["models"]["evolt-small-photo"],
                     priors=record.get("priors of v2 training objects", {}))
    print(f"shipped {best} as evolt-small-photo", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("data")
    d.add_argument("--train-per-category", type=int, default=1000)
    d.add_argument("--workers", type=int, default=2)
    d.add_argument("--overwrite", action="store_true",
                   help="write into a root that lists other objects (extend one made with fewer)")
    d.set_defaults(func=cmd_data)
    t = sub.add_parser("train")
    t.add_argument("--run", type=Path, default=RUNS / "evolt-small-photo-all")
    t.add_argument("--steps", type=int, default=6000)
    t.add_argument("--minutes", type=float, default=None)
    t.add_argument("--lr", type=float, default=1e-4)
    t.add_argument("--val-every", type=int, default=1000)
    t.add_argument("--mask-noise", type=float, default=0.0,
                   help="probability per view of a segmenter-like mask error (volt3d.data.mask_noise)")
    t.set_defaults(func=cmd_train)
    sh = sub.add_parser("ship")
    sh.add_argument("--run", type=Path, default=RUNS / "evolt-small-photo-all")
    sh.add_argument("--record", type=Path, default=ROOT / "results" / "photos" / "photos-9.json")
    sh.set_defaults(func=cmd_ship)
    r = sub.add_parser("priors")
    r.add_argument("--per-category", type=int, default=10, help="photo-split test objects per category")
    r.add_argument("--out", type=Path, default=ROOT / "results" / "photos" / "priors-v2.json")
    r.set_defaults(func=cmd_priors)
    a = p.parse_args(argv)
    return a.func(a)


if __name__ == "__main__":
    raise SystemExit(main())
