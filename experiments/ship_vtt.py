"""Issue 27, item 4: a VTT for the default model, started from evolt-small, trained on the best data here.

    python experiments/fine_tune_v2.py data     # the v2 set: 13,000 train / 390 val / 1,300 test objects
    python experiments/photos.py data           # photo-camera views of 2,600 of those training objects
    python experiments/ship_vtt.py data         # both under one split: runs/ship-vtt/data (links)
    python experiments/ship_vtt.py train        # resumable: rerun it
    python experiments/ship_vtt.py report       # against evolt-small on the same objects, priors beside
    python experiments/ship_vtt.py ship         # into the package as vtt-small

The model is VTT (``volt3d.models.tokens``, docs/view-tokens.md) at the small preset with the paper's linear
head (``upsample=linear``), so that ``init_partial`` copies from the shipped ``evolt-small`` its CNN trunk,
its volume queries and decoder blocks and its head (the same names and shapes); the view tokens, their
place codes and the factorised encoder start fresh. It trains under the project's one recipe (batch 16, a
view count from [2, 8] per step, BCE + Dice, AdamW 3e-4 with warm-up and cosine decay) on the v2 training
objects from R2N2 cameras and, as objects of their own (ids ``p-<id>``), the photo-camera views of the
first 200 per category of them (``runs/photos/data-photo``: elevation 0-60°, lenses 25-65°, framed as
``volt3d reconstruct`` frames a photo). Validation every 1,000 steps at 8 views on both val sets picks the
checkpoint and its threshold. The real objects of ``../shared/data`` are scored only, never chosen with.

``ship`` is for a run whose report meets issue 27's targets (≥ 0.02 IoU over evolt-small at 1 and 24 views,
F-Score not lower). The first run (2026-12-22, 11,768 steps under a 91-minute budget) did not: it trails
evolt-small by 0.025-0.047 IoU on every set and view count (docs/view-tokens.md,
``results/ship-vtt/ship_vtt.json``), and was not shipped.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import BASE, ROOT, load_avg, load_record, machine, md_table, save_record  # noqa: E402
from photos import link_roots  # noqa: E402

V2 = ROOT / "data" / "procedural-13-v2"
PHOTO = ROOT / "runs" / "photos" / "data-photo"
RUNS = ROOT / "runs" / "ship-vtt"
REAL = ROOT.parent / "shared" / "data" / "shapenet-r2n2-real"  # scored only: never trained on or chosen with
FRESH = RUNS / "fresh"  # objects of another seed: `volt3d data generate --out runs/ship-vtt/fresh ...`
FRESH_ARGS = {"per_category": 100, "seed": 20261222}
RECORD = ROOT / "results" / "ship-vtt" / "ship_vtt.json"
VIEWS = (1, 2, 3, 4, 8, 24)
NAME = "vtt-small"
MODEL = {"model": "vtt", "preset": "small", "model_overrides": {"upsample": "linear"}}


def cmd_data(args) -> int:
    for root in (V2, PHOTO):
        if not (root / "ShapeNet.json").is_file():
            raise SystemExit(f"{root}: no ShapeNet.json; see this script's docstring for the command")
    link_roots(RUNS / "data", {"": V2, "p-": PHOTO})
    print(f"linked {V2} and {PHOTO} (p-) into {RUNS / 'data'}", flush=True)
    return 0


def cmd_train(args) -> int:
    from volt3d.engine import train
    from volt3d.recipe import load_train_config

    cfg = load_train_config(None, None, {
        **BASE, **MODEL, "data_root": str(RUNS / "data"), "out_dir": str(args.run),
        "init_from": "evolt-small", "init_partial": True, "lr": args.lr, "warmup_steps": args.warmup,
        "max_steps": args.steps, "time_budget_minutes": args.minutes, "epochs": 10_000, "val_every": 10_000,
        "val_every_steps": args.val_every, "val_views": 8, "ckpt_every_steps": 500})
    print(f"training into {args.run} (load {load_avg()})", flush=True)
    train(cfg, resume=True, command="python " + " ".join(sys.argv))
    return 0


def _scores(r: dict) -> dict:
    return {str(v): {"iou": round(x["iou"], 4), "fscore": round(x["fscore"], 4), "n": x["n"]}
            for v, x in r["per_view"].items()}


def _run_summary(run: Path) -> dict:
    """The run's validations (step, best-threshold val IoU at 8 views on the 520 val objects) and its end."""
    import json

    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    end = next((r for r in reversed(rows) if "stopped" in r), {})
    val = [[r["step"], round(r["val_iou_best_threshold"], 4)] for r in rows if r.get("split") == "val"]
    return {"val": val, **{k: end.get(k) for k in ("step", "stopped", "elapsed_s")}}


def cmd_report(args) -> int:
    """The candidate and the shipped evolt-small on the same objects and views, each at its threshold chosen
    on the v2 val objects: the v2 test objects, freshly generated objects and the real objects; the priors
    of the candidate's training objects beside. Each figure is kept in the record as it is made, so an
    interrupted report resumes."""
    from volt3d.evaluation import evaluate
    from volt3d.paper.priors import prior_baselines

    if not (FRESH / "ShapeNet.json").is_file():
        raise SystemExit(f"{FRESH}: no objects; make them with `volt3d data generate --out {FRESH} "
                         f"--per-category {FRESH_ARGS['per_category']} --seed {FRESH_ARGS['seed']}`")
    record = load_record(args.record)
    record.update(machine=machine(), fresh=FRESH_ARGS, views=list(VIEWS), run=_run_summary(args.run))
    save_record(args.record, record)
    models = {NAME: args.run / "checkpoints" / "best", "evolt-small": "evolt-small"}
    for name, ckpt in models.items():
        if args.only and name != args.only:
            continue
        res = record.setdefault("models", {}).setdefault(name, {})
        out = RUNS / "eval" / name
        if "v2 test" not in res:
            print(f"{name}: v2 test (load {load_avg()})", flush=True)
            r = evaluate(ckpt, V2, views=VIEWS, out=out / "v2", progress=False,
                         fscore_max_objects=args.fscore_objects)
            res.update(threshold=r["threshold"], **{"v2 test": _scores(r)})
            save_record(args.record, record)
        for job, root in (("fresh objects", FRESH), ("real objects", REAL)):
            if job not in res:
                print(f"{name}: {job} (load {load_avg()})", flush=True)
                r = evaluate(ckpt, root, views=VIEWS, out=out / job.split()[0], thresholds=[res["threshold"]],
                             progress=False, fscore_max_objects=args.fscore_objects)
                res[job] = _scores(r)
                save_record(args.record, record)
    if args.only:
        return 0
    if "priors" not in record:
        # the means of the candidate's training objects, the threshold from its val objects, scored on the
        # test objects the models were scored on
        record["priors"] = {job: {p: round(v[p]["iou"], 4) for p in ("category", "global")} for job, v in (
            (job, prior_baselines(RUNS / "data", eval_root=root)) for job, root in
            (("v2 test", V2), ("fresh objects", FRESH), ("real objects", REAL)))}
        save_record(args.record, record)
    print("\n".join(tables(record)))
    return 0


def tables(record: dict) -> list[str]:
    """One table per set: IoU / F-Score@1 % per view count for each model, the gain, the priors."""
    lines = []
    a, b = (record["models"][n] for n in (NAME, "evolt-small"))
    for job in ("v2 test", "fresh objects", "real objects"):
        pri = record["priors"][job]
        rows = [[n, *(f"{m[job][str(v)]['iou']:.3f} / {m[job][str(v)]['fscore']:.3f}" for v in VIEWS)]
                for n, m in ((NAME, a), ("evolt-small", b))]
        gain = [{k: a[job][str(v)][k] - b[job][str(v)][k] for k in ("iou", "fscore")} for v in VIEWS]
        rows.append([f"{NAME} − evolt-small", *(f"{g['iou']:+.3f} / {g['fscore']:+.3f}" for g in gain)])
        rows.append(["priors: category / global", *([""] * (len(VIEWS) - 1)),
                     f"{pri['category']:.3f} / {pri['global']:.3f}"])
        n = a[job]["24"]["n"]
        lines += [f"{job} ({n} objects), IoU / F-Score@1 %:", "",
                  md_table(["model", *(f"{v} view{'s' * (v > 1)}" for v in VIEWS)], rows), ""]
    return lines


def cmd_ship(args) -> int:
    """Copy the run's best checkpoint into the package as ``vtt-small`` (weights as trained, fp32; the meta
    with where it came from and the report's figures)."""
    import json
    import shutil

    from volt3d.checkpoint import PRETRAINED_DIR, init_weights, load_meta
    from volt3d.models import create_model

    best = args.run / "checkpoints" / "best"
    meta = json.loads((best / "meta.json").read_text())
    record = load_record(args.record)
    v2 = load_meta("evolt-small")["pretrained"]["data"]
    split = json.loads((RUNS / "data" / "ShapeNet.json").read_text())
    meta["config"].update(data_root="DATA", out_dir=f"runs/ship-vtt/{NAME}")
    fresh_model = create_model(MODEL["model"], MODEL["preset"], **MODEL["model_overrides"])
    start = init_weights(fresh_model, "evolt-small", partial=True)  # what the run's start copied
    meta["pretrained"] = {
        "name": NAME,
        "data": {**v2, "command": "python experiments/fine_tune_v2.py data; python experiments/photos.py "
                 "data; python experiments/ship_vtt.py data", "cameras": ["r2n2", "photo"],
                 "photo_cameras": {"command": "python experiments/photos.py data", "objects": "p-<id>"},
                 "split": {k: sum(len(e[k]) for e in split) for k in ("train", "val", "test")}},
        "started_from": {"name": "evolt-small", "init_partial": True, "tensors_copied": start["init_copied"],
                         "tensors_fresh": start["init_fresh"]},
        "recipe": {"model": "vtt", "overrides": MODEL["model_overrides"], "lr": meta["config"]["lr"],
                   "warmup_steps": meta["config"]["warmup_steps"], "max_steps": meta["config"]["max_steps"]},
        "step": meta["step"],
        "evaluations": record.get("models", {}).get(NAME, {}),
        "priors": record.get("priors", {}),
        "card": "docs/pretrained-vtt.md",
    }
    shutil.copyfile(best / "model.safetensors", PRETRAINED_DIR / f"{NAME}.safetensors")
    (PRETRAINED_DIR / f"{NAME}.json").write_text(json.dumps(meta, indent=1) + "\n")
    print(f"shipped {best} as {NAME}", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("data")
    t = sub.add_parser("train")
    t.add_argument("--run", type=Path, default=RUNS / NAME)
    t.add_argument("--steps", type=int, default=12_000)
    t.add_argument("--minutes", type=float, default=None, help="stop cleanly after this many minutes")
    t.add_argument("--lr", type=float, default=3e-4)
    t.add_argument("--warmup", type=int, default=300)
    t.add_argument("--val-every", type=int, default=1000)
    r = sub.add_parser("report")
    r.add_argument("--run", type=Path, default=RUNS / NAME)
    r.add_argument("--record", type=Path, default=RECORD)
    r.add_argument("--fscore-objects", type=int, default=390, help="F-Score on the first N test objects")
    r.add_argument("--only", choices=(NAME, "evolt-small"), help="score this model only; no tables")
    sh = sub.add_parser("ship")
    sh.add_argument("--run", type=Path, default=RUNS / NAME)
    sh.add_argument("--record", type=Path, default=RECORD)
    args = p.parse_args(argv)
    return {"data": cmd_data, "train": cmd_train, "report": cmd_report, "ship": cmd_ship}[args.cmd](args)


if __name__ == "__main__":
    raise SystemExit(main())
