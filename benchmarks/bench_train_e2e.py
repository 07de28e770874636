"""Where a whole ``volt3d train`` run's time goes, idle and beside one competing CPU-bound process.

Each case runs ``volt3d train`` as a user would (a subprocess, the default validation and saving, EVolT
small, batch 16 × 8 views) on a generated set of 13 × 40 objects, then reads the run's own records: its
objects/s end to end (training objects / wall seconds from the first step to the end, set-up excluded),
the step's own rate in the same run (objects / seconds inside ``TrainingStep``, from the last record's
``profile``), and the seconds spent waiting for data, validating, saving and logging. "Loaded" runs a
single-threaded busy loop (one core) for the whole run. The load average is recorded before and after.

Cases: ``store`` (the default: pre-decoded store, nice-10 workers), ``store-sched-idle`` (the same, workers
at SCHED_IDLE, the previous policy), ``png`` (``store=off``: PNGs decoded per sample), and, with
``--baseline DIR`` (a checkout of an earlier commit, e.g. ``git worktree add /tmp/base 09585a0``), that
code's ``volt3d train``, whose records have no profile (its step rate is not measured in the run).

    python benchmarks/bench_train_e2e.py --baseline /tmp/base   # -> benchmarks/train_e2e.{json,md}
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SRC = HERE.parent / "src"
BUSY = "while True: pass"
IDLE_WORKERS = (
    "import os, runpy, sys, volt3d.threads as t\n"
    "def init(worker_id):\n"
    "    import signal; signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
    "    os.nice(19); os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))\n"
    "t.loader_worker_init = init\n"
    "sys.argv = ['volt3d'] + sys.argv[1:]\n"
    "runpy.run_module('volt3d.cli', run_name='__main__')\n"
)


def cpu_name() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor()


def cpu_flags() -> list[str]:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("flags"):
            return sorted(f for f in line.split() if f.startswith(("amx", "avx512_bf16", "avx512f")))
    return []


def matmul_peak_gflops(dtype: str = "float32", n: int = 2048, repeats: int = 10) -> float:
    """The machine's matmul rate on its 2 threads (GFLOP/s), measured idle after the cases: the figure
    every objects/s here is a fraction of."""
    import torch

    torch.set_num_threads(os.cpu_count() or 1)
    a = torch.randn(n, n, dtype=getattr(torch, dtype))
    a @ a
    t = time.perf_counter()
    for _ in range(repeats):
        a @ a
    return round(2 * n**3 * repeats / (time.perf_counter() - t) / 1e9, 1)


def run_case(
    name: str,
    data: Path,
    out: Path,
    steps: int,
    *,
    loaded: bool,
    src: Path = SRC,
    extra: tuple[str, ...] = (),
    idle_workers: bool = False,
) -> dict:
    args = [
        "train",
        "-q",
        "--data",
        str(data),
        "--out",
        str(out),
        "--max-steps",
        str(steps),
        "--workers",
        "2",
        "n_views=8",
        "n_views_range=none",
        "batch_size=16",
        *extra,
    ]
    cmd = (
        [sys.executable, "-c", IDLE_WORKERS, *args]
        if idle_workers
        else [sys.executable, "-m", "volt3d.cli", *args]
    )
    env = {**os.environ, "PYTHONPATH": str(src)}
    busy = subprocess.Popen([sys.executable, "-c", BUSY]) if loaded else None
    load0 = os.getloadavg()
    t0 = time.time()
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    finally:
        if busy is not None:
            busy.kill()
    wall = time.time() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{name}: exit {proc.returncode}\n{proc.stderr[-3000:]}")
    records = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    train = [r for r in records if r.get("split") == "train" and "loss" in r]
    last = records[-1]
    first_t = train[0]["time"]
    objects = 16 * (last["step"] - train[0]["step"])
    e2e = objects / (last["time"] - first_t)
    row = {
        "case": name,
        "loaded": loaded,
        "steps": last["step"],
        "wall_s": round(wall, 1),
        "e2e_objects_per_s": round(e2e, 1),
        "validations": sum(r.get("split") == "val" for r in records),
        "load_before": [round(x, 2) for x in load0],
        "load_after": [round(x, 2) for x in os.getloadavg()],
        "data_wait_fraction": round(
            sum(r.get("data_wait_fraction", 0) for r in train[1:]) / max(1, len(train) - 1), 3
        )
        if "data_wait_fraction" in train[-1]
        else None,
    }
    profile = last.get("profile")
    if profile:
        row["profile_s"] = profile
        row["step_objects_per_s"] = round(16 * last["step"] / profile["step"], 1)
        row["e2e_over_step"] = round(e2e / row["step_objects_per_s"], 3)
        total = sum(profile.values())
        row["overhead_share"] = round((profile["validate"] + profile["save"]) / total, 3)
    print(json.dumps(row), flush=True)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=None, help="a generated root (default: generate 13 × 40)")
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--baseline", type=Path, default=None, help="checkout of an earlier commit to compare")
    ap.add_argument("--cases", default="store,store-sched-idle,png,baseline")
    ap.add_argument("--out", type=Path, default=HERE / "train_e2e")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_e2e_"))
    data = args.data
    if data is None:
        data = work / "data"
        subprocess.run(
            [
                sys.executable,
                "-m",
                "volt3d.cli",
                "data",
                "generate",
                "--out",
                str(data),
                "--per-category",
                "40",
                "--workers",
                "2",
                "--seed",
                "0",
            ],
            check=True,
            env={**os.environ, "PYTHONPATH": str(SRC)},
        )
    cases = args.cases.split(",")
    rows = []
    for loaded in (False, True):
        for case in cases:
            tag = f"{case}-{'loaded' if loaded else 'idle'}"
            if case == "store":
                rows.append(run_case(case, data, work / tag, args.steps, loaded=loaded))
            elif case == "store-sched-idle":
                rows.append(run_case(case, data, work / tag, args.steps, loaded=loaded, idle_workers=True))
            elif case == "png":
                rows.append(run_case(case, data, work / tag, args.steps, loaded=loaded, extra=("store=off",)))
            elif case == "baseline" and args.baseline is not None:
                rows.append(
                    run_case(case, data, work / tag, args.steps, loaded=loaded, src=args.baseline / "src")
                )
    idle = {r["case"]: r["e2e_objects_per_s"] for r in rows if not r["loaded"]}
    for r in rows:
        if r["loaded"] and r["case"] in idle:
            r["loaded_over_idle"] = round(r["e2e_objects_per_s"] / idle[r["case"]], 3)
    import torch

    result = {
        "machine": {
            "cpu": cpu_name(),
            "flags": cpu_flags(),
            "cores": os.cpu_count(),
            "torch": torch.__version__,
            "python": platform.python_version(),
        },
        "command": " ".join(["python", "benchmarks/bench_train_e2e.py", *sys.argv[1:]]),
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "steps": args.steps,
        "rows": rows,
    }
    args.out.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    lines = [
        f"# `volt3d train` end to end ({result['date']})",
        "",
        f"Machine: {result['machine']['cpu']} ({', '.join(result['machine']['flags']) or 'no AVX-512'}), "
        f"{result['machine']['cores']} cores, torch {result['machine']['torch']}; matmul "
        f"{result['machine']['fp32_matmul_gflops']} GFLOP/s fp32, "
        f"{result['machine']['bf16_matmul_gflops']} bf16 "
        "(2 threads, idle). Command: "
        f"`{result['command']}`. EVolT small, batch 16 × 8 views, {args.steps} steps, default validation "
        "and saving, 2 workers; loaded = beside one single-threaded busy loop.",
        "",
        "| case | load | e2e obj/s | step obj/s (same run) | e2e / step | loaded / idle | waiting for data | "
        "validate + save share | validations | load avg before → after |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['case']} | {'loaded' if r['loaded'] else 'idle'} | {r['e2e_objects_per_s']} | "
            f"{r.get('step_objects_per_s', '–')} | {r.get('e2e_over_step', '–')} | "
            f"{r.get('loaded_over_idle', '–')} | "
            f"{'–' if r['data_wait_fraction'] is None else r['data_wait_fraction']} | "
            f"{r.get('overhead_share', '–')} | {r['validations']} | "
            f"{r['load_before'][0]} → {r['load_after'][0]} |"
        )
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
