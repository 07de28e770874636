"""Weight interpolation between the shipped evolt-small and its photo-camera fine-tune (WiSE-FT: Wortsman
et al., "Robust fine-tuning of zero-shot models", CVPR 2022): θ(α) = (1 - α) θ_evolt-small + α θ_photo.

    python experiments/soup.py --alphas 0 0.25 0.5 0.75 1 --out results/photos/soup.json

Both ends start from the same weights (the fine-tune's init), so the path between them stays in one basin,
and a point on it can keep most of the fine-tune's photo gain at little of its R2N2 cost. Each α is scored
on **val objects only** (procedural, of ``python experiments/photos.py data``): the R2N2 views of
``data-r2n2``'s val objects (24 views, the model's threshold), and the first ``--photos`` photos of
``data-photo``'s val objects, segmented by the shipped segmenter, through the user's path; each α's
checkpoint stays in ``runs/photos/soup-A/checkpoints/best`` for the test figures. ``--ship A --record
results/photos/photos-2.json`` copies it into the package as ``evolt-small-wise`` with its test figures
(``python experiments/photos.py report --also evolt-small-wise=...`` makes them).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
from safetensors.torch import load_file, save_file

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import ROOT, load_avg, machine  # noqa: E402

from volt3d import metrics  # noqa: E402
from volt3d.checkpoint import PRETRAINED_DIR, write_checksums  # noqa: E402
from volt3d.data.binvox import read_binvox  # noqa: E402
from volt3d.data.r2n2 import load_split  # noqa: E402
from volt3d.inference import load  # noqa: E402
from volt3d.photos import photo_split_objects, score_objects, summary  # noqa: E402

RUNS = ROOT / "runs" / "photos"
BASE_WEIGHTS = PRETRAINED_DIR / "evolt-small.safetensors"
PHOTO_RUN = RUNS / "evolt-small-photo" / "checkpoints" / "best"


def soup(alpha: float, out: Path, photo_run: Path = PHOTO_RUN) -> Path:
    """θ(alpha) written as a checkpoint directory ``out`` with the photo run's meta; returns ``out``."""
    a, b = load_file(BASE_WEIGHTS), load_file(photo_run / "model.safetensors")
    if a.keys() != b.keys():
        raise ValueError(f"{BASE_WEIGHTS} and {photo_run} hold different tensors")
    mixed = {k: ((1 - alpha) * a[k].double() + alpha * b[k].double()).to(a[k].dtype)
             if a[k].is_floating_point() else b[k] for k in a}
    out.mkdir(parents=True, exist_ok=True)
    save_file(mixed, out / "model.safetensors")
    meta = json.loads((photo_run / "meta.json").read_text())
    meta["soup"] = {"alpha": alpha, "of": ["evolt-small", _name(photo_run)], "command": " ".join(sys.argv)}
    (out / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    write_checksums(out)
    return out


SHIPPED_NAME = "evolt-small-wise"


def _name(photo_run: Path) -> str:
    """The fine-tune's name in the record: ``evolt-small-photo`` for the shipped one's run, else its run
    folder relative to the repository (``runs/photos/evolt-small-photo-all``)."""
    run = photo_run.resolve().parent.parent
    return "evolt-small-photo" if run == PHOTO_RUN.resolve().parent.parent else os.path.relpath(run, ROOT)


def ship(alpha: float, record_file: Path | None, photo_run: Path = PHOTO_RUN, prefix: str = "soup") -> int:
    """Copy θ(alpha) into the package as ``SHIPPED_NAME``: weights and meta, with where it came from and,
    from ``record_file``, its test figures and the priors."""
    ckpt = soup(alpha, RUNS / f"{prefix}-{alpha:g}" / "checkpoints" / "best", photo_run)
    meta = json.loads((ckpt / "meta.json").read_text())
    photo = json.loads((PRETRAINED_DIR / "evolt-small-photo.json").read_text())["pretrained"]
    record = json.loads(record_file.read_text()) if record_file is not None else {}
    evaluations = dict(record.get("models", {}).get(SHIPPED_NAME, {}))
    for e in evaluations.values():
        if isinstance(e, dict):
            e.pop("objects", None)
    meta["config"].update(data_root="DATA", out_dir=f"runs/photos/{prefix}-{alpha:g}")
    meta["pretrained"] = {
        "name": SHIPPED_NAME, "data": photo["data"],
        "interpolation": {"alpha": alpha, "of": ["evolt-small", _name(photo_run)],
                          "chosen_by": "the largest alpha whose R2N2 val IoU (24 views) is within 0.005 of "
                                       f"evolt-small's (results/photos/{prefix}.json, {prefix}-fine.json)"},
        "started_from": {"name": "evolt-small", "step": 15000}, "step": meta.get("step"),
        "evaluations": evaluations,  # the priors of the data, which the photo fine-tune's meta names
        "priors": photo.get("priors") or record.get("priors", {}),
    }
    shutil.copyfile(ckpt / "model.safetensors", PRETRAINED_DIR / f"{SHIPPED_NAME}.safetensors")
    (PRETRAINED_DIR / f"{SHIPPED_NAME}.json").write_text(json.dumps(meta, indent=1) + "\n")
    print(f"shipped {ckpt} as {SHIPPED_NAME}")
    return 0


def r2n2_val_iou(ckpt: Path, root: Path, views: int = 24) -> float:
    rec = load(ckpt, max_views=views)
    ious = []
    for entry in load_split(root / "ShapeNet.json"):
        for mid in entry["val"]:
            obj = root / "ShapeNetRendering" / entry["taxonomy_id"] / mid / "rendering"
            p = rec.reconstruct(sorted(obj.glob("*.png"))[:views])
            gt = read_binvox(root / "ShapeNetVox32" / entry["taxonomy_id"] / mid / "model.binvox").occupancy
            ious.append(float(metrics.iou_batch(p[None], gt[None], [rec.threshold])[0, 0]))
    return float(np.mean(ious))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--alphas", type=float, nargs="*", default=[])
    p.add_argument("--photos", type=int, default=8, help="photos per val object")
    p.add_argument("--out", type=Path, default=None, help="the JSON of the val figures")
    p.add_argument("--ship", type=float, default=None, help="ship this α's checkpoint as " + SHIPPED_NAME)
    p.add_argument("--record", type=Path, default=None, help="the report record with its test figures")
    p.add_argument("--photo-run", type=Path, default=PHOTO_RUN,
                   help="the fine-tune's checkpoint (default: the shipped evolt-small-photo's run)")
    p.add_argument("--prefix", default="soup", help="each α's checkpoint goes to runs/photos/PREFIX-α")
    args = p.parse_args(argv)
    if args.ship is not None:
        return ship(args.ship, args.record, args.photo_run, args.prefix)
    rows = []
    for alpha in args.alphas:
        ckpt = soup(alpha, RUNS / f"{args.prefix}-{alpha:g}" / "checkpoints" / "best", args.photo_run)
        photo = summary(score_objects(load(ckpt), photo_split_objects(
            RUNS / "data-photo", RUNS / "data-r2n2", views=args.photos, split="val")))
        rows.append({"alpha": alpha, "r2n2_val_iou_24": round(r2n2_val_iou(ckpt, RUNS / "data-r2n2"), 4),
                     "photo_val_iou": round(photo["iou_photo"], 4),
                     "photo_val_mask_iou": round(photo["mask_iou"], 4),
                     "photo_val_objects": photo["objects"]})
        print(json.dumps(rows[-1]), flush=True)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "machine": machine(),
                                        "load": load_avg(), "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
