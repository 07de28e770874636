"""Photos: the segmenter, the model retrained for photo cameras, and their evaluation (docs/photos.md).

    python experiments/photos.py data         # photo- and R2N2-camera versions of large-set objects
    python experiments/photos.py segmenter    # trains src/volt3d/pretrained/segmenter.safetensors
    python experiments/photos.py train        # evolt-small retrained on both cameras (resumable)
    python experiments/photos.py report       # results/photos/photos.json and the tables of docs/photos.md
    python experiments/photos.py card         # its photo figures into the packaged model cards

``data`` writes, with generator v2, the first ``--train-per-category`` training objects, 10 val and
``--test-per-category`` test objects of each category of the large set (``--per-category 2858 --seed 0``:
the set the shipped model was trained and chosen on, so no test object here was trained on), twice:
``runs/photos/data-photo`` with photo cameras (``--cameras photo``: elevation 0-60°, lenses 25-65°; photos
in clutter for the val and test objects) and ``runs/photos/data-r2n2`` with R2N2's cameras (the bytes of
the shipped model's own v2 training data). ``runs/photos/data-both`` lists the objects of both under one
split (links, the photo-camera ones renamed ``p-<id>``), for training.

``segmenter`` trains the segmenter on the training objects of both roots in procedural clutter
(:mod:`volt3d.segment_train`), validated on their val objects. ``train`` starts from the shipped
``evolt-small`` and trains on ``data-both`` with the one recipe at a lower LR (a fine-tune), validated on
both cameras' val objects. ``report`` scores the shipped and the retrained model, each through
``volt3d.load(...).reconstruct`` with the segmenter, on: the real objects on real photographs
(``volt3d photos make-real``; evaluation only), the procedural photo split (24 photos each, against the
same objects from R2N2 cameras), and the R2N2 protocol on the v2 test objects; with the priors of the
training objects beside every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import BASE, ROOT, load_avg, machine  # noqa: E402

LARGE = (2858, 0)
RUNS = ROOT / "runs" / "photos"
RECORD = ROOT / "results" / "photos" / "photos.json"
_RECORD = [RECORD]  # the record this run writes: report --record


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def link_roots(out: Path, roots: dict[str, Path]) -> Path:
    """One R2N2-layout root listing the objects of ``roots`` ({prefix: root}) as ``<prefix><id>`` links."""
    merged: dict[str, dict] = {}
    for prefix, root in roots.items():
        for e in json.loads((root / "ShapeNet.json").read_text()):
            m = merged.setdefault(e["taxonomy_id"], {"taxonomy_id": e["taxonomy_id"],
                                                     "taxonomy_name": e["taxonomy_name"],
                                                     "train": [], "val": [], "test": []})
            for split in ("train", "val", "test"):
                for mid in e[split]:
                    for kind in ("ShapeNetRendering", "ShapeNetVox32"):
                        dst = out / kind / e["taxonomy_id"] / f"{prefix}{mid}"
                        dst.parent.mkdir(parents=True, exist_ok=True)
                        if not dst.exists():
                            os.symlink(os.path.relpath(root / kind / e["taxonomy_id"] / mid, dst.parent), dst)
                    m[split].append(f"{prefix}{mid}")
    (out / "ShapeNet.json").write_text(json.dumps(list(merged.values()), indent=1) + "\n")
    return out


def cmd_data(args) -> int:
    from volt3d.data.procedural.generate import DEFAULT, GeneratorConfig, first_indices, generate_objects

    n, seed = LARGE
    counts = {"train": args.train_per_category, "val": 10, "test": args.test_per_category}
    indices = first_indices(n, seed, counts)
    for name, config in (("data-r2n2", DEFAULT), ("data-photo", GeneratorConfig(cameras="photo"))):
        _log(f"{sum(map(len, indices.values()))} objects -> {RUNS / name}")
        generate_objects(RUNS / name, indices, seed, config, per_category=n, workers=args.workers,
                         overwrite=args.overwrite)
    link_roots(RUNS / "data-both", {"p-": RUNS / "data-photo", "": RUNS / "data-r2n2"})
    _log("done")
    return 0


def cmd_segmenter(args) -> int:
    from volt3d.segment import SHIPPED
    from volt3d.segment_train import train

    out = Path(args.out or SHIPPED)
    roots = [RUNS / "data-photo", RUNS / "data-r2n2", *args.more_data]
    card = train(roots, out, steps=args.steps, minutes=args.minutes,
                 workers=args.workers, lr=args.lr, seed=args.seed, init=args.init,
                 backgrounds=args.backgrounds, recolour=args.recolour,
                 widths=None if args.widths is None else tuple(args.widths), close=args.close,
                 grey_pairs=args.grey_pairs)
    card.update(machine=machine(), load=load_avg(), command="python " + " ".join(sys.argv),
                data=[os.path.relpath(Path(r).resolve(), ROOT) for r in roots])
    out.with_suffix(".json").write_text(json.dumps(card, indent=1) + "\n")
    return 0


def fine_tune_config(data_root: Path, run: Path, *, steps: int, minutes: float | None, lr: float,
                     val_every: int, preprocess: dict) -> dict:
    """The recipe's overrides (``volt3d.recipe``) for a fine-tune of the shipped evolt-small on
    ``data_root`` into ``run``: ``train`` here and ``photo_all.py train``."""
    return {
        **BASE,
        "model": "evolt",
        "data_root": str(data_root),
        "out_dir": str(run),
        "init_from": "evolt-small",
        "lr": lr,  # a fine-tune of a converged model: a tenth of the recipe's 3e-4 ... 1e-4
        "warmup_steps": 50,
        "max_steps": steps,
        "time_budget_minutes": minutes,
        "epochs": 10_000,
        "val_every": 10_000,
        "val_every_steps": val_every,
        "val_views": 8,
        "log_every": 50,
        "preprocess": preprocess,
    }


def cmd_train(args) -> int:
    from volt3d.engine import train
    from volt3d.recipe import load_train_config

    cfg = load_train_config(None, None, fine_tune_config(
        RUNS / "data-both", args.run, steps=args.steps, minutes=args.minutes, lr=args.lr,
        val_every=args.val_every, preprocess={"horizontal_flip": False, "reframe_probability": args.reframe}))
    train(cfg, resume=True, command="python " + " ".join(sys.argv))
    return 0


REAL = ROOT.parent / "shared" / "data" / "shapenet-r2n2-real"  # scored only: never trained on or chosen with


def _record() -> dict:
    return json.loads(_RECORD[0].read_text()) if _RECORD[0].is_file() else {}


def _save(record: dict) -> None:
    _RECORD[0].parent.mkdir(parents=True, exist_ok=True)
    _RECORD[0].write_text(json.dumps(record, indent=1) + "\n")


def _protocol(ckpt: str, data: Path, out: Path, views: tuple[int, ...]) -> dict:
    from volt3d.evaluation import evaluate

    r = evaluate(ckpt, data, views=views, out=out, progress=False, fscore_max_objects=260)
    return {"threshold": r["threshold"],
            "views": {v: {"n": x["n"], "iou": x["iou"], "fscore": x["fscore"]}
                      for v, x in r["per_view"].items()}}


def cmd_report(args) -> int:
    """Every figure is kept in the record as it is made, so an interrupted report resumes."""
    from volt3d.inference import load
    from volt3d.paper.priors import prior_baselines
    from volt3d.photos import photo_split_objects, real_set_objects

    _RECORD[0] = args.record
    record = _record()
    shipped = _segmenter()
    made_with = record.setdefault("segmenter", shipped)
    if not same_segmenter(made_with, shipped):
        raise SystemExit(f"{args.record}: made with the segmenter of sha256 {made_with['sha256'][:12]}… "
                         f"reading at {made_with.get('read_side', 192)} px, not the shipped one: resume it "
                         "with that segmenter or start a new --record")
    record.update(machine=machine(), command="python " + " ".join(sys.argv))
    retrained = str(args.run) not in ("", ".")
    models = {"shipped evolt-small": "evolt-small",
              **({"retrained": str(args.run / "checkpoints" / "best")} if retrained else {}),
              **dict(a.split("=", 1) for a in args.also)}
    for name, ckpt in models.items():
        shown = ckpt if not Path(ckpt).exists() else os.path.relpath(ckpt, ROOT)
        res = record.setdefault("models", {}).setdefault(name, {"checkpoint": shown})
        jobs = {
            "r2n2 protocol (v2 test)": lambda c=ckpt, n=name: _protocol(
                c, RUNS / "data-r2n2", RUNS / "eval" / n.replace(" ", "-") / "r2n2", (1, 3, 24)),
            "real objects, clean renders": lambda c=ckpt, n=name: _protocol(
                c, REAL, RUNS / "eval" / n.replace(" ", "-") / "real", (1, 3, 24)),
            "real objects on real photographs": lambda c=ckpt: _scored(
                load(c), real_set_objects(args.set, REAL)),
            "procedural photo split": lambda c=ckpt: _scored(load(c), photo_split_objects(
                RUNS / "data-photo", RUNS / "data-r2n2", views=24, per_category=args.per_category)),
        }
        for job, run in jobs.items():
            if job not in res:
                _log(f"{name}: {job} (load {load_avg()})")
                res[job] = run()
                _save(record)
    if "priors" not in record:
        pri = {"v2 test": prior_baselines(RUNS / "data-r2n2"),
               "real objects": prior_baselines(RUNS / "data-r2n2", eval_root=REAL)}
        record["priors"] = {k: {p: v[p]["iou"] for p in ("global", "category")} for k, v in pri.items()}
        _save(record)
    if "procedural photo split" not in record["priors"]:
        objects = photo_split_objects(RUNS / "data-photo", RUNS / "data-r2n2", per_category=args.per_category)
        record["priors"]["procedural photo split"] = _split_priors(objects)
        _save(record)
    print("\n".join(tables(record)))
    return 0


DOC = ROOT / "docs" / "photos.md"
PHOTO_JOBS = ("real objects on real photographs", "procedural photo split")


def _f(x: float) -> str:
    return f"{x:.3f}"


def tables(record: dict) -> list[str]:
    """The figure tables of docs/photos.md, from the record."""
    models, pri = record["models"], record["priors"]
    lines = ["| model | set | objects | IoU, photos | IoU, photos with their true masks | "
             "IoU, same views clean | photos / clean | F-Score, photos / clean | mask IoU | "
             "views flagged unsure | refused |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, m in models.items():
        for job in PHOTO_JOBS:
            if job in m:
                s = m[job]["summary"]
                true = _f(s["iou_photo_true_masks"]) if "iou_photo_true_masks" in s else "-"
                cells = [name, job, s["objects"], _f(s["iou_photo"]), true, _f(s["iou_clean"]),
                         _f(s["photo_over_clean"]), f"{_f(s['fscore_photo'])} / {_f(s['fscore_clean'])}",
                         _f(s["mask_iou"]), s["unsure_views"], s["refused"]]
                lines.append("| " + " | ".join(map(str, cells)) + " |")
    lines += ["", "The R2N2 protocol (`volt3d evaluate`: threshold chosen on val, the first M views of each "
              "test object), IoU / F-Score@1 %:", "",
              "| model | set | 1 view | 3 views | 24 views | category mean shape | global mean shape |",
              "|---|---|---|---|---|---|---|"]
    for name, m in models.items():
        for job, prior in (("r2n2 protocol (v2 test)", "v2 test"),
                           ("real objects, clean renders", "real objects")):
            if job in m:
                v = m[job]["views"]
                cells = " | ".join(f"{_f(v[k]['iou'])} / {_f(v[k]['fscore'])}" for k in ("1", "3", "24"))
                lines.append(f"| {name} | {job} ({v['24']['n']}) | {cells} | {_f(pri[prior]['category'])} | "
                             f"{_f(pri[prior]['global'])} |")
    return lines


def _split_priors(objects, root: Path | None = None) -> dict:
    """The global and category mean shapes of the training objects of ``root`` (default data-r2n2), at the
    thresholds ``prior_baselines`` chose on its val objects, scored on ``objects``."""
    import numpy as np

    from volt3d import metrics
    from volt3d.data.binvox import read_binvox
    from volt3d.data.r2n2 import load_split, split_items, voxel_path
    from volt3d.paper.priors import prior_baselines

    root = RUNS / "data-r2n2" if root is None else Path(root)
    pri = prior_baselines(root)
    items = split_items(load_split(root / "ShapeNet.json"), "train")
    train = np.stack([read_binvox(voxel_path(root, t, m)).occupancy for t, m in items])
    tax = np.array([t for t, _ in items])
    gt = np.stack([read_binvox(o["voxels"]).occupancy for o in objects])
    means = {"global": np.stack([train.mean(0)] * len(objects)),
             "category": np.stack([train[tax == o["taxonomy_id"]].mean(0) for o in objects])}
    return {k: float(metrics.iou_batch(m, gt, [pri[k]["threshold"]])[:, 0].mean()) for k, m in means.items()}


def _scored(reconstructor, objects) -> dict:
    from volt3d.photos import score_objects, summary

    rows = score_objects(reconstructor, objects)
    return {"summary": summary(rows), "objects": rows}


def cmd_masks(args) -> int:
    """Mask IoU of the border matting, the segmenter and ``auto_mask`` (the two combined) on procedural val
    objects on plain backgrounds and in clutter (256² JPEGs): what the rule of :mod:`volt3d.masking` rests
    on."""
    _RECORD[0] = args.record
    import numpy as np

    from volt3d import masking, segment
    from volt3d.data.procedural import clutter
    from volt3d.data.r2n2 import read_png_rgba
    from volt3d.images import estimate_mask
    from volt3d.segment_train import plain_scene, view_files

    seg = segment.load(args.segmenter) if args.segmenter else segment.shipped()
    files = view_files([RUNS / "data-photo", RUNS / "data-r2n2"], "val")
    rng = np.random.default_rng(args.seed)

    def iou(a, b) -> float:
        return float(((a > 0.5) & (b > 0.5)).sum() / max(((a > 0.5) | (b > 0.5)).sum(), 1))

    out = {}
    for kind in ("plain", "clutter"):
        r = {"border matting": [], "segmenter": [], "auto_mask": []}
        used_border = 0
        for _ in range(args.images):
            obj, *others = (read_png_rgba(files[int(rng.integers(len(files)))]) for _ in range(3))
            scene = plain_scene(obj, rng, 256) if kind == "plain" else clutter.compose(obj, rng, 256, others)
            rgb, cover = scene
            rgb = clutter.jpeg(rgb, 90)
            r["border matting"].append(iou(estimate_mask(rgb).alpha, cover))
            r["segmenter"].append(iou(seg(rgb)[0], cover))
            alpha, _, _, source, _ = masking.auto_mask(rgb, "x", seg)
            r["auto_mask"].append(iou(alpha, cover))
            used_border += source == "estimated"
        out[kind] = {k: round(float(np.mean(v)), 4) for k, v in r.items()}
        out[kind]["auto_mask used the border"] = used_border
    record = _record()
    record["mask rule"] = {"images": args.images, "seed": args.seed, "load": load_avg(), **out}
    _save(record)
    print(json.dumps(out, indent=1))
    return 0


SHIPPED_NAME = "evolt-small-photo"


def ship_photo_model(best: Path, *, data_command: str, split_root: Path, out_dir: str, evaluations: dict,
                     priors: dict) -> None:
    """Copy the checkpoint ``best`` of a photo-camera fine-tune into the package as ``evolt-small-photo``
    (weights as trained; the meta with its data (``data_command``, the split of ``split_root``), start,
    recipe, test ``evaluations`` less their per-object rows, and ``priors``)."""
    import shutil

    from volt3d.checkpoint import PRETRAINED_DIR

    meta = json.loads((best / "meta.json").read_text())
    meta["config"].update(data_root="DATA", out_dir=out_dir)
    split = json.loads((split_root / "ShapeNet.json").read_text())
    cfg = meta["config"]
    meta["pretrained"] = {
        "name": SHIPPED_NAME,
        "data": {"command": data_command, "per_category": LARGE[0], "seed": LARGE[1],
                 "generator": {"shapes": "v2", "materials": "v2"}, "cameras": ["r2n2", "photo"],
                 "split": {k: sum(len(e[k]) for e in split) for k in ("train", "val", "test")}},
        "started_from": {"name": "evolt-small", "step": 15000},
        "recipe": {"model": "evolt", "lr": cfg["lr"], "warmup_steps": cfg["warmup_steps"]},
        "step": meta["step"],
        "evaluations": {k: {kk: vv for kk, vv in v.items() if kk != "objects"} if isinstance(v, dict) else v
                        for k, v in evaluations.items()},
        "priors": priors,
    }
    shutil.copyfile(best / "model.safetensors", PRETRAINED_DIR / f"{SHIPPED_NAME}.safetensors")
    (PRETRAINED_DIR / f"{SHIPPED_NAME}.json").write_text(json.dumps(meta, indent=1) + "\n")


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def _segmenter() -> dict:
    """The shipped segmenter: its file's sha256 and the rule that shipped it (its card's ``shipped_by``)."""
    from volt3d.segment import READ_SIDE, SHIPPED

    card = json.loads(SHIPPED.with_suffix(".json").read_text())
    return {"sha256": _sha256(SHIPPED), "shipped_by": card.get("shipped_by"), "read_side": READ_SIDE}


def same_segmenter(made_with: dict, shipped: dict) -> bool:
    """Whether a record was made with the shipped segmenter: its weights and the side it reads photos at
    (records from before ``read_side`` was kept read them at 192)."""
    return (made_with.get("sha256") == shipped["sha256"]
            and made_with.get("read_side", 192) == shipped["read_side"])


def cmd_card(args) -> int:
    """Write a report's photo figures into the packaged model cards (``pretrained["photos"]``) of the models
    it scored, with the record's name, date and segmenter; refused unless that segmenter is the shipped one,
    so that a card never states another segmenter's figures."""
    from volt3d.checkpoint import PRETRAINED_DIR

    record, shipped = json.loads(args.record.read_text()), _segmenter()
    made_with = record.get("segmenter", {})
    if not same_segmenter(made_with, shipped):
        raise SystemExit(f"{args.record}: its segmenter ({made_with.get('sha256') or 'not recorded'}, read "
                         f"at {made_with.get('read_side', 192)} px) is not the shipped one "
                         f"({shipped['sha256']}, {shipped['read_side']} px); rerun `report` with a new "
                         "--record first")
    # a run's checkpoint scored before it was packaged counts as the packaged model whose weights it is
    packaged = {_sha256(w): w.stem for w in PRETRAINED_DIR.glob("*.safetensors")}
    written = []
    for res in record.get("models", {}).values():
        weights = ROOT / res["checkpoint"] / "model.safetensors"
        name = packaged.get(_sha256(weights), res["checkpoint"]) if weights.is_file() else res["checkpoint"]
        card_path = PRETRAINED_DIR / f"{name}.json"
        if not card_path.is_file() or not all(j in res for j in PHOTO_JOBS):
            continue
        card = json.loads(card_path.read_text())
        card["pretrained"]["photos"] = {
            "record": os.path.relpath(args.record, ROOT), "date": record.get("machine", {}).get("date"),
            "segmenter": record["segmenter"], **{j: res[j]["summary"] for j in PHOTO_JOBS},
            "priors": {j: record["priors"][j] for j in ("real objects", "procedural photo split")}}
        card_path.write_text(json.dumps(card, indent=1) + "\n")
        written.append(card_path.name)
    if not written:
        raise SystemExit(f"{args.record}: no packaged model with both photo figures in it")
    _log(f"photo figures of {args.record} written into {', '.join(written)}")
    return 0


def cmd_ship(args) -> int:
    """Copy the retrained model's best checkpoint into the package as ``evolt-small-photo``
    (:func:`ship_photo_model`), and the segmenter as ``segmenter``."""
    import shutil

    best = args.run / "checkpoints" / "best"
    record = _record()
    ship_photo_model(best, data_command="python experiments/photos.py data", split_root=RUNS / "data-both",
                     out_dir=f"runs/photos/{SHIPPED_NAME}",
                     evaluations=record.get("models", {}).get("retrained", {}),
                     priors=record.get("priors", {}))
    _log(f"shipped {best} as {SHIPPED_NAME}")
    if args.segmenter is not None:
        from volt3d.segment import SHIPPED

        card = json.loads(args.segmenter.with_suffix(".json").read_text())
        card["data"] = ["python experiments/photos.py data: runs/photos/data-photo, runs/photos/data-r2n2"]
        shutil.copyfile(args.segmenter, SHIPPED)
        SHIPPED.with_suffix(".json").write_text(json.dumps(card, indent=1) + "\n")
        _log(f"shipped {args.segmenter} as {SHIPPED}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("data")
    d.add_argument("--train-per-category", type=int, default=200)
    d.add_argument("--test-per-category", type=int, default=20)
    d.add_argument("--workers", type=int, default=2)
    d.add_argument("--overwrite", action="store_true",
                   help="write into roots that list other objects (e.g. made with --train-per-category 0): "
                        "the objects the new split lists are kept, others deleted")
    d.set_defaults(func=cmd_data)
    s = sub.add_parser("segmenter")
    s.add_argument("--out", default=None)
    s.add_argument("--steps", type=int, default=4000)
    s.add_argument("--minutes", type=float, default=None)
    s.add_argument("--workers", type=int, default=1)
    s.add_argument("--lr", type=float, default=2e-3)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--init", type=Path, default=None, help="continue from these segmenter weights")
    s.add_argument("--backgrounds", type=Path, default=None,
                   help="photographs behind some scenes (experiments/backgrounds.py makes the folder)")
    s.add_argument("--recolour", type=float, default=0.0, help="share of objects and props recoloured")
    s.add_argument("--widths", type=int, nargs="+", default=None,
                   help="channels per stage; with --init, that segmenter widened to them")
    s.add_argument("--close", type=float, default=0.0,
                   help="share of photographs cropped close-up (clutter.photo_crop); adds a validation set")
    s.add_argument("--grey-pairs", type=float, default=0.0,
                   help="share of samples over a photograph with both it and the object made grey")
    s.add_argument("--more-data", nargs="*", type=Path, default=[],
                   help="more roots (e.g. runs/sweethome/data-photo) whose renders train and validate it; "
                        "each gives as many renders as data-photo (drawn, or repeated)")
    s.set_defaults(func=cmd_segmenter)
    t = sub.add_parser("train")
    t.add_argument("--run", type=Path, default=RUNS / "evolt-small-photo")
    t.add_argument("--steps", type=int, default=3000)
    t.add_argument("--minutes", type=float, default=None)
    t.add_argument("--lr", type=float, default=1e-4)
    t.add_argument("--val-every", type=int, default=500)
    t.add_argument("--reframe", type=float, default=0.0,
                   help="probability per view of framing a render as a photo is framed (preprocess)")
    t.set_defaults(func=cmd_train)
    r = sub.add_parser("report")
    r.add_argument("--run", type=Path, default=RUNS / "evolt-small-photo",
                   help="the retrained run to report as 'retrained'; '' reports only evolt-small and --also")
    r.add_argument("--set", type=Path, default=RUNS / "real-on-photos",
                   help="made by `volt3d photos make-real --out runs/photos/real-on-photos`")
    r.add_argument("--per-category", type=int, default=10, help="photo-split test objects per category")
    r.add_argument("--record", type=Path, default=RECORD, help="the record to resume and write")
    r.add_argument("--also", nargs="*", default=[], metavar="NAME=CHECKPOINT", help="more models to score")
    r.set_defaults(func=cmd_report)
    mk = sub.add_parser("masks")
    mk.add_argument("--segmenter", type=Path, default=None)
    mk.add_argument("--images", type=int, default=80)
    mk.add_argument("--seed", type=int, default=123)
    mk.add_argument("--record", type=Path, default=RECORD, help="the record to write the figures into")
    mk.set_defaults(func=cmd_masks)
    c = sub.add_parser("card")
    c.add_argument("--record", type=Path, default=RECORD,
                   help="a report's record, made with the shipped segmenter")
    c.set_defaults(func=cmd_card)
    sh = sub.add_parser("ship")
    sh.add_argument("--run", type=Path, default=RUNS / "evolt-small-photo")
    sh.add_argument("--segmenter", type=Path, default=None, help="also ship these segmenter weights")
    sh.set_defaults(func=cmd_ship)
    a = p.parse_args(argv)
    return a.func(a)


if __name__ == "__main__":
    raise SystemExit(main())
