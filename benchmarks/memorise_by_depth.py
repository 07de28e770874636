"""Trainability of the view encoder by depth: can a tiny VolT / EVolT memorise a few procedural objects?

    .venv/bin/python benchmarks/memorise_by_depth.py [--objects 4] [--steps 300] [--layers 1 2 4 8]

Generates ``--objects`` procedural objects (half chairs, half tables), trains a tiny VolT and EVolT
(d = 32, 2 heads, 32² input) with L = ``--layers`` encoder blocks on them for ``--steps`` steps per seed,
and scores them on the same objects (val = test = train) by the evaluation protocol. A model that is
wired right memorises them; the figures show how the plain view attention of VolT and the DiView of
EVolT (Sec. 3.2) train as L grows, the paper's motivation for DiView, without a long run. Writes
``benchmarks/memorise_by_depth.json`` and ``benchmarks/memorise_by_depth.md``.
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

from volt3d.data.procedural.generate import generate_dataset
from volt3d.engine import train
from volt3d.evaluation import evaluate
from volt3d.recipe import TrainConfig, load_train_config

HERE = Path(__file__).parent
TINY = {"input_size": 32, "small_channels": [8, 16], "d": 32, "heads": 2, "d_ff": 64, "dec_layers": 1,
        "embed_pool": 1}
PLAIN = {"train_background": None, "brightness": 0, "contrast": 0, "saturation": 0, "lighting_std": 0,
         "horizontal_flip": False, "channel_permutation": False}


def dataset(root: Path, objects: int) -> Path:
    generate_dataset(root, categories=["03001627", "04379243"], per_category=objects // 2, seed=0,
                     workers=1, progress=False)
    split = json.loads((root / "ShapeNet.json").read_text())
    for e in split:
        e["train"] = e["val"] = e["test"] = e["train"] + e["val"] + e["test"]
    (root / "ShapeNet.json").write_text(json.dumps(split))
    return root


def memorise(root: Path, out: Path, model: str, layers: int, steps: int, seed: int) -> dict:
    cfg = load_train_config(TrainConfig(), overrides={
        "model": model, "preset": "small", "model_overrides": {**TINY, "enc_layers": layers},
        "data_root": str(root), "out_dir": str(out), "batch_size": 4, "n_views": 4, "val_views": 4,
        "lr": 1e-2, "warmup_steps": 5, "max_steps": steps, "epochs": 10**6, "val_every": 10**6,
        "num_workers": 0, "progress": False, "tensorboard": False, "log_every": 25, "seed": seed,
        "preprocess": PLAIN, "loss": "bce", "n_views_range": None})
    t = time.perf_counter()
    run = train(cfg)
    r = evaluate(run, root, views=[4], num_workers=0, fscore_workers=1, progress=False)["per_view"]["4"]
    return {"model": model, "layers": layers, "seed": seed, "iou": r["iou"],
            "seconds": time.perf_counter() - t}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", type=int, default=4)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--layers", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--seeds", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = dataset(Path(tmp) / "data", args.objects)
        for layers in args.layers:
            for model in ("volt", "evolt"):
                for seed in range(args.seeds):
                    rows.append(memorise(root, Path(tmp) / f"{model}-{layers}-{seed}", model, layers,
                                         args.steps, seed))
                    print(json.dumps(rows[-1]), flush=True)
    result = {"command": "python benchmarks/memorise_by_depth.py " + " ".join(
        f"--{k} {' '.join(map(str, v)) if isinstance(v, list) else v}" for k, v in vars(args).items()),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}",
        "load_average": os.getloadavg(), "rows": rows}
    (HERE / "memorise_by_depth.json").write_text(json.dumps(result, indent=1) + "\n")
    table = ["| L | VolT IoU (per seed) | EVolT IoU (per seed) |", "|---|---|---|"]
    for layers in args.layers:
        cell = {m: " / ".join(f"{r['iou']:.3f}" for r in rows if r["model"] == m and r["layers"] == layers)
                for m in ("volt", "evolt")}
        table.append(f"| {layers} | {cell['volt']} | {cell['evolt']} |")
    md = (f"## Memorising {args.objects} procedural objects by encoder depth\n\n`{result['command']}`, "
          f"one thread, load average {result['load_average'][0]:.1f}. Tiny presets (d = 32), "
          f"{args.steps} steps, batch 4, 4 views, lr 1e-2; 4-view IoU on the training objects themselves.\n\n"
          + "\n".join(table) + "\n")
    (HERE / "memorise_by_depth.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
