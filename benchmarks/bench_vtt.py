"""VTT's reconstruction cost against EVolT-small's, timed in one process (issue 27: ≤ 2× at 24 views).

    .venv/bin/python benchmarks/bench_vtt.py            # -> benchmarks/vtt.json

The small presets of EVolT, VTT, VTT with AttSets' pooling (``vtt-pooled``: mixing=pooled,
readout=pooled), the default ``vtt-r2n2`` (the long comparison's arm of that name: AttSets' 64² input
and R2N2 encoder, its residual 3-D decoder) and ``vtt-r2n2-conv`` (the same with VTT's
transposed-convolution head), batch 1 (one object, as `volt3d reconstruct`), M = 1, 8, 24 views, each at
its own input size (128², the vtt-r2n2 pair 64²), in fp32 and through ``FastInference`` (``-fast``: bf16
weights, channels-last, what `volt3d reconstruct` runs by default where the CPU has bf16); the model
forward only (image decoding and masking are the same for all). Weights do not change
the cost, so the models are freshly built. They are timed interleaved, each the median of ``REPS`` after
warm-up, so that load from other processes hits all alike; the load average at start and end is recorded.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from pathlib import Path

import torch

from volt3d.models import create_model

VIEWS = (1, 8, 24)
REPS = 15
OUT = Path(__file__).resolve().parent / "vtt.json"
MODELS = {"evolt": ("evolt", {}), "vtt": ("vtt", {}),
          "vtt-pooled": ("vtt", {"mixing": "pooled", "readout": "pooled"}),
          "vtt-r2n2": ("vtt", {"mixing": "pooled", "readout": "pooled", "upsample": "residual",
                               "backbone": "r2n2", "input_size": 64, "tokens": 2}),
          "vtt-r2n2-conv": ("vtt", {"mixing": "pooled", "readout": "pooled", "upsample": "conv",
                                    "backbone": "r2n2", "input_size": 64, "tokens": 2})}


def _cpu() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor()


@torch.inference_mode()
def main() -> int:
    from volt3d.fast import FastInference

    torch.manual_seed(0)
    plain = {n: create_model(m, "small", **o).eval() for n, (m, o) in MODELS.items()}
    # as `volt3d reconstruct` runs them by default: bf16 weights, channels-last (volt3d.fast)
    models = {**plain, **{f"{n}-fast": FastInference(mod) for n, mod in plain.items()}}
    load0 = os.getloadavg()
    rows = {}
    for m in VIEWS:
        xs = {n: torch.randn(1, m, 3, plain[n.removesuffix("-fast")].input_size,
                             plain[n.removesuffix("-fast")].input_size) for n in models}
        times: dict[str, list[float]] = {n: [] for n in models}
        for n, model in models.items():
            model(xs[n])  # warm-up
        for _ in range(REPS):
            for n, model in models.items():
                t = time.perf_counter()
                model(xs[n])
                times[n].append(time.perf_counter() - t)
        med = {n: statistics.median(v) * 1000 for n, v in times.items()}
        base = {n: "evolt-fast" if n.endswith("-fast") else "evolt" for n in med}
        rows[str(m)] = {**{f"{n}_ms": round(v, 2) for n, v in med.items()},
                        **{f"{n}_over_evolt": round(v / med[base[n]], 2)
                           for n, v in med.items() if n != base[n]}}
        print(m, rows[str(m)], flush=True)
    record = {"cpu": _cpu(), "threads": torch.get_num_threads(), "torch": torch.__version__,
              "load_start": [round(v, 2) for v in load0], "load_end": [round(v, 2) for v in os.getloadavg()],
              "date": time.strftime("%Y-%m-%d"), "views": rows,
              "parameters": {n: sum(p.numel() for p in mod.parameters()) for n, mod in plain.items()}}
    OUT.write_text(json.dumps(record, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
