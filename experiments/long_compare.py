"""Issue 27, item 2: the long comparison at equal budget on the v2 set (docs/long-compare.md).

    python experiments/fine_tune_v2.py data            # the v2 objects: 13,000 train / 390 val / 1,300 test
    python experiments/long_compare.py train           # every arm in turn, resumable: rerun it
    python experiments/long_compare.py report          # tests the finished arms; the record, figure and doc

Arms: VTT, EVolT, VolT and AttSets at their small presets, EVolT and VolT with two seeds, each trained
from scratch for ``--steps`` optimiser steps (15,000 by default) under the project's one recipe
(``volt3d.recipe.TrainConfig``: batch 16, a view count drawn per step, BCE + Dice, AdamW with warm-up and
cosine decay to ``--steps``), the same data and data order for one seed, one arm at a time on the whole
machine; val IoU at 8 views on the 390 val objects every ``--val-every`` steps is the learning curve and
picks the checkpoint. A session that ends kills the arm; ``train`` continues it from ``checkpoints/last``.

``report`` scores each finished arm's ``checkpoints/best`` with the R2N2 protocol
(``volt3d.evaluation.evaluate``, threshold chosen on val) at 1, 2, 3, 4, 8 and 24 views on the 1,300 test
objects, with F-Score@1 % on the first ``--fscore-objects``; then, at the same val threshold, the seven real
objects of ``../shared/data/shapenet-r2n2-real`` (scored only: never trained on or chosen with). The shape
priors of the same training objects are scored on the same objects. CPU-hours: the wall time of the run's
own metrics rows (interruptions between sessions left out) times the threads it trained with.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import BASE, ROOT, load_avg, load_record, machine, md_table, save_record  # noqa: E402

DATA = ROOT / "data" / "procedural-13-v2"
REAL = ROOT.parent / "shared" / "data" / "shapenet-r2n2-real"
RUNS = ROOT / "runs" / "long-compare"
RECORD = ROOT / "results" / "long-compare" / "long_compare.json"
DOC = ROOT / "docs" / "long-compare.md"
FIGURE = ROOT / "docs" / "img" / "long-compare.png"
VIEWS = (1, 2, 3, 4, 8, 24)
GAP_S = 300  # metrics rows further apart than this are an interruption, not training
# name -> (registered model, seed[, model overrides]), in the order they train: the new model and the
# paper's pair first, the later candidates after.
ARMS = {
    "evolt": ("evolt", 0),
    "vtt": ("vtt", 0),
    "volt": ("volt", 0),
    "attsets": ("attsets", 0),
    "evolt-seed1": ("evolt", 1),
    "volt-seed1": ("volt", 1),
    "vtt-pooled": ("vtt", 0, {"mixing": "pooled", "readout": "pooled"}),
    # vtt-pooled with AttSets' (3D-R2N2's) residual 3-D decoder: one change from the arm above
    "vtt-residual": ("vtt", 0, {"mixing": "pooled", "readout": "pooled", "upsample": "residual"}),
    # vtt-residual with AttSets' input and encoder (64² views, the R2N2 residual 2-D encoder, its 2×2 map
    # as four tokens per view): with both, VTT differs from AttSets only in its token mixing and queries
    "vtt-r2n2": ("vtt", 0, {"mixing": "pooled", "readout": "pooled", "upsample": "residual",
                            "backbone": "r2n2", "input_size": 64, "tokens": 2}),
    # vtt-r2n2 with VTT's transposed-convolution head in place of the residual 3-D decoder (one change):
    # vtt-pooled led vtt-residual by 0.010 at 24 views with it, and it costs less in fp32
    "vtt-r2n2-conv": ("vtt", 0, {"mixing": "pooled", "readout": "pooled", "upsample": "conv",
                                 "backbone": "r2n2", "input_size": 64, "tokens": 2}),
    # its second seed: its lead over AttSets at 24 views (+0.004) was twice the largest two-seed spread
    "vtt-r2n2-conv-seed1": ("vtt", 1, {"mixing": "pooled", "readout": "pooled", "upsample": "conv",
                                       "backbone": "r2n2", "input_size": 64, "tokens": 2}),
}


def arm_spec(arm: str) -> tuple[str, int, dict]:
    """(registered model, seed, model overrides) of an arm of ``ARMS``."""
    model, seed, *rest = ARMS[arm]
    return model, seed, (rest[0] if rest else {})


def stopped(run: Path) -> dict | None:
    """The ``stopped`` record of a run that reached its end, else None."""
    path = run / "metrics.jsonl"
    lines = path.read_text().splitlines() if path.is_file() else []
    last = json.loads(lines[-1]) if lines else {}
    return last if "stopped" in last else None


def curve(run: Path, threads: int) -> list[dict]:
    """Per validation: step, best-threshold val IoU and the CPU-hours of training before it (the wall time
    between consecutive metrics rows, gaps over ``GAP_S`` left out, times ``threads``)."""
    out, wall, prev = [], 0.0, None
    for row in map(json.loads, (run / "metrics.jsonl").read_text().splitlines()):
        t = row.get("time")
        if t is not None and prev is not None and 0 < t - prev <= GAP_S:
            wall += t - prev
        prev = t if t is not None else prev
        if row.get("split") == "val":
            out.append({"step": row["step"], "val_iou": round(row["val_iou_best_threshold"], 4),
                        "cpu_hours": round(wall * threads / 3600, 3)})
    return out


def resumed_at(run: Path) -> int:
    """The step the run's last process started from: 0, or the checkpoint it resumed from (found where the
    logged train steps go back, less the logging interval), so that its profile's time is per its steps."""
    steps = [r["step"] for r in map(json.loads, (run / "metrics.jsonl").read_text().splitlines())
             if r.get("split") == "train" and "stopped" not in r]
    back = [i for i in range(1, len(steps)) if steps[i] <= steps[i - 1]]
    if not back:
        return 0
    i = back[-1]
    return steps[i] - (steps[i + 1] - steps[i] if i + 1 < len(steps) else 0)


def cmd_train(args) -> int:
    from volt3d.engine import train
    from volt3d.recipe import load_train_config

    if not (args.data / "ShapeNet.json").is_file():
        raise SystemExit(f"{args.data}: no ShapeNet.json; make it with "
                         "`python experiments/fine_tune_v2.py data`")
    for arm in args.arms or ARMS:
        model, seed, overrides = arm_spec(arm)
        out = args.runs / arm
        if stopped(out):
            print(f"{arm}: done, {out}", flush=True)
            continue
        print(f"{arm}: training into {out} (load {load_avg()})", flush=True)
        cfg = load_train_config(None, None, {
            **BASE, "model": model, "model_overrides": overrides, "data_root": str(args.data),
            "out_dir": str(out), "max_steps": args.steps,
            "epochs": 10_000, "val_every": 10_000, "val_every_steps": args.val_every, "val_views": 8,
            "seed": seed})
        train(cfg, resume=True, command="python " + " ".join(sys.argv))
    return 0


def _scores(r: dict) -> dict:
    return {str(v): {"iou": round(x["iou"], 4), "fscore": round(x["fscore"], 4)}
            for v, x in r["per_view"].items()}


def evaluate_arm(arm: str, run: Path, args) -> dict:
    """One finished arm's test (every view count of ``VIEWS``) and real-object scores and its curve."""
    from volt3d.evaluation import evaluate
    from volt3d.models import create_model

    model, seed, overrides = arm_spec(arm)
    stop = stopped(run)
    best = run / "checkpoints" / "best"
    print(f"{arm}: testing (load {load_avg()})", flush=True)
    test = evaluate(best, args.data, views=VIEWS, out=run / "eval", progress=False,
                    fscore_max_objects=args.fscore_objects)
    real = evaluate(best, args.real, views=(1, 24), out=run / "eval-real", thresholds=[test["threshold"]],
                    progress=False)
    config = json.loads((run / "config.json").read_text()) if (run / "config.json").is_file() else {}
    threads = config.get("threads") or os.cpu_count()  # what it trained with (torch's default: every core)
    return {"model": model, "seed": seed, "overrides": overrides, "run": os.path.relpath(run, ROOT),
            "parameters": sum(p.numel() for p in create_model(model, "small", **overrides).parameters()),
            "steps": stop["step"],
            "s_per_step": round(stop["profile"]["step"] / (stop["step"] - resumed_at(run)), 3),
            "threads": threads, "bf16": bool(config.get("bf16")),  # as trained: fp32 where bf16 is emulated
            "curve": curve(run, threads), "threshold": test["threshold"],
            "test": _scores(test), "real": _scores(real)}


def priors(args) -> dict:
    from volt3d.paper.priors import prior_baselines

    test, real = prior_baselines(args.data), prior_baselines(args.data, eval_root=args.real)
    return {"test": {p: round(test[p]["iou"], 4) for p in ("category", "global")},
            "real": {p: round(real[p]["iou"], 4) for p in ("category", "global")}}


def cmd_report(args) -> int:
    record = load_record(args.record)
    record.update(data=os.path.relpath(args.data, ROOT), steps=args.steps, machine=machine())
    arms = record.setdefault("arms", {})
    for arm in ARMS:
        run = args.runs / arm
        if arm in arms or not stopped(run):
            continue
        arms[arm] = evaluate_arm(arm, run, args) | {"machine": machine(), "load": load_avg()}
        save_record(args.record, record)
    if "priors" not in record:
        record["priors"] = priors(args)
    save_record(args.record, record)
    if arms:
        figure(record, args.figure)
        args.doc.write_text(doc(record))
        print(args.doc.read_text())
    return 0


def figure(record: dict, path: Path) -> None:
    """Val IoU against steps and against CPU-hours, one line per arm, the priors' val level dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for arm, a in record["arms"].items():
        for ax, key in zip(axes, ("step", "cpu_hours"), strict=True):
            ax.plot([c[key] for c in a["curve"]], [c["val_iou"] for c in a["curve"]], marker=".", label=arm,
                    linestyle="--" if "seed1" in arm else "-")
    for ax, label in zip(axes, ("optimiser steps (batch 16)", "CPU-hours of training"), strict=True):
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("val IoU, 8 views (390 v2 val objects)")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def cpu_name(m: dict, bf16: bool | None = None) -> str:
    """The CPU of a ``common.machine`` record, with its family where recorded, and the arm's precision."""
    return (f"{m.get('cpu', '?')}" + (f", family {m['cpu_family']}" if m.get("cpu_family") else "")
            + ("" if bf16 is None else ", bf16" if bf16 else ", fp32"))


def seed_means(arms: dict) -> list[str]:
    """A table of each system's test IoU as the mean over its seeds (``<arm>`` and ``<arm>-seed1``), with
    the spread of two seeds, and which system leads each view count by that mean; empty when no arm has a
    second seed."""
    groups: dict[str, list[str]] = {}
    for arm in arms:
        groups.setdefault(arm.removesuffix("-seed1"), []).append(arm)
    if all(len(g) == 1 for g in groups.values()):
        return []
    mean = {g: {v: sum(arms[a]["test"][str(v)]["iou"] for a in m) / len(m) for v in VIEWS}
            for g, m in groups.items()}
    rows = [[g, len(m)] + [f"{mean[g][v]:.3f}" + (
        f" ± {abs(arms[m[0]]['test'][str(v)]['iou'] - arms[m[1]]['test'][str(v)]['iou']) / 2:.3f}"
        if len(m) == 2 else "") for v in VIEWS] for g, m in groups.items()]
    best = {v: max(mean, key=lambda g: mean[g][v]) for v in VIEWS}
    lead = [g for g in groups if all(best[v] == g for v in VIEWS)]
    return ["Each system as the mean of its seeds (± half the two seeds' difference), test IoU:", "",
            md_table(["system", "seeds"] + [f"IoU {v}" for v in VIEWS], rows), "",
            "By that mean, the best system at each view count: " + ", ".join(f"{v}: {best[v]}" for v in VIEWS)
            + "." + (f" {lead[0]} leads every other system at every view count." if lead else "")]


def doc(record: dict) -> str:
    """docs/long-compare.md from the record."""
    pri, arms = record["priors"], record["arms"]
    header = (["arm", "params", "s / step", "steps", "CPU-h"] + [f"IoU {v}" for v in VIEWS]
              + ["F 24", "CPU, training precision"])
    rows = [[arm, f"{a['parameters'] / 1e6:.2f}M", f"{a['s_per_step']:.2f}", a["steps"],
             f"{a['curve'][-1]['cpu_hours']:.2f}"] + [f"{a['test'][str(v)]['iou']:.3f}" for v in VIEWS]
            + [f"{a['test']['24']['fscore']:.3f}", cpu_name(a["machine"], a.get("bf16"))]
            for arm, a in arms.items()]
    rows.append(["priors: category / global", "", "", "", ""] + [""] * (len(VIEWS) - 1)
                + [f"{pri['test']['category']:.3f} / {pri['test']['global']:.3f}", "", ""])
    real = [[arm, f"{a['real']['1']['iou']:.3f}", f"{a['real']['24']['iou']:.3f}",
             f"{a['real']['24']['fscore']:.3f}"] for arm, a in arms.items()]
    real.append(["priors: category / global", "",
                 f"{pri['real']['category']:.3f} / {pri['real']['global']:.3f}", ""])
    missing = [a for a in ARMS if a not in arms]
    best = {v: max(arms, key=lambda a: arms[a]["test"][str(v)]["iou"]) for v in VIEWS}
    new = [a for a in arms if arm_spec(a)[0] == "vtt"]  # the candidates beyond the paper's systems
    leads = {a: sum(best[v] == a for v in VIEWS) for a in new}
    verdict = " ".join([f"Test IoU, the best arm at each view count: "
                        f"{', '.join(f'{v}: {best[v]}' for v in VIEWS)}."]
                       + [f"{a} leads every finished arm at every view count." if n == len(VIEWS) else
                          f"{a} leads at {n} of {len(VIEWS)} view counts." for a, n in leads.items()]
                       + [f"{a} is VTT with " + ", ".join(f"{k}={v}" for k, v in arm_spec(a)[2].items())
                          + " (docs/view-tokens.md)." for a in new if arm_spec(a)[2]])
    return "\n".join([
        "# The long comparison at equal budget (issue 27)", "",
        "Made by `python experiments/fine_tune_v2.py data`, `python experiments/long_compare.py train`, "
        "then `... report` (`results/long-compare/long_compare.json` holds every figure, the machine and "
        "the curves). Every arm trains from scratch on the 13,000 training objects of the v2 set "
        f"(`{record['data']}`) for {record['steps']:,} steps of batch 16 under the one recipe; its "
        "checkpoint is the best of its validations on the 390 val objects, its threshold chosen on them. "
        "Test: the 1,300 "
        "test objects (F-Score@1 % on the first of them, see the record). The shape priors are the mean "
        "shapes of the same training objects, scored on the same objects. Seconds per step and CPU-hours "
        "compare only between arms trained on the same CPU (the last column: AMD's family 25 is Zen 3, 26 "
        "Zen 5). The recipe trains in bf16 autocast where the CPU has native bf16 (Zen 5) and in fp32 where "
        "it would be emulated (Zen 3): arms trained on different CPUs differ in precision too.", "",
        md_table(header, rows), "", verdict, "", *seed_means(arms), "",
        "Real objects (`../shared/data/shapenet-r2n2-real`, one per category, scored only, at the threshold "
        "chosen on v2 val):", "",
        md_table(["arm", "IoU 1 view", "IoU 24 views", "F 24"], real), "",
        "![val IoU against steps and CPU-hours](img/long-compare.png)", "",
        ("Not finished yet: " + ", ".join(missing) + " (`train` continues them)." if missing else
         "Every arm finished."), ""])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("command", choices=("train", "report"))
    p.add_argument("--data", type=Path, default=DATA)
    p.add_argument("--real", type=Path, default=REAL)
    p.add_argument("--runs", type=Path, default=RUNS)
    p.add_argument("--record", type=Path, default=RECORD)
    p.add_argument("--doc", type=Path, default=DOC)
    p.add_argument("--figure", type=Path, default=FIGURE)
    p.add_argument("--steps", type=int, default=15_000)
    p.add_argument("--val-every", type=int, default=1000)
    p.add_argument("--fscore-objects", type=int, default=390)
    p.add_argument("--arms", nargs="+", choices=list(ARMS), default=None)
    args = p.parse_args(argv)
    return cmd_train(args) if args.command == "train" else cmd_report(args)


if __name__ == "__main__":
    raise SystemExit(main())
