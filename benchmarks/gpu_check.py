"""The Python stages of ``benchmarks/gpu_check.sh``; each writes one JSON file, the last gathers them.

    python benchmarks/gpu_check.py env OUT/env.json
    python benchmarks/gpu_check.py boxes ROOT --objects 600          # data without an OpenGL renderer
    python benchmarks/gpu_check.py train OUT/train_peak.json -- --model evolt --preset paper ...
    python benchmarks/gpu_check.py infer OUT/infer.json --checkpoint RUN/checkpoints/last --data ROOT
    python benchmarks/gpu_check.py summary OUT --run RUN --data ROOT  # -> OUT/gpu_check.json

``train`` is ``volt3d train`` (``volt3d.cli.main``, what the console script calls) in this process, so that
the GPU's peak memory can be read after it. ``infer`` times what ``volt3d reconstruct`` runs
(:func:`volt3d.inference.load`, whose runner is :class:`volt3d.fast.FastInference`) at M views, batch 1:
the model alone on the device (synchronised), then the whole path from 24 PNG files to probabilities,
then the mesh.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import shutil
import statistics
import sys
import time
from pathlib import Path

# The modules volt3d imports, by import name (pyproject.toml's dependencies).
DEPENDENCIES = ("torch", "numpy", "scipy", "PIL", "trimesh", "mcubes", "skimage", "tqdm", "safetensors",
                "matplotlib", "moderngl", "yaml")
MIB = 2**20


def write(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")


def read(path: Path) -> dict | list | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def shm_free_gib() -> float | None:
    """Free space of /dev/shm, where DataLoader workers hand over their batches (a paper-preset batch of
    64 objects × 8 views × 224² in float32 is 0.6 GiB, and each worker keeps several in flight)."""
    try:
        return round(shutil.disk_usage("/dev/shm").free / 2**30, 1)
    except OSError:
        return None


def cmd_env(args: argparse.Namespace) -> int:
    """What this Python has: torch and its CUDA, the device, bf16, triton, NCCL, volt3d, missing modules."""
    out: dict = {"python": sys.version.split()[0], "executable": sys.executable,
                 "machine": platform.machine(), "cpus": os.cpu_count(), "shm_free_gib": shm_free_gib(),
                 "missing": [m for m in DEPENDENCIES if importlib.util.find_spec(m) is None]}
    try:
        import torch
        import torch.distributed as dist
    except ImportError as e:
        out["torch_error"] = str(e)
        write(args.out, out)
        return 1
    out.update(torch=torch.__version__, cuda_build=torch.version.cuda,
               cuda_available=torch.cuda.is_available(),
               triton=importlib.util.find_spec("triton") is not None, nccl=dist.is_nccl_available())
    if torch.cuda.is_available():
        props = torch.cuda.get_device_properties(0)
        out.update(device_name=props.name, capability=list(torch.cuda.get_device_capability(0)),
                   device_memory_mib=round(props.total_memory / MIB), device_count=torch.cuda.device_count())
    try:
        import volt3d
        from volt3d.fast import bf16_supported

        out["volt3d"] = str(Path(volt3d.__file__).parent)
        out["bf16_supported"] = bf16_supported(torch.device("cuda" if torch.cuda.is_available() else "cpu"))
    except Exception as e:  # reported: the later stages say what it breaks
        out["volt3d_error"] = f"{type(e).__name__}: {e}"
    write(args.out, out)
    print(json.dumps(out, indent=2))
    return 0 if "volt3d" in out else 1


def cmd_boxes(args: argparse.Namespace) -> int:
    """A two-category R2N2-layout set of boxes drawn with PIL, where ``volt3d data generate`` finds no
    OpenGL backend: the same files the loader reads (24 PNGs, metadata, binvox, ShapeNet.json)."""
    import numpy as np
    from PIL import Image

    from volt3d.data.binvox import write_binvox

    rng = np.random.default_rng(0)
    entries = [{"taxonomy_id": t, "taxonomy_name": n, "train": [], "val": [], "test": []}
               for t, n in (("00000001", "box"), ("00000002", "slab"))]
    for k in range(args.objects):
        entry, split = entries[k % 2], ("train",) * 7 + ("val",) + ("test",) * 2
        model_id = f"obj{k:05d}"
        entry[split[k % 10]].append(model_id)
        size = rng.integers(6, 28, 3)
        lo, hi = 16 - size // 2, 16 + (size + 1) // 2
        occ = np.zeros((32, 32, 32), bool)
        occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = True
        vox = args.root / "ShapeNetVox32" / entry["taxonomy_id"] / model_id
        vox.mkdir(parents=True, exist_ok=True)
        write_binvox(vox / "model.binvox", occ)
        ren = args.root / "ShapeNetRendering" / entry["taxonomy_id"] / model_id / "rendering"
        ren.mkdir(parents=True, exist_ok=True)
        colour = [*rng.integers(0, 200, 3), 255]
        for v in range(24):
            img = np.zeros((137, 137, 4), np.uint8)
            w, h = int(size[0] * 3 + rng.integers(-2, 3)), int(size[1] * 3 + rng.integers(-2, 3))
            img[60 - h // 2:60 + h // 2, 68 - w // 2:68 + w // 2] = colour
            Image.fromarray(img, "RGBA").save(ren / f"{v:02d}.png")
        (ren / "renderings.txt").write_text("".join(f"{v:02d}.png\n" for v in range(24)))
        (ren / "rendering_metadata.txt").write_text("0 25 0 0.8 25\n" * 24)
    (args.root / "ShapeNet.json").write_text(json.dumps(entries))
    print(f"wrote {args.objects} boxes to {args.root}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    """``volt3d train ARGS`` here, then the device's peak memory (MiB) to ``args.out``."""
    import torch

    from volt3d.cli import main

    rc = main(["train", *args.train_args])
    peak = {"rc": rc}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        peak.update(peak_allocated_mib=round(torch.cuda.max_memory_allocated() / MIB),
                    peak_reserved_mib=round(torch.cuda.max_memory_reserved() / MIB))
    write(args.out, peak)
    return rc


def first_object_views(root: Path, n: int) -> list[Path]:
    """The first ``n`` render files of the first object of the test split (else val, else train)."""
    from volt3d.data.r2n2 import load_split, rendering_dir, rendering_names, split_items

    split = load_split(root / "ShapeNet.json")
    for name in ("test", "val", "train"):
        items = split_items(split, name)
        if items:
            d = rendering_dir(root, *items[0])
            return [d / f for f in rendering_names(d)[:n]]
    raise ValueError(f"{root / 'ShapeNet.json'}: no objects in any split")


def cmd_infer(args: argparse.Namespace) -> int:
    import torch

    from volt3d.distributed import resolve_device
    from volt3d.inference import Reconstructor, load, to_mesh
    from volt3d.models import create_model

    out: dict = {"views": args.views, "reps": args.reps, "path": "volt3d.inference.load -> FastInference"}
    if args.checkpoint and Path(args.checkpoint).is_dir():
        rec = load(args.checkpoint, device=args.device)
        out["checkpoint"] = str(args.checkpoint)
    else:  # no trained checkpoint: the same architecture untrained, which costs the same
        rec = Reconstructor(create_model("evolt", "paper"), {}, device=resolve_device(args.device))
        out["checkpoint"] = "none: evolt/paper, untrained"
    dev = rec.device
    out.update(device=str(dev), dtype=str(rec.runner.dtype) if hasattr(rec.runner, "dtype") else None,
               input_size=rec.preprocess_config.input_size)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats()

    def timed(fn, reps: int) -> list[float]:
        times = []
        for _ in range(reps):
            sync()
            t = time.perf_counter()
            fn()
            sync()
            times.append((time.perf_counter() - t) * 1e3)
        return times

    S = rec.preprocess_config.input_size
    for batch in (1, *([8] if args.batch8 else [])):
        x = torch.randn(batch, args.views, 3, S, S, device=dev)
        warm = timed(lambda x=x: rec.runner(x), args.warmup)
        ms = [t / batch for t in timed(lambda x=x: rec.runner(x), args.reps)]
        key = "model" if batch == 1 else "model_batch8"
        out[f"{key}_first_call_ms"] = round(warm[0], 2)
        out[f"{key}_ms_per_object_median"] = round(statistics.median(ms), 2)
        out[f"{key}_ms_per_object_min"] = round(min(ms), 2)
        write(args.out, out)  # what is measured so far survives a timeout
        print(f"batch {batch}, M={args.views}: {out[f'{key}_ms_per_object_median']} ms per object (median)",
              flush=True)
    files = first_object_views(args.data, args.views)
    out["image_files"] = len(files)
    grid = rec.reconstruct(files)
    ms = timed(lambda: rec.reconstruct(files), max(1, args.reps // 4))
    out["reconstruct_ms_median"] = round(statistics.median(ms), 2)
    write(args.out, out)
    t = time.perf_counter()
    try:
        to_mesh(grid, rec.threshold)
        out["mesh_ms"] = round((time.perf_counter() - t) * 1e3, 2)
    except ValueError as e:  # an untrained or barely trained model may put nothing above the threshold
        out["mesh_error"] = str(e)
    if dev.type == "cuda":
        out["peak_allocated_mib"] = round(torch.cuda.max_memory_allocated() / MIB)
    write(args.out, out)
    print(json.dumps(out, indent=2))
    return 0


def train_summary(run: Path) -> dict:
    """objects/s and the rest from the run's own files (config.json, metrics.jsonl)."""
    cfg = read(run / "config.json") or {}
    records = []
    try:
        records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line]
    except (OSError, ValueError) as e:
        return {"error": f"no metrics.jsonl in {run}: {e}"}
    train = [r for r in records if r.get("split") == "train" and "objects_per_s" in r]
    out = {k: cfg.get(k) for k in ("model", "preset", "batch_size", "n_views", "n_views_range", "bf16",
                                   "channels_last", "compile", "num_workers", "store", "max_steps")}
    out["steps"] = max((r.get("step", 0) for r in records), default=0)
    stops = [r for r in records if "stopped" in r]
    if stops:
        out.update(stopped=stops[-1]["stopped"], elapsed_s=round(stops[-1].get("elapsed_s") or 0, 1))
        if "profile" in stops[-1]:  # seconds in the step, waiting for data, validating, saving, logging
            out["profile_s"] = stops[-1]["profile"]
        elapsed = stops[-1].get("elapsed_s")
        if out["steps"] and elapsed and cfg.get("batch_size"):
            out["objects_per_s_end_to_end"] = round(out["steps"] * cfg["batch_size"] / elapsed, 1)
    # The first records hold start-up (workers, cuDNN's autotuning): the steady rate is from the rest.
    steady = [r for r in train if r["step"] > max(20, out["steps"] // 10)] or train[1:] or train
    if steady:
        rates = [r["objects_per_s"] for r in steady]
        out.update(objects_per_s_median=round(statistics.median(rates), 1),
                   objects_per_s_max=round(max(rates), 1), objects_per_s_records=len(rates),
                   views=sorted({r.get("views") for r in steady}))
        waits = [r["data_wait_fraction"] for r in steady if "data_wait_fraction" in r]
        if waits:  # the share of the time the step waited for the loader: near 0, the GPU is the limit
            out["data_wait_fraction_median"] = round(statistics.median(waits), 3)
    losses = [r["loss"] for r in train if r.get("loss") is not None]
    if losses:
        out.update(first_loss=round(losses[0], 4), last_loss=round(losses[-1], 4))
    vals = [r for r in records if "val_iou_best_threshold" in r]
    if vals:
        out["val_iou"] = round(vals[-1]["val_iou_best_threshold"], 4)
    return out


def gpu_samples(path: Path) -> dict:
    """Mean and max GPU utilisation (%) and max memory used (MiB) of ``nvidia-smi -lms`` samples."""
    util, mem = [], []
    try:
        for line in path.read_text().splitlines():
            parts = [p.strip() for p in line.split(",")]
            if len(parts) == 2 and all(p.isdigit() for p in parts):
                util.append(int(parts[0]))
                mem.append(int(parts[1]))
    except OSError:
        return {}
    if not util:
        return {}
    return {"gpu_util_mean_pct": round(statistics.mean(util), 1), "gpu_util_max_pct": max(util),
            "gpu_memory_used_max_mib": max(mem), "gpu_samples": len(util)}


def test_summary(path: Path) -> dict | None:
    """Counts and skip reasons of a pytest JUnit XML file."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError):
        return None
    cases = list(root.iter("testcase"))
    out = {"tests": len(cases), "failed": [], "skipped": {}, "passed": 0}
    for case in cases:
        name = case.get("name")
        if case.find("skipped") is not None:
            out["skipped"][name] = case.find("skipped").get("message")
        elif case.find("failure") is not None or case.find("error") is not None:
            bad = case.find("failure") if case.find("failure") is not None else case.find("error")
            out["failed"].append(f"{name}: {(bad.get('message') or '')[:300]}")
        else:
            out["passed"] += 1
    return out


def cmd_summary(args: argparse.Namespace) -> int:
    out_dir: Path = args.out_dir
    stages = {}
    tsv = out_dir / "stages.tsv"
    for line in tsv.read_text().splitlines() if tsv.is_file() else []:
        name, status, rc, seconds, note = (line.split("\t") + [""] * 5)[:5]
        stages[name] = {"status": status, "rc": int(rc or 0), "seconds": int(seconds or 0), "note": note}
        log = out_dir / note
        if status in ("failed", "timeout") and note.endswith(".log") and log.is_file():
            stages[name]["log_tail"] = log.read_text(errors="replace").splitlines()[-8:]
    gpu = None
    smi = out_dir / "nvidia-smi-query.csv"
    if smi.is_file() and smi.read_text().strip():
        fields = [p.strip() for p in smi.read_text().splitlines()[0].split(",")]
        name, memory, driver = (fields + [""] * 3)[:3]
        gpu = {"name": name, "memory_total": memory, "driver": driver}
    train = train_summary(args.run) if args.run else {}
    train.update(read(out_dir / "train_peak.json") or {})
    train.update(gpu_samples(out_dir / "nvidia-smi-train.csv"))
    data = read(out_dir / "data.json") or {}
    split = read(args.data / "ShapeNet.json") if args.data else None
    if isinstance(split, list):
        data["objects"] = {s: sum(len(e.get(s, [])) for e in split) for s in ("train", "val", "test")}
    summary = {"smoke": args.smoke, "gpu": gpu, "env": read(out_dir / "env.json"), "data": data,
               "stages": stages, "train": train,
               "inference": read(out_dir / "infer.json"),
               "tests": test_summary(out_dir / "test_cuda.xml"), "wall_s": args.wall_s}
    write(out_dir / "gpu_check.json", summary)
    print(json.dumps(summary, indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("env")
    s.add_argument("out", type=Path)
    s.set_defaults(func=cmd_env)
    s = sub.add_parser("boxes")
    s.add_argument("root", type=Path)
    s.add_argument("--objects", type=int, default=600)
    s.set_defaults(func=cmd_boxes)
    s = sub.add_parser("train")
    s.add_argument("out", type=Path)
    s.add_argument("train_args", nargs=argparse.REMAINDER)
    s.set_defaults(func=cmd_train)
    s = sub.add_parser("infer")
    s.add_argument("out", type=Path)
    s.add_argument("--checkpoint", type=Path, default=None)
    s.add_argument("--data", type=Path, required=True)
    s.add_argument("--views", type=int, default=24)
    s.add_argument("--reps", type=int, default=20)
    s.add_argument("--warmup", type=int, default=3)
    s.add_argument("--batch8", action="store_true", help="also time batches of 8 objects")
    s.add_argument("--device", default="auto")
    s.set_defaults(func=cmd_infer)
    s = sub.add_parser("summary")
    s.add_argument("out_dir", type=Path)
    s.add_argument("--run", type=Path, default=None)
    s.add_argument("--data", type=Path, default=None)
    s.add_argument("--smoke", action="store_true")
    s.add_argument("--wall-s", type=int, default=None)
    s.set_defaults(func=cmd_summary)
    args = p.parse_args(argv)
    if getattr(args, "train_args", None) and args.train_args[0] == "--":
        args.train_args = args.train_args[1:]
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
