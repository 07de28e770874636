"""Procedural ShapeNet generation speed: objects/s for 24 views + voxels written, end to end.

    .venv/bin/python benchmarks/bench_generation.py [--per-category 8] [--workers 2] [--repeats 2]

Times ``generate_dataset`` into a fresh temporary directory (worker start-up included) and, in
one process, each stage of one object (shape, mesh, render, voxelise, PNG writing). Writes
``benchmarks/generation.json`` and ``benchmarks/generation.md``. The machine's load average is
recorded beside the figures: on a shared machine it explains most of the spread between runs.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

from volt3d.data.camera import camera_from_metadata
from volt3d.data.procedural.generate import generate_dataset, object_seeds, sample_views
from volt3d.data.procedural.render import Renderer
from volt3d.data.procedural.shapes import FAMILIES, build_shape
from volt3d.data.procedural.voxelize import voxelize

HERE = Path(__file__).resolve().parent


def _cpu_seconds() -> float:
    """User + system CPU time of this process and of its finished children (the pool's workers)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def stage_times(objects_per_category: int = 2) -> dict[str, float]:
    """Mean wall and CPU milliseconds per object of each stage, in this process (one worker)."""
    renderer = Renderer()
    wall = dict.fromkeys(("shape", "mesh", "render", "voxelize", "png"), 0.0)
    n = 0
    cpu0 = time.process_time()
    for tax in FAMILIES:
        for i in range(objects_per_category):
            shape_rng, view_rng = object_seeds(0, tax, i)
            cams = [camera_from_metadata(*row) for row in sample_views(view_rng)]
            t = time.perf_counter()
            shape = build_shape(tax, shape_rng)
            t1 = time.perf_counter()
            mesh = shape.mesh()
            t2 = time.perf_counter()
            images = renderer.render(mesh, cams)
            t3 = time.perf_counter()
            voxelize(shape)
            t4 = time.perf_counter()
            for image in images:
                Image.fromarray(image, mode="RGBA").save(io.BytesIO(), format="PNG", compress_level=1)
            t5 = time.perf_counter()
            for key, dt in zip(wall, (t1 - t, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True):
                wall[key] += dt
            n += 1
    cpu = time.process_time() - cpu0
    renderer.release()
    out = {f"{k}_ms": round(1000 * v / n, 2) for k, v in wall.items()}
    out["total_cpu_ms"] = round(1000 * cpu / n, 2)
    return out


def quality(per_category: int, seed: int = 1) -> dict[str, dict[str, float]]:
    """Per category, over ``per_category`` objects and all 24 views: the R2N2 silhouette IoU of the
    voxels against the render alpha (``volt3d.data.camera.voxel_silhouette``, the protocol of the
    real-data test) and the render statistics of ``../shared/data/README.md``."""
    from scipy import ndimage

    from volt3d.data.camera import silhouette_iou, voxel_silhouette

    renderer = Renderer()
    table = {}
    for tax, (name, _) in FAMILIES.items():
        ious, sides, cover, edge, grey = [], [], [], [], []
        for i in range(per_category):
            shape_rng, view_rng = object_seeds(seed, tax, i)
            shape = build_shape(tax, shape_rng)
            cams = [camera_from_metadata(*row) for row in sample_views(view_rng)]
            images = renderer.render(shape.mesh(), cams)
            occ, scale, _ = voxelize(shape)
            surface = occ & ~ndimage.binary_erosion(occ)
            alpha = images[..., 3].astype(int)
            obj = alpha > 0
            ious.append(
                np.mean(
                    [
                        silhouette_iou(voxel_silhouette(surface, scale, c), m)
                        for c, m in zip(cams, obj, strict=True)
                    ]
                )
            )
            sides.append(np.mean([max(np.ptp(np.nonzero(m)[0]), np.ptp(np.nonzero(m)[1])) + 1 for m in obj]))
            cover.append(obj.mean())
            edge.append(((alpha > 0) & (alpha < 255)).sum() / obj.sum())
            grey.append(images[..., :3].mean(-1)[alpha == 255].mean())
        table[name] = {
            "iou_mean": round(float(np.mean(ious)), 3),
            "iou_min": round(float(np.min(ious)), 3),
            "frac_objects_iou_ge_0.85": round(float(np.mean(np.array(ious) >= 0.85)), 2),
            "bbox_side_px": round(float(np.mean(sides)), 1),
            "coverage": round(float(np.mean(cover)), 3),
            "partial_alpha_frac": round(float(np.mean(edge)), 3),
            "grey": round(float(np.mean(grey)), 1),
        }
    renderer.release()
    return table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-category", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--quality-per-category", type=int, default=8, help="objects per category for IoU/stats")
    args = ap.parse_args()

    runs = []
    for r in range(args.repeats):
        tmp = Path(tempfile.mkdtemp(prefix="volt3d-bench-gen-"))
        try:
            load = os.getloadavg()[0]
            cpu0 = _cpu_seconds()
            t = time.perf_counter()
            generate_dataset(
                tmp, per_category=args.per_category, seed=r, workers=args.workers, progress=False
            )
            dt = time.perf_counter() - t
            cpu = _cpu_seconds() - cpu0
            n = args.per_category * len(FAMILIES)
            size = sum(f.stat().st_size for f in tmp.rglob("*") if f.is_file())
            runs.append(
                {
                    "objects": n,
                    "seconds": round(dt, 2),
                    "objects_per_s": round(n / dt, 2),
                    "cpu_ms_per_object": round(1000 * cpu / n, 1),
                    "load_avg_1min_before": round(load, 2),
                    "bytes_per_object": size // n,
                }
            )
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    stages = stage_times()
    qual = quality(args.quality_per_category)
    renderer = Renderer()
    with renderer.ctx:
        gl = renderer.ctx.info["GL_RENDERER"]
    renderer.release()
    best = max(r["objects_per_s"] for r in runs)
    result = {
        "command": "benchmarks/bench_generation.py "
        f"--per-category {args.per_category} --workers {args.workers} --repeats {args.repeats}",
        "workers": args.workers,
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "gl_renderer": gl,
        "runs": runs,
        "best_objects_per_s": best,
        "median_objects_per_s": round(float(np.median([r["objects_per_s"] for r in runs])), 2),
        "cpu_ms_per_object": round(float(np.median([r["cpu_ms_per_object"] for r in runs])), 1),
        "stages_one_process": stages,
        "quality_per_category": qual,
        "target_objects_per_s": 20,
    }
    (HERE / "generation.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "# Procedural ShapeNet generation speed",
        "",
        f"`{result['command']}` on {os.cpu_count()} CPU cores, renderer `{gl}`.",
        "Each object: shape, 24 renders (137×137 RGBA PNG), metadata, 32³ binvox, written atomically.",
        "",
        "| run | objects | seconds | objects/s | CPU ms/object | load avg before |",
        "|---|---|---|---|---|---|",
        *[
            f"| {i} | {r['objects']} | {r['seconds']} | {r['objects_per_s']} | {r['cpu_ms_per_object']} "
            f"| {r['load_avg_1min_before']} |"
            for i, r in enumerate(runs)
        ],
        "",
        f"Best {best} objects/s, median {result['median_objects_per_s']} (target ≥ 20 with 2 workers).",
        f"CPU cost: {result['cpu_ms_per_object']} ms per object (all processes, renderer threads included),",
        f"i.e. {os.cpu_count()} otherwise idle cores could sustain about "
        f"{round(os.cpu_count() * 1000 / result['cpu_ms_per_object'], 1)} objects/s; the wall-clock rate "
        "is lower when other jobs share the cores (load average column).",
        "",
        "Per-object stages in one process (wall ms; `total_cpu_ms` counts the renderer's threads too):",
        "",
        "| " + " | ".join(stages) + " |",
        "|" + "---|" * len(stages),
        "| " + " | ".join(str(v) for v in stages.values()) + " |",
        "",
        f"Quality, {args.quality_per_category} objects per category (seed 1), all 24 views: silhouette IoU",
        "of the voxels against the render alpha (the real-data protocol; real bench 0.93, chair 0.95) and",
        "render statistics (13 real objects: bbox side 93 px, coverage 0.16, partial alpha 0.21, grey 132).",
        "",
        "| category | IoU mean | IoU min | objects ≥ 0.85 | bbox side px | coverage | partial alpha | grey |",
        "|---|---|---|---|---|---|---|---|",
        *[
            f"| {name} | {q['iou_mean']} | {q['iou_min']} | {q['frac_objects_iou_ge_0.85']} "
            f"| {q['bbox_side_px']} | {q['coverage']} | {q['partial_alpha_frac']} | {q['grey']} |"
            for name, q in qual.items()
        ],
        "",
    ]
    (HERE / "generation.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
