"""The views of one object segmented together (``volt3d.segment.refine_views``), measured on validation
composites of several views of one object (docs/segmenter.md).

    python experiments/fine_tune_v2.py data                # data/procedural-13-v2 (its val objects)
    python experiments/backgrounds.py --src runs/photos/bg-src --out runs/photos/backgrounds-2
    python experiments/sweethome.py --src runs/photos/bg-src --out runs/sweethome   # optional: val meshes
    python experiments/segmenter_joint.py                  # results/segmenter/joint.json

A user gives ``VIEWS`` photos of one object. Each set here is ``OBJECTS`` val objects of the roots, each
seen in ``VIEWS`` of its renders, every view composited (:func:`volt3d.data.procedural.clutter.compose`,
two other objects' views as clutter, up to three held-out props behind it, a mirror and a JPEG round trip
as in training) over a crop of a held-out photograph of ``backgrounds-2/val``: ``different`` draws a photo
per view (the photo evaluation's way), ``same`` one photo per object (one room seen from several sides),
``recoloured`` is ``different`` with the object recoloured, alike in all its views. Each colour weight of
``WEIGHTS`` and share of ``SHARES`` runs the shipped segmenter through ``Segmenter.views``; mask IoU at 0.5
against the coverage. The first half of the objects choose (:func:`chosen`), the second half confirm.
Validation data only, never the photo evaluation's photographs or objects.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import ROOT, load_avg, machine  # noqa: E402

OUT = ROOT / "results" / "segmenter" / "joint.json"
ROOTS = [ROOT / "data" / "procedural-13-v2", ROOT / "runs" / "sweethome" / "data-r2n2"]
BACKGROUNDS = ROOT / "runs" / "photos" / "backgrounds-2"
SHARES = (0.0, 0.25, 0.5, 0.75, 1.0)
WEIGHTS = (0.8, 1.2, 1.6)  # the colour weight: 0.8 was chosen for one view alone (segmenter_refine.py)
TIE = 0.005
VIEWS = 3
OBJECTS = 104
SETS = ("different", "same", "recoloured")


def objects(roots: list[Path]) -> list[list[Path]]:
    """The render files of each val object of ``roots`` that exist, one list per object."""
    from volt3d.data.r2n2 import load_split

    out = []
    for root in roots:
        if not (root / "ShapeNet.json").is_file():
            print(f"{root}: not there, left out", flush=True)
            continue
        for entry in load_split(root / "ShapeNet.json"):
            for mid in entry["val"]:
                files = sorted((root / "ShapeNetRendering" / entry["taxonomy_id"] / mid / "rendering")
                               .glob("*.png"))
                if len(files) >= VIEWS:
                    out.append(files)
    return out


def scene(views: list[Path], pool: list[list[Path]], rng: np.random.Generator, photos, props, kind: str,
          side: int = 256) -> list[tuple[np.ndarray, np.ndarray]]:
    """``VIEWS`` composites of one object's ``views`` (see the module docstring), with their coverages."""
    from volt3d.data.procedural import clutter
    from volt3d.data.r2n2 import read_png_rgba

    pick = rng.choice(len(views), VIEWS, replace=False)
    one_photo = photos[int(rng.integers(len(photos)))]
    paint_seed = int(rng.integers(2**63))
    out = []
    for i in pick:
        obj = read_png_rgba(views[int(i)])
        if kind == "recoloured":
            obj = clutter.recolour(obj, np.random.default_rng(paint_seed), photos)
        others = [read_png_rgba(pool[int(j)][int(rng.integers(len(pool[int(j)])))])
                  for j in rng.choice(len(pool), 2, replace=False)]
        photo = one_photo if kind == "same" else photos[int(rng.integers(len(photos)))]
        extra = [props[int(j)] for j in rng.integers(len(props), size=rng.integers(4))]
        rgb, cover = clutter.compose(obj, rng, side, others, background=photo, props=extra)
        if rng.random() < 0.5:
            rgb, cover = rgb[:, ::-1], cover[:, ::-1]
        rgb = clutter.jpeg(np.ascontiguousarray(rgb), int(rng.integers(50, 96)))
        out.append((np.ascontiguousarray(rgb), np.ascontiguousarray(cover)))
    return out


def iou(pred: np.ndarray, truth: np.ndarray) -> float:
    return float((pred & truth).sum() / max(int((pred | truth).sum()), 1))


def chosen(record: dict) -> str:
    """The (weight, share) whose mean IoU over every set's first half is within ``TIE`` of the best: of
    those, the smallest share, then the smallest weight (the network's own map is trusted where they tie)."""
    means = {s: float(np.mean([r[k]["choose"] for k in SETS])) for s, r in record["grid"].items()}
    best = max(means.values())
    return min((s for s, m in means.items() if m >= best - TIE),
               key=lambda s: tuple(float(x.split("=")[1]) for x in s.split(", ")[::-1]))


def voxels(views: list[Path]) -> Path:
    """The voxel file of the object whose render files ``views`` are (R2N2 layout)."""
    folder = views[0].parent.parent  # ROOT/ShapeNetRendering/TAX/MID
    return folder.parent.parent.parent / "ShapeNetVox32" / folder.parent.name / folder.name / "model.binvox"


def reconstructions(model: str, sets: dict, pool: list[list[Path]], picked, shares) -> dict:
    """Per share, the IoU of ``model``'s reconstructions from each object's composites through the user's
    path (``Reconstructor.prepare``: its views segmented together with ``masking.SHARED`` = share, framed,
    reconstructed) against the object's voxels, at the model's threshold: what a mask is for."""
    from volt3d import masking, metrics
    from volt3d.data.binvox import read_binvox
    from volt3d.inference import load

    rec, out, before = load(model), {}, masking.SHARED
    truth = [read_binvox(voxels(pool[int(i)])).occupancy for i in picked]
    for share in shares:
        masking.SHARED, row = share, {}
        for kind, scenes in sets.items():
            ious = [float(metrics.iou(rec.predict(rec.model_input(rec.prepare([rgb for rgb, _ in views],
                                                                             warn=False))), gt,
                                      [rec.threshold])[0]) for views, gt in zip(scenes, truth, strict=True)]
            half = len(ious) // 2
            row[kind] = {"choose": round(float(np.mean(ious[:half])), 4),
                         "confirm": round(float(np.mean(ious[half:])), 4)}
        out[f"shared={share}"] = row
        print(model, share, json.dumps(row), flush=True)
    masking.SHARED = before
    return out


PHOTO_RUNS = ROOT / "runs" / "photos"
CONFIGS = ((0.0, 0.2), (1.0, 0.2), (0.0, 1.0), (1.0, 1.0))  # (masking.SHARED, segment.KEEP)


def photo_val(model: str, views: tuple[int, ...] = (3, 24)) -> dict:
    """``model``'s reconstructions from the photos of the procedural photo split's **val** objects (the
    130 val objects of ``runs/photos/data-photo``: photo cameras in procedural clutter, the photo split's
    own kind, never its test objects) through the user's path, at each (share, keep) of ``CONFIGS`` and
    the first ``views`` photos: IoU and mask IoU means (``volt3d.photos.score_objects``)."""
    from volt3d import masking, segment
    from volt3d.inference import load
    from volt3d.photos import photo_split_objects, score_objects

    rec, out, before = load(model), {}, (masking.SHARED, segment.KEEP)
    for shared, keep in CONFIGS:
        masking.SHARED, segment.KEEP = shared, keep
        for v in views:
            rows = score_objects(rec, photo_split_objects(PHOTO_RUNS / "data-photo", PHOTO_RUNS / "data-r2n2",
                                                          views=v, split="val"))
            out[f"shared={shared}, keep={keep}, views={v}"] = {
                "iou": round(float(np.mean([r["iou_photo"] for r in rows])), 4),
                "mask_iou": round(float(np.mean([r["mask_iou"] for r in rows])), 4), "objects": len(rows)}
            print(shared, keep, v, out[f"shared={shared}, keep={keep}, views={v}"], flush=True)
    masking.SHARED, segment.KEEP = before
    return out


def main(argv: list[str] | None = None) -> int:
    from volt3d.segment import load
    from volt3d.segment_train import read_backgrounds, read_props

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--roots", nargs="+", type=Path, default=ROOTS)
    p.add_argument("--backgrounds", type=Path, default=BACKGROUNDS)
    p.add_argument("--objects", type=int, default=OBJECTS)
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--keep", nargs="*", type=float, default=[], metavar="SHARE",
                   help="with --reconstruct: also reconstruct at these segment.KEEP values (share 1.0; "
                        "the record's shares were at KEEP 0.2, the value before this choice)")
    p.add_argument("--reconstruct", default=None, metavar="MODEL",
                   help="also score MODEL's reconstructions from the composites at each share (the record's "
                        "'reconstructions'), and choose the share by them")
    p.add_argument("--photo-val", default=None, metavar="MODEL",
                   help="only score MODEL on the photo split's val objects at each of CONFIGS (the record's "
                        "'photo split val')")
    args = p.parse_args(argv)
    if args.photo_val:
        record = json.loads(args.out.read_text()) if args.out.is_file() else {}
        record["photo split val"] = {"model": args.photo_val, "command": "python " + " ".join(sys.argv),
                                     "machine": machine(), "load": load_avg(), **photo_val(args.photo_val)}
        args.out.write_text(json.dumps(record, indent=1) + "\n")
        return 0
    from volt3d import segment

    seg, shipped_keep = load(), segment.KEEP  # the grid below runs at the former cleaning, then restores it
    pool = objects(args.roots)
    photos = read_backgrounds(args.backgrounds / "val")
    props = read_props(args.backgrounds / "props" / "val")
    rng = np.random.default_rng(2026)
    chosen_objects = rng.choice(len(pool), min(args.objects, len(pool)), replace=False)
    sets = {k: [scene(pool[int(i)], pool, rng, photos, props, k) for i in chosen_objects] for k in SETS}
    record = {"machine": machine(), "load": load_avg(), "command": "python " + " ".join(sys.argv),
              "roots": [str(r.relative_to(ROOT)) if r.is_relative_to(ROOT) else str(r) for r in args.roots],
              "objects": len(chosen_objects), "views": VIEWS, "grid": {}}
    if args.keep and args.out.is_file():  # the grid and shares are in the record already: add the keeps
        record = {**json.loads(args.out.read_text()), "keep_command": "python " + " ".join(sys.argv)}
    else:
        segment.KEEP = 0.2  # the cleaning when the share was chosen (the keep is chosen after it, below)
        for weight, share in [(w, s) for w in WEIGHTS for s in SHARES]:
            seg.colour, row = weight, {}
            for kind, scenes in sets.items():
                ious = []
                for views in scenes:
                    found = seg.views([rgb for rgb, _ in views], shared=share)
                    pairs = zip(found, views, strict=True)
                    ious.append(np.mean([iou(a > 0.5, c > 0.5) for (a, _, _), (_, c) in pairs]))
                half = len(ious) // 2
                row[kind] = {"choose": round(float(np.mean(ious[:half])), 4),
                             "confirm": round(float(np.mean(ious[half:])), 4)}
            record["grid"][f"weight={weight}, shared={share}"] = row
            print(weight, share, json.dumps(row), flush=True)
        record["chosen"] = chosen(record)
        if args.reconstruct:
            from volt3d.segment import COLOUR

            shares = reconstructions(args.reconstruct, sets, pool, chosen_objects, SHARES)
            record["reconstructions"] = {"model": args.reconstruct, "views": VIEWS, "weight": COLOUR,
                                         "shares": shares}
            record["chosen by the reconstructions"] = chosen({"grid": record["reconstructions"]["shares"]})
    if args.reconstruct and args.keep:
        record["keep"] = {}
        for keep in args.keep:
            segment.KEEP = keep
            record["keep"][f"keep={keep}"] = reconstructions(args.reconstruct, sets, pool, chosen_objects,
                                                             [1.0])["shared=1.0"]
        segment.KEEP = shipped_keep
        keeps = {"keep=0.2": record["reconstructions"]["shares"]["shared=1.0"], **record["keep"]}
        means = {k: float(np.mean([r[s]["choose"] for s in SETS])) for k, r in keeps.items()}
        best = max(means.values())  # the least removed within TIE of the best
        record["chosen keep"] = min((k for k, m in means.items() if m >= best - TIE),
                                    key=lambda k: float(k.split("=")[1]))
        print("keep chosen on the first halves:", record["chosen keep"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=1) + "\n")
    print("chosen on the first halves:", record["chosen"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
