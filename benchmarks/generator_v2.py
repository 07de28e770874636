"""Generator v1 against v2 on the image figures of the real R2N2 renders, and the silhouette check.

    .venv/bin/python benchmarks/generator_v2.py --work /tmp/gen --configs v1:v1 v2:v1 v1:v2 v2:v2 \
        [--per-category 10] [--seed 0] [--real ../shared/data/shapenet-r2n2-real] [--sheet PNG]

For each SHAPES:MATERIALS config, generates (or completes) ``WORK/shapes-S-materials-M`` with
``volt3d data generate``'s generator and prints, over all its objects, the figures of the table in
``../shared/data/README.md`` (``volt3d.data.gap``'s definitions): mean, range over objects, and the
share of objects inside the real range; then the silhouette check (mean IoU over the 24 views of the
voxel surface projected with the R2N2 camera against the render's alpha, as
``tests/test_procedural.py`` computes it). ``--real`` adds the real objects' row; ``--sheet`` writes
a contact sheet of the last config (view 00 of 8 objects per category, one row per category).
Configs run one after another, so they can be run one per command on a busy machine.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw
from scipy import ndimage

from volt3d.data.binvox import read_binvox
from volt3d.data.camera import camera_from_metadata, read_metadata, silhouette_iou, voxel_silhouette
from volt3d.data.gap import measure_dataset
from volt3d.data.procedural.generate import GeneratorConfig, generate_dataset
from volt3d.data.r2n2 import load_split, read_png_rgba, rendering_dir, rendering_names, voxel_path

FIGURES = ["side_px", "coverage", "grey_mean", "grey_std", "colour_fraction", "partial_alpha"]
# Range over the 13 real objects measured in ../shared/data/README.md.
REAL_RANGE = [(73, 110), (0.05, 0.24), (81, 189), (23, 68), (0.0, 0.90), (0.10, 0.38)]


def figures(root: Path) -> str:
    """One markdown row per figure: mean (min-max) and the share of objects inside the real range."""
    a = np.array([[r[k] for k in FIGURES] for r in measure_dataset(root)])
    cells = []
    for j, (lo, hi) in enumerate(REAL_RANGE):
        inside = np.mean((a[:, j] >= lo) & (a[:, j] <= hi))
        cells.append(f"{a[:, j].mean():.3g} ({a[:, j].min():.3g}–{a[:, j].max():.3g}), {inside:.0%} in")
    return f"| {root.name} ({len(a)}) | " + " | ".join(cells) + " |"


def silhouettes(root: Path) -> str:
    """Mean silhouette IoU per object: voxel surface seen by each view's camera vs alpha > 0."""
    per_object = []
    for entry in load_split(root / "ShapeNet.json"):
        for mid in entry["train"] + entry["val"] + entry["test"]:
            directory = rendering_dir(root, entry["taxonomy_id"], mid)
            meta = read_metadata(directory / "rendering_metadata.txt")
            vox = read_binvox(voxel_path(root, entry["taxonomy_id"], mid))
            surface = vox.occupancy & ~ndimage.binary_erosion(vox.occupancy)
            alphas = [read_png_rgba(directory / n)[..., 3] > 0 for n in rendering_names(directory)]
            per_object.append(np.mean([
                silhouette_iou(voxel_silhouette(surface, vox.scale, camera_from_metadata(*m)), a)
                for m, a in zip(meta, alphas, strict=True)
            ]))
    v = np.array(per_object)
    share = np.mean(v >= 0.85)
    return f"{root.name}: mean IoU {v.mean():.3f}, min {v.min():.3f}, {share:.0%} of {len(v)} objects >= 0.85"


def contact_sheet(root: Path, out: Path, n: int = 8) -> None:
    rows = []
    for e in load_split(root / "ShapeNet.json"):
        ids = sorted(e["train"] + e["val"] + e["test"])[:n]
        tiles = [read_png_rgba(rendering_dir(root, e["taxonomy_id"], m) / "00.png").astype(float)
                 for m in ids]
        row = np.concatenate([t[..., :3] * t[..., 3:] / 255 + 240 * (1 - t[..., 3:] / 255) for t in tiles], 1)
        label = Image.new("RGB", (90, row.shape[0]), (240, 240, 240))
        ImageDraw.Draw(label).text((6, row.shape[0] // 2 - 6), e["taxonomy_name"], fill=(0, 0, 0))
        rows.append(np.concatenate([np.asarray(label, dtype=float), row], 1))
    Image.fromarray(np.concatenate(rows).astype(np.uint8)).save(out, optimize=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--configs", nargs="+", default=["v1:v1", "v2:v2"], metavar="SHAPES:MATERIALS")
    ap.add_argument("--per-category", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--real", type=Path, default=None)
    ap.add_argument("--sheet", type=Path, default=None)
    args = ap.parse_args()
    print("| set (objects) | " + " | ".join(FIGURES) + " |\n|" + "---|" * (len(FIGURES) + 1))
    if args.real is not None:
        print(figures(args.real))
    root = None
    for config in args.configs:
        shapes, materials = config.split(":")
        root = args.work / f"shapes-{shapes}-materials-{materials}"
        generate_dataset(root, args.per_category, args.seed, categories=None, progress=False,
                         config=GeneratorConfig(shapes, materials))
        print(figures(root))
        print(silhouettes(root))
    if args.sheet is not None and root is not None:
        contact_sheet(root, args.sheet)
        print(f"wrote {args.sheet}")


if __name__ == "__main__":
    main()
