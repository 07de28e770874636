"""Inference speed on CPU, one object per call: fp32, bf16 autocast and the fast path, and cost vs views.

    .venv/bin/python benchmarks/bench_inference.py            # -> benchmarks/inference*.{json,md,png}
    .venv/bin/python benchmarks/bench_inference.py --compile  # also FastInference(model, compile=True)
    .venv/bin/python benchmarks/bench_inference.py --models evolt --presets small --views 1 2 --reps 1 \\
        --vs-views-models evolt --out /tmp/bench                # a quick check of the script itself

Part 1, per model and preset at M = 24 views, batch 1: seconds per object for ``model.eval()`` under
``torch.inference_mode`` ("fp32"), the same fp32 weights under ``torch.autocast("cpu", bfloat16)``
("autocast"), :class:`volt3d.fast.FastInference` (bf16 weights, channels-last; "fast", the default of
``volt3d reconstruct``) and, with ``--compile``, ``FastInference(model, compile=True)`` ("fast+compile",
its first call reported apart as the compile time). Each path is warmed up once, then the repetitions
are interleaved (fp32, autocast, fast, fp32, ...) so that load from other processes hits all paths
alike, and the best of each is kept. Also: forward FLOPs per object (``FlopCounterMode`` on the meta
device), the fast path's FLOP/s as a fraction of the bf16 matmul peak measured at start, and its
agreement with fp32: max |sigmoid(fast) - sigmoid(fp32)| and the fraction of the 32³ voxels whose
(p > 0.3) decision differs.

Part 2, per model of ``--vs-views-models`` (paper preset, fast path): seconds per object at each M of
``--views``, with a plot and two linearity ratios: t(M_max) / t(1), and t(M_max) over its linear
extrapolation from M = 1 and 2 (near 1: cost linear in M; far above 1: an M² term).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import shlex
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

# benchmarks/ is sys.path[0] when this file runs as a script.
from bench_models import cpu_name, flops_per_object, matmul_gflops

from volt3d.fast import FastInference
from volt3d.models import create_model

HERE = Path(__file__).resolve().parent
DEFAULT_MODELS = ("evolt", "volt", "volt_plus", "pix2vox_a", "pix2vox_pp_a", "r2n2", "attsets")
PATH_VIEWS = 24
VS_VIEWS_PRESET = "paper"
THRESHOLD = 0.3
MATMUL_N = 2048

Runner = Callable[[torch.Tensor], torch.Tensor]


def loadavg() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def error_text(e: Exception) -> str:
    lines = str(e).strip().splitlines()
    return f"{type(e).__name__}: {lines[0] if lines else ''}"


def fp32_runner(model: nn.Module) -> Runner:
    def run(x: torch.Tensor) -> torch.Tensor:
        with torch.inference_mode():
            return model(x)
    return run


def autocast_runner(model: nn.Module) -> Runner:
    def run(x: torch.Tensor) -> torch.Tensor:
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
            return model(x).float()
    return run


def build_runners(model: nn.Module, compile: bool) -> tuple[dict[str, Runner], dict[str, str]]:
    """The paths to time, by name, and the errors of those that could not be built."""
    builders: dict[str, Callable[[], Runner]] = {
        "fp32": lambda: fp32_runner(model), "autocast": lambda: autocast_runner(model),
        "fast": lambda: FastInference(model)}
    if compile:
        builders["fast+compile"] = lambda: FastInference(model, compile=True)
    runners, errors = {}, {}
    for path, build in builders.items():
        try:
            runners[path] = build()
        except Exception as e:  # a path that fails is reported, the others still run
            errors[path] = error_text(e)
    return runners, errors


def timed_call(fn: Runner, x: torch.Tensor) -> tuple[float, torch.Tensor]:
    t0 = time.perf_counter()
    out = fn(x)
    return time.perf_counter() - t0, out


def warm_up(runners: dict[str, Runner], x: torch.Tensor, label: str,
            errors: dict[str, str]) -> tuple[dict[str, float], dict[str, torch.Tensor]]:
    """One call per path: its seconds (the compile time for a compiled path) and its logits. A path
    that raises is moved from ``runners`` to ``errors``."""
    first, logits = {}, {}
    for path in list(runners):
        try:
            first[path], logits[path] = timed_call(runners[path], x)
        except Exception as e:
            errors[path] = error_text(e)
            del runners[path]
            print(f"{label}: {path} failed: {errors[path]}", flush=True)
            continue
        print(f"{label}: {path} warm-up {first[path]:.3f} s", flush=True)
    return first, logits


def interleaved_times(runners: dict[str, Runner], x: torch.Tensor, reps: int) -> dict[str, list[float]]:
    """Seconds of ``reps`` calls of each path, taken in turn (a, b, c, a, b, c, ...)."""
    times: dict[str, list[float]] = {path: [] for path in runners}
    for _ in range(reps):
        for path, fn in runners.items():
            times[path].append(timed_call(fn, x)[0])
    return times


def agreement(logits: torch.Tensor, reference: torch.Tensor) -> dict[str, float]:
    """Max |Δp| and the fraction of voxels whose (p > THRESHOLD) decision differs from ``reference``."""
    p, q = torch.sigmoid(logits.float()), torch.sigmoid(reference.float())
    return {"max_abs_dp": (p - q).abs().max().item(),
            "flipped_fraction": ((p > THRESHOLD) != (q > THRESHOLD)).float().mean().item()}


def release(compiled: bool = False) -> None:
    """Collect what the caller has just deleted; after ``torch.compile``, also drop dynamo's caches,
    which hold the compiled graphs and, through them, the model."""
    if compiled:
        torch._dynamo.reset()
    gc.collect()


def bench_paths(name: str, preset: str, *, reps: int, compile: bool, bf16_peak: float) -> dict:
    """Part 1 for one (model, preset); ``bf16_peak`` in FLOP/s."""
    label = f"{name}/{preset} M={PATH_VIEWS}"
    torch.manual_seed(0)
    model = create_model(name, preset).eval()
    S = model.input_size
    x = torch.randn(1, PATH_VIEWS, 3, S, S)
    out: dict = {"model": name, "preset": preset, "views": PATH_VIEWS, "input_size": S,
                 "params": sum(p.numel() for p in model.parameters())}
    out["flops_per_object"] = flops = flops_per_object(name, preset, PATH_VIEWS)
    print(f"{label}: {flops / 1e9:.1f} GFLOP/object", flush=True)
    runners, errors = build_runners(model, compile)
    first, logits = warm_up(runners, x, label, errors)
    times = interleaved_times(runners, x, reps)
    best = {path: min(t) for path, t in times.items()}
    for path, s in best.items():
        print(f"{label}: {path} best of {reps}: {s:.3f} s/object", flush=True)
    out.update(seconds=best, times=times, first_call_seconds=first, errors=errors)
    if "fast+compile" in first:
        out["compile_seconds"] = first["fast+compile"]
    if "fp32" in logits:
        out["agreement"] = {p: agreement(v, logits["fp32"]) for p, v in logits.items() if p != "fp32"}
    if "fp32" in best and "fast" in best:
        out["speedup_fast_vs_fp32"] = best["fp32"] / best["fast"]
    out["fraction_of_bf16_peak"] = {p: flops / best[p] / bf16_peak for p in ("fast", "fast+compile")
                                    if p in best}
    del model, runners, logits
    release(compiled=compile)
    return out


def linearity(seconds: dict[int, float]) -> dict:
    """Slope of the least-squares line through the origin (s/view), t(M_max)/t(1), and t(M_max) over
    t(1) + (M_max - 1)(t(2) - t(1)), the line through the points at M = 1 and 2."""
    Ms = np.array(sorted(seconds), dtype=float)
    ts = np.array([seconds[int(M)] for M in Ms])
    out: dict = {"max_views": int(Ms[-1]), "slope_s_per_view": float((Ms * ts).sum() / (Ms * Ms).sum()),
                 "ratio_max_over_1": None, "ratio_max_over_linear": None}
    M, t_max = int(Ms[-1]), float(ts[-1])
    if 1 in seconds:
        out["ratio_max_over_1"] = t_max / seconds[1]
    if 1 in seconds and 2 in seconds and M > 2:
        t1, t2 = seconds[1], seconds[2]
        out["ratio_max_over_linear"] = t_max / (M * (t2 - t1) + (2 * t1 - t2))
    return out


def time_views(fast: Runner, xs: dict[int, torch.Tensor], reps: int, label: str) -> dict[int, list[float]]:
    """Seconds of ``reps`` calls at each M, after one warm-up call per M; repetitions interleaved."""
    for M, x in xs.items():
        print(f"{label} M={M}: warm-up {timed_call(fast, x)[0]:.3f} s", flush=True)
    times: dict[int, list[float]] = {M: [] for M in xs}
    for _ in range(reps):
        for M, x in xs.items():
            times[M].append(timed_call(fast, x)[0])
    return times


def bench_vs_views(name: str, views: list[int], reps: int) -> dict:
    """Part 2 for one model: fast path, paper preset, each M of ``views``."""
    label = f"{name}/{VS_VIEWS_PRESET} fast"
    torch.manual_seed(0)
    model = create_model(name, VS_VIEWS_PRESET).eval()
    S = model.input_size
    xs = {M: torch.randn(1, M, 3, S, S) for M in views}
    out: dict = {"model": name, "preset": VS_VIEWS_PRESET, "input_size": S}
    try:
        fast = FastInference(model)
        del model  # only the bf16 copy is timed
        release()
        times = time_views(fast, xs, reps, label)
    except Exception as e:
        out["error"] = error_text(e)
        print(f"{label}: failed: {out['error']}", flush=True)
        return out
    del fast
    release()
    seconds = {M: min(t) for M, t in times.items()}
    for M, s in seconds.items():
        print(f"{label} M={M}: best of {reps}: {s:.3f} s/object", flush=True)
    out.update(times={str(M): t for M, t in times.items()}, seconds={str(M): s for M, s in seconds.items()},
               seconds_per_view={str(M): s / M for M, s in seconds.items()}, **linearity(seconds))
    return out


def plot_vs_views(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for r in rows:
        if "error" in r:
            continue
        Ms = sorted(int(M) for M in r["seconds"])
        (line,) = ax.plot(Ms, [r["seconds"][str(M)] for M in Ms], marker="o", label=r["model"])
        ax.plot([0, Ms[-1]], [0, r["slope_s_per_view"] * Ms[-1]], "--", color=line.get_color(), alpha=0.6,
                label=f"{r['model']}: {1e3 * r['slope_s_per_view']:.0f} ms/view (fit through 0)")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("views M")
    ax.set_ylabel("seconds per object (fast path)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def cell(v: float | None, spec: str = ".3f", suffix: str = "") -> str:
    return "–" if v is None else f"{v:{spec}}{suffix}"


def paths_table(rows: list[dict]) -> list[str]:
    lines = [f"| model | preset | GFLOP/obj (M={PATH_VIEWS}) | fp32 s | autocast s | fast s | fast+compile s "
             "| fast vs fp32 speed-up | % of bf16 peak (fast) | max \\|Δp\\| | voxels flipped |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    notes = []
    for r in rows:
        s, agree = r["seconds"], r.get("agreement", {}).get("fast", {})
        compiled = cell(s.get("fast+compile"))
        if "compile_seconds" in r:
            compiled += f" (compile {r['compile_seconds']:.0f} s)"
        flipped = agree.get("flipped_fraction")
        lines.append(
            f"| {r['model']} | {r['preset']} | {r['flops_per_object'] / 1e9:.1f} | {cell(s.get('fp32'))} "
            f"| {cell(s.get('autocast'))} | {cell(s.get('fast'))} | {compiled} "
            f"| {cell(r.get('speedup_fast_vs_fp32'), '.2f', 'x')} "
            f"| {cell(r['fraction_of_bf16_peak'].get('fast'), '.0%')} "
            f"| {cell(agree.get('max_abs_dp'), '.1e')} "
            f"| {cell(None if flipped is None else 100 * flipped, '.3f', ' %')} |")
        notes += [f"- {r['model']}/{r['preset']} {path}: {msg}" for path, msg in r["errors"].items()]
    return lines + (["", "Paths that failed (–):", "", *notes] if notes else [])


def views_table(rows: list[dict], views: list[int]) -> list[str]:
    ok = [r for r in rows if "error" not in r]
    lines = ["| M | " + " | ".join(f"{r['model']} s/obj | {r['model']} s/view" for r in ok) + " |",
             "|---|" + "---|---|" * len(ok)]
    for M in views:
        pairs = (f"{r['seconds'][str(M)]:.3f} | {r['seconds_per_view'][str(M)]:.3f}" for r in ok)
        lines.append(f"| {M} | " + " | ".join(pairs) + " |")
    lines.append("")
    for r in ok:
        M, lin = r["max_views"], r["ratio_max_over_linear"]
        verdict = ("needs M = 1, 2 and a larger M" if lin is None else "linear" if 0.8 <= lin <= 1.25
                   else "faster than linear (an M² term?)" if lin > 1.25
                   else "sub-linear (more views per call use the cores better)")
        lines.append(f"- {r['model']}: t({M}) / t(1) = {cell(r['ratio_max_over_1'], '.2f')}; t({M}) / linear "
                     f"extrapolation from M = 1, 2 = {cell(lin, '.2f')}: {verdict}. Fit through the origin: "
                     f"{1e3 * r['slope_s_per_view']:.0f} ms per view.")
    lines += [f"- {r['model']}: failed: {r['error']}" for r in rows if "error" in r]
    return lines


def write_markdown(res: dict, path: Path) -> None:
    m, mm = res["machine"], res["matmul_gflop_per_s"]
    lines = [
        "# Inference benchmark (CPU, one object per call)", "",
        f"Machine: {m['cpu']} ({m['cpu_count']} cores), {m['threads']} torch threads, torch {m['torch']}. "
        f"Load average at start / end: {res['loadavg_start']} / {res['loadavg_end']} (with a load average "
        "above the thread count other processes shared the CPU: times are the best of the repetitions and "
        "still upper bounds).",
        f"Matmul ({MATMUL_N}²), measured at start: fp32 {mm['fp32']:.0f} GFLOP/s, "
        f"bf16 {mm['bf16']:.0f} GFLOP/s.",
        f"Command: `{res['command']}`; raw numbers in `inference.json`.", "",
        f"## Paths (M = {PATH_VIEWS} views, batch 1, best of {res['reps']} interleaved repetitions)", "",
        "fp32: `model.eval()` under `torch.inference_mode()`; autocast: fp32 weights under "
        "`torch.autocast(\"cpu\", dtype=torch.bfloat16)`; fast: `volt3d.fast.FastInference(model)` (bf16 "
        "weights, channels-last); fast+compile: `FastInference(model, compile=True)`, timed after its first "
        "call (the compile). FLOPs from `FlopCounterMode` (a multiply-add counts 2). Δp and flipped voxels: "
        f"fast against fp32, sigmoid probabilities, decision p > {THRESHOLD} over the 32³ voxels.", "",
        *paths_table(res["paths"]),
    ]
    vs = res.get("vs_views")
    if vs:
        lines += ["", f"## Cost vs views (fast path, {VS_VIEWS_PRESET} presets, batch 1, "
                  f"best of {res['reps']})", "",
                  "The linear extrapolation from M = 1, 2 is t(1) + (M - 1)(t(2) - t(1)); a ratio near 1 "
                  "means the cost grows linearly in M, far above 1 an M² term. "
                  "Plot: `inference_vs_views.png`.", "", *views_table(vs["models"], vs["views"])]
    path.write_text("\n".join(lines) + "\n")


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", nargs="+", default=list(DEFAULT_MODELS), help="models of part 1")
    p.add_argument("--presets", nargs="+", default=["paper"], help="presets of part 1")
    p.add_argument("--views", nargs="+", type=int, default=[1, 2, 4, 8, 16, 24], help="M of part 2")
    p.add_argument("--vs-views-models", nargs="+", default=["evolt", "pix2vox_a"],
                   help="models of part 2 (paper preset, fast path); 'none' skips it")
    p.add_argument("--reps", type=int, default=3, help="timed repetitions per path, after one warm-up")
    p.add_argument("--compile", action="store_true", help="also time FastInference(model, compile=True)")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's own)")
    p.add_argument("--out", type=Path, default=HERE, help="output folder")
    args = p.parse_args()
    if args.reps < 1 or min(args.views) < 1:
        p.error(f"--reps and --views must be at least 1, found --reps {args.reps} --views {args.views}")
    return args


def main() -> None:
    args = parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    machine = {"cpu": cpu_name(), "cpu_count": os.cpu_count(), "threads": torch.get_num_threads(),
               "torch": torch.__version__}
    res: dict = {"command": shlex.join(sys.orig_argv), "loadavg_start": loadavg(), "machine": machine,
                 "reps": args.reps, "threshold": THRESHOLD, "matmul_n": MATMUL_N}
    t0 = time.time()
    res["matmul_gflop_per_s"] = mm = matmul_gflops(MATMUL_N)
    print(f"matmul {MATMUL_N}²: fp32 {mm['fp32']:.0f} GFLOP/s, bf16 {mm['bf16']:.0f} GFLOP/s", flush=True)
    bf16_peak = mm["bf16"] * 1e9
    res["paths"] = [bench_paths(n, p, reps=args.reps, compile=args.compile, bf16_peak=bf16_peak)
                    for n in args.models for p in args.presets]
    vs_models = [] if args.vs_views_models == ["none"] else args.vs_views_models
    if vs_models:
        views = sorted(set(args.views))
        res["vs_views"] = {"preset": VS_VIEWS_PRESET, "views": views,
                           "models": [bench_vs_views(n, views, args.reps) for n in vs_models]}
    res["loadavg_end"] = loadavg()
    res["wall_seconds"] = time.time() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "inference.json").write_text(json.dumps(res, indent=1) + "\n")
    write_markdown(res, args.out / "inference.md")
    if vs_models:
        plot_vs_views(res["vs_views"]["models"], args.out / "inference_vs_views.png",
                      f"{res['machine']['cpu']}, {res['machine']['threads']} threads, "
                      f"load {res['loadavg_start'][0]} -> {res['loadavg_end'][0]}")
    print((args.out / "inference.md").read_text())


if __name__ == "__main__":
    main()
