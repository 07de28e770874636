"""Real meshes on real photographs that the evaluation never reads: a development set for issue 26.

    python experiments/sweethome.py --src runs/photos/bg-src --out runs/sweethome --voxels-only
    python experiments/photo_proxy.py make       # runs/photos/meshes-on-photos
    python experiments/photo_proxy.py report --also NAME=CHECKPOINT ...   # results/photos/proxy.json

The real set of docs/photos.md (seven ShapeNet objects over scikit-image's photographs) is reserved: no
choice may read it, and its 21 photographs swing by up to 0.35 IoU per object between two segmenters
that every validation set calls equal (docs/photos.md, findings 12-16). This set is built the same way
(:func:`volt3d.photos.make_real_set`: each view pasted at a random place and scale, the object about half
the frame, on a random crop of a photograph, saved as RGB JPEG with its true mask beside it) from what
choices may read:

- **objects**: the val and test models of Sweet Home 3D's catalogues (``experiments/sweethome.py``: real
  furniture, lamps, cars and a phone; 48 models, which no reconstruction model trained on; the segmenter
  trained on the other 185 and was chosen on these), with voxels made from their meshes;
- **photographs**: the held-out photographs of the segmenter's background folders (``val/`` of
  ``backgrounds-3``: wallpapers, textures, package sample pictures; of ``backgrounds-salient``:
  photographs of one salient thing each), which no segmenter trained on;
- **views**: ``--views`` of each object's 24 R2N2-camera renders (the real set's kind) and as many of its
  photo-camera renders (elevation 0-60°, framed: :mod:`volt3d.data.procedural.photo`), each in
  ``--draws`` independent draws of views, photographs and placements.

``report`` scores each model through the user's path (:func:`volt3d.photos.score_objects`: the shipped
segmenter, the framing, the model), beside the same views with their true masks and as clean renders,
with the category and global mean shapes of v2's 13,000 training objects on the same objects.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import ROOT, load_avg, machine  # noqa: E402

SWEETHOME = ROOT / "runs" / "sweethome"
BACKGROUNDS = (ROOT / "runs" / "photos" / "backgrounds-3" / "val",
               ROOT / "runs" / "photos" / "backgrounds-salient" / "val")
SET = ROOT / "runs" / "photos" / "meshes-on-photos"
RECORD = ROOT / "results" / "photos" / "proxy.json"
V2 = ROOT / "data" / "procedural-13-v2"
KINDS = {"r2n2 cameras": "data-r2n2", "photo cameras": "data-photo"}
SPLITS = ("val", "test")


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def held_out_photographs(folders=BACKGROUNDS) -> dict:
    """{folder/name: RGB uint8} of the held-out photographs."""
    import numpy as np
    from PIL import Image

    out = {}
    for folder in folders:
        files = sorted(Path(folder).glob("*.jpg"))
        if not files:
            raise SystemExit(f"{folder}: no held-out photographs (experiments/backgrounds.py makes them)")
        out.update({f"{folder.parent.name}/{f.name}": np.asarray(Image.open(f).convert("RGB"))
                    for f in files})
    return out


def _draw_dir(kind: str, draw: int) -> Path:
    return SET / KINDS[kind] / f"draw-{draw}"


def cmd_make(args) -> int:
    from volt3d.photos import make_real_set

    photos = held_out_photographs()
    for kind, root in KINDS.items():
        for draw in range(args.draws):
            out = make_real_set(SWEETHOME / root, _draw_dir(kind, draw), views=args.views,
                                seed=1000 * draw + list(KINDS).index(kind), photos=photos, splits=SPLITS)
            _log(f"{kind}, draw {draw}: {out}")
    return 0


def objects(kind: str, draws: int) -> list[dict]:
    from volt3d.photos import real_set_objects

    out = []
    for draw in range(draws):
        out += real_set_objects(_draw_dir(kind, draw), SWEETHOME / KINDS[kind])
    return out


def cmd_report(args) -> int:
    from photos import _scored, _segmenter, _split_priors, same_segmenter

    from volt3d.inference import load

    record = json.loads(args.record.read_text()) if args.record.is_file() else {}
    shipped = _segmenter()
    if not same_segmenter(record.setdefault("segmenter", shipped), shipped):
        raise SystemExit(f"{args.record}: made with another segmenter; start a new --record")
    record.update(machine=machine(), command="python " + " ".join(sys.argv), draws=args.draws)
    models = dict(a.split("=", 1) for a in args.also)
    for name, ckpt in models.items():
        shown = ckpt if not Path(ckpt).exists() else os.path.relpath(ckpt, ROOT)
        res = record.setdefault("models", {}).setdefault(name, {"checkpoint": shown})
        for kind in KINDS:
            if kind not in res:
                _log(f"{name}: {kind} (load {load_avg()})")
                res[kind] = _scored(load(ckpt), objects(kind, args.draws))
                args.record.parent.mkdir(parents=True, exist_ok=True)
                args.record.write_text(json.dumps(record, indent=1) + "\n")
    if "priors" not in record:
        record["priors"] = {"training objects": "data/procedural-13-v2 (13,000)",
                            **_split_priors(objects("r2n2 cameras", args.draws), V2)}
        args.record.write_text(json.dumps(record, indent=1) + "\n")
    print("\n".join(table(record)))
    return 0


def cmd_masks(args) -> int:
    """Mask IoU of the user's masking path (:func:`volt3d.masking.auto_masks`: the border matting where the
    background is plain, else the segmenter, the views of an object together) on this set, per camera
    kind and split, for each combination of the segmenter's input side, colour weight and shared
    share: the knobs of :mod:`volt3d.segment` and :mod:`volt3d.masking` re-measured on real meshes over
    held-out photographs. Choose on ``val``; ``test`` says whether the choice holds."""
    import itertools

    import numpy as np
    from photos import _segmenter
    from PIL import Image

    from volt3d import masking, segment
    from volt3d.photos import mask_iou

    shipped, val_ids = segment.shipped(), _val_ids()
    record = json.loads(args.out.read_text()) if args.out.is_file() else {}
    record.update(machine=machine(), command="python " + " ".join(sys.argv), draws=args.draws,
                  segmenter=_segmenter()["sha256"])
    rows = record.setdefault("configs", {})
    for side, colour, shared in itertools.product(args.side, args.colour, args.shared):
        key = f"side {side}, colour {colour}, shared {shared}"
        if key in rows:
            continue
        seg = segment.Segmenter(shipped.net, side=side, flip=segment.FLIP, colour=colour)
        t0, res = time.perf_counter(), {}
        for kind in KINDS:
            for obj in objects(kind, args.draws):
                rgbs = [np.asarray(Image.open(f).convert("RGB")) for f in obj["photos"]]
                found = masking.auto_masks(rgbs, [str(f) for f in obj["photos"]], seg, shared=shared)
                ious = [0.0 if isinstance(a, Exception) else mask_iou(a[0], Path(m))
                        for a, m in zip(found, obj["masks"], strict=True)]
                split = "val" if obj["model_id"] in val_ids else "test"
                res.setdefault(f"{kind}, {split}", []).extend(ious)
        rows[key] = {k: float(np.mean(v)) for k, v in sorted(res.items())}
        rows[key]["seconds"] = round(time.perf_counter() - t0, 1)
        _log(f"{key}: " + ", ".join(f"{k} {v:.3f}" for k, v in rows[key].items()) + f" (load {load_avg()})")
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=1) + "\n")
    return 0


def _val_ids() -> set[str]:
    from volt3d.data.r2n2 import load_split, split_items

    return {m for _, m in split_items(load_split(SWEETHOME / "data-r2n2" / "ShapeNet.json"), "val")}


def table(record: dict) -> list[str]:
    pri = record["priors"]
    lines = [f"Priors of v2's training objects on these objects: category {pri['category']:.3f}, "
             f"global {pri['global']:.3f}.", "",
             "| model | views | objects | IoU, photos | with true masks | clean | photos / clean | "
             "F-Score, photos | mask IoU | unsure views |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name, m in record.get("models", {}).items():
        for kind in KINDS:
            if kind in m:
                s = m[kind]["summary"]
                lines.append(f"| {name} | {kind} | {s['objects']} | {s['iou_photo']:.3f} | "
                             f"{s['iou_photo_true_masks']:.3f} | {s['iou_clean']:.3f} | "
                             f"{s['photo_over_clean']:.3f} | {s['fscore_photo']:.3f} | {s['mask_iou']:.3f} | "
                             f"{s['unsure_views']} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("make")
    m.add_argument("--views", type=int, default=3)
    m.add_argument("--draws", type=int, default=2)
    r = sub.add_parser("report")
    r.add_argument("--draws", type=int, default=2)
    r.add_argument("--record", type=Path, default=RECORD)
    r.add_argument("--also", nargs="+", required=True, metavar="NAME=CHECKPOINT")
    k = sub.add_parser("masks")
    k.add_argument("--draws", type=int, default=2)
    k.add_argument("--side", type=int, nargs="+", default=[192])
    k.add_argument("--colour", type=float, nargs="+", default=[0.8])
    k.add_argument("--shared", type=float, nargs="+", default=[1.0])
    k.add_argument("--out", type=Path, default=ROOT / "results" / "photos" / "proxy-masks.json")
    a = p.parse_args(argv)
    return {"make": cmd_make, "report": cmd_report, "masks": cmd_masks}[a.cmd](a)


if __name__ == "__main__":
    raise SystemExit(main())
