"""The paper's tables as Markdown: Table 1 (parameters), Tables 2 and 3 beside the paper's numbers, the
shape priors and why a system stayed below them, the ranking, the depth ablation, sim-to-real, the
run-to-run noise and the runs."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from volt3d.paper.plan import (
    PAPER_PARAMS_M,
    PAPER_T3_VIEWS,
    PaperPlan,
    label,
    paper_table2,
    paper_table3,
)
from volt3d.paper.priors import PRIOR_NAMES


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A Markdown table; None is written "–", a float with three decimals."""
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
    t["table1"] = markdown_table(["System", "paper (M)", "paper preset here (M)", "Δ",
                                  "small preset used (M)"], [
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
        t[f"table2_{key}_vs_paper"] = markdown_table(["Category", *[label(m) for m in models]], rows)
    ref3 = paper_table3()
    common = [v for v in sorted(plan.views, reverse=True) if v in PAPER_T3_VIEWS]
    rows = [[f"{label(m)} {name}", *[_pair(s[key][m].get(v), ref3[key].get(m, {}).get(v)) for v in common]]
            for key, name in (("iou", "IoU"), ("fscore", "F-Score")) for m in models]
    t["table3_vs_paper"] = markdown_table(["System", *map(str, common)], rows)
    if s.get("priors"):
        t["priors"] = markdown_table(["Prior (no images)", "threshold (val)", "test IoU", "class-mean IoU"], [
            [PRIOR_NAMES[k], p_["threshold"], p_["iou"], p_["iou_class_mean"]]
            for k, p_ in s["priors"].items()])
        below = [label(m) for m in models if s["iou"][m].get(v_max, 1.0) <= s["priors"]["category"]["iou"]]
        t["priors"] += (f"\n\nSystems at or below the category mean shape at {v_max} views: "
                        + (", ".join(below) if below else "none") + ".")
    if s.get("priors") and models:
        t["against_priors"] = _against_priors(s, models, v_max)
    if s.get("ranking"):
        t["ranking"] = markdown_table(["paper's pair", "paper ΔIoU (24 views)", "ours ΔIoU", "noise ±ε",
                                       "verdict"], [
            [f"{label(r['a'])} {r['relation']} {label(r['b'])}", f"{r['paper_d']:+.3f}",
             "–" if r["d"] is None else f"{r['d']:+.3f}", f"{r['noise']:.3f}", f"**{r['verdict']}**"]
            for r in s["ranking"]])
    if s.get("changes"):
        t["changes"] = markdown_table(["claim", "first run", "this run", "what changed"], [
            [c["claim"], c["before"], f"**{c['now']}**", c["text"]] for c in s["changes"]])
    dep = s["depth"]
    depths = sorted({int(k) for d in dep.values() for k in d})
    t["depth"] = markdown_table(["L", *[f"{label(m)} {k}" for m in dep for k in ("IoU", "F")]],
                                [[d, *[dep[m].get(d, {}).get(k) for m in dep for k in ("iou", "fscore")]]
                                 for d in depths])
    if s["real"]:
        t["real"] = _real(s)
    if s["noise"]:
        n = s["noise"]
        t["noise"] = markdown_table(["views", "IoU seed 0", f"IoU seed {n['seeds'][1]}", "|ΔIoU|", "F seed 0",
                                     f"F seed {n['seeds'][1]}", "|ΔF|"],
                                    [[v, *n["iou"][v], abs(n["iou"][v][0] - n["iou"][v][1]), *n["fscore"][v],
                                      abs(n["fscore"][v][0] - n["fscore"][v][1])] for v in n["iou"]])
    t["training"] = markdown_table(["run", "steps", "stopped by", "training min", "time cap min",
                                    "recorded by"], [
        [name, (i or {}).get("steps"), (i or {}).get("stopped"),
         round(i["train_s"] / 60, 1) if i and i.get("train_s") else None,
         round(i["time_cap_minutes"], 1) if i and i.get("time_cap_minutes") else None,
         _origin((s.get("origins") or {}).get(name))]
        for name, i in s["training"].items()])
    return t


def _real(s: dict) -> str:
    """Sim-to-real: each system's and each prior's IoU per category of the real objects."""
    v = max(next(iter(s["real"].values())))
    cats = sorted({c for r in s["real"].values() for c in r[v]["per_category"]})
    names = {c: x["name"] for r in s["real"].values() for c, x in r[v]["per_category"].items()}
    rows = [[label(m), *[r[v]["per_category"].get(c, {}).get("iou") for c in cats], r[v]["iou"],
             r[v]["fscore"], (r.get(1) or {}).get("iou")] for m, r in s["real"].items()]
    rows += [[f"*{PRIOR_NAMES[k]}*", *[p_["per_category"].get(c) for c in cats], p_["iou"], None, None]
             for k, p_ in (s.get("real_priors") or {}).items()]
    return (markdown_table(["System", *[f"IoU {names[c]}" for c in cats], f"IoU mean ({v} views)",
                            "F-Score mean", "IoU mean (1 view)"], rows)
            + f"\n\n{v} views of each real object (the 1-view column: the first view alone); "
            "threshold chosen on procedural val. The priors (in italics) are the means of the "
            "procedural training shapes, thresholded on procedural val, scored on the real "
            "objects.")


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
    return (markdown_table(["System", f"IoU ({v} views)", "F-Score", "− category prior", "− global prior",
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
