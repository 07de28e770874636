"""Shared pieces of the experiments (recipe sweep, data scaling, the long run).

Each experiment trains through :func:`volt3d.engine.train` and evaluates through
:func:`volt3d.evaluation.evaluate`, exactly as ``volt3d train`` / ``volt3d evaluate`` do; what lives here
is only the bookkeeping: balanced subsets of a split, a resumable JSON record, Markdown tables.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path
from typing import Any

from volt3d.fileio import atomic_write_json
from volt3d.recipe import TrainConfig

ROOT = Path(__file__).resolve().parents[1]

# The large set: `volt3d data generate --out data/procedural-13-large --per-category 2858 --seed 0
# --generator v1`.
DEFAULT_DATA = Path(os.environ.get("VOLT3D_LARGE_DATA", ROOT / "data" / "procedural-13-large"))
# The sweep's committed record (experiments/recipe_sweep.py writes runs/sweep/sweep.json; it is copied here).
SWEEP_RECORD = ROOT / "results" / "recipe-sweep" / "sweep.json"

# The training recipe (volt3d.recipe: TrainConfig's defaults, chosen by recipe_sweep.py, whose runs vary its
# LR, warm-up, batch and loss). Every experiment trains under it; BASE is how all of them depart from it.
RECIPE = TrainConfig()
BASE = {
    "log_every": 25,  # runs of thousands of steps: a record every 25 is enough for a curve
    "tensorboard": False,  # each experiment's record is its JSON, made from metrics.jsonl
    "progress": False,  # the runs go unattended, into log files
}


def subset_split(data_root: Path, out: Path, *, train: int | None, val: int | None, test: int | None) -> Path:
    """A ShapeNet.json-format split holding the first ``train``/``val``/``test`` ids (sorted ids, which are
    md5 hashes, so a deterministic random subset) of each category of ``data_root/ShapeNet.json``; None keeps
    the whole list. Written to ``out`` (rewritten only if it changes)."""
    entries = json.loads((Path(data_root) / "ShapeNet.json").read_text())
    limits = {"train": train, "val": val, "test": test}
    sub = [
        {**e, **{s: sorted(e[s])[:n] if n is not None else sorted(e[s]) for s, n in limits.items()}}
        for e in entries
    ]
    text = json.dumps(sub, indent=1) + "\n"
    out.parent.mkdir(parents=True, exist_ok=True)
    if not out.is_file() or out.read_text() != text:
        out.write_text(text)
    return out


def split_sizes(split_file: Path) -> dict[str, int]:
    entries = json.loads(Path(split_file).read_text())
    return {s: sum(len(e[s]) for e in entries) for s in ("train", "val", "test")}


def load_record(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.is_file() else {}


def save_record(path: Path, record: dict[str, Any]) -> None:
    atomic_write_json(path, record, indent=1)


def machine() -> dict[str, Any]:
    """The machine a figure was measured on: the CPU's name, family and model (the same name covers AMD
    Zen 3 and Zen 5, families 25 and 26), whether it has native bf16 (AVX512-BF16 or AMX), cores, torch."""
    import torch

    info = Path("/proc/cpuinfo")
    fields: dict[str, str] = {}
    for line in info.read_text().splitlines() if info.is_file() else []:
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    flags = set(fields.get("flags", "").split())
    return {
        "cpu": fields.get("model name") or platform.processor() or platform.machine(),
        "cpu_family": fields.get("cpu family"), "cpu_model": fields.get("model"),
        "bf16": sorted(flags & {"avx512_bf16", "amx_bf16"}),
        "cores": os.cpu_count(),
        "torch": torch.__version__,
        "date": time.strftime("%Y-%m-%d"),
    }


def val_curve(run: Path) -> list[tuple[int, float]]:
    """(step, best-threshold val IoU) of every validation in ``run/metrics.jsonl``."""
    out = []
    path = Path(run) / "metrics.jsonl"
    if path.is_file():
        for line in path.read_text().splitlines():
            r = json.loads(line)
            if r.get("split") == "val":
                out.append((int(r["step"]), float(r["val_iou_best_threshold"])))
    return out


def train_speed(run: Path) -> float | None:
    """Median training objects/s logged in ``run/metrics.jsonl``."""
    path = Path(run) / "metrics.jsonl"
    if not path.is_file():
        return None
    xs = sorted(
        r["objects_per_s"]
        for r in map(json.loads, path.read_text().splitlines())
        if r.get("split") == "train" and r.get("objects_per_s") and r.get("step", 0) > 1
    )
    return xs[len(xs) // 2] if xs else None


def md_table(header: list[str], rows: list[list[Any]]) -> str:
    def fmt(x: Any) -> str:
        if isinstance(x, float):
            return f"{x:.4f}" if abs(x) < 10 else f"{x:.0f}"
        return str(x)

    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(fmt(x) for x in row) + " |" for row in rows]
    return "\n".join(lines)


def load_avg() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())
