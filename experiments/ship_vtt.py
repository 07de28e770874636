"""Issue 27, item 4: a VTT for the default model, trained on the best data here. Three candidates
(``--name``, ``CANDIDATES``): ``vtt-small``, below, ``vtt-r2n2-small`` (the default since 2026-12-25) and
``vtt-r2n2-conv-small``, at the end of this text.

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

``vtt-r2n2-small`` is the long comparison's ``vtt-r2n2`` arm (VTT on AttSets' 64² input and 3D-R2N2's
residual 2-D encoder, four tokens per view, pooled mixing and readout, AttSets' residual 3-D decoder;
docs/long-compare.md), whose 15,000 steps from scratch on the v2 training objects gave it the lead at 1-4
views there. Started from that run's checkpoint (every tensor), it trains on under the same recipe with a new
warm-up and cosine decay on both cameras of all 13,000 training objects (``runs/photos/data-all``, made by
``python experiments/photo_all.py data``: the v2 views and, as ``p-<id>``, their photo-camera views),
validated on both cameras' val objects:

    python experiments/long_compare.py train --arms vtt-r2n2
    python experiments/photo_all.py data
    python experiments/ship_vtt.py train --name vtt-r2n2-small
    python experiments/ship_vtt.py report --name vtt-r2n2-small

``vtt-r2n2-conv-small`` is the same recipe from the long comparison's ``vtt-r2n2-conv`` arm (VTT's
transposed-convolution head in place of the residual 3-D decoder):

    python experiments/long_compare.py train --arms vtt-r2n2-conv
    python experiments/ship_vtt.py train --name vtt-r2n2-conv-small

``vtt-r2n2-conv-1v-small`` starts from the shipped ``vtt-r2n2-conv-small`` and trains on the same data at LR
1e-4 for 8,000 steps with a view count drawn from [1, 8] rather than [2, 8]: one departure, one-view steps,
where every VTT had tied evolt-small (fresh objects, 1 view):

    python experiments/ship_vtt.py train --name vtt-r2n2-conv-1v-small
    python experiments/ship_vtt.py train --name vtt-r2n2-conv-2v-small    # its control: [2, 8] views
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import BASE, ROOT, load_avg, load_record, machine, md_table, save_record  # noqa: E402
from long_compare import RUNS as LONG_RUNS  # noqa: E402
from long_compare import arm_spec  # noqa: E402
from photos import link_roots  # noqa: E402

V2 = ROOT / "data" / "procedural-13-v2"
PHOTO = ROOT / "runs" / "photos" / "data-photo"
RUNS = ROOT / "runs" / "ship-vtt"
REAL = ROOT.parent / "shared" / "data" / "shapenet-r2n2-real"  # scored only: never trained on or chosen with
FRESH = RUNS / "fresh"  # objects of another seed: `volt3d data generate --out runs/ship-vtt/fresh ...`
FRESH_ARGS = {"per_category": 100, "seed": 20261222}
RESULTS = ROOT / "results" / "ship-vtt"
VIEWS = (1, 2, 3, 4, 8, 24)
REPLACES = "evolt-small-wise"  # the default before a VTT: scored beside, where a record has it
# (a candidate's "replaces" names another: the default it would replace)


def from_arm(arm: str) -> dict:
    """A candidate that starts from every tensor of a long-comparison arm's best checkpoint and trains on
    both cameras of the 13,000 v2 training objects for 24,000 steps."""
    return {"model": {"model": "vtt", "preset": "small", "model_overrides": arm_spec(arm)[2]},
            "init_from": LONG_RUNS / arm / "checkpoints" / "best", "init_partial": False,
            "data": ROOT / "runs" / "photos" / "data-all", "steps": 24_000,
            "record": RESULTS / f"{arm}-small.json",
            "data_command": "python experiments/fine_tune_v2.py data; python experiments/photo_all.py data",
            "photo_cameras": {"command": "python experiments/photo_all.py data", "objects": "p-<id>"}}


def trained_on(name: str, **train) -> dict:
    """A candidate that starts from every tensor of the shipped vtt-r2n2-conv-small and trains 8,000 steps
    more on its data at LR 1e-4, with ``train`` overriding the recipe; scored beside that model."""
    return {**from_arm("vtt-r2n2-conv"), "init_from": "vtt-r2n2-conv-small", "steps": 8_000, "lr": 1e-4,
            "train": train, "record": RESULTS / f"{name}.json", "replaces": "vtt-r2n2-conv-small"}


# name -> the model, where it starts, the data it trains on, its steps and record
CANDIDATES = {
    "vtt-small": {
        "model": {"model": "vtt", "preset": "small", "model_overrides": {"upsample": "linear"}},
        "init_from": "evolt-small", "init_partial": True, "data": RUNS / "data", "steps": 12_000,
        "record": RESULTS / "ship_vtt.json",
        "data_command": "python experiments/fine_tune_v2.py data; python experiments/photos.py data; "
                        "python experiments/ship_vtt.py data",
        "photo_cameras": {"command": "python experiments/photos.py data", "objects": "p-<id>"}},
    "vtt-r2n2-small": from_arm("vtt-r2n2"),
    # the same from the long comparison's vtt-r2n2-conv arm (the transposed-convolution head)
    "vtt-r2n2-conv-small": from_arm("vtt-r2n2-conv"),
    # the shipped vtt-r2n2-conv-small trained on with one-view steps: the recipe draws 2-8 views a step, so
    # the one-view case (half of issue 27's targets, and where it ties evolt-small) was never trained
    "vtt-r2n2-conv-1v-small": trained_on("vtt-r2n2-conv-1v-small", n_views_range=(1, 8)),
    # its control: the same steps and LR with the recipe's [2, 8] views
    "vtt-r2n2-conv-2v-small": trained_on("vtt-r2n2-conv-2v-small"),
}


def cmd_data(args) -> int:
    for root in (V2, PHOTO):
        if not (root / "ShapeNet.json").is_file():
            raise SystemExit(f"{root}: no ShapeNet.json; see this script's docstring for the command")
    link_roots(RUNS / "data", {"": V2, "p-": PHOTO})
    print(f"linked {V2} and {PHOTO} (p-) into {RUNS / 'data'}", flush=True)
    return 0


def cmd_train(args) -> int:
    from volt3d.checkpoint import PRETRAINED
    from volt3d.engine import train
    from volt3d.recipe import load_train_config

    c = CANDIDATES[args.name]
    if not (c["data"] / "ShapeNet.json").is_file():
        raise SystemExit(f"{c['data']}: no ShapeNet.json; make it: {c['data_command']}")
    if not Path(c["init_from"]).exists() and c["init_from"] not in PRETRAINED:
        raise SystemExit(f"{c['init_from']}: no checkpoint to start from; see this script's docstring")
    cfg = load_train_config(None, None, {
        **BASE, **c["model"], "data_root": str(c["data"]), "out_dir": str(args.run),
        "init_from": str(c["init_from"]), "init_partial": c["init_partial"],
        "lr": args.lr or c.get("lr", 3e-4), "warmup_steps": args.warmup,
        "max_steps": args.steps or c["steps"], "time_budget_minutes": args.minutes,
        "epochs": 10_000, "val_every": 10_000, "val_every_steps": args.val_every, "val_views": 8,
        "ckpt_every_steps": 500, **c.get("train", {})})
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
    c, name = CANDIDATES[args.name], args.name
    # evolt-small: what issue 27's targets are against; evolt-small-wise: the default it would replace
    replaces = c.get("replaces", REPLACES)
    models = {name: args.run / "checkpoints" / "best", "evolt-small": "evolt-small", replaces: replaces}
    if args.only and args.only not in models:
        raise SystemExit(f"--only {args.only}: not a model of this report; give one of {', '.join(models)}")
    record = load_record(c["record"])
    record.update(machine=machine(), fresh=FRESH_ARGS, views=list(VIEWS), run=_run_summary(args.run))
    save_record(c["record"], record)
    for model, ckpt in models.items():
        if args.only and model != args.only:
            continue
        res = record.setdefault("models", {}).setdefault(model, {})
        out = RUNS / "eval" / model
        if "v2 test" not in res:
            print(f"{model}: v2 test (load {load_avg()})", flush=True)
            r = evaluate(ckpt, V2, views=VIEWS, out=out / "v2", progress=False,
                         fscore_max_objects=args.fscore_objects)
            res.update(threshold=r["threshold"], **{"v2 test": _scores(r)})
            save_record(c["record"], record)
        for job, root in (("fresh objects", FRESH), ("real objects", REAL)):
            if job not in res:
                print(f"{model}: {job} (load {load_avg()})", flush=True)
                r = evaluate(ckpt, root, views=VIEWS, out=out / job.split()[0], thresholds=[res["threshold"]],
                             progress=False, fscore_max_objects=args.fscore_objects)
                res[job] = _scores(r)
                save_record(c["record"], record)
    if args.only:
        return 0
    if "priors" not in record:
        # the means of the candidate's training objects, the threshold from its val objects, scored on the
        # test objects the models were scored on
        record["priors"] = {job: {p: round(v[p]["iou"], 4) for p in ("category", "global")} for job, v in (
            (job, prior_baselines(c["data"], eval_root=root)) for job, root in
            (("v2 test", V2), ("fresh objects", FRESH), ("real objects", REAL)))}
        save_record(c["record"], record)
    print("\n".join(tables(record, name, replaces)))
    return 0


def tables(record: dict, name: str, replaces: str = REPLACES) -> list[str]:
    """One table per set: IoU / F-Score@1 % per view count for each model, the gain, the priors."""
    lines = []
    a, b = (record["models"][n] for n in (name, "evolt-small"))
    for job in ("v2 test", "fresh objects", "real objects"):
        pri = record["priors"][job]
        others = [("evolt-small", b)]
        if job in record["models"].get(replaces, {}):  # records before it was scored beside lack it
            others.append((replaces, record["models"][replaces]))
        rows = [[n, *(f"{m[job][str(v)]['iou']:.3f} / {m[job][str(v)]['fscore']:.3f}" for v in VIEWS)]
                for n, m in ((name, a), *others)]
        for other, m in others:
            gain = [{k: a[job][str(v)][k] - m[job][str(v)][k] for k in ("iou", "fscore")} for v in VIEWS]
            rows.append([f"{name} − {other}", *(f"{g['iou']:+.3f} / {g['fscore']:+.3f}" for g in gain)])
        rows.append(["priors: category / global", *([""] * (len(VIEWS) - 1)),
                     f"{pri['category']:.3f} / {pri['global']:.3f}"])
        n = a[job]["24"]["n"]
        lines += [f"{job} ({n} objects), IoU / F-Score@1 %:", "",
                  md_table(["model", *(f"{v} view{'s' * (v > 1)}" for v in VIEWS)], rows), ""]
    return lines


def cmd_ship(args) -> int:
    """Copy the run's best checkpoint into the package under the candidate's name (weights as trained,
    fp32; the meta with where it came from and the report's figures)."""
    import json
    import shutil

    from volt3d.checkpoint import PRETRAINED_DIR, init_weights, load_meta
    from volt3d.models import create_model

    c, name = CANDIDATES[args.name], args.name
    model = c["model"]
    best = args.run / "checkpoints" / "best"
    meta = json.loads((best / "meta.json").read_text())
    record = load_record(c["record"])
    v2 = load_meta("evolt-small")["pretrained"]["data"]
    split = json.loads((c["data"] / "ShapeNet.json").read_text())
    origin = Path(c["init_from"])
    start_name = origin.relative_to(ROOT).as_posix() if origin.is_absolute() else str(origin)
    meta["config"].update(data_root="DATA", out_dir=f"runs/ship-vtt/{name}", init_from=start_name)
    fresh_model = create_model(model["model"], model["preset"], **model["model_overrides"])
    start = init_weights(fresh_model, str(c["init_from"]), partial=c["init_partial"])  # what the start copied
    meta["pretrained"] = {
        "name": name,
        "data": {**v2, "command": c["data_command"], "cameras": ["r2n2", "photo"],
                 "photo_cameras": c["photo_cameras"],
                 "split": {k: sum(len(e[k]) for e in split) for k in ("train", "val", "test")}},
        "started_from": {"name": start_name,
                         "init_partial": c["init_partial"], "tensors_copied": start["init_copied"],
                         "tensors_fresh": start["init_fresh"]},
        "recipe": {"model": model["model"], "overrides": model["model_overrides"], "lr": meta["config"]["lr"],
                   "warmup_steps": meta["config"]["warmup_steps"], "max_steps": meta["config"]["max_steps"]},
        "step": meta["step"],
        "evaluations": record.get("models", {}).get(name, {}),
        "priors": record.get("priors", {}),
        "card": f"docs/pretrained-{name.removesuffix('-small')}.md",
    }
    shutil.copyfile(best / "model.safetensors", PRETRAINED_DIR / f"{name}.safetensors")
    (PRETRAINED_DIR / f"{name}.json").write_text(json.dumps(meta, indent=1) + "\n")
    print(f"shipped {best} as {name}", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("data")
    t = sub.add_parser("train")
    t.add_argument("--steps", type=int, default=None, help="default: the candidate's (CANDIDATES)")
    t.add_argument("--minutes", type=float, default=None, help="stop cleanly after this many minutes")
    t.add_argument("--lr", type=float, default=None, help="default: the candidate's, else 3e-4")
    t.add_argument("--warmup", type=int, default=300)
    t.add_argument("--val-every", type=int, default=1000)
    r = sub.add_parser("report")
    r.add_argument("--fscore-objects", type=int, default=390, help="F-Score on the first N test objects")
    r.add_argument("--only", help=f"score this model only (the candidate, evolt-small or {REPLACES}, or the"
                   " candidate's replaces);"
                   " no tables")
    sh = sub.add_parser("ship")
    for q in (t, r, sh):
        q.add_argument("--name", choices=list(CANDIDATES), default="vtt-small")
        q.add_argument("--run", type=Path, default=None, help="default: runs/ship-vtt/NAME")
    args = p.parse_args(argv)
    if args.cmd != "data" and args.run is None:
        args.run = RUNS / args.name
    return {"data": cmd_data, "train": cmd_train, "report": cmd_report, "ship": cmd_ship}[args.cmd](args)


if __name__ == "__main__":
    raise SystemExit(main())
