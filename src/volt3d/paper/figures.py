"""The paper's figures (PNG, into the results directory): IoU against views, per-category bars, the
depth ablation, the divergence analysis and the reconstructions of each system."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from volt3d.paper.plan import PaperPlan, label
from volt3d.paper.priors import PRIOR_NAMES
from volt3d.paper.records import has_checkpoint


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


def plot_reconstructions(models: list[tuple[str, Any, dict]], root: Path, path: Path,
                         views: Sequence[int]) -> bool:
    """One test object per category (every object when there are fewer than two per category): the
    first view, the ground truth, each model's prediction from the first v views for each v."""
    from volt3d.analysis import input_view, model_dataset, predict
    from volt3d.plots import plot_qualitative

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
        rows.append({"name": f"{names.get(t, t)} {mid[:8]}", "input": input_view(root, t, mid),
                     "gt": first[(i, 1)]["voxels"].numpy(), "pred": pred})
    plot_qualitative(rows, path, views)
    return True


def _fresh(out: Path, deps: Sequence[Path]) -> bool:
    return out.is_file() and all(d.is_file() and d.stat().st_mtime < out.stat().st_mtime for d in deps)


def figures(plan: PaperPlan, s: dict, evals: dict[str, dict]) -> list[str]:
    """Write the PNGs into the results directory; the divergence analysis also sets ``s["divergence"]``."""
    from volt3d.analysis import analyze, view_curves
    from volt3d.checkpoint import load_model
    from volt3d.plots import plot_views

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
