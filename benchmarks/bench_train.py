"""Training throughput of every registered model (small presets), idle and beside a competing load.

    .venv/bin/python benchmarks/bench_train.py                       # all nine -> benchmarks/train.{json,md}
    .venv/bin/python benchmarks/bench_train.py --models evolt --modes plain fast compile
    .venv/bin/python benchmarks/bench_train.py --models evolt --load-policies   # idle vs loaded

One optimiser step = ``volt3d.step.TrainingStep``, the step ``volt3d train`` takes (the batch augmentation,
forward, the recipe's loss, backward, clipping, the fused AdamW), on batch 16 × 8 views of
``step.synthetic_batch`` (random uint8 views, a box as target: speed does not depend on the values). The
committed ``train.json``/``train.md`` (2026-12-15) were made with a hand-written step (BCE, no clipping,
a per-parameter AdamW for ``plain``). Paths:

- ``plain``: fp32, contiguous memory (``bf16=false channels_last=false``).
- ``fast``: the default now: bf16 autocast, channels-last images and 2-D kernels, fused AdamW.
- ``compile``: ``fast`` with ``torch.compile`` of the model (``compile=true``); the seconds of the
  first three steps are reported as the compile cost.

FLOPs of one step come from ``FlopCounterMode`` on one real fp32 step (forward and backward, a
multiply-add counts 2); the fraction of the bf16 matmul peak (2048², measured by this script at start)
is FLOPs / seconds / peak. Every (model, path) runs in its own process, so settings and RSS do not
leak between them. Times are the best of ``--steps`` steps after warm-up.

``--load-policies``: the same step for EVolT-small under each thread policy, with the machine idle and
again beside one competing CPU-bound process (a single-threaded numpy matmul loop, started before and
stopped after each measurement), reporting loaded / idle throughput.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from volt3d.distributed import DistInfo
from volt3d.fast import bf16_supported, to_channels_last
from volt3d.models import create_model, list_models
from volt3d.recipe import TrainConfig, preprocess_config
from volt3d.step import TrainingStep, synthetic_batch
from volt3d.threads import ThreadGovernor

BATCH, VIEWS = 16, 8
HERE = Path(__file__).resolve().parent
# name: (torch threads or None for the default, extra environment)
POLICIES: dict[str, tuple[int | None, dict[str, str]]] = {
    "follows the load (volt3d.threads.ThreadGovernor, the default)": (None, {"BENCH_GOVERNOR": "1"}),
    "2 threads (torch default)": (None, {}),
    "2 threads, OMP_WAIT_POLICY=PASSIVE": (None, {"OMP_WAIT_POLICY": "PASSIVE"}),
    "2 threads, GOMP_SPINCOUNT=10000": (None, {"GOMP_SPINCOUNT": "10000"}),
    "1 thread": (1, {}),
    "1 thread, OMP_WAIT_POLICY=PASSIVE": (1, {"OMP_WAIT_POLICY": "PASSIVE"}),
}
COMPETITOR = ("import numpy as np\n"
              "a = np.random.rand(1024, 1024)\n"
              "while True:\n"
              "    a @ a\n")


def worker(name: str, mode: str, steps: int) -> dict:
    """One model's training step, timed: ``volt3d.step.TrainingStep``, the step ``volt3d train`` takes
    (the batch augmentation on uint8 views, forward, the recipe's loss, backward, clipping, AdamW), on
    ``step.synthetic_batch``. *plain*: fp32, contiguous; *fast*: bf16 autocast where native, channels-last;
    *compile*: fast + ``torch.compile``."""
    torch.manual_seed(0)
    fast = mode in ("fast", "compile")
    model = create_model(name, "small").train()
    cfg = TrainConfig(model=name, bf16=fast and bf16_supported(), channels_last=fast, n_views_range=None)
    if fast:
        to_channels_last(model, three_d=False)
    train_step = TrainingStep.build(model, cfg, DistInfo(), input_size=model.input_size)
    if mode == "compile":
        train_step.net = torch.compile(model)
    pre = preprocess_config(cfg, model.input_size)
    batch = synthetic_batch(BATCH, VIEWS, pre.crop_size, preprocess=pre)

    def step() -> None:
        train_step([batch], cfg.lr)

    t0 = time.perf_counter()
    for _ in range(3):  # warm-up: oneDNN primitives, the allocator, and the compilation for ``compile``
        step()
    warmup = time.perf_counter() - t0
    governor = ThreadGovernor(interval=1.0) if os.environ.get("BENCH_GOVERNOR") else None
    times = []
    cpu0 = time.process_time()
    for _ in range(steps):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
        if governor is not None:
            governor.update()
    cpu_per_object = (time.process_time() - cpu0) / (steps * BATCH)
    times.sort()
    out = {"model": name, "mode": mode, "input_size": model.input_size, "batch": BATCH, "views": VIEWS,
           "seconds_per_step": times[0], "median_seconds_per_step": times[len(times) // 2],
           "objects_per_s": BATCH / times[0], "median_objects_per_s": BATCH / times[len(times) // 2],
           "warmup_seconds": warmup, "threads": torch.get_num_threads(),
           "cpu_ms_per_object": 1e3 * cpu_per_object,
           "omp_env": {k: v for k, v in os.environ.items() if k.startswith(("OMP_", "GOMP_"))},
           "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20}
    if mode == "plain":
        with FlopCounterMode(display=False) as counter:  # one fp32 forward + backward of the same step
            train_step([batch], cfg.lr)
        out["flops_per_step"] = counter.get_total_flops()
    return out


def matmul_peak(n: int = 2048) -> float:
    """bf16 matmul GFLOP/s of this process (best of several)."""
    a, b = torch.randn(n, n, dtype=torch.bfloat16), torch.randn(n, n, dtype=torch.bfloat16)
    for _ in range(3):
        a @ b
    best = float("inf")
    for _ in range(20):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return 2 * n ** 3 / best / 1e9


def run(args: list[str], *, threads: int | None = None, env: dict[str, str] | None = None) -> dict:
    cmd = [sys.executable, __file__, *(["--threads", str(threads)] if threads else []), "--worker", *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **(env or {})})
    if proc.returncode:
        tail = proc.stderr.strip().splitlines()
        return {"error": tail[-1] if tail else f"exit status {proc.returncode}", "args": args}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def with_competitor(fn):
    """``fn()`` while one single-threaded numpy matmul loop runs beside it."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-c", COMPETITOR], env=env)
    try:
        time.sleep(1.0)
        return fn()
    finally:
        proc.kill()
        proc.wait()


E2E_POLICIES = {"follows the load (default)": [], "--threads 2": ["--threads", "2"],
                "--threads 1": ["--threads", "1"]}


def e2e(root: Path, extra: list[str], out: Path, steps: int = 160, skip: int = 40) -> dict:
    """``volt3d train`` of EVolT-small on ``root`` (batch 16 × 8 views, the default fast path and 2
    loader workers): objects/s between steps ``skip`` and ``steps`` from metrics.jsonl."""
    cmd = [sys.executable, "-m", "volt3d.cli", "train", "--out", str(out), "--data", str(root),
           "--max-steps", str(steps), *extra, "batch_size=16", "n_views=8", "val_every=100000",
           "val_max_objects=16", "log_every=10", "progress=false", "tensorboard=false", "compile=false"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode:
        return {"error": proc.stderr.strip().splitlines()[-1], "command": cmd}
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    t = {r["step"]: r["time"] for r in rows if r.get("split") == "train" and "loss" in r}
    return {"objects_per_s": (steps - skip) * 16 / (t[steps] - t[skip]), "args": extra}


def cpu_name() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def policy_table(rows: dict[str, dict], key: str) -> list[str]:
    """Markdown rows: idle and loaded ``key`` per thread policy, and their ratio."""
    lines = ["| thread policy | idle obj/s | loaded obj/s | loaded / idle |", "|---|---|---|---|"]
    for policy, r in rows.items():
        error = r["idle"].get("error") or r["loaded"].get("error")
        if error:
            lines.append(f"| {policy} | error: {error} |||")
            continue
        i, ld = r["idle"][key], r["loaded"][key]
        lines.append(f"| {policy} | {i:.1f} | {ld:.1f} | {100 * ld / i:.0f} % |")
    return lines


def write_markdown(res: dict, path: Path) -> None:
    peak = res["bf16_matmul_gflop_per_s"]
    lines = [f"Machine: {res['machine']}. Load average at start / end: {res['loadavg_start']} / "
             f"{res['loadavg_end']}. bf16 matmul peak (2048²) measured at start: {peak:.0f} GFLOP/s.",
             f"Command: `{res['command']}`. Batch {BATCH} × {VIEWS} views, best of {res['steps']} steps "
             "after 3 warm-up steps (median in brackets).", ""]
    if res["models"]:
        lines += ["| model | input | GFLOP/step | plain obj/s | fast obj/s | compile obj/s | fast / plain "
                  "| % of bf16 peak (fast; compile) | compile cost s |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for name, modes in res["models"].items():
            plain, fast, comp = (modes.get(m, {}) for m in ("plain", "fast", "compile"))
            if any("error" in m for m in (plain, fast, comp)):
                err = next(m["error"] for m in (plain, fast, comp) if "error" in m)
                lines.append(f"| {name} | error: {err} ||||||||")
                continue
            flops = plain.get("flops_per_step")

            def obj(m: dict) -> str:
                return f"{m['objects_per_s']:.1f} ({m['median_objects_per_s']:.1f})" if m else "–"

            def frac(m: dict, flops: int | None = flops) -> str:
                return f"{100 * flops / m['seconds_per_step'] / 1e9 / peak:.0f} %" if m and flops else "–"

            ratio = f"{fast['objects_per_s'] / plain['objects_per_s']:.2f}×" if plain and fast else "–"
            cost = f"{comp['warmup_seconds']:.0f}" if comp else "–"
            lines.append(f"| {name} | {plain.get('input_size', fast.get('input_size'))}² "
                         f"| {flops / 1e9:.1f} | {obj(plain)} | {obj(fast)} | {obj(comp)} | {ratio} "
                         f"| {frac(fast)}; {frac(comp)} | {cost} |")
    if res.get("e2e"):
        lines += ["", f"End to end: `volt3d train` of EVolT-small on `{res['e2e_root']}` (batch 16 × 8 "
                  "views, 2 loader workers, decoded PNGs; objects/s over steps 40-160), idle and beside the "
                  "same competing process:", "", *policy_table(res["e2e"], "objects_per_s")]
    if res.get("policies"):
        lines += ["", "EVolT-small, fast path, idle and beside one CPU-bound process (a single-threaded "
                  "numpy matmul loop):", "", *policy_table(res["policies"], "median_objects_per_s"),
                  "\n(medians: under load the best step is luck, the median is what a run gets)"]
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worker", nargs=3, help=argparse.SUPPRESS)
    parser.add_argument("--threads", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--models", nargs="*", default=None, help="default: every registered model")
    parser.add_argument("--modes", nargs="+", default=["plain", "fast", "compile"],
                        choices=("plain", "fast", "compile"))
    parser.add_argument("--steps", type=int, default=10, help="measured steps per run (default 10)")
    parser.add_argument("--load-policies", action="store_true",
                        help="only the thread-policy table: EVolT-small idle vs beside a competing process")
    parser.add_argument("--e2e", type=Path, default=None, metavar="ROOT",
                        help="with --load-policies: also `volt3d train` end to end on this dataset root")
    parser.add_argument("--out", type=Path, default=HERE / "train", help="output stem (STEM.json, STEM.md)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.worker:
        name, mode, steps = args.worker
        print(json.dumps(worker(name, mode, int(steps))))
        return
    res = {"machine": f"{cpu_name()}, {os.cpu_count()} CPUs, torch {torch.__version__}",
           "command": " ".join(["python", "benchmarks/bench_train.py", *sys.argv[1:]]),
           "steps": args.steps, "loadavg_start": [round(v, 2) for v in os.getloadavg()],
           "bf16_matmul_gflop_per_s": matmul_peak(), "models": {}, "policies": {}, "e2e": {}}
    if args.load_policies:
        for policy, (threads, env) in POLICIES.items():
            job = ["evolt", "fast", str(args.steps)]
            idle = run(job, threads=threads, env=env)
            loaded = with_competitor(lambda job=job, t=threads, e=env: run(job, threads=t, env=e))
            res["policies"][policy] = {"idle": idle, "loaded": loaded}
            print(policy, {k: v.get("median_objects_per_s") for k, v in res["policies"][policy].items()},
                  flush=True)
        if args.e2e is not None:
            res["e2e_root"] = str(args.e2e)
            with tempfile.TemporaryDirectory() as tmp:
                for k, (policy, extra) in enumerate(E2E_POLICIES.items()):
                    idle = e2e(args.e2e, extra, Path(tmp) / f"idle{k}")
                    loaded = with_competitor(lambda x=extra, k=k: e2e(args.e2e, x, Path(tmp) / f"loaded{k}"))
                    res["e2e"][policy] = {"idle": idle, "loaded": loaded}
                    print("end to end", policy, idle.get("objects_per_s"), loaded.get("objects_per_s"),
                          flush=True)
    else:
        for name in args.models or list_models():
            res["models"][name] = {}
            for mode in args.modes:
                r = run([name, mode, str(args.steps)])
                res["models"][name][mode] = r
                print(name, mode, r.get("objects_per_s", r.get("error")), flush=True)
    res["loadavg_end"] = [round(v, 2) for v in os.getloadavg()]
    args.out.with_suffix(".json").write_text(json.dumps(res, indent=1) + "\n")
    write_markdown(res, args.out.with_suffix(".md"))
    print(args.out.with_suffix(".md").read_text())


if __name__ == "__main__":
    main()
