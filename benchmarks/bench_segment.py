"""What the automatic mask costs per image: the shipped segmenter, the border matting, and both as
``volt3d reconstruct`` runs them (:func:`volt3d.masking.auto_mask`), on 512² RGB photos.

    .venv/bin/python benchmarks/bench_segment.py        # -> benchmarks/segment.{json,md}

The images are procedural composites (:func:`volt3d.data.procedural.clutter.compose` of the sample
objects in ``../shared/data/shapenet-r2n2-sample``, at 512²), so the figure needs no photograph. Each
path is warmed up, then timed ``--reps`` times over the images, interleaved; the median per image is
reported, with the torch threads, the CPU and the load average beside it; and the views of one object
segmented together (:func:`volt3d.masking.auto_masks`, groups of 4, per view). Target (issue 26):
auto_mask adds at most 50 ms per 512² image on a 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from bench_models import cpu_name
from PIL import Image

from volt3d import masking, segment
from volt3d.data.procedural import clutter
from volt3d.images import estimate_mask

HERE = Path(__file__).resolve().parent
SAMPLE = HERE.parent.parent / "shared" / "data" / "shapenet-r2n2-sample"


def images(n: int, side: int) -> list[np.ndarray]:
    renders = sorted(SAMPLE.glob("ShapeNetRendering/*/*/rendering/0[0-3].png"))
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        rgba = np.asarray(Image.open(renders[i % len(renders)]).convert("RGBA"))
        out.append(clutter.compose(rgba, rng, side)[0])
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--side", type=int, default=512)
    p.add_argument("--images", type=int, default=8)
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--out", type=Path, default=HERE / "segment")
    p.add_argument("--also", nargs="*", default=[], metavar="NAME=FILE",
                   help="other segmenter weights timed beside the shipped one, in the same process")
    a = p.parse_args()
    seg = segment.shipped()
    if seg is None:
        raise SystemExit(f"no shipped segmenter at {segment.SHIPPED}")
    ims = images(a.images, a.side)
    paths = {"segmenter": seg, "border matting": estimate_mask,
             "auto_mask": lambda rgb: masking.auto_mask(rgb, "bench", seg)}
    for spec in a.also:
        name, path = spec.split("=", 1)
        other = segment.load(path)
        paths[f"segmenter ({name})"] = other
        paths[f"auto_mask ({name})"] = lambda rgb, o=other: masking.auto_mask(rgb, "bench", o)
    for f in paths.values():
        f(ims[0])
    times: dict[str, list[float]] = {k: [] for k in paths}
    for _ in range(a.reps):
        for name, f in paths.items():
            for rgb in ims:
                t = time.perf_counter()
                f(rgb)
                times[name].append(time.perf_counter() - t)
    together = "auto_masks, 4 views together (per view)"  # one object's views: prepare_views' path
    paths[together] = None
    times[together] = []
    for _ in range(a.reps):
        for i in range(0, len(ims) - 3, 4):
            t = time.perf_counter()
            masking.auto_masks(ims[i:i + 4], ["bench"] * 4, seg)
            times[together].append((time.perf_counter() - t) / 4)
    result = {
        "cpu": cpu_name(), "cores": os.cpu_count(), "torch_threads": torch.get_num_threads(),
        "load_average": [round(v, 2) for v in os.getloadavg()], "side": a.side, "images": a.images,
        "reps": a.reps, "date": time.strftime("%Y-%m-%d"),
        "ms_per_image": {k: round(1000 * float(np.median(v)), 1) for k, v in times.items()},
        "ms_p90": {k: round(1000 * float(np.percentile(v, 90)), 1) for k, v in times.items()},
    }
    a.out.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    rows = "\n".join(f"| {k} | {result['ms_per_image'][k]} | {result['ms_p90'][k]} |" for k in paths)
    a.out.with_suffix(".md").write_text(
        f"{a.images} procedural {a.side}² RGB images × {a.reps}; {result['cpu']}, {result['cores']} cores, "
        f"{result['torch_threads']} torch threads, load average {result['load_average']}, "
        f"{result['date']}\n\n"
        f"| path | median ms / image | p90 ms |\n|---|---|---|\n{rows}\n")
    print(a.out.with_suffix(".md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
