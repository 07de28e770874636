"""What a plan writes: Tables 1-3 beside the paper's, the figures, the environment, the notes against
previous results and ``docs/paper-results.md``."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from volt3d.paper.plan import (
    FSCORE_CPU_S,
    INFER_CPU_S,
    LOAD_CPU_S,
    PAPER_PARAMS_M,
    PAPER_T3_VIEWS,
    TRAIN_CPU_S,
    WALL_PER_CPU_S,
    PaperPlan,
    label,
    paper_table2,
    paper_table3,
    plan_runs,
    plan_sizes,
)
from volt3d.paper.priors import PRIOR_NAMES
from volt3d.paper.records import has_checkpoint


def _md(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    def cell(x):
        return "–" if x is None else f"{x:.3f}" if isinstance(x, float) else str(x)

    return "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
                      *("| " + " | ".join(cell(x) for x in row) + " |" for row in rows)])


def _pair(ours: float | None, paper: float | None) -> str:
    return f"{'–' if ours is None else f'{ours:.3f}'} / {'–' if paper is None else f'{paper:.3f}'}"


def tables(plan: PaperPlan, s: dict, evals: dict[str, dict]) -> dict[str, str]:
    """Markdown tables: ``table1``, ``ours`` (Tables 2 and 3 in the paper's layout), ``table2_vs_paper``,
    ``table3_vs_paper``, ``depth``, ``real``, ``noise``, ``training``."""
    from volt3d.report import results_tables

    t: dict[str, str] = {}
    p = s["params"]
    t["table1"] = _md(["System", "paper (M)", "paper preset here (M)", "Δ", "small preset used (M)"], [
        [label(m), f"{PAPER_PARAMS_M[m]:.2f}" if m in PAPER_PARAMS_M else "–", f"{p[m]['paper'] / 1e6:.2f}",
         f"{100 * (p[m]['paper'] / 1e6 / PAPER_PARAMS_M[m] - 1):+.1f} %" if m in PAPER_PARAMS_M else "–",
         f"{p[m]['small'] / 1e6:.2f}"] for m in p])
    t["ours"] = results_tables({label(m): ev for m, ev in evals.items()}) if evals else "(no evaluation yet)"
    ref2, v_max = paper_table2(), max(plan.views)
    models = list(s["per_category"])
    cats = sorted({c for m in models for c in s["per_category"][m]})
    for key, i in (("iou", 0), ("fscore", 1)):
        rows = [[s["per_category"][models[0]].get(c, {}).get("name", c),
                 *[_pair(s["per_category"][m].get(c, {}).get(key), ref2.get(c, {}).get(m, (None, None))[i])
                   for m in models]] for c in cats]
        rows.append(["**Overall**", *[_pair(s[key][m].get(v_max), ref2["overall"].get(m, (None, None))[i])
                                      for m in models]])
        t[f"table2_{key}_vs_paper"] = _md(["Category", *[label(m) for m in models]], rows)
    ref3 = paper_table3()
    common = [v for v in sorted(plan.views, reverse=True) if v in PAPER_T3_VIEWS]
    rows = [[f"{label(m)} {name}", *[_pair(s[key][m].get(v), ref3[key].get(m, {}).get(v)) for v in common]]
            for key, name in (("iou", "IoU"), ("fscore", "F-Score")) for m in models]
    t["table3_vs_paper"] = _md(["System", *map(str, common)], rows)
    if s.get("priors"):
        t["priors"] = _md(["Prior (no images)", "threshold (val)", "test IoU", "class-mean IoU"], [
            [PRIOR_NAMES[k], p_["threshold"], p_["iou"], p_["iou_class_mean"]]
            for k, p_ in s["priors"].items()])
        below = [label(m) for m in models if s["iou"][m].get(v_max, 1.0) <= s["priors"]["category"]["iou"]]
        t["priors"] += (f"\n\nSystems at or below the category mean shape at {v_max} views: "
                        + (", ".join(below) if below else "none") + ".")
    if s.get("priors") and models:
        t["against_priors"] = _against_priors(s, models, v_max)
    if s.get("ranking"):
        t["ranking"] = _md(["paper's pair", "paper ΔIoU (24 views)", "ours ΔIoU", "noise ±ε", "verdict"], [
            [f"{label(r['a'])} {r['relation']} {label(r['b'])}", f"{r['paper_d']:+.3f}",
             "–" if r["d"] is None else f"{r['d']:+.3f}", f"{r['noise']:.3f}", f"**{r['verdict']}**"]
            for r in s["ranking"]])
    if s.get("changes"):
        t["changes"] = _md(["claim", "first run", "this run", "what changed"], [
            [c["claim"], c["before"], f"**{c['now']}**", c["text"]] for c in s["changes"]])
    dep = s["depth"]
    depths = sorted({int(k) for d in dep.values() for k in d})
    t["depth"] = _md(["L", *[f"{label(m)} {k}" for m in dep for k in ("IoU", "F")]],
                     [[d, *[dep[m].get(d, {}).get(k) for m in dep for k in ("iou", "fscore")]]
                      for d in depths])
    if s["real"]:
        v = max(next(iter(s["real"].values())))
        cats = sorted({c for r in s["real"].values() for c in r[v]["per_category"]})
        names = {c: x["name"] for r in s["real"].values() for c, x in r[v]["per_category"].items()}
        rows = [[label(m), *[r[v]["per_category"].get(c, {}).get("iou") for c in cats], r[v]["iou"],
                 r[v]["fscore"], (r.get(1) or {}).get("iou")] for m, r in s["real"].items()]
        rows += [[f"*{PRIOR_NAMES[k]}*", *[p_["per_category"].get(c) for c in cats], p_["iou"], None, None]
                 for k, p_ in (s.get("real_priors") or {}).items()]
        t["real"] = _md(["System", *[f"IoU {names[c]}" for c in cats], f"IoU mean ({v} views)",
                         "F-Score mean", "IoU mean (1 view)"], rows)
        t["real"] += (f"\n\n{v} views of each real object (the 1-view column: the first view alone); "
                      "threshold chosen on procedural val. The priors (in italics) are the means of the "
                      "procedural training shapes, thresholded on procedural val, scored on the real "
                      "objects.")
    if s["noise"]:
        n = s["noise"]
        t["noise"] = _md(["views", "IoU seed 0", f"IoU seed {n['seeds'][1]}", "|ΔIoU|", "F seed 0",
                          f"F seed {n['seeds'][1]}", "|ΔF|"],
                         [[v, *n["iou"][v], abs(n["iou"][v][0] - n["iou"][v][1]), *n["fscore"][v],
                           abs(n["fscore"][v][0] - n["fscore"][v][1])] for v in n["iou"]])
    t["training"] = _md(["run", "steps", "stopped by", "training min", "time cap min", "recorded by"], [
        [name, (i or {}).get("steps"), (i or {}).get("stopped"),
         round(i["train_s"] / 60, 1) if i and i.get("train_s") else None,
         round(i["time_cap_minutes"], 1) if i and i.get("time_cap_minutes") else None,
         _origin((s.get("origins") or {}).get(name))]
        for name, i in s["training"].items()])
    return t


def _origin(o: dict | None) -> str:
    """A run record's source (``volt3d.paper.records``) in a few words."""
    if not o:
        return "–"
    if o.get("restored_from"):
        return o["restored_from"]
    precision = f", {o['precision']}" if o.get("precision") else ""
    return f"commit {str(o.get('commit', '?'))[:7]}, {o.get('date', '?')}{precision}"


def _against_priors(s: dict, models: Sequence[str], v: int) -> str:
    """Each system's IoU beside the priors, the margin over the category prior, and the last validations
    (still rising or flat), which say whether a system below the prior ran out of steps."""
    cat, glob = s["priors"]["category"]["iou"], s["priors"]["global"]["iou"]
    rows, below = [], []
    for m in models:
        x = s["iou"][m].get(v)
        curve = s.get("val_curves", {}).get(m) or {}
        steps = sorted(curve)
        trend = " → ".join(f"{curve[k]:.3f}" for k in steps[-3:]) if steps else "–"
        beyond = x is not None and x > cat
        rows.append([label(m), x, s["fscore"][m].get(v), f"{x - cat:+.3f}" if x is not None else "–",
                     f"{x - glob:+.3f}" if x is not None else "–", "yes" if beyond else "**no**", trend])
        if x is not None and not beyond:
            below.append(m)
    why = "".join(f"\n- {label(m)}: {_why_below(s, m, models, v, cat)}" for m in below)
    return (_md(["System", f"IoU ({v} views)", "F-Score", "− category prior", "− global prior",
                 "beyond the category prior", "val IoU at the last validations (8 views)"], rows)
            + f"\n\nCategory mean shape {cat:.3f}, global mean shape {glob:.3f} on the same test objects."
            + (f"\n\nWhy a system did not beat the category prior, from its records:{why}" if why else ""))


def _why_below(s: dict, m: str, models: Sequence[str], v: int, cat: float) -> str:
    """What a run's records say about a system at or below the category prior: whether it trained all
    its planned steps, whether its val IoU was still rising by more than the noise, how it compared with
    the systems that beat the prior at the same step, and whether its val threshold sat at the grid's edge."""
    from volt3d.metrics import THRESHOLDS
    from volt3d.paper.claims import tolerance

    parts = []
    tr = s.get("training", {}).get(m) or {}
    if tr.get("stopped") == "time_budget":
        parts.append(f"its run stopped at its time cap after {tr['steps']} of {tr['steps_planned']} steps "
                     f"({tr['train_s'] / 60:.1f} min of training)")
    elif tr.get("steps") is not None:
        parts.append(f"it trained all {tr['steps']} planned steps")
    curve = s.get("val_curves", {}).get(m) or {}
    steps = sorted(curve)
    eps = tolerance(s)[0]
    if len(steps) >= 2:
        gain = curve[steps[-1]] - curve[steps[-2]]
        state = "still rising" if gain > eps else "flat"
        parts.append(f"its val IoU was {state} at its last validations ({curve[steps[-2]]:.3f} at step "
                     f"{steps[-2]}, {curve[steps[-1]]:.3f} at step {steps[-1]}; noise ±{eps:.3f})")
        first = steps[0]
        beat = [o for o in models if o != m and (s["iou"].get(o, {}).get(v) or 0.0) > cat]
        others = [s["val_curves"][o][first] for o in beat if first in (s["val_curves"].get(o) or {})]
        if others:
            span = f"{min(others):.3f}" + (f"–{max(others):.3f}" if max(others) > min(others) else "")
            parts.append(f"at step {first} it scored {curve[first]:.3f} on val where the systems that beat "
                         f"the prior scored {span}, so it learned slower under the shared recipe")
    t = s.get("thresholds", {}).get(m)
    if t is not None and float(t) >= max(THRESHOLDS):
        parts.append(f"its val-chosen threshold is the grid's highest ({float(t):g}), so its occupancies "
                     "run high and a higher threshold might score more")
    return ("; ".join(parts) or "its records say nothing more") + "."


def plot_bars(s: dict, path: Path, models: Sequence[str] = ("evolt", "volt", "pix2vox_a")) -> bool:
    """Fig. 3 style: per-category and overall 24-view IoU and F-Score, one bar per model."""
    from matplotlib.figure import Figure

    models = [m for m in models if m in s["per_category"]]
    if not models:
        return False
    cats = sorted(s["per_category"][models[0]], key=lambda c: s["per_category"][models[0]][c]["name"])
    names = [s["per_category"][models[0]][c]["name"] for c in cats] + ["overall"]
    v = max(s["views"])
    fig = Figure(figsize=(max(8.0, 0.9 * len(names)), 6.5))
    for ax, key, title in zip(fig.subplots(2, 1), ("iou", "fscore"), ("IoU", "F-Score@1%"), strict=True):
        w = 0.8 / len(models)
        for i, m in enumerate(models):
            vals = [s["per_category"][m].get(c, {}).get(key) or 0.0 for c in cats] + [s[key][m][v] or 0.0]
            ax.bar(np.arange(len(names)) + (i - (len(models) - 1) / 2) * w, vals, w, label=label(m))
        ax.set_xticks(np.arange(len(names)), names, rotation=30, ha="right", fontsize=8)
        ax.set_ylabel(f"{v}-view {title}")
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return True


def plot_depth(s: dict, path: Path) -> bool:
    """Depth ablation: IoU and F-Score at the largest view count against encoder blocks L."""
    from matplotlib.figure import Figure

    if not s["depth"]:
        return False
    fig = Figure(figsize=(9, 3.4))
    for ax, key, title in zip(fig.subplots(1, 2), ("iou", "fscore"), ("IoU", "F-Score@1%"), strict=True):
        for m, d in s["depth"].items():
            ax.plot(list(d), [x[key] for x in d.values()], marker="o", label=label(m))
        ax.set_xlabel("encoder blocks L")
        ax.set_ylabel(f"{max(s['views'])}-view {title}")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return True


def _input_view(root: Path, taxonomy_id: str, model_id: str) -> np.ndarray:
    from volt3d.data.r2n2 import read_png_rgba, rendering_dir, rendering_names

    d = rendering_dir(root, taxonomy_id, model_id)
    rgba = read_png_rgba(d / rendering_names(d)[0], size=None).astype(np.float64) / 255
    return rgba[..., :3] * rgba[..., 3:] + (1 - rgba[..., 3:])


def plot_reconstructions(models: list[tuple[str, Any, dict]], root: Path, path: Path,
                         views: Sequence[int]) -> bool:
    """One test object per category (every object when there are fewer than two per category): the
    first view, the ground truth, each model's prediction from the first v views for each v."""
    from volt3d.analysis import model_dataset, plot_qualitative, predict

    views = [v for v in views if v <= 24]
    if not models or not views:
        return False
    sets = {lab: model_dataset(root, m, meta, n_views=max(views)) for lab, m, meta in models}
    first = next(iter(sets.values()))
    names = {e["taxonomy_id"]: e["taxonomy_name"] for e in json.loads((root / "ShapeNet.json").read_text())}
    picks = list({t: i for i, (t, _) in reversed(list(enumerate(first.items)))}.values())[::-1]
    rows = []
    for i in sorted(picks):
        t, mid = first.items[i]
        pred = {lab: {v: p >= float(meta.get("threshold", 0.3))
                      for v, p in predict(m, sets[lab], i, views).items()} for lab, m, meta in models}
        rows.append({"name": f"{names.get(t, t)} {mid[:8]}", "input": _input_view(root, t, mid),
                     "gt": first[(i, 1)]["voxels"].numpy(), "pred": pred})
    plot_qualitative(rows, path, views)
    return True


def _fresh(out: Path, deps: Sequence[Path]) -> bool:
    return out.is_file() and all(d.is_file() and d.stat().st_mtime < out.stat().st_mtime for d in deps)


def figures(plan: PaperPlan, s: dict, evals: dict[str, dict]) -> list[str]:
    """Write the PNGs into the results directory; the divergence analysis also sets ``s["divergence"]``."""
    from volt3d.analysis import analyze, plot_views, view_curves
    from volt3d.checkpoint import load_model

    res = Path(plan.results)
    made = []
    if evals:
        refs = {PRIOR_NAMES[k]: p["iou"] for k, p in (s.get("priors") or {}).items()}
        plot_views({label(m): view_curves(ev) for m, ev in evals.items()}, res / "views.png", refs)
        made.append("views.png")
    if plot_bars(s, res / "bars.png"):
        made.append("bars.png")
    if plot_depth(s, res / "depth.png"):
        made.append("depth.png")
    # Only the runs whose checkpoints are on this machine can be drawn: a run restored from its record
    # (volt3d.paper.records, finished on another machine) keeps the figures made where it ran.
    ckpt = {m: plan.run_dir(m) / "checkpoints" / "best" for m in evals if has_checkpoint(plan, m)}
    weights = {m: c / "model.safetensors" for m, c in ckpt.items()}
    loaded = {m: (label(m), *load_model(c)) for m, c in ckpt.items()}
    have = [m for m in ("volt", "evolt") if m in evals]
    pair = [m for m in have if m in loaded]
    aj = res / "analysis.json"
    if pair and pair == have and not _fresh(aj, [weights[m] for m in pair]):
        analyze([loaded[m] for m in pair], plan.data, res, n_objects=plan.analysis_objects,
                n_views=max(plan.views), qualitative_objects=0)
    if have and aj.is_file():
        a = json.loads(aj.read_text())
        s["divergence"] = {m: a["models"][label(m)]["divergence"]["mean"] for m in have
                           if (a["models"].get(label(m)) or {}).get("divergence")}
        made += [f for f in ("divergence.png", "divergence_kde.png", "attention.png") if (res / f).is_file()]
    # One figure of every system when all are here; otherwise the full figure made earlier (if any) stays
    # and the systems here get their own, named after them.
    part = "" if set(loaded) == set(evals) else "-" + "-".join(loaded)
    for stem, root, views in (("qualitative", plan.data, plan.qualitative_views),
                              ("sim2real", Path(plan.real_root) if plan.real_root else None,
                               (min(24, max(plan.views)),))):
        if root is None or not (root / "ShapeNet.json").is_file():
            continue
        if part and (res / f"{stem}.png").is_file():
            made.append(f"{stem}.png")
        name = f"{stem}{part}.png"
        if loaded and (_fresh(res / name, list(weights.values())) or plot_reconstructions(
                list(loaded.values()), root, res / name, views)):
            made.append(name)
    return made


def changed_outside(porcelain: Sequence[str], top: str | Path, own: Sequence[str | Path | None]) -> bool:
    """Whether any of ``git status --porcelain`` lines (``XY path`` or ``XY old -> new``, paths from the
    repository root ``top``) names a file outside ``own`` (files or folders)."""
    mine = [Path(p).resolve() for p in own if p]
    for line in porcelain:
        if not line.strip():
            continue
        f = (Path(top) / line[3:].split(" -> ")[-1].strip('"')).resolve()
        if not any(f == m or m in f.parents for m in mine):
            return True
    return False


def environment(command: str, own: Sequence[str | Path | None] = ()) -> dict[str, Any]:
    """Commit (and whether the tracked files differ from it, not counting ``own``: the files the plan
    writes itself, which a resumed run finds changed by its earlier stages), machine, software, load, the
    command."""
    import torch

    def git(*args):
        try:
            return subprocess.run(["git", *args], cwd=Path(__file__).parent, capture_output=True, text=True,
                                  timeout=10).stdout
        except (OSError, subprocess.SubprocessError):
            return ""

    top = git("rev-parse", "--show-toplevel").strip()

    info = Path("/proc/cpuinfo")
    lines = info.read_text().splitlines() if info.is_file() else []
    cpu = next((x.split(":", 1)[1].strip() for x in lines if x.startswith("model name")),
               platform.processor())
    changed = git("status", "--porcelain", "--untracked-files=no").splitlines() if top else []
    return {"commit": git("rev-parse", "HEAD").strip() or "unknown",
            "tree_modified": changed_outside(changed, top, own),
            "machine": f"{cpu or platform.machine()}, {os.cpu_count()} CPUs", "torch": torch.__version__,
            "python": platform.python_version(), "load_average": os.getloadavg() if hasattr(os, "getloadavg")
            else None, "command": command, "date": time.strftime("%Y-%m-%d %H:%M %Z")}


def compare_previous(s: dict, previous: dict | None) -> list[str]:
    """Notes on what may make these results differ from a previous ``paper.json`` (other dataset bytes,
    runs stopped by their time cap) and how far its numbers moved, against the run-to-run noise."""
    notes = [f"run {name} stopped by its time cap at step {i['steps']} of {i['steps_planned']}: the runs "
             "did not all get the same budget" for name, i in s["training"].items()
             if i and i.get("stopped") == "time_budget"]
    if not previous:
        return notes
    old_sha = (previous.get("dataset") or {}).get("sha256")
    if old_sha and old_sha != s["dataset"]["sha256"]:
        return [*notes, f"the dataset bytes differ from the previous results' (sha256 {old_sha[:12]}… vs "
                        f"{s['dataset']['sha256'][:12]}…), so how far the numbers moved is not reported: "
                        "they were scored on other bytes"]
    v = str(max(s["views"]))
    moved = {m: abs(x[int(v)] - previous["iou"][m][v]) for m, x in s["iou"].items()
             if v in (previous.get("iou") or {}).get(m, {}) and int(v) in x}
    if moved:
        m = max(moved, key=moved.get)
        eps = s["noise_tolerance"]["value"]
        within = "within" if moved[m] <= eps else "beyond"
        notes.append(f"against the previous results the {v}-view IoU moved by at most {moved[m]:.3f} "
                     f"({label(m)}; run-to-run noise {eps:.3f}): {within} the noise")
    return notes


def _loads(tim: dict) -> str:
    """The range of the 1-minute load average over the stages' starts and ends, in words."""
    xs = [x for pairs in (tim.get("load") or {}).values() for pair in pairs for x in pair if x is not None]
    return f"{min(xs):.1f}–{max(xs):.1f}" if xs else "not recorded"


def document(plan: PaperPlan, s: dict, t: dict[str, str], claims_md: str) -> str:
    """``docs/paper-results.md``: our numbers beside the paper's and the priors, how the run was sized, the
    verdicts and what changed since the previous run."""
    env, d, tim, tr = s["environment"], s["dataset"], s["timing"], plan.train
    rel = os.path.relpath(Path(plan.results), Path(plan.doc).parent) if plan.doc else plan.results
    eps, eps_src = s["noise_tolerance"]["value"], s["noise_tolerance"]["source"]
    n, v_max = plan_sizes(plan), max(plan.views)
    est = tim["estimate_s"]
    cost = _md(["run", "train CPU-s / step", "inference CPU-s / view", "est. train min", "est. eval min",
                "measured train min", "measured eval min"],
               [[r.name, TRAIN_CPU_S.get(r.model), INFER_CPU_S.get(r.model),
                 f"{est.get(f'train {r.name}', 0) / 60:.1f}", f"{est.get(f'eval {r.name}', 0) / 60:.1f}",
                 *[f"{tim['stages_s'][k] / 60:.1f}" if k in tim["stages_s"] else "–"
                   for k in (f"train {r.name}", f"eval {r.name}")]]
                for r in plan_runs(plan)])
    cap = f"{plan.time_cap}× its planned time" if plan.time_cap else "no limit"
    flip = "on" if (tr.get("preprocess") or {}).get("horizontal_flip", True) else "off"
    modified = " (working tree modified)" if env["tree_modified"] else ""
    figs = "\n\n".join(f"![{f[:-4]}]({rel}/{f})" for f in s["figures"])
    notes = "\n".join(f"- {x}" for x in s["notes"]) or "None."
    missing = s.get("missing") or []
    n_runs = len(plan_runs(plan))
    status = (f"\n\n**In progress: {n_runs - len(missing)} of {n_runs} runs finished** (not yet: "
              f"{', '.join(missing)}). What needs a missing run says \"not measured\"; rerun the command to "
              "go on (finished runs are skipped, an interrupted one resumes)." if missing else "")
    prev = ""
    if plan.previous and plan.doc:
        prev_doc = os.path.relpath(Path(plan.previous).parent.parent / "docs" / "paper-results-v1.md",
                                   Path(plan.doc).parent)
        prev = (f"The first run (1,000 steps on 728 objects) is kept as a record in `{plan.previous}/` and "
                f"[{Path(prev_doc).name}]({prev_doc}).")
    sub = plan.subset or {}
    per_cat_test = n["test"] // len(plan.categories or range(13))
    data_line = (f"per category the first {sub.get('train')} training, {sub.get('val')} val and "
                 f"{sub.get('test')} test objects (by sorted id) of the set of {d['per_category']} objects "
                 "per category" if plan.subset else f"{d['per_category']} objects per category")
    return f"""# The paper on the procedural benchmark

Generated by `{env['command']}` (`volt3d.paper`): every number here is measured by that command and
every verdict is computed from these numbers. Commit `{env['commit']}`{modified}, {env['date']};
{env['machine']}; torch {env['torch']}. Measured work time **{tim['measured_wall_s'] / 60:.1f} min**
over all sessions (estimate {tim['estimate_total_s'] / 60:.1f} min; budget {plan.budget_minutes:g} min);
1-minute load average {_loads(tim)} at the stages' starts and ends. Data sha256 `{d['sha256']}`.
Everything is in `{plan.results}/paper.json`. {prev}{status}

## Verdicts

{claims_md}

Run-to-run noise ε = {eps:.3f} IoU, {eps_src}. "Not shown" means that the difference lies within ±ε.

## What changed since the first run

{t.get('changes', 'No previous run to compare with.')}

## The paper's ranking, pair by pair ({v_max}-view IoU)

{t.get('ranking', 'Not measured.')}

## Every system against the shape priors

The mean training occupancy, for all objects or per category (the category given), thresholded on val
(`volt3d.paper.priors`): a system must beat the category prior to show that it reads shapes from its
views.

{t.get('against_priors', 'Not measured (no dataset).')}

## Set-up

- Data `{d['preset']}`, generator {d.get('generator', 'v1')}: {data_line}, seed {d['seed']};
  {d['split']['train']} / {d['split']['val']} / {d['split']['test']} train / val / test objects, of which
  the first {per_cat_test} test objects per category ({d.get('scored_test', n['test'])}) are scored;
  sha256 of the files `{d['sha256']}` (a rerun with another checksum scores on other bytes).
- Every run: the small preset and the same recipe (`volt3d.paper.TRAIN`, the one chosen on val in
  [recipe.md](recipe.md)), **{plan.steps} optimiser steps**: batch {tr['batch_size']}, training views drawn
  uniformly from {tr['n_views_range']} per step, AdamW lr {tr['lr']} (β 0.9 / 0.999, weight decay
  {tr['weight_decay']}), {tr['warmup_steps']} warm-up steps then cosine, gradient clip {tr['grad_clip']},
  loss {tr['loss']}, horizontal flip {flip}, bf16 autocast where the CPU has native bf16 (else fp32; the
  runs table says which), channels-last; best checkpoint by val IoU at
  {tr['val_views']} views. The budget is the same number of steps, not of minutes: every model sees the
  same data and a rerun trains the same runs on any machine. Time cap per run: {cap} ("stopped by"
  `time_budget` below would mean a run ended early).
- Evaluation: threshold chosen on val at {v_max} views among 0.2 / 0.3 / 0.4 / 0.5 and applied to test
  with the first M renderings; IoU as the sample-weighted mean, F-Score@1 % by the what3d recipe
  (`volt3d.metrics`).

### Sizing

Single-thread CPU seconds per training step (batch 16 at 8 and 16 views, interpolated to the mean of
12.5; bf16, channels-last; decoding {LOAD_CPU_S} CPU-s a view added) and per fp32 inference view, measured
for each small preset on this machine by `volt3d paper --measure-costs`. One F-score costs
{FSCORE_CPU_S} CPU-s. Two idle cores are assumed to deliver {WALL_PER_CPU_S} wall-s per CPU-s. The steps
per run are the most that fit the budget (`volt3d.paper.steps_for_budget`):

{cost}

## Table 1: parameters (M)

{t['table1']}

## Table 2: {v_max}-view IoU and F-Score@1 % per category, ours / paper (24 views)

{t['table2_iou_vs_paper']}

{t['table2_fscore_vs_paper']}

## Table 3: overall IoU and F-Score per number of views, ours / paper

{t['table3_vs_paper']}

## Reference: the shape priors

{t.get('priors', 'Not measured (no dataset).')}

## Our Tables 2 and 3 in the paper's layout

{t['ours']}

## Depth ablation ({v_max} views)

{t['depth']}

## Sim-to-real: the real ShapeNet objects

Scored only: no run trained on them or was chosen with them.

{t.get('real', 'Not measured: ' + '; '.join(s['notes']))}

## Run-to-run noise

{t.get('noise', 'No seed repeat finished.')}

## Runs

Each finished run's marker, metrics log and evaluations are kept in `{plan.results}/runs/NAME/` (committed;
`volt3d.paper.records`), so that a session on a fresh machine skips the runs finished elsewhere and still
reports them; "recorded by" says where each ran. A record rebuilt from an earlier summary holds only what
that summary kept (its other cells read "–"). A figure that needs a model is drawn only where the model's
checkpoint is: a file named `qualitative-NAMES.png` or `sim2real-NAMES.png` shows the systems trained in a
later session than the figure without a suffix.

{t['training']}

## Notes

{notes}

## Figures

{figs}

## What differs from the paper

Small presets (VolT family: d = 128, 4 encoder and 2 decoder blocks, 128² input, about 2 M parameters)
trained for {plan.steps} steps on procedural shapes on a CPU, without pretrained weights and without
Pix2Vox's refiner, where the paper trains its models to convergence on ShapeNet. Absolute numbers are
therefore not comparable with the paper's; the claims concern differences, which is what the verdicts
test.
"""
