"""The measured numbers of a plan's finished runs (:func:`summarize`) and the verdict on each of the
paper's claims C1-C5 computed from them (:func:`verdicts`), against the run-to-run noise."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from volt3d.paper.plan import SMALL_ENC_LAYERS, PaperPlan, RunSpec, label
from volt3d.paper.priors import prior_baselines


def _read(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def count_params(model: str, preset: str, **overrides) -> int:
    """Parameters of a registered model, built on the meta device (no memory, no time)."""
    import torch

    from volt3d.models import create_model

    with torch.device("meta"):
        return sum(p.numel() for p in create_model(model, preset, **overrides).parameters())


def summarize(plan: PaperPlan, runs: Sequence[RunSpec]) -> dict[str, Any]:
    """The measured numbers of every finished run: ``iou``/``fscore`` {model: {views: x}}, ``per_category``
    (largest view count), ``depth`` {model: {L: {iou, fscore}}}, ``noise`` (seed repeat), ``real``,
    ``params``, ``training``, ``priors`` (:mod:`volt3d.paper.priors`); the analysis adds ``divergence``."""
    evals = {r.name: _read(plan.run_dir(r.name) / "eval" / "results.json") for r in runs}
    s: dict[str, Any] = {"iou": {}, "fscore": {}, "per_category": {}, "depth": {}, "real": {}, "training": {},
                         "thresholds": {}, "noise": None, "views": list(plan.views)}
    v_max = max(plan.views)
    for r in runs:
        ev = evals[r.name]
        s["training"][r.name] = _read(plan.run_dir(r.name) / "paper-train.json")
        if ev is None:
            continue
        pv = {int(v): x for v, x in ev["per_view"].items()}
        if r.role == "main":
            s["iou"][r.model] = {v: x["iou"] for v, x in sorted(pv.items())}
            s["fscore"][r.model] = {v: x["fscore"] for v, x in sorted(pv.items())}
            s["per_category"][r.model] = pv[v_max]["per_category"]
            s["thresholds"][r.model] = ev["threshold"]
            real = _read(plan.run_dir(r.name) / "real" / "results.json")
            if real is not None:
                s["real"][r.model] = {int(v): {"iou": x["iou"], "fscore": x["fscore"],
                                               "per_category": x["per_category"]}
                                      for v, x in real["per_view"].items()}
        depth = r.overrides.get("enc_layers", SMALL_ENC_LAYERS)
        if r.model in plan.depth_models and r.role in ("main", "depth") and depth in plan.depths:
            s["depth"].setdefault(r.model, {})[depth] = {k: pv[v_max][k] for k in ("iou", "fscore")}
    if plan.repeat is not None:
        m, seed = plan.repeat
        a, b = evals.get(m), evals.get(f"{m}-seed{seed}")
        if a is not None and b is not None:
            common = sorted(set(a["per_view"]) & set(b["per_view"]), key=int)
            s["noise"] = {"model": m, "seeds": [0, seed],
                          **{k: {int(v): [a["per_view"][v][k], b["per_view"][v][k]] for v in common}
                             for k in ("iou", "fscore")}}
    s["depth"] = {m: dict(sorted(d.items())) for m, d in s["depth"].items()}
    s["params"] = {m: {"paper": count_params(m, "paper"), "small": count_params(m, "small")}
                   for m in dict.fromkeys([*plan.models, "evolt", "pix2vox_a", "pix2vox_pp_a"])}
    split = plan.split_file if plan.split_file.is_file() else None  # the scored test objects
    has_data = (Path(plan.data) / "ShapeNet.json").is_file()
    s["priors"] = prior_baselines(plan.data, split_file=split) if has_data else {}
    real = Path(plan.real_root) if plan.real_root else None
    s["real_priors"] = (prior_baselines(plan.data, split_file=split, eval_root=real)
                        if s["priors"] and real is not None and (real / "ShapeNet.json").is_file() else {})
    tr = plan.recipe
    s["train_views"] = list(tr["n_views_range"] or [tr["n_views"]] * 2)
    s["val_curves"] = {r.name: _val_curve(plan.run_dir(r.name) / "metrics.jsonl") for r in runs}
    return s


def _val_curve(path: Path) -> dict[int, float]:
    """``{step: val IoU at the best threshold}`` of a run's metrics log (empty if none)."""
    from volt3d.report import read_metrics

    if not path.is_file():
        return {}
    return {int(r["step"]): float(r["val_iou_best_threshold"]) for r in read_metrics(path)
            if r.get("split") == "val" and "val_iou_best_threshold" in r}


MIN_TOL, ASSUMED_TOL = 0.005, 0.01
CLAIMS = {"C1": "EVolT beats VolT at 24 views (IoU and F-Score@1%)",
          "C2": "EVolT's view divergence D stays above VolT's at every encoder layer after the first",
          "C3": "the transformers keep improving from 8 to 24 views while Pix2Vox-A flattens",
          "C4": "EVolT has about 30 % of the parameters of Pix2Vox-A (and Pix2Vox++/A)",
          "C5": "VolT degrades with encoder depth and EVolT does not"}


def tolerance(summary: dict) -> tuple[float, str]:
    """Run-to-run noise ε: the largest |ΔIoU| between the two seeds at ≥ 8 views (at least 0.005), or
    0.01, said to be assumed, without a repeat."""
    n = summary.get("noise")
    if n and n.get("iou"):
        d = {int(v): abs(a - b) for v, (a, b) in n["iou"].items()}
        big = [x for v, x in d.items() if v >= 8] or list(d.values())
        return max(max(big), MIN_TOL), f"measured (two seeds of {label(n['model'])}, max |ΔIoU| at ≥ 8 views)"
    return ASSUMED_TOL, "assumed (no seed repeat finished)"


def _verdict(claim: str, verdict: str, text: str, numbers: dict) -> dict:
    return {"claim": claim, "statement": CLAIMS[claim], "verdict": verdict, "text": text, "numbers": numbers}


def verdicts(summary: dict) -> list[dict]:
    """The verdict on each claim C1-C5 from the measured numbers: ``holds``, ``does not hold``, ``partly``,
    ``not shown (within noise)`` or ``not measured``, with the numbers and a sentence saying why."""
    iou, eps = summary.get("iou", {}), tolerance(summary)[0]
    views = sorted(set.intersection(*(set(map(int, v)) for v in iou.values()))) if iou else []
    return [_c1(summary, views, eps), _c2(summary), _c3(summary, views, eps), _c4(summary), _c5(summary, eps)]


def _c1(summary: dict, views: list[int], eps: float) -> dict:
    """C1 (:data:`CLAIMS`): EVolT beats VolT at the most views measured, in IoU and F-Score."""
    iou, fs = summary.get("iou", {}), summary.get("fscore", {})
    hi = max(views) if views else None
    if hi is not None and {"volt", "evolt"} <= set(iou):
        d, df = iou["evolt"][hi] - iou["volt"][hi], fs["evolt"][hi] - fs["volt"][hi]
        nums = {"views": hi, "iou_evolt": iou["evolt"][hi], "iou_volt": iou["volt"][hi], "d_iou": d,
                "d_fscore": df, "noise": eps, "paper_d_iou": 0.738 - 0.714}
        v = "holds" if d > eps and df > 0 else "does not hold" if d < -eps else "not shown (within noise)"
        why = "" if v == "holds" else (
            " DiView changes one projection per block; the paper's margin (+0.024) is of the order of the "
            "noise of short runs of small models, which may not yet use the extra path (see training steps).")
        priors = summary.get("priors") or {}
        glob, cat = (priors.get(k, {}).get("iou") for k in ("global", "category"))
        if glob is not None and iou["volt"][hi] <= glob + eps:
            why += (f" VolT scores at the global mean shape ({glob:.3f}: one prediction for every object): "
                    "within this budget it did not learn to read shapes from the views, so the margin "
                    "measures how trainable each encoder is, not what DiView adds to a converged VolT.")
        elif cat is not None and iou["volt"][hi] <= cat + eps:
            why += (f" VolT scores at or below the category mean shape ({cat:.3f}, which is given the "
                    "category and ignores the images), so the margin compares encoders that have at most "
                    "learned the category.")
        return _verdict("C1", v, f"{hi}-view IoU EVolT {iou['evolt'][hi]:.3f} vs VolT "
                                 f"{iou['volt'][hi]:.3f} (Δ {d:+.3f}, F Δ {df:+.3f}; noise ±{eps:.3f})."
                                 f"{why}",
                        nums)
    return _verdict("C1", "not measured", "VolT or EVolT has no evaluation.", {})


def _c2(summary: dict) -> dict:
    """C2 (:data:`CLAIMS`): EVolT's view divergence D stays above VolT's after the first layer."""
    dv = summary.get("divergence") or {}
    if {"volt", "evolt"} <= set(dv) and len(dv["volt"]) > 1:
        e, b = dv["evolt"][1:], dv["volt"][1:]
        above = [x > y for x, y in zip(e, b, strict=False)]
        v = "holds" if all(above) else "does not hold" if not any(above) else "partly"
        why = "" if v == "holds" else (" Over a short run the attention may stay near uniform in both models "
                                       "(D near 0), so DiView has little to preserve.")
        return _verdict("C2", v, f"D above VolT's at {sum(above)} of {len(above)} layers after the first "
                                 f"(EVolT {', '.join(f'{x:.3g}' for x in dv['evolt'])}; VolT "
                                 f"{', '.join(f'{x:.3g}' for x in dv['volt'])}).{why}",
                        {"evolt": dv["evolt"], "volt": dv["volt"], "above": above})
    return _verdict("C2", "not measured", "No divergence analysis of VolT and EVolT.", {})


def _c3(summary: dict, views: list[int], eps: float) -> dict:
    """C3 (:data:`CLAIMS`): the transformers gain more than Pix2Vox-A from 8 to the most views."""
    iou = summary.get("iou", {})
    hi = max(views) if views else None
    lo = 8 if 8 in views[:-1] else (min(views) if views else None)
    if lo is not None and lo < hi and {"volt", "evolt", "pix2vox_a"} <= set(iou):
        g = {m: iou[m][hi] - iou[m][lo] for m in iou}
        t = min(g["volt"], g["evolt"])
        v = ("holds" if t > g["pix2vox_a"] + eps and t > eps else
             "does not hold" if max(g["volt"], g["evolt"]) <= g["pix2vox_a"] else "not shown (within noise)")
        hi_train = (summary.get("train_views") or [1, 8])[1]
        why = "" if v == "holds" else (
            f" Training used at most {hi_train} views; a model that has not learned to fuse many views gains "
            "little beyond them." if hi_train < hi else
            f" Training drew 1 to {hi_train} views, so the models saw as many views as they are tested on.")
        return _verdict("C3", v, f"IoU gain {lo}→{hi} views: " + ", ".join(
            f"{label(m)} {x:+.3f}" for m, x in g.items()) + f" (noise ±{eps:.3f}; paper: EVolT +0.040, "
            f"Pix2Vox-A +0.004).{why}", {"from": lo, "to": hi, "gain": g, "noise": eps})
    return _verdict("C3", "not measured", "Needs VolT, EVolT and Pix2Vox-A at two view counts.", {})


def _c4(summary: dict) -> dict:
    """C4 (:data:`CLAIMS`): EVolT has 24-36 % of the parameters of Pix2Vox-A and Pix2Vox++/A."""
    p = summary.get("params", {})
    if {"evolt", "pix2vox_a", "pix2vox_pp_a"} <= set(p):
        r = {m: p["evolt"]["paper"] / p[m]["paper"] for m in ("pix2vox_a", "pix2vox_pp_a")}
        small = p["evolt"]["small"] / p["pix2vox_a"]["small"]
        v = "holds" if all(0.24 <= x <= 0.36 for x in r.values()) else "does not hold"
        return _verdict("C4", v, f"paper presets: EVolT / Pix2Vox-A = {r['pix2vox_a']:.1%}, EVolT / "
                                 f"Pix2Vox++/A = {r['pix2vox_pp_a']:.1%} (paper: 25.4 %, 30.1 %). The "
                                 f"small presets trained here are not sized by this rule ({small:.0%}).",
                        {"ratio": r, "ratio_small": small})
    return _verdict("C4", "not measured", "Parameter counts missing.", {})


def _c5(summary: dict, eps: float) -> dict:
    """C5 (:data:`CLAIMS`): VolT degrades with encoder depth and EVolT does not."""
    dep = summary.get("depth", {})
    if {"volt", "evolt"} <= set(dep) and min(len(dep["volt"]), len(dep["evolt"])) > 1:
        def drop(m):
            d = {int(k): x["iou"] for k, x in dep[m].items()}
            return max(d.values()) - d[max(d)], d
        (dv_, iv), (de_, ie) = drop("volt"), drop("evolt")
        v = ("holds" if dv_ > eps and de_ <= eps else "does not hold" if dv_ <= eps or de_ > dv_
             else "partly")
        why = "" if v == "holds" else (" With a fixed step budget deeper encoders are also less trained; the "
                                       "paper's degradation concerns converged models.")
        return _verdict("C5", v, f"IoU by L: VolT {_fmt_curve(iv)}, EVolT {_fmt_curve(ie)}; drop from "
                                 f"best to deepest VolT {dv_:.3f}, EVolT {de_:.3f} (noise ±{eps:.3f})."
                                 f"{why}",
                        {"volt": iv, "evolt": ie, "drop_volt": dv_, "drop_evolt": de_, "noise": eps})
    return _verdict("C5", "not measured", "The depth ablation has fewer than two depths.", {})


def _fmt_curve(d: dict[int, float]) -> str:
    return ", ".join(f"L{k} {x:.3f}" for k, x in sorted(d.items()))


# The paper's ranking on 24-view IoU (Table 2, overall): EVolT > VolT+ > VolT ≈ Pix2Vox++/A > Pix2Vox-A, as
# adjacent pairs (a, relation, b) with the paper's difference a - b.
PAPER_RANKING = (("evolt", ">", "volt_plus"), ("volt_plus", ">", "volt"), ("volt", "≈", "pix2vox_pp_a"),
                 ("pix2vox_pp_a", ">", "pix2vox_a"))


def ranking(summary: dict, pairs: Sequence[tuple[str, str, str]] = PAPER_RANKING) -> list[dict]:
    """Each pair of the paper's ranking at the largest common view count, against the noise ε: ``a > b`` is
    ``reproduced`` when ours differ by more than +ε, ``reversed`` below -ε, else ``within noise``;
    ``a ≈ b`` is ``reproduced`` within ±ε, else ``not reproduced``. ``not measured`` without both runs."""
    from volt3d.paper.plan import paper_table2

    iou, eps = summary.get("iou", {}), tolerance(summary)[0]
    ref = paper_table2()["overall"]
    out = []
    for a, rel, b in pairs:
        row = {"a": a, "relation": rel, "b": b, "paper_d": ref[a][0] - ref[b][0], "noise": eps}
        if a not in iou or b not in iou:
            out.append({**row, "views": None, "d": None, "verdict": "not measured"})
            continue
        v = max(set(iou[a]) & set(iou[b]), key=int)
        d = iou[a][v] - iou[b][v]
        if rel == ">":
            verdict = "reproduced" if d > eps else "reversed" if d < -eps else "within noise"
        else:
            verdict = "reproduced" if abs(d) <= eps else "not reproduced"
        out.append({**row, "views": int(v), "d": d, "verdict": verdict})
    return out


def _status(iou: float | None, priors: dict) -> str:
    """Where a score stands against the shape priors, in words."""
    glob, cat = (priors.get(k, {}).get("iou") for k in ("global", "category"))
    if iou is None or glob is None or cat is None:
        return "unscored"
    if iou <= glob + ASSUMED_TOL:
        return f"at the global mean shape ({iou:.3f}; prior {glob:.3f})"
    if iou <= cat + ASSUMED_TOL:
        return f"at or below the category mean shape ({iou:.3f}; prior {cat:.3f})"
    return f"above the category mean shape ({iou:.3f} against {cat:.3f})"


def changes(summary: dict, previous: dict | None) -> list[dict]:
    """Per claim, the previous run's verdict beside this one's, and a sentence on what changed and why:
    the set-up (steps, data, LR, training views) and the numbers behind each claim, then and now."""
    if not previous or not previous.get("claims"):
        return []
    prev = {c["claim"]: c for c in previous["claims"]}
    pp, np_ = previous.get("plan") or {}, summary.get("plan") or {}
    ptr, ntr = pp.get("train") or {}, np_.get("train") or {}
    n0, n1 = ((x.get("dataset") or {}).get("split", {}).get("train") for x in (previous, summary))
    setup = (f"Then {pp.get('steps')} steps on {n0} "
             f"training objects at LR {ptr.get('lr')} with {ptr.get('n_views_range')} training views; now "
             f"{np_.get('steps')} steps on {n1} at "
             f"LR {ntr.get('lr')} with {ntr.get('n_views_range')}.")
    hi = str(max(summary.get("views") or [24]))

    def at(s: dict, m: str) -> float | None:
        x = (s.get("iou") or {}).get(m) or {}
        return x.get(hi, x.get(int(hi)))

    out = []
    for c in summary.get("claims", []):
        k, before = c["claim"], prev.get(c["claim"], {})
        if k == "C1":
            why = (f"VolT was {_status(at(previous, 'volt'), previous.get('priors') or {})} and is now "
                   f"{_status(at(summary, 'volt'), summary.get('priors') or {})}; EVolT was "
                   f"{_status(at(previous, 'evolt'), previous.get('priors') or {})} and is now "
                   f"{_status(at(summary, 'evolt'), summary.get('priors') or {})}.")
        elif k == "C2":
            d0, d1 = previous.get("divergence") or {}, summary.get("divergence") or {}
            why = "D per layer after the first, " + "; ".join(
                f"{label(m)} then {', '.join(f'{x:.3g}' for x in d0.get(m, [])[1:]) or '–'}, now "
                f"{', '.join(f'{x:.3g}' for x in d1.get(m, [])[1:]) or '–'}" for m in ("evolt", "volt")) + "."
        elif k == "C3":
            g0, g1 = ((x.get("numbers") or {}).get("gain") or {} for x in (before, c))
            both = [m for m in ("evolt", "volt", "pix2vox_a") if m in g0 and m in g1]
            why = (("IoU gain from 8 to 24 views, " + "; ".join(
                f"{label(m)} then {g0[m]:+.3f}, now {g1[m]:+.3f}" for m in both) + ".") if both else
                "Not measured now (it needs VolT, EVolT and Pix2Vox-A).") + (
                f" Training views were {ptr.get('n_views_range')}, now {ntr.get('n_views_range')}.")
        elif k == "C4":
            why = "Parameter counts do not depend on training: unchanged by construction."
        else:
            a0, a1 = ((x.get("numbers") or {}) for x in (before, c))
            nan = float("nan")
            why = (f"drop from the best to the deepest encoder, VolT then {a0.get('drop_volt', nan):.3f}, "
                   f"now {a1.get('drop_volt', nan):.3f}; EVolT then "
                   f"{a0.get('drop_evolt', nan):.3f}, now {a1.get('drop_evolt', nan):.3f}.")
        out.append({"claim": k, "before": before.get("verdict", "not measured"), "now": c["verdict"],
                    "changed": before.get("verdict") != c["verdict"],
                    "text": why + ("" if k == "C4" else " " + setup)})
    return out
