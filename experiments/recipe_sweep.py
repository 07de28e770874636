"""Issue 11, item 2: the training recipe of VolT and EVolT (small preset) chosen on val.

Every run sees the same number of training objects (``--objects``, default 16,000: 1,000 steps at batch 16)
of the large procedural set, under the recipe with ``common.BASE``, and is scored by its val IoU at 8
views (best of the thresholds 0.2-0.5) on a balanced val subset (``--val-per-category`` objects of each
category). Stage 1 sweeps the learning rate; stages 2-4 vary warm-up, batch size (at equal objects, so at
equal compute) and loss around each model's best stage-1 learning rate. Each run also records diagnostics
at its end on 64 val objects: the gradient norm of each block and the normalised entropy of the
attention rows per layer (1 = uniform over the views).

    python experiments/recipe_sweep.py --data DATA --out runs/sweep     # resumable: finished runs are kept

writes ``runs/sweep/sweep.json`` and ``docs/recipe.md`` (only val figures: the test split is not read).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import (  # noqa: E402
    BASE,
    DEFAULT_DATA,
    RECIPE,
    ROOT,
    load_avg,
    load_record,
    machine,
    md_table,
    save_record,
    split_sizes,
    subset_split,
    train_speed,
    val_curve,
)

LRS = (1e-4, 3e-4, 1e-3, 2e-3)
MODELS = ("evolt", "volt")


def run_name(model: str, lr: float, warmup: int, batch: int, loss: str, extra: str = "") -> str:
    return f"{model}-lr{lr:g}-w{warmup}-b{batch}-{loss}{extra}"


def diagnose(checkpoint: Path, data: Path, split_file: Path, n_objects: int = 64) -> dict:
    """Gradient norm per block and attention entropy per layer of a checkpoint on val objects (8 views)."""
    import torch

    from volt3d.checkpoint import load_model
    from volt3d.config import apply_overrides
    from volt3d.data.r2n2 import ShapeNetR2N2
    from volt3d.data.transforms import Preprocess, PreprocessConfig
    from volt3d.losses import get_loss

    model, meta = load_model(checkpoint)
    saved = {k: v for k, v in (meta.get("preprocess") or {}).items() if k != "input_size"}
    pre = apply_overrides(PreprocessConfig(input_size=model.input_size), saved)
    ds = ShapeNetR2N2(
        data,
        split_file=split_file,
        split="val",
        n_views=8,
        view_selection="first",
        preprocess=Preprocess(pre, train=False),
    )
    idx = torch.linspace(0, len(ds) - 1, n_objects).long().tolist()
    items = [ds[i] for i in idx]
    images = torch.stack([it["images"] for it in items])
    voxels = torch.stack([it["voxels"] for it in items])
    model.train()
    logits, attn = model(images, return_attention=True)
    get_loss(meta["config"]["loss"])(logits.float(), voxels).backward()

    def norm(module) -> float:
        gs = [p.grad.norm() ** 2 for p in module.parameters() if p.grad is not None]
        return float(torch.stack(gs).sum().sqrt()) if gs else 0.0

    grads = {"embedding": norm(model.embedding)}
    for i, b in enumerate(model.encoder.blocks):
        grads[f"encoder.{i}"] = norm(b)
    grads["decoder.queries"] = float(model.decoder.queries.grad.norm())
    for i, b in enumerate(model.decoder.blocks):
        grads[f"decoder.{i}"] = norm(b)
    grads["head"] = norm(model.head)

    def entropy(scores: torch.Tensor) -> float:  # (B, H, rows, M): mean row entropy / log M
        p = scores.detach().float().clamp_min(1e-12)
        return float((-(p * p.log()).sum(-1)).mean() / math.log(p.shape[-1]))

    return {
        "grad_norm": grads,
        "encoder_entropy": [entropy(a) for a in attn["encoder"]],
        "decoder_entropy": [entropy(a) for a in attn["decoder"]],
        "embedding_std_over_views": float(model.embedding(images).detach().std(1).mean()),
    }


def train_run(name: str, overrides: dict, args, split: Path, record: dict, out_json: Path) -> dict:
    from volt3d.engine import train
    from volt3d.recipe import load_train_config

    if name in record["runs"]:
        return record["runs"][name]
    run = args.out / name
    steps = args.objects // overrides.get("batch_size", RECIPE.batch_size)
    cfg = load_train_config(
        None,
        None,
        {
            **BASE,
            **overrides,
            "data_root": str(args.data),
            "split_file": str(split),
            "out_dir": str(run),
            "max_steps": steps,
            "epochs": 10_000,
            "val_every": 10_000,
            "seed": args.seed,
            "compile": False,
        },
    )
    print(f"[{time.strftime('%H:%M:%S')}] {name}: {steps} steps (load {load_avg()})", flush=True)
    t0, load0 = time.perf_counter(), load_avg()
    train(cfg, resume=True, command=f"experiments/recipe_sweep.py ({name})")
    minutes = (time.perf_counter() - t0) / 60
    curve = val_curve(run)
    result = {
        "overrides": overrides,
        "steps": steps,
        "objects": args.objects,
        "val_iou": curve[-1][1],
        "minutes": round(minutes, 2),
        "objects_per_s": train_speed(run),
        "load_start": load0,
        "load_end": load_avg(),
        "diagnostics": diagnose(run / "checkpoints" / "last", args.data, split),
    }
    print(f"    val IoU {result['val_iou']:.4f} in {minutes:.1f} min", flush=True)
    record["runs"][name] = result
    save_record(out_json, record)
    return result


def best_lr(record: dict, model: str) -> float:
    runs = [r for r in record["runs"].values() if r["overrides"]["model"] == model and r.get("stage") == 1]
    return max(runs, key=lambda r: r["val_iou"])["overrides"]["lr"]


def plan(record: dict, stage: int, ablations: tuple[str, ...] | None = None) -> list[tuple[str, dict]]:
    """The runs of ``stage``; for stage 5, only the departures named in ``ablations`` (default: all)."""
    ablations = tuple(ABLATIONS) if ablations is None else ablations
    out = []
    for model in MODELS:
        if stage == 1:
            for lr in LRS:
                out.append((model, dict(model=model, lr=lr, warmup_steps=50)))
            continue
        lr = best_lr(record, model)
        if stage == 2:
            out.append((model, dict(model=model, lr=lr, warmup_steps=250)))
        elif stage == 3:
            out.append((model, dict(model=model, lr=lr, warmup_steps=50, batch_size=32)))
        elif stage == 4:
            out.append((model, dict(model=model, lr=lr, warmup_steps=50, loss="bce")))
        elif stage == 5 and model == "volt":  # ablations of VolT at its best recipe of stages 1-4
            base = best_recipe(record, model)
            if "pre-norm" in ablations:
                out.append((model, {**base, **ABLATIONS["pre-norm"]}))
                # pre-norm again at the LR where the paper's post-norm VolT stayed at the mean shape
                out.append((model, {**base, "lr": max(LRS), **ABLATIONS["pre-norm"]}))
            for key, extra in ABLATIONS.items():
                if key != "pre-norm" and key in ablations:
                    out.append((model, {**base, **extra}))
    return out


# Departures from the paper's VolT, each a named option (docs/recipe.md says what each buys).
# The small preset pools each view's trunk map to 2×2 cells (embed_pool=2) before the projection to d.
ABLATIONS = {
    "pre-norm": {"model_overrides": {"norm_first": True}},
    "1 pooled cell per view": {"model_overrides": {"embed_pool": 1}},
    "16 pooled cells per view": {"model_overrides": {"embed_pool": 4}},
    "decoder and head LR x3": {"lr_scale": {"decoder": 3.0, "head": 3.0}},
    "MLP head (hidden 512)": {"model_overrides": {"head_hidden": 512}},
    "no E^pos on the queries": {"model_overrides": {"query_pos": False}},
    "512 queries of 4³": {"model_overrides": {"num_queries": 512}},
}


def best_recipe(record: dict, model: str) -> dict:
    runs = [r for r in record["runs"].values() if r["overrides"]["model"] == model and r.get("stage", 0) <= 4]
    return dict(max(runs, key=lambda r: r["val_iou"])["overrides"])


def name_of(o: dict) -> str:
    extra = ""
    for key, val in ABLATIONS.items():
        if all(o.get(k) == v for k, v in val.items()):
            extra = "-" + re.sub(r"[^A-Za-z0-9.-]+", "_", key)
    return run_name(
        o["model"],
        o["lr"],
        o["warmup_steps"],
        o.get("batch_size", RECIPE.batch_size),
        o.get("loss", RECIPE.loss),
        extra,
    )


def write_doc(record: dict, path: Path) -> None:
    runs = record["runs"]
    rows = []
    for _, r in sorted(runs.items(), key=lambda kv: (kv[1]["overrides"]["model"], kv[1]["stage"], kv[0])):
        o = r["overrides"]
        d = r["diagnostics"]
        rows.append(
            [
                o["model"],
                r["stage"],
                f"{o['lr']:g}",
                o["warmup_steps"],
                o.get("batch_size", 16),
                r["steps"],
                o.get("loss", RECIPE.loss),
                next((k for k, v in ABLATIONS.items() if all(o.get(a) == b for a, b in v.items())), "paper"),
                r["val_iou"],
                f"{r['objects_per_s']:.0f}" if r["objects_per_s"] else "-",
                r["load_start"].split()[0],
                f"{d['embedding_std_over_views']:.3f}",
                " ".join(f"{x:.2f}" for x in d["encoder_entropy"]),
                " ".join(f"{x:.2f}" for x in d["decoder_entropy"]),
            ]
        )
    best = {
        m: max((r for r in runs.values() if r["overrides"]["model"] == m), key=lambda r: r["val_iou"])
        for m in MODELS
        if any(r["overrides"]["model"] == m for r in runs.values())
    }
    grads = []
    for _, r in sorted(runs.items(), key=lambda kv: (kv[1]["overrides"]["model"], kv[1]["stage"], kv[0])):
        o, g = r["overrides"], r["diagnostics"]["grad_norm"]
        arch = next((k for k, v in ABLATIONS.items() if all(o.get(a) == b for a, b in v.items())), "paper")
        loss = o.get("loss", RECIPE.loss)
        label = f"{o['model']} lr {o['lr']:g} w{o['warmup_steps']} b{o.get('batch_size', 16)} {loss}"
        grads.append([f"{label} ({arch})", r["val_iou"], *[f"{v:.3g}" for v in g.values()]])
    sizes = record["split"]
    text = [
        "# Training recipe of VolT and EVolT (small preset), chosen on val",
        "",
        "Made by `python experiments/recipe_sweep.py` (every figure, the command and the machine:",
        "`runs/sweep/sweep.json`, copied to `results/recipe-sweep/`).",
        f"Data: the large procedural set ({sizes['train']:,} training objects; val subset of {sizes['val']}",
        f"objects, {record['val_per_category']} per category). Every run sees {record['objects']:,} training",
        "objects (steps × batch), with n_views in [2, 8], BCE + Dice, bf16, AdamW (wd 0.05), cosine decay",
        "to 1 % after a linear warm-up, no mirror flip. Score: val IoU at 8 views, best of the thresholds",
        "0.2-0.5. Stage 1",
        "is the LR grid; stages 2-4 vary warm-up, batch (at equal objects seen) and loss around each model's",
        "best LR; stage 5 is VolT's ablations (named options, the `architecture` column) at its best recipe,",
        "and pre-norm once more at LR 2e-3. `load` is the 1-minute load average when the run started;",
        "`view std` the std of the",
        "embeddings x^m over the 8 views of an object (0: every view embeds alike); entropy: mean normalised",
        "entropy of the attention rows per layer (1.0 = uniform over the views).",
        "",
        md_table(
            [
                "model",
                "stage",
                "lr",
                "warm-up",
                "batch",
                "steps",
                "loss",
                "architecture",
                "val IoU",
                "obj/s",
                "load",
                "view std",
                "encoder entropy",
                "decoder entropy",
            ],
            rows,
        ),
        "",
        "Gradient norm per block of every run after its last step (one batch of 64 val objects, train mode):",
        "",
        md_table(
            ["run", "val IoU", *next(iter(best.values()))["diagnostics"]["grad_norm"]] if best else ["run"],
            grads,
        ),
        "",
    ]
    path.write_text("\n".join(text) + record.get("notes", "") + "\n")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "sweep")
    p.add_argument("--objects", type=int, default=16_000)
    p.add_argument("--val-per-category", type=int, default=30)
    p.add_argument("--stages", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    p.add_argument("--models", nargs="+", default=list(MODELS), choices=MODELS)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--ablations", nargs="+", default=list(ABLATIONS), choices=list(ABLATIONS), help="stage 5: which"
    )
    p.add_argument("--doc", type=Path, default=ROOT / "docs" / "recipe.md")
    args = p.parse_args()
    split = subset_split(args.data, args.out / "split.json", train=None, val=args.val_per_category, test=0)
    out_json = args.out / "sweep.json"
    record = load_record(out_json) or {"runs": {}}
    record.update(
        machine=machine(),
        objects=args.objects,
        val_per_category=args.val_per_category,
        split=split_sizes(split),
        command=" ".join(sys.argv),
    )
    for stage in args.stages:
        for model, o in plan(record, stage, tuple(args.ablations)):
            name = name_of(o)
            if name in record["runs"] or model not in args.models:
                continue
            r = train_run(name, o, args, split, record, out_json)
            r["stage"] = stage
            r["ablation"] = stage == 5
            save_record(out_json, record)
            write_doc(record, args.doc)
    write_doc(record, args.doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
