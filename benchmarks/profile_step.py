"""Where the time goes: torch.profiler breakdown of one EVolT-small training step and one paper-preset
EVolT inference (24 views, batch 1), by kind of operator.

    .venv/bin/python benchmarks/profile_step.py --out benchmarks/profile_after
    PYTHONPATH=<checkout of an older commit>/src .venv/bin/python benchmarks/profile_step.py \\
        --infer autocast --optimizer foreach --out benchmarks/profile_before

Only volt3d APIs that older commits have too are used (``create_model``, ``fast.to_channels_last``;
``volt3d.fast`` only for ``--infer fast``), so the same script profiles the code before and after a
change. Self CPU time of every operator over ``--steps`` profiled steps is summed into the categories of
:data:`CATEGORIES` (first match wins) and reported as a share of the total and as ms per step.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from torch.profiler import ProfilerActivity, profile

from volt3d.fast import to_channels_last
from volt3d.models import create_model

CATEGORIES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("optimizer (AdamW)", ("adam", "optimizer", "_foreach", "lerp", "addcdiv", "sqrt")),
    ("convolution forward", ("mkldnn_convolution", "conv2d", "conv3d", "convolution_overrideable",
                             "slow_conv", "_convolution")),
    ("convolution backward", ("convolution_backward",)),
    ("batch norm", ("batch_norm",)),
    ("layer norm", ("layer_norm",)),
    ("activations (ReLU etc.)", ("relu", "threshold", "clamp", "leaky", "elu", "gelu", "sigmoid", "tanh")),
    ("attention (softmax, SDPA)", ("softmax", "scaled_dot_product", "flash_attention", "bmm", "baddbmm")),
    ("linear layers (addmm, mm)", ("addmm", "aten::mm", "linear", "matmul")),
    ("layout and dtype copies", ("copy_", "_to_copy", "contiguous", "clone", "to_dense", "reorder", "cat")),
    ("pooling", ("pool",)),
    ("loss", ("binary_cross_entropy",)),
)


def categorise(name: str) -> str:
    lower = name.lower()
    for label, keys in CATEGORIES:
        if any(k in lower for k in keys):
            return label
    return "other (elementwise, reductions, autograd bookkeeping)"


def breakdown(prof, steps: int) -> dict:
    totals: dict[str, float] = {}
    top: list[tuple[float, str]] = []
    for evt in prof.key_averages():
        us = evt.self_cpu_time_total
        if us <= 0:
            continue
        totals[categorise(evt.key)] = totals.get(categorise(evt.key), 0.0) + us
        top.append((us, evt.key))
    total = sum(totals.values())
    rows = {k: {"ms_per_step": v / 1e3 / steps, "share": v / total}
            for k, v in sorted(totals.items(), key=lambda kv: -kv[1])}
    top.sort(reverse=True)
    return {"total_ms_per_step": total / 1e3 / steps, "categories": rows,
            "top_ops": [{"op": k, "ms_per_step": us / 1e3 / steps} for us, k in top[:12]]}


def profiled(fn, *, warmup: int, steps: int) -> tuple[dict, float]:
    for _ in range(warmup):
        fn()
    t0 = time.perf_counter()
    for _ in range(steps):
        fn()
    wall = (time.perf_counter() - t0) / steps
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            fn()
    return breakdown(prof, steps), wall


def train_step_fn(optimizer: str):
    torch.manual_seed(0)
    model = to_channels_last(create_model("evolt", "small").train(), three_d=False)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-4, fused=True if optimizer == "fused" else None)
    S = model.input_size
    x = torch.randn(16, 8, S, S, 3).permute(0, 1, 4, 2, 3)  # channels-last views
    target = (torch.rand(16, 32, 32, 32) < 0.05).float()

    def step() -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            logits = model(x)
        loss = F.binary_cross_entropy_with_logits(logits.float(), target)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return step


def infer_fn(mode: str):
    torch.manual_seed(0)
    model = create_model("evolt", "paper").eval()
    x = torch.randn(1, 24, 3, model.input_size, model.input_size)
    if mode == "fast":
        from volt3d.fast import FastInference

        fast = FastInference(model)
        return lambda: fast(x)

    def run() -> None:
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
            model(x)
    return run


def write_markdown(res: dict, path: Path) -> None:
    lines = [f"`{res['command']}` — load average {res['loadavg_start']} at start, {res['loadavg_end']} "
             f"at end, {res['threads']} torch threads.", ""]
    for key, title in (("train", "EVolT-small training step, batch 16 × 8 views, 128², bf16 autocast"),
                       ("infer", f"EVolT paper preset, 24 views, batch 1 ({res['infer_mode']})")):
        r = res[key]
        lines += [f"**{title}**: {1e3 * r['wall_seconds']:.0f} ms wall per step unprofiled; profiled self "
                  f"CPU time {r['total_ms_per_step']:.0f} ms per step.", "",
                  "| category | ms / step | share |", "|---|---|---|"]
        for cat, v in r["categories"].items():
            lines.append(f"| {cat} | {v['ms_per_step']:.1f} | {100 * v['share']:.0f} % |")
        lines += ["", "Top operators: " + "; ".join(f"`{t['op']}` {t['ms_per_step']:.1f} ms"
                                                    for t in r["top_ops"][:6]), ""]
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--optimizer", choices=("fused", "foreach"), default="fused")
    parser.add_argument("--infer", choices=("fast", "autocast"), default="fast")
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "profile_after")
    args = parser.parse_args()
    res = {"command": " ".join(["python", "benchmarks/profile_step.py", *sys.argv[1:]]),
           "volt3d": str(Path(sys.modules["volt3d"].__file__).parent), "threads": torch.get_num_threads(),
           "infer_mode": args.infer, "loadavg_start": [round(v, 2) for v in os.getloadavg()]}
    info, wall = profiled(train_step_fn(args.optimizer), warmup=3, steps=args.steps)
    res["train"] = {**info, "wall_seconds": wall}
    info, wall = profiled(infer_fn(args.infer), warmup=2, steps=max(2, args.steps // 2))
    res["infer"] = {**info, "wall_seconds": wall}
    res["loadavg_end"] = [round(v, 2) for v in os.getloadavg()]
    args.out.with_suffix(".json").write_text(json.dumps(res, indent=1) + "\n")
    write_markdown(res, args.out.with_suffix(".md"))
    print(args.out.with_suffix(".md").read_text())


if __name__ == "__main__":
    main()
