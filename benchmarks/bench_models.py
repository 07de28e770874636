"""Size, cost and speed of every registered model on this machine (CPU).

    .venv/bin/python benchmarks/bench_models.py            # all models -> benchmarks/models.{json,md}
    .venv/bin/python benchmarks/bench_models.py --models evolt pix2vox_a --out /tmp/bench
    .venv/bin/python benchmarks/bench_models.py --params   # parameter tables of docs/models.md only

Per model and preset (small, paper): parameters; forward FLOPs per object (``FlopCounterMode``, counted
on the meta device) and fp32 inference objects/s with the process's peak RSS at M = 1, 8, 24 views;
for the small presets, training objects/s at batch 16 x 8 views with bf16 autocast and channels-last 2D
layers (AdamW step included) and its peak RSS. Also EVolT vs Pix2Vox-A (paper presets, 24 views, fp32
and bf16, runs interleaved so that load from other processes hits both alike) and the machine's fp32 and
bf16 matmul GFLOP/s, so that each model's achieved FLOP/s reads as a fraction of it.

Every (model, preset) runs in its own process, so each peak RSS is that model's alone. Wall times are
the best of several repetitions after warm-up; the load average at start and end is recorded because
the CPU may be shared.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode

from volt3d.models import create_model, list_models

VIEWS = (1, 8, 24)
INFER_BATCH = {"small": 4, "paper": 1}
TRAIN_BATCH, TRAIN_VIEWS = 16, 8
GIB = 2 ** 30
LIMITS = {"train_small_peak_rss_gib": 6.0, "infer_paper_24_peak_rss_gib": 8.0}


def peak_rss() -> int:
    """Peak resident set size of this process so far, in bytes (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def timed(fn, *, warmup: int = 1, min_reps: int = 2, max_reps: int = 5, min_seconds: float = 2.0) -> float:
    """Best wall time of ``fn()`` after ``warmup`` calls: on a shared CPU the fastest repetition is the
    one least disturbed by other processes (the convention of ``timeit``)."""
    for _ in range(warmup):
        fn()
    times: list[float] = []
    while len(times) < min_reps or (sum(times) < min_seconds and len(times) < max_reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def channels_last_2d(model: torch.nn.Module) -> torch.nn.Module:
    """Channels-last memory for the 2D layers (3D convolutions keep their layout)."""
    for m in model.modules():
        if isinstance(m, torch.nn.Conv2d | torch.nn.BatchNorm2d):
            m.to(memory_format=torch.channels_last)
    return model


def flops_per_object(name: str, preset: str, M: int) -> int:
    with torch.device("meta"):
        model = create_model(name, preset).eval()
        x = torch.randn(1, M, 3, model.input_size, model.input_size)
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        model(x)
    return counter.get_total_flops()


def worker_infer(name: str, preset: str) -> dict:
    torch.manual_seed(0)
    model = create_model(name, preset).eval()
    params = sum(p.numel() for p in model.parameters())
    out = {"model": name, "preset": preset, "input_size": model.input_size, "params": params,
           "trainable_params": sum(p.numel() for p in model.parameters() if p.requires_grad),
           "rss_after_build_gib": peak_rss() / GIB, "views": {}}
    B = INFER_BATCH[preset]
    for M in VIEWS:
        x = torch.randn(B, M, 3, model.input_size, model.input_size)
        with torch.inference_mode():
            seconds = timed(lambda x=x: model(x), min_reps=3, max_reps=30, min_seconds=4.0)
        flops = flops_per_object(name, preset, M)
        out["views"][str(M)] = {"batch": B, "seconds_per_batch": seconds, "objects_per_s": B / seconds,
                                "gflops_per_object": flops / 1e9,
                                "achieved_gflop_per_s": flops * B / seconds / 1e9,
                                "peak_rss_gib": peak_rss() / GIB}
    return out


def worker_train(name: str) -> dict:
    torch.manual_seed(0)
    model = channels_last_2d(create_model(name, "small").train())
    S = model.input_size
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    x = torch.randn(TRAIN_BATCH, TRAIN_VIEWS, S, S, 3).permute(0, 1, 4, 2, 3)  # channels-last views
    target = (torch.rand(TRAIN_BATCH, 32, 32, 32) < 0.05).float()

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16):
            logits = model(x)
        loss = F.binary_cross_entropy_with_logits(logits.float(), target)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    # Two warm-up steps: the bf16 kernels are set up over the first two.
    seconds = timed(step, warmup=2, min_reps=5, max_reps=8, min_seconds=6.0)
    return {"model": name, "batch": TRAIN_BATCH, "views": TRAIN_VIEWS, "seconds_per_step": seconds,
            "objects_per_s": TRAIN_BATCH / seconds, "peak_rss_gib": peak_rss() / GIB}


def worker_compare(names: list[str], M: int = 24, reps: int = 3) -> dict:
    """Paper presets at M views, batch 1, fp32 and bf16 autocast; repetitions interleaved across models."""
    torch.manual_seed(0)
    models = {n: create_model(n, "paper").eval() for n in names}
    xs = {n: torch.randn(1, M, 3, m.input_size, m.input_size) for n, m in models.items()}
    times: dict[str, dict[str, list[float]]] = {n: {"fp32": [], "bf16": []} for n in names}
    with torch.inference_mode():
        for rep in range(reps + 1):
            for dtype in ("fp32", "bf16"):
                for n, m in models.items():
                    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == "bf16"):
                        t0 = time.perf_counter()
                        m(xs[n])
                        dt = time.perf_counter() - t0
                    if rep:  # the first round is a warm-up
                        times[n][dtype].append(dt)
    out = {"views": M, "batch": 1,
           "seconds": {n: {k: min(v) for k, v in t.items()} for n, t in times.items()}}
    a, b = names
    out["speedup"] = {k: out["seconds"][b][k] / out["seconds"][a][k] for k in ("fp32", "bf16")}
    out["params_ratio"] = (sum(p.numel() for p in models[a].parameters())
                           / sum(p.numel() for p in models[b].parameters()))
    return out


def matmul_gflops(n: int = 2048) -> dict:
    out = {}
    for label, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
        seconds = timed(lambda a=a, b=b: a @ b, min_reps=5, max_reps=300, min_seconds=3.0)
        out[label] = 2 * n ** 3 / seconds / 1e9
    return out


PAPER_PARAMS = {"volt": 28.63e6, "evolt": 29.03e6, "volt_plus": 96.76e6, "pix2vox_a": 114.24e6,
                "pix2vox_pp_a": 96.31e6, "pix2vox_f": 7.41e6, "r2n2": 35.97e6}
# VolT layouts considered for the paper preset (docs/models.md): overrides of the paper preset.
VOLT_LAYOUTS = {
    "chosen: VGG16 conv1_1..conv5_3, 6 enc + 4 dec, d_ff 2048, N=64 of 8³": {},
    "N=512 of 4³": {"num_queries": 512},
    "6 enc + 3 dec": {"dec_layers": 3},
    "6 enc + 6 dec (DETR)": {"dec_layers": 6},
    "6 enc + 6 dec, d_ff 1024 in both": {"dec_layers": 6, "d_ff": 1024},
    "VGG16 pool5 map flattened (7²·512 -> d)": {"embed_pool": 7},
}


def count(name: str, preset: str, **overrides) -> int:
    with torch.device("meta"):
        model = create_model(name, preset, **overrides)
    return sum(p.numel() for p in model.parameters())


def params_table() -> str:
    """Markdown: parameters of every model's presets against the papers', and the VolT layouts tried."""
    lines = ["| model | paper (M) | paper preset here (M) | Δ | small preset (M) |", "|---|---|---|---|---|"]
    for name in list_models():
        here, small = count(name, "paper"), count(name, "small")
        ref = PAPER_PARAMS.get(name)
        ref_s, delta = (f"{ref / 1e6:.2f}", f"{100 * (here / ref - 1):+.1f} %") if ref else ("-", "-")
        lines.append(f"| {name} | {ref_s} | {here / 1e6:.2f} | {delta} | {small / 1e6:.2f} |")
    lines += ["", "| VolT layout (paper preset) | VolT (M) | Δ vs 28.63 | EVolT - VolT (M) |",
              "|---|---|---|---|"]
    for label, ov in VOLT_LAYOUTS.items():
        v, e = count("volt", "paper", **ov), count("evolt", "paper", **ov)
        lines.append(f"| {label} | {v / 1e6:.2f} | {100 * (v / 28.63e6 - 1):+.1f} % | {(e - v) / 1e6:.3f} |")
    return "\n".join(lines)


def run_worker(args: list[str], threads: int | None = None) -> dict:
    cmd = [sys.executable, __file__, *(["--threads", str(threads)] if threads else []), "--worker", *args]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode:
        tail = proc.stderr.strip().splitlines()
        return {"error": tail[-1] if tail else f"exit status {proc.returncode}", "args": args}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def fmt(v: float, digits: int = 2) -> str:
    return f"{v:.{digits}f}"


def write_markdown(res: dict, path: Path) -> None:
    mm = res["matmul_gflop_per_s"]
    lines = [
        "# Model benchmark (CPU)",
        "",
        f"Machine: {res['machine']['cpu']}, {res['machine']['threads']} torch threads, torch "
        f"{res['machine']['torch']}. Load average at start / end: {res['loadavg_start']} / "
        f"{res['loadavg_end']} (times are the best of several runs; with a load "
        "average above the thread count other processes shared the CPU and speeds are lower bounds).",
        f"Matmul ({res['matmul_n']}²): fp32 {fmt(mm['fp32'], 0)} GFLOP/s, bf16 {fmt(mm['bf16'], 0)} GFLOP/s.",
        "Produced by `.venv/bin/python benchmarks/bench_models.py`; raw numbers in `models.json`.",
        "",
        "## Inference (fp32, `torch.inference_mode`)",
        "",
        "FLOPs per object from `torch.utils.flop_counter.FlopCounterMode` (a multiply-add counts 2). Batch 4 "
        "(small) or 1 (paper). Peak RSS is the process's, after the runs up to that M.",
        "",
        "Small-preset inference runs tiny kernels: on a shared CPU each parallel op can wait a scheduler "
        "slice for its second thread (a profile of EVolT-small at B=4, M=1 under load shows 5-7 ms per "
        "LayerNorm or ReLU call), so those rows measure the load more than the model. The training rows "
        "(batch 16 x 8 views) and the paper presets run large kernels and are less affected; the matmul "
        "peak is measured under the same load, so a model can exceed its \"100 %\".",
        "",
        "| model | preset | input | params (M) | GFLOP/obj M=1 / 8 / 24 | obj/s M=1 / 8 / 24 "
        "| % of fp32 matmul peak (M=24) | peak RSS GiB (M=24) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in res["inference"]:
        if "error" in r:
            lines.append(f"| {r.get('model', '?')} | {r.get('preset', '?')} | error: {r['error']} |||||")
            continue
        v = r["views"]
        g = " / ".join(fmt(v[str(M)]["gflops_per_object"], 1) for M in VIEWS)
        o = " / ".join(fmt(v[str(M)]["objects_per_s"], 2) for M in VIEWS)
        frac = 100 * v["24"]["achieved_gflop_per_s"] / mm["fp32"]
        lines.append(f"| {r['model']} | {r['preset']} | {r['input_size']}² | {fmt(r['params'] / 1e6)} | {g} "
                     f"| {o} | {fmt(frac, 0)} % | {fmt(v['24']['peak_rss_gib'])} |")
    lines += ["", f"## Training, small presets (batch {TRAIN_BATCH} x {TRAIN_VIEWS} views, bf16 autocast, "
              "channels-last 2D layers, BCE, AdamW step)", "",
              "| model | s/step | objects/s | peak RSS GiB |", "|---|---|---|---|"]
    for r in res["training"]:
        if "error" in r:
            lines.append(f"| {r.get('model', '?')} | error: {r['error']} |||")
            continue
        lines.append(f"| {r['model']} | {fmt(r['seconds_per_step'])} | {fmt(r['objects_per_s'], 1)} "
                     f"| {fmt(r['peak_rss_gib'])} |")
    c = res["evolt_vs_pix2vox_a"]
    if "error" not in c:
        s = c["seconds"]
        lines += ["", "## EVolT vs Pix2Vox-A (paper presets, 24 views, batch 1, interleaved runs)", "",
                  "| | EVolT s/object | Pix2Vox-A s/object | Pix2Vox-A / EVolT |", "|---|---|---|---|"]
        for k in ("fp32", "bf16"):
            lines.append(f"| {k} | {fmt(s['evolt'][k])} | {fmt(s['pix2vox_a'][k])} "
                         f"| {fmt(c['speedup'][k])}x |")
        lines.append(f"\nEVolT has {fmt(100 * c['params_ratio'], 1)} % of Pix2Vox-A's parameters.")
    lines += ["", "## Memory checks", ""]
    for key, ok in res["checks"].items():
        lines.append(f"- {key}: {'pass' if ok['pass'] else 'FAIL'} (max {fmt(ok['max_gib'])} GiB, limit "
                     f"{fmt(ok['limit_gib'], 0)} GiB; {ok['worst']})")
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worker", nargs="+", help=argparse.SUPPRESS)
    parser.add_argument("--models", nargs="*", default=None, help="models to run (default: all registered)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads in every worker (default: torch's own, one per core)")
    parser.add_argument("--markdown-only", action="store_true",
                        help="rewrite STEM.md from an existing STEM.json without measuring")
    parser.add_argument("--params", action="store_true", help="print the parameter tables only (seconds)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "models",
                        help="output stem: writes STEM.json and STEM.md")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.worker:
        kind, *rest = args.worker
        result = {"infer": lambda: worker_infer(*rest), "train": lambda: worker_train(*rest),
                  "compare": lambda: worker_compare(rest), "matmul": matmul_gflops}[kind]()
        print(json.dumps(result))
        return
    if args.params:
        print(params_table())
        return
    if args.markdown_only:
        write_markdown(json.loads(args.out.with_suffix(".json").read_text()), args.out.with_suffix(".md"))
        return
    names = args.models or list_models()
    res: dict = {"loadavg_start": [round(v, 2) for v in os.getloadavg()],
                 "machine": {"cpu": cpu_name(), "threads": torch.get_num_threads(),
                             "torch": torch.__version__, "cpu_count": os.cpu_count()},
                 "matmul_n": 2048}
    t0 = time.time()
    th = args.threads
    res["matmul_gflop_per_s"] = run_worker(["matmul"], th)
    res["inference"] = [run_worker(["infer", n, p], th) for n in names for p in ("small", "paper")]
    res["training"] = [run_worker(["train", n], th) for n in names]
    res["evolt_vs_pix2vox_a"] = run_worker(["compare", "evolt", "pix2vox_a"], th)
    res["loadavg_end"] = [round(v, 2) for v in os.getloadavg()]
    res["wall_seconds"] = time.time() - t0
    train = [r for r in res["training"] if "error" not in r]
    paper = [r for r in res["inference"] if "error" not in r and r["preset"] == "paper"]
    checks = (("train_small_peak_rss_gib", train, lambda r: r["peak_rss_gib"]),
              ("infer_paper_24_peak_rss_gib", paper, lambda r: r["views"]["24"]["peak_rss_gib"]))
    for key, rows, get in checks:
        worst = max(rows, key=get, default=None)
        res.setdefault("checks", {})[key] = {
            "limit_gib": LIMITS[key], "max_gib": get(worst) if worst else float("nan"),
            "pass": bool(rows) and get(worst) < LIMITS[key], "worst": worst["model"] if worst else "none"}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(res, indent=1) + "\n")
    write_markdown(res, args.out.with_suffix(".md"))
    print(args.out.with_suffix(".md").read_text())


if __name__ == "__main__":
    main()
