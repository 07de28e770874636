"""VTT's departures from EVolT, each ablated at equal steps (docs/view-tokens.md).

    python experiments/view_tokens.py ablate --steps 2000     # trains every arm in turn; resumes
    python experiments/view_tokens.py report                  # tests them; the record and its table

Data: ``runs/photos/data-r2n2`` (``python experiments/photos.py data``): procedural v2 objects seen from the
R2N2 cameras, 2,600 train, 130 val, 260 test objects. Every arm trains from scratch under the small
preset's recipe (``volt3d.recipe.TrainConfig``: batch 16, a view count drawn from [2, 8] per step,
BCE + Dice, AdamW lr 3e-4 with warm-up and cosine decay to ``--steps``), the same seed and data order,
one arm at a time on the whole machine; val IoU (8 views) every ``--val-every`` steps picks its
checkpoint. ``report`` scores each with the R2N2 protocol (``volt3d.evaluation.evaluate``, threshold on
val) at 1, 3 and 24 views, beside the shape priors of the same training objects (``prior_baselines``),
into ``results/view-tokens/ablation.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import BASE, ROOT, load_avg, machine  # noqa: E402

RUNS = ROOT / "runs" / "view-tokens"
DATA = ROOT / "runs" / "photos" / "data-r2n2"
RECORD = ROOT / "results" / "view-tokens" / "ablation.json"
# name -> (registered model, its overrides): the baseline, VTT, and VTT with each departure taken back.
ARMS = {
    "evolt": ("evolt", {}),
    "vtt": ("vtt", {}),
    "vtt, 1 token per view": ("vtt", {"tokens": 1}),
    "vtt, linear head": ("vtt", {"upsample": "linear"}),
    "vtt, joint attention": ("vtt", {"mixing": "joint"}),
    "vtt, pooled readout": ("vtt", {"readout": "pooled"}),
    "vtt, pooled mixing and readout": ("vtt", {"mixing": "pooled", "readout": "pooled"}),
}


def run_dir(arm: str) -> Path:
    return RUNS / arm.replace(", ", "-").replace(" ", "-")


def cmd_ablate(args) -> int:
    from volt3d.engine import train
    from volt3d.recipe import load_train_config

    for arm in args.arms or ARMS:
        model, overrides = ARMS[arm]
        out = run_dir(arm)
        if (out / "checkpoints" / "best").is_dir() and _stopped(out):
            print(f"{arm}: done, {out}", flush=True)
            continue
        print(f"{arm}: training into {out} (load {load_avg()})", flush=True)
        cfg = load_train_config(None, None, {
            **BASE, "model": model, "model_overrides": overrides, "data_root": str(DATA),
            "out_dir": str(out), "max_steps": args.steps, "epochs": 10_000, "val_every": 10_000,
            "val_every_steps": args.val_every, "val_views": 8, "seed": args.seed,
            **({"bf16": False} if args.fp32 else {})})
        train(cfg, resume=True, command="python " + " ".join(sys.argv))
    return 0


def _stopped(run: Path) -> dict | None:
    """The last line of a finished run's metrics (its ``stopped`` record), else None."""
    lines = (run / "metrics.jsonl").read_text().splitlines() if (run / "metrics.jsonl").is_file() else []
    last = json.loads(lines[-1]) if lines else {}
    return last if "stopped" in last else None


def _curve(run: Path) -> list[dict]:
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    return [{"step": r["step"], "val_iou": round(r["val_iou_best_threshold"], 4)}
            for r in rows if r.get("split") == "val"]


def cmd_report(args) -> int:
    from volt3d.evaluation import evaluate
    from volt3d.models import create_model
    from volt3d.paper.priors import prior_baselines

    record = json.loads(RECORD.read_text()) if RECORD.is_file() else {}
    record.update(machine=machine(), command="python " + " ".join(sys.argv))
    for arm, (model, overrides) in ARMS.items():
        run = run_dir(arm)
        stop = _stopped(run)
        if stop is None or arm in record.get("arms", {}):
            continue
        print(f"{arm}: testing (load {load_avg()})", flush=True)
        r = evaluate(run / "checkpoints" / "best", DATA, views=(1, 3, 24), out=run / "eval", progress=False,
                     fscore_max_objects=260)
        params = sum(p.numel() for p in create_model(model, "small", **overrides).parameters())
        record.setdefault("arms", {})[arm] = {
            "model": model, "overrides": overrides, "parameters": params, "run": os.path.relpath(run, ROOT),
            "steps": stop["step"], "minutes": round(stop["elapsed_s"] / 60, 1),
            "s_per_step": round(stop["profile"]["step"] / stop["step"], 3), "curve": _curve(run),
            "threshold": r["threshold"], "machine": machine(),
            "bf16": bool(json.loads((run / "config.json").read_text()).get("bf16")),
            "test": {str(v): {"iou": round(x["iou"], 4), "fscore": round(x["fscore"], 4)}
                     for v, x in r["per_view"].items()}}
        RECORD.parent.mkdir(parents=True, exist_ok=True)
        RECORD.write_text(json.dumps(record, indent=1) + "\n")
    if "priors" not in record:
        pri = prior_baselines(DATA)
        record["priors"] = {p: round(pri[p]["iou"], 4) for p in ("global", "category")}
    RECORD.write_text(json.dumps(record, indent=1) + "\n")
    print("\n".join(table(record)))
    return 0


def table(record: dict) -> list[str]:
    pri = record["priors"]
    lines = ["| arm | parameters | s / step | best val IoU (8 views) | test IoU 1 / 3 / 24 views | "
             "F-Score@1% 24 views |", "|---|---|---|---|---|---|"]
    for arm, a in record["arms"].items():
        t = a["test"]
        lines.append(f"| {arm} | {a['parameters'] / 1e6:.2f}M | {a['s_per_step']:.2f} | "
                     f"{max(c['val_iou'] for c in a['curve']):.3f} | "
                     f"{t['1']['iou']:.3f} / {t['3']['iou']:.3f} / {t['24']['iou']:.3f} | "
                     f"{t['24']['fscore']:.3f} |")
    lines.append(f"| category mean shape / global mean shape (priors) | | | | {pri['category']:.3f} / "
                 f"{pri['global']:.3f} | |")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("ablate")
    a.add_argument("--steps", type=int, default=2000)
    a.add_argument("--val-every", type=int, default=500)
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--arms", nargs="+", choices=list(ARMS), default=None)
    a.add_argument("--fp32", action="store_true",
                   help="train in fp32 even where the CPU has native bf16 (as the arms of a CPU without it)")
    a.set_defaults(func=cmd_ablate)
    r = sub.add_parser("report")
    r.set_defaults(func=cmd_report)
    args = p.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
