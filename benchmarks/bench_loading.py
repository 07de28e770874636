"""Loading throughput: objects/s through ShapeNetR2N2 + DataLoader, with and without the uint8 cache.

Training set-up: 8 random views per object, training augmentations on, input 128² (and the paper's
224² for reference), batch 32, shuffled, 2 DataLoader workers. Objects are copies of the two real
sample objects under new ids (loading speed only; never train on them) and, with ``--root``, the
train split of that root (e.g. ``volt3d data generate`` output).

    .venv/bin/volt3d data generate --out /tmp/gen_bench --per-category 62 --seed 1 --workers 2 --generator v1
    .venv/bin/python benchmarks/bench_loading.py --root /tmp/gen_bench   # -> benchmarks/loading.{json,md}
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import torch

from volt3d.data.r2n2 import ShapeNetR2N2, rendering_dir, voxel_path
from volt3d.data.transforms import Preprocess, PreprocessConfig

HERE = Path(__file__).resolve().parent
SAMPLE = HERE.parent.parent / "shared" / "data" / "shapenet-r2n2-sample"


def replicate(dst: Path, copies: int) -> Path:
    entries = []
    for e in json.loads((SAMPLE / "ShapeNet.json").read_text()):
        t, m = e["taxonomy_id"], e["test"][0]
        ids = [f"bench-copy-{m}-{k:04d}" for k in range(copies)]
        for new in ids:
            shutil.copytree(rendering_dir(SAMPLE, t, m).parent, dst / "ShapeNetRendering" / t / new)
            shutil.copytree(voxel_path(SAMPLE, t, m).parent, dst / "ShapeNetVox32" / t / new)
        entries.append({**e, "train": ids, "val": [], "test": []})
    split = dst / "ShapeNet.json"
    split.write_text(json.dumps(entries))
    for p in dst.rglob("*"):
        p.chmod(0o755 if p.is_dir() else 0o644)
    return split


def measure(root, split, size, workers, cache_dir, epochs, batch_size=32, n_views=8):
    ds = ShapeNetR2N2(
        root,
        split,
        split="train",
        n_views=n_views,
        view_selection="random",
        preprocess=Preprocess(PreprocessConfig(input_size=size), train=True),
        cache_dir=cache_dir,
    )
    build_s = None
    if cache_dir is not None:
        t = time.perf_counter()
        ds.build_cache()
        build_s = time.perf_counter() - t
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=True, num_workers=workers)
    rates, cpu_rates = [], []
    for epoch in range(epochs + 1):
        ds.set_epoch(epoch)
        n, t0 = 0, time.perf_counter()  # includes worker start-up: a conservative figure
        cpu0 = _cpu_seconds()
        for batch in loader:
            n += batch["images"].shape[0]
        wall = time.perf_counter() - t0
        # Non-persistent workers have exited here, so their CPU time is in RUSAGE_CHILDREN.
        cpu = _cpu_seconds() - cpu0
        if epoch > 0:
            rates.append(n / wall)
            cpu_rates.append(n / cpu)
    assert batch["images"].shape[1:] == (n_views, 3, size, size)
    return {
        "objects_per_s": max(rates),
        "epochs": rates,
        "objects_per_cpu_s": max(cpu_rates),
        "cache_build_s": build_s,
        "objects": len(ds),
    }


def _cpu_seconds() -> float:
    """User + system CPU time of this process and its exited children (the DataLoader workers)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--root", type=Path, default=None, help="also benchmark this root's train split (e.g. generated data)"
    )
    parser.add_argument("--copies", type=int, default=400, help="copies of each sample object")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--epochs", type=int, default=2, help="timed epochs (best is reported)")
    parser.add_argument("--out", type=Path, default=HERE / "loading.json")
    args = parser.parse_args()

    load_start = os.getloadavg()[0]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sources = [
            ("copies of the 2 real sample objects", tmp / "root", replicate(tmp / "root", args.copies))
        ]
        if args.root is not None:
            sources.append((f"procedural ({args.root.name})", args.root, args.root / "ShapeNet.json"))
        for k, (source, root, split) in enumerate(sources):
            for size in (128, 224):
                for cached in (False, True):
                    cache_dir = tmp / f"cache{k}-{size}" if cached else None
                    r = measure(root, split, size, args.workers, cache_dir, args.epochs)
                    rows.append(
                        {
                            "data": source,
                            "input_size": size,
                            "views": 8,
                            "workers": args.workers,
                            "cache": cached,
                            **r,
                        }
                    )
                    print(json.dumps(rows[-1]), flush=True)
    result = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"load average {load_start:.1f} at the start, {os.getloadavg()[0]:.1f} at the end",
        "python": sys.version.split()[0],
        "torch": torch.__version__,
        "command": "python benchmarks/bench_loading.py " + " ".join(sys.argv[1:]),
        "batch_size": 32,
        "target_objects_per_s": 150,
        "rows": rows,
    }
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    md = [
        "# Loading benchmark",
        "",
        f"Machine: {result['machine']}; torch {result['torch']}.",
        f"Command: `{result['command']}`. 8 random views, training augmentations, batch 32, shuffled,",
        f"{args.workers} DataLoader workers (started each epoch, start-up included); best of {args.epochs} "
        "epochs after a warm-up epoch. Target ≥ 150 objects/s at 128².",
        f"Procedural data: the train split of `{args.root}` "
        f"({next(r['objects'] for r in rows if r['data'].startswith('procedural'))} objects)."
        if args.root is not None
        else "",
        "",
        "objects/s is wall-clock on this machine as it was (a load average above 2 means other jobs shared",
        "its 2 cores: the figure is then a lower bound); objects per",
        "CPU-second counts the CPU time of the main process and the workers, a load-independent figure",
        "(2 uncontended workers deliver at most about twice it).",
        "",
        "| data | input | cache | objects/s | objects per CPU-s | cache build (s) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        build = f"{r['cache_build_s']:.1f}" if r["cache_build_s"] is not None else "–"
        kind = "uint8 .npy" if r["cache"] else "PNG"
        md.append(
            f"| {r['data']} | {r['input_size']}² | {kind} | {r['objects_per_s']:.0f} "
            f"| {r['objects_per_cpu_s']:.0f} | {build} |"
        )
    args.out.with_suffix(".md").write_text("\n".join(md) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
