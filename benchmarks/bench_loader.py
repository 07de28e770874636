"""What loading costs per object, per core: the pre-decoded store against PNG decoding, at 128² and 224².

Training set-up: 8 random views per object, the recipe's augmentation (and the field's, with the mirror
flip), batch 16. One thread, CPU time (``time.process_time``), so the figure is per core and does not depend
on what else runs. Three parts of a batch's path are timed:

- **worker**: what a DataLoader worker does per batch from the store (``StoreBatches[keys]``: gather the
  uint8 views, unpack the voxels, draw each object's augmentation);
- **augment**: the one pass on the training device (``Augment``) that turns the uint8 views into the
  model's input (here on the CPU, in the main process);
- **png**: the per-sample path (``store=off``): ``ShapeNetR2N2`` decoding 8 PNGs and ``Preprocess``, per
  object, for comparison.

Objects per CPU-second of worker + augment is what a core spends per object end to end; a GPU does the
augment part on the device, so a worker core then feeds worker-only objects/s. Also timed: the DataLoader
delivering whole batches with 1 worker (wall objects/s, main process only consuming).

    python benchmarks/bench_loader.py --root DATA_ROOT   # -> benchmarks/loader.{json,md}
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import torch

from volt3d.data.augment import Augment
from volt3d.data.batching import KeyedSamples, StoreBatches, TrainBatches, make_loader
from volt3d.data.r2n2 import ShapeNetR2N2
from volt3d.data.store import open_store
from volt3d.data.transforms import Preprocess, PreprocessConfig

HERE = Path(__file__).resolve().parent


def cpu_s(fn, repeats: int) -> float:
    fn()
    t = time.process_time()
    for _ in range(repeats):
        fn()
    return (time.process_time() - t) / repeats


def measure(
    root: Path, store_parent: Path, side: int, flip: bool, repeats: int, batch: int = 16, views: int = 8
) -> dict:
    cfg = PreprocessConfig(input_size=side, horizontal_flip=flip)
    ds = ShapeNetR2N2(
        root,
        root / "ShapeNet.json",
        split="train",
        n_views=views,
        view_selection="random",
        preprocess=Preprocess(cfg, train=True),
    )
    t0 = time.perf_counter()
    store = open_store(store_parent, root, ds.items, crop=cfg.crop_size, workers=2)
    build_s = time.perf_counter() - t0
    batches = StoreBatches(store, cfg, train=True, view_selection="random")
    sampler = TrainBatches(len(ds), batch, n_views=views, n_views_range=None)
    keys = list(sampler)
    t0 = time.process_time()
    for key in keys:  # the first epoch: pages mapped and the views' CRCs checked once (then never again)
        batches[key]
    first_epoch = (time.process_time() - t0) / (len(keys) * batch)
    for epoch in range(1, 4):  # steady state: most views read (and checked) once already
        sampler.set_epoch(epoch)
        for key in sampler:
            batches[key]
    sampler.set_epoch(4)
    keys = list(sampler)
    k = iter(range(10**9))
    worker = cpu_s(lambda: batches[keys[next(k) % len(keys)]], repeats) / batch
    sample = batches[keys[0]]
    aug = Augment(side)
    augment = cpu_s(lambda: aug(sample["views"], sample["params"]), repeats) / batch
    keyed = KeyedSamples(ds)
    png = cpu_s(lambda: [keyed[key] for key in keys[next(k) % len(keys)]], max(2, repeats // 4)) / batch
    loader = make_loader(
        batches, sampler=sampler, device=torch.device("cpu"), num_workers=1, persistent=False
    )
    it = iter(loader)
    next(it)
    t, n = time.perf_counter(), 0
    for b in it:
        n += len(b["model_id"])
    wall = n / (time.perf_counter() - t)
    return {
        "side": side,
        "flip": flip,
        "objects": len(ds),
        "store_build_s": round(build_s, 1),
        "worker_first_epoch_ms": round(first_epoch * 1e3, 3),
        "worker_ms": round(worker * 1e3, 3),
        "augment_ms": round(augment * 1e3, 3),
        "png_ms": round(png * 1e3, 2),
        "worker_objects_per_cpu_s": round(1 / worker),
        "worker_plus_augment_objects_per_cpu_s": round(1 / (worker + augment)),
        "png_objects_per_cpu_s": round(1 / png, 1),
        "loader_1_worker_objects_per_s": round(wall),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", type=Path, required=True, help="a generated root (volt3d data generate)")
    ap.add_argument("--repeats", type=int, default=40)
    ap.add_argument("--out", type=Path, default=HERE / "loader")
    args = ap.parse_args()
    torch.set_num_threads(1)
    parent = Path(tempfile.mkdtemp(prefix="bench_store_"))
    # Untimed: the store is built (2 processes) and its fresh pages written back first. Timed right after the
    # build, the first row's worker ran 2-3x slower than the same row timed again (1.09 against 0.37 ms an
    # object on the AMD EPYC of 2026-12-22): the row-to-row spread of the tables before this pass.
    measure(args.root, parent, 128, False, 2)
    os.sync()
    load0 = os.getloadavg()
    rows = [
        measure(args.root, parent, side, flip, args.repeats) for side in (128, 224) for flip in (False, True)
    ]
    cpu = next(
        (
            ln.split(":", 1)[1].strip()
            for ln in Path("/proc/cpuinfo").read_text().splitlines()
            if ln.startswith("model name")
        ),
        platform.processor(),
    )
    result = {
        "machine": {"cpu": cpu, "cores": os.cpu_count(), "torch": torch.__version__},
        "load_before": [round(x, 2) for x in load0],
        "load_after": [round(x, 2) for x in os.getloadavg()],
        "command": f"python benchmarks/bench_loader.py --root {args.root}",
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "rows": rows,
    }
    args.out.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    lines = [
        f"# Loader cost per object, one core ({result['date']})",
        "",
        f"Machine: {cpu}, {os.cpu_count()} cores, torch {torch.__version__}; load average "
        f"{result['load_before'][0]} → {result['load_after'][0]}. 8 random views, batch 16, one thread, "
        f"CPU time. `{result['command']}` ({rows[0]['objects']} training objects).",
        "",
        "| input | mirror flip | worker ms/object (first epoch) | augment ms/object | worker obj/CPU-s | "
        "worker + augment "
        "obj/CPU-s | PNG path obj/CPU-s | DataLoader, 1 worker, obj/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['side']}² | {'yes' if r['flip'] else 'no'} | {r['worker_ms']} "
            f"({r['worker_first_epoch_ms']}) | {r['augment_ms']} | "
            f"{r['worker_objects_per_cpu_s']} | {r['worker_plus_augment_objects_per_cpu_s']} | "
            f"{r['png_objects_per_cpu_s']} | {r['loader_1_worker_objects_per_s']} |"
        )
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
