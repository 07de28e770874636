"""The figure "photos → masks → reconstructions" (docs/img/photos.png), drawn through the user's path.

    python experiments/photos_figure.py \
        --checkpoints evolt-small evolt-small-photo vtt-r2n2-conv-small \
        --labels evolt-small evolt-small-photo "default (vtt-r2n2-conv-small)" --out docs/img/photos.png

One row per object, in two groups: the seven real objects on real photographs
(``runs/photos/real-on-photos``, written by ``volt3d photos make-real``) and one object of each of a few
categories of the procedural photo split (``runs/photos/data-photo``). Per row: each photo (RGB JPEG, at
most ``--views``) with the mask the tool found drawn on it (outside the mask faded, its edge outlined) and,
below it, how the mask was obtained, its confidence and its IoU against the true mask; then each model's
reconstruction from those photos (``Reconstructor.prepare`` with no mask, as ``volt3d reconstruct``
does), voxels at the model's threshold, with its IoU against the ground truth; then the ground truth.
The masks do not depend on the model: they are found once per photo.
"""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import ROOT  # noqa: E402

from volt3d import metrics  # noqa: E402
from volt3d.data.binvox import read_binvox  # noqa: E402
from volt3d.images import ImageError  # noqa: E402
from volt3d.inference import load  # noqa: E402
from volt3d.photos import mask_iou, photo_split_objects, real_set_objects  # noqa: E402
from volt3d.plots import render_voxels  # noqa: E402

RUNS = ROOT / "runs" / "photos"
REAL_ROOT = ROOT.parent / "shared" / "data" / "shapenet-r2n2-real"
CATEGORIES = ("aeroplane", "chair", "table", "display")  # of the procedural split: two also in the real set
PANEL = 1.9  # inches per panel: 6 columns (2 models) make 1254 px
DPI = 110
RENDER = 200  # px of a voxel render: about a panel at DPI


def _name(checkpoint: str) -> str:
    """A checkpoint's default label: the last part of its path that is not a generic checkpoint name."""
    return [p for p in Path(checkpoint).parts if p not in ("checkpoints", "best", "last")][-1]


def overlay(photo_path: Path, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The photo (RGB float in [0, 1]) faded to white outside ``mask``, and the mask at the photo's size."""
    rgb = np.asarray(Image.open(photo_path).convert("RGB"), dtype=np.float32) / 255.0
    m = Image.fromarray((np.clip(mask, 0, 1) * 255).astype(np.uint8)).resize(rgb.shape[1::-1], Image.BILINEAR)
    a = np.asarray(m, dtype=np.float32)[..., None] / 255.0
    return rgb * (0.25 + 0.75 * a) + 0.75 * (1.0 - a), a[..., 0]


def objects(views: int, categories: tuple[str, ...]) -> list[tuple[str, list[dict]]]:
    """The two groups of rows: (title, objects), each object with a "name" for its row."""
    real = real_set_objects(RUNS / "real-on-photos", REAL_ROOT)
    for o in real:
        o["name"] = o["model_id"].removeprefix("sample-")
        o["photos"], o["masks"] = o["photos"][:views], o["masks"][:views]
    names = {e["taxonomy_id"]: e["taxonomy_name"]
             for e in json.loads((RUNS / "data-photo" / "ShapeNet.json").read_text())}
    procedural = []
    for o in photo_split_objects(RUNS / "data-photo", RUNS / "data-r2n2", views=views, per_category=1):
        if names[o["taxonomy_id"]] in categories:
            procedural.append({**o, "name": names[o["taxonomy_id"]]})
    return [("Real ShapeNet objects pasted on real photographs", real),
            ("Procedural objects in procedural clutter (photo cameras)", procedural)]


def rows_of(group: list[dict], models: dict, views: int) -> list[dict]:
    """Per object: the photo panels and, per model label, the reconstruction and its IoU (None if refused)."""
    first = next(iter(models.values()))
    out = []
    for o in group:
        gt = read_binvox(o["voxels"]).occupancy
        prepared, photos = [], []
        for p, m in zip(o["photos"], o["masks"], strict=True):
            try:
                v = first.prepare([p], warn=False)[0]
            except ImageError as e:  # the tool refuses this photo, and with it the object
                reason = str(e).removeprefix(f"{p}: ")
                photos.append((np.asarray(Image.open(p).convert("RGB")), None,
                               textwrap.fill(f"refused: {reason}", 36, max_lines=3)))
                continue
            unsure = ", unsure" if v.warning else ""
            photos.append((*overlay(p, v.mask), f"{v.mask_source} {v.confidence:.2f}{unsure}\n"
                                                f"mask IoU {mask_iou(v.mask, Path(m)):.2f}"))
            prepared.append(v)
        recon = {}
        for label, r in models.items():
            if len(prepared) < len(o["photos"]):
                recon[label] = None
                continue
            probs = r.predict(r.model_input(prepared))
            recon[label] = (probs >= r.threshold, float(metrics.iou(probs, gt, [r.threshold])[0]))
        out.append({"name": o["name"], "photos": photos, "recon": recon, "gt": gt > 0.5})
    return out


def draw(groups: list[tuple[str, list[dict]]], labels: list[str], views: int, out: Path) -> None:
    cols = views + len(labels) + 1
    heights = [len(rows) + 0.35 for _, rows in groups]
    fig = Figure(figsize=(PANEL * cols, PANEL * 1.22 * sum(heights)), layout="constrained")
    for sub, (title, rows) in zip(fig.subfigures(len(groups), 1, height_ratios=heights), groups, strict=True):
        sub.suptitle(title, fontsize=10, weight="bold")
        axes = sub.subplots(len(rows), cols, squeeze=False)
        for r, row in enumerate(rows):
            panels = [(im, mask, text, f"photo {i + 1} + mask found")
                      for i, (im, mask, text) in enumerate(row["photos"])]
            panels += [(None, None, "", "")] * (views - len(row["photos"]))
            for label in labels:
                rec = row["recon"][label]
                panels.append((render_voxels(rec[0], size=RENDER), None, f"IoU {rec[1]:.3f}", label) if rec
                              else (None, None, "no reconstruction:\na photo was refused", label))
            panels.append((render_voxels(row["gt"], size=RENDER), None, "", "ground truth"))
            for c, (im, mask, text, header) in enumerate(panels):
                ax = axes[r, c]
                ax.set_xticks([])
                ax.set_yticks([])
                if im is not None:
                    ax.imshow(im)
                    if mask is not None:
                        ax.contour(mask, [0.5], colors="#d62728", linewidths=0.7)
                    ax.set_xlabel(text, fontsize=7, labelpad=2)
                elif text:  # a blank square, the size of the renders beside it
                    ax.imshow(np.ones((RENDER, RENDER, 3)))
                    ax.text(0.5, 0.5, text, fontsize=7, ha="center", va="center", transform=ax.transAxes)
                else:
                    ax.axis("off")
                if r == 0:
                    ax.set_title(header, fontsize=8)
            axes[r, 0].set_ylabel(row["name"], fontsize=9)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI)
    Image.open(out).convert("RGB").quantize(256, method=Image.Quantize.MEDIANCUT).save(out, optimize=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoints", nargs="+", required=True, help="shipped model names or checkpoint paths")
    ap.add_argument("--labels", nargs="+", help="one per checkpoint (default: the checkpoint names)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "photos.png")
    ap.add_argument("--views", type=int, default=3, help="photos per object (the real set has 3)")
    ap.add_argument("--categories", nargs="+", default=list(CATEGORIES), help="procedural rows")
    args = ap.parse_args(argv)
    labels = args.labels or [_name(c) for c in args.checkpoints]
    if len(labels) != len(args.checkpoints):
        ap.error(f"{len(labels)} labels for {len(args.checkpoints)} checkpoints: give one per checkpoint")
    models = {lab: load(c) for lab, c in zip(labels, args.checkpoints, strict=True)}
    groups = [(title, rows_of(group, models, args.views))
              for title, group in objects(args.views, tuple(args.categories))]
    draw(groups, labels, args.views, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
