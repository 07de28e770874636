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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-category", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()

    runs = []
    for r in range(args.repeats):
        tmp = Path(tempfile.mkdtemp(prefix="volt3d-bench-gen-"))
        try:
            load = os.getloadavg()[0]
            t = time.perf_counter()
            generate_dataset(tmp, per_category=args.per_category, seed=r, workers=args.workers, progress=False)
            dt = time.perf_counter() - t
            n = args.per_category * len(FAMILIES)
            size = sum(f.stat().st_size for f in tmp.rglob("*") if f.is_file())
            runs.append({"objects": n, "seconds": round(dt, 2), "objects_per_s": round(n / dt, 2),
                         "load_avg_1min_before": round(load, 2), "bytes_per_object": size // n})
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    stages = stage_times()
    renderer = Renderer()
    with renderer.ctx:
        gl = renderer.ctx.info["GL_RENDERER"]
    renderer.release()
    best = max(r["objects_per_s"] for r in runs)
    result = {
        "command": f"benchmarks/bench_generation.py --per-category {args.per_category} --workers {args.workers}",
        "workers": args.workers,
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "gl_renderer": gl,
        "runs": runs,
        "best_objects_per_s": best,
        "median_objects_per_s": float(np.median([r["objects_per_s"] for r in runs])),
        "stages_one_process": stages,
        "target_objects_per_s": 20,
    }
    (HERE / "generation.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "# Procedural ShapeNet generation speed",
        "",
        f"`{result['command']}` on {os.cpu_count()} CPU cores, renderer `{gl}`.",
        "Each object: shape, 24 renders (137×137 RGBA PNG), metadata, 32³ binvox, written atomically.",
        "",
        "| run | objects | seconds | objects/s | load avg before |",
        "|---|---|---|---|---|",
        *[f"| {i} | {r['objects']} | {r['seconds']} | {r['objects_per_s']} | {r['load_avg_1min_before']} |"
          for i, r in enumerate(runs)],
        "",
        f"Best {best} objects/s, median {result['median_objects_per_s']} (target ≥ 20 with 2 workers).",
        "",
        "Per-object stages in one process (wall ms; `total_cpu_ms` counts the renderer's threads too):",
        "",
        "| " + " | ".join(stages) + " |",
        "|" + "---|" * len(stages),
        "| " + " | ".join(str(v) for v in stages.values()) + " |",
        "",
    ]
    (HERE / "generation.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
