"""Rebuild the run records (``volt3d.paper.records``) of the paper runs finished before records existed,
from the summary that committed them.

The ten runs finished on 2026-12-16 lived only in ``runs/paper/`` on that machine, which is gone; their
numbers are in ``results/paper/paper.json`` as committed at 56d25a5. This writes, per finished run, the
files a record holds, reduced to what that summary kept:

- ``paper-train.json``: the training marker, as it was (the summary copied it whole);
- ``eval/results.json``: ``per_view`` IoU and F-Score (main runs and the seed repeat: every view count;
  depth runs: 24 views), the per-category scores at 24 views and the threshold (chosen on val);
- ``real/results.json`` (main runs): the real-object IoU and F-Score at 1, 8 and 24 views, per category;
- ``metrics.jsonl``: the validations (step, val IoU at the best threshold) the summary's curves held;
- ``paper-state.json``: the minutes and load per stage.

Every file says ``restored_from``. What the summary did not keep (per-object scores, class means, the
max over thresholds) is absent, so those table cells read "–". Run it once, from the repository root,
before the report rewrites ``paper.json``::

    python experiments/restore_paper_records.py results/paper/paper.json --commit 56d25a5
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from volt3d.fileio import atomic_write_json
from volt3d.paper.plan import PaperPlan, plan_runs
from volt3d.paper.records import ORIGIN, STATE, record_dir


def per_view(values: dict[str, dict]) -> dict[str, dict]:
    return {v: dict(x) for v, x in sorted(values.items(), key=lambda kv: int(kv[0]))}


def build(summary: dict, source: str) -> dict[str, dict[str, object]]:
    """``{run name: {relative path: JSON object or list of lines}}`` for every run the summary finished."""
    plan = PaperPlan()
    v_max = str(max(summary["views"]))
    out: dict[str, dict[str, object]] = {}
    for run in plan_runs(plan):
        marker = summary["training"].get(run.name)
        if not marker:
            continue
        files: dict[str, object] = {"paper-train.json": marker}
        if run.role == "main":
            m = run.model
            pv = {v: {"iou": summary["iou"][m][v], "fscore": summary["fscore"][m][v]}
                  for v in summary["iou"][m]}
            pv[v_max]["per_category"] = summary["per_category"][m]
            files["eval/results.json"] = {"per_view": per_view(pv), "threshold": summary["thresholds"][m],
                                          "threshold_source": "val", "restored_from": source}
            if m in summary.get("real", {}):
                files["real/results.json"] = {"per_view": per_view(summary["real"][m]),
                                              "threshold": summary["thresholds"][m],
                                              "threshold_source": "val", "restored_from": source}
        elif run.role == "depth":
            depth = str(run.overrides["enc_layers"])
            files["eval/results.json"] = {"per_view": {v_max: dict(summary["depth"][run.model][depth])},
                                          "restored_from": source}
        else:  # the seed repeat: the second of each pair
            n = summary["noise"]
            pv = {v: {"iou": n["iou"][v][1], "fscore": n["fscore"][v][1]} for v in n["iou"]}
            files["eval/results.json"] = {"per_view": per_view(pv), "restored_from": source}
        curve = summary.get("val_curves", {}).get(run.name) or {}
        files["metrics.jsonl"] = [{"split": "val", "step": int(k), "val_iou_best_threshold": x,
                                   "restored_from": source} for k, x in sorted(curve.items(), key=lambda kv:
                                                                               int(kv[0]))]
        out[run.name] = files
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("summary", type=Path, help="the committed paper.json")
    ap.add_argument("--commit", required=True, help="the commit that holds it")
    ap.add_argument("--results", default="results/paper")
    args = ap.parse_args()
    summary = json.loads(args.summary.read_text())
    source = f"{args.summary.as_posix()} at {args.commit}"
    plan = PaperPlan(results=args.results)
    for name, files in build(summary, source).items():
        r = record_dir(plan, name)
        if r.exists():
            raise SystemExit(f"{r} exists: refusing to overwrite a record")
        for rel, obj in files.items():
            p = r / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            if rel.endswith(".jsonl"):
                p.write_text("".join(json.dumps(x) + "\n" for x in obj))
            else:
                atomic_write_json(p, obj)
        atomic_write_json(r / ORIGIN, {"restored_from": source, "data_sha256": summary["dataset"]["sha256"],
                                       "files": sorted(files)})
        print(f"{r}: {', '.join(sorted(files))}")
    timing = summary["timing"]
    state = {"stages": {k: v for k, v in timing["stages_s"].items()}, "load": timing.get("load", {}),
             "restored_from": source}
    atomic_write_json(Path(args.results) / "runs" / STATE, state)


if __name__ == "__main__":
    main()
