"""``volt3d analyze``: the paper's analysis figures for one or more trained models.

For each model (VolT and EVolT side by side, as the paper does), on the same random test objects:

- ``divergence.png`` (Fig. 5): view divergence D (Eq. "Dis") per encoder layer, per object and as
  mean ± std, one line per model; heads are averaged before D (see ``metrics.layer_divergence``).
- ``divergence_kde.png`` (supplement, Eq. "D"): per layer, the Gaussian KDE (Scott's bandwidth) of
  the per-row terms D_m^i over N_object objects × N_view views.
- ``attention.png`` (Fig. 4): the head-averaged view-to-view score matrix of every encoder layer
  for one object, one row per model.
- ``views.png``: overall IoU and F-Score@1% against the number of views, from evaluation results.
- ``qualitative.png``: one row per object; an input view, the ground truth and each model's
  prediction from the first 12, 18 and 24 views, rendered as shaded voxels.

and ``analysis.json`` with the numbers behind them. Defaults follow the paper: 100 objects,
24 views. Models that return no encoder attention (the CNN baselines) appear only in the
qualitative and view-count figures. Figures use matplotlib's object API (``Figure``, no pyplot),
so no backend is selected and no display is needed.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import torch
import torch.nn as nn
from matplotlib.figure import Figure
from tqdm.auto import tqdm

from volt3d import metrics
from volt3d.report import display_name, find_evaluation

Model = tuple[str, nn.Module, dict]  # (label, model, checkpoint meta)


def load_models(checkpoints: Sequence[str | os.PathLike], map_location: str = "cpu") -> list[Model]:
    """``(label, model, meta)`` for each checkpoint; labels are the paper's names, made unique."""
    from volt3d.checkpoint import load_model

    out, taken = [], set()
    for path in checkpoints:
        model, meta = load_model(path, map_location=map_location)
        label = display_name(meta.get("model", {}))
        while label in taken:
            label += "'"
        taken.add(label)
        out.append((label, model, {**meta, "checkpoint": str(path)}))
    return out


def model_dataset(root, model: nn.Module, meta: dict, *, split_file=None, split: str = "test",
                  n_views: int = 24, categories=None):
    """The evaluation dataset for one model: first ``n_views`` renders, its own preprocessing.
    ``split_file`` defaults to ``root/ShapeNet.json`` if present, else the packaged standard split."""
    from volt3d.config import apply_overrides
    from volt3d.data.r2n2 import ShapeNetR2N2
    from volt3d.data.transforms import Preprocess, PreprocessConfig

    if split_file is None and (Path(root) / "ShapeNet.json").is_file():
        split_file = Path(root) / "ShapeNet.json"
    cfg = apply_overrides(PreprocessConfig(), meta.get("preprocess") or {})
    size = getattr(model, "input_size", cfg.input_size)
    if cfg.input_size != size:
        cfg = apply_overrides(cfg, {"input_size": size})
    return ShapeNetR2N2(root, split_file=split_file, split=split, n_views=n_views, view_selection="first",
                        preprocess=Preprocess(cfg, train=False), categories=categories)


def _forward(model: nn.Module, images: torch.Tensor) -> tuple[torch.Tensor, dict]:
    try:
        out = model(images, return_attention=True)
    except TypeError:  # a model without the keyword: no attention to analyse
        return model(images), {}
    return out if isinstance(out, tuple) else (out, {})


@torch.inference_mode()
def collect(model: nn.Module, dataset, indices: Sequence[int], *, n_views: int = 24, batch_size: int = 4,
            device: str | torch.device = "cpu", threshold: float = 0.3,
            progress: str | None = None) -> dict[str, Any]:
    """Run ``model`` on objects ``indices`` at ``n_views`` views and gather the analysis inputs;
    ``progress``: the label of a progress bar over the objects (None: no bar).

    Returns ``terms`` (L, K, M) per-row D_m (head-averaged; None without encoder attention),
    ``D`` (L, K), ``example`` (L, M, M) head-averaged scores of the first object, and ``iou``
    (K,) at ``threshold``.
    """
    model = model.to(device).eval()
    terms, example, ious = [], None, []
    bar = tqdm(total=len(indices), desc=progress, unit="object", disable=progress is None, leave=False)
    for start in range(0, len(indices), batch_size):
        items = [dataset[(int(i), n_views)] for i in indices[start:start + batch_size]]
        bar.update(len(items))
        images = torch.stack([it["images"] for it in items]).to(device)
        logits, attn = _forward(model, images)
        gt = torch.stack([it["voxels"] for it in items])
        ious.append(metrics.iou_batch(torch.sigmoid(logits.float()), gt, thresholds=(threshold,))[:, 0])
        enc = attn.get("encoder") or []
        if enc:
            terms.append(metrics.layer_divergence_terms(enc))
            if example is None:
                example = np.stack([a[0].float().mean(0).cpu().numpy() for a in enc])
    bar.close()
    t = np.concatenate(terms, axis=1) if terms else None
    return {"terms": t, "D": None if t is None else t.mean(-1), "example": example,
            "iou": np.concatenate(ious)}


@torch.inference_mode()
def predict(model: nn.Module, dataset, index: int, views: Sequence[int],
            device: str | torch.device = "cpu") -> dict[int, np.ndarray]:
    """Occupancy probabilities (32, 32, 32) of object ``index`` from its first v views, for each v."""
    item = dataset[(int(index), max(views))]
    images = item["images"][None].to(device)
    return {v: torch.sigmoid(_forward(model, images[:, :v])[0][0].float()).cpu().numpy() for v in views}


def render_voxels(grid, size: int = 160, azim: float = 45.0, elev: float = 25.0,
                  color=(0.45, 0.62, 0.85)) -> np.ndarray:
    """Shaded orthographic render of a binary grid (32, 32, 32) [x, y, z], +Y up -> RGB (size, size, 3).

    Hand-written z-buffer (matplotlib's ``voxels`` takes seconds per grid): every exposed face that
    looks at the camera is sampled densely, projected, and the nearest sample per pixel is kept,
    shaded by its face normal (Lambert) with darkened face borders. Framing is the whole grid, so
    renders of one object are comparable.
    """
    g = np.asarray(grid) > 0.5
    n = g.shape[0]
    img = np.ones((size, size, 3))
    if not g.any():
        return img
    a, e = np.radians(azim), np.radians(elev)
    view = np.array([np.cos(e) * np.sin(a), np.sin(e), np.cos(e) * np.cos(a)])  # towards the camera
    right = np.cross([0.0, 1.0, 0.0], view)
    right /= np.linalg.norm(right)
    up = np.cross(view, right)
    light = view + 0.6 * up - 0.4 * right
    light /= np.linalg.norm(light)
    scale = 0.96 * size / (n * np.sqrt(3))
    k = int(np.ceil(scale * 1.6)) + 1
    s = (np.arange(k) + 0.5) / k - 0.5
    su, sv = [x.ravel() for x in np.meshgrid(s, s)]
    border = (np.abs(su) > 0.5 - 0.7 / k) | (np.abs(sv) > 0.5 - 0.7 / k)
    padded = np.pad(g, 1)
    pts, shade = [], []
    for axis in range(3):
        for sign in (-1, 1):
            normal = np.zeros(3)
            normal[axis] = sign
            if normal @ view <= 0:
                continue
            exposed = g & ~np.roll(padded, -sign, axis)[1:-1, 1:-1, 1:-1]
            centres = np.argwhere(exposed) - (n - 1) / 2 + normal / 2  # (F, 3)
            t1, t2 = np.eye(3)[[i for i in range(3) if i != axis]]
            p = centres[:, None] + su[None, :, None] * t1 + sv[None, :, None] * t2  # (F, k², 3)
            pts.append(p.reshape(-1, 3))
            lam = 0.35 + 0.65 * max(normal @ light, 0.0)
            shade.append(np.tile(np.where(border, 0.75 * lam, lam), len(centres)))
    p, shade = np.concatenate(pts), np.concatenate(shade)
    u = np.clip(((p @ right) * scale + size / 2).astype(int), 0, size - 1)
    v = np.clip((size / 2 - (p @ up) * scale).astype(int), 0, size - 1)
    pix = v * size + u
    order = np.lexsort((-(p @ view), pix))  # per pixel, nearest first
    first = order[np.r_[True, pix[order][1:] != pix[order][:-1]]]
    img.reshape(-1, 3)[pix[first]] = shade[first, None] * np.asarray(color)
    return img


def _colors(labels):
    return {lab: matplotlib.colormaps["tab10"](i % 10) for i, lab in enumerate(labels)}


def plot_divergence(d: dict[str, np.ndarray], path: Path) -> None:
    """Fig. 5: per-object D per layer (left) and mean ± std per layer (right); d: label -> (L, K)."""
    fig = Figure(figsize=(10, 3.8))
    ax0, ax1 = fig.subplots(1, 2)
    colors = _colors(d)
    rng = np.random.default_rng(0)
    for i, (lab, D) in enumerate(d.items()):
        layers = np.arange(1, len(D) + 1)
        off = (i - (len(d) - 1) / 2) * 0.15
        for li, row in zip(layers, D, strict=True):
            ax0.scatter(li + off + rng.uniform(-0.05, 0.05, len(row)), row, s=6, alpha=0.5, color=colors[lab],
                        label=lab if li == 1 else None)
        ax1.errorbar(layers, D.mean(1), yerr=D.std(1), marker="o", capsize=3, color=colors[lab], label=lab)
    k = next(iter(d.values())).shape[1]
    for ax, title in ((ax0, f"D per object ({k} objects)"), (ax1, "mean ± std")):
        ax.set_xlabel("encoder layer")
        ax.set_xticks(np.arange(1, max(len(D) for D in d.values()) + 1))
        ax.set_ylabel("D")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def plot_kde(terms: dict[str, np.ndarray], path: Path) -> None:
    """Supplement figure: KDE of the per-row terms D_m^i per layer; terms: label -> (L, K, M)."""
    n_layers = max(len(t) for t in terms.values())
    cols = min(3, n_layers)
    rows = -(-n_layers // cols)
    fig = Figure(figsize=(3.6 * cols, 2.8 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    hi = max(float(t.max()) for t in terms.values())
    grid = np.linspace(0, hi * 1.15 if hi > 0 else 1e-3, 400)
    colors = _colors(terms)
    for li in range(rows * cols):
        ax = axes.flat[li]
        if li >= n_layers:
            ax.axis("off")
            continue
        for lab, t in terms.items():
            if li < len(t):
                ax.plot(grid, metrics.kde(t[li].ravel(), grid), color=colors[lab], label=lab)
        ax.set_title(f"Layer {li + 1}")
        ax.set_xlabel("D")
        ax.grid(alpha=0.3)
    axes.flat[0].set_ylabel("density")
    axes.flat[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def plot_attention(examples: dict[str, np.ndarray], path: Path, title: str = "") -> None:
    """Fig. 4: head-averaged (M, M) scores of each encoder layer, one row per model."""
    n_layers = max(len(x) for x in examples.values())
    fig = Figure(figsize=(2.6 * n_layers, 2.6 * len(examples)))
    axes = fig.subplots(len(examples), n_layers, squeeze=False)
    for r, (lab, mats) in enumerate(examples.items()):
        for li in range(n_layers):
            ax = axes[r, li]
            ax.set_xticks([])
            ax.set_yticks([])
            if li < len(mats):
                im = ax.imshow(mats[li], cmap="viridis", vmin=0, vmax=float(mats.max()))
            if r == 0:
                ax.set_title(f"Layer {li + 1}")
            if li == 0:
                ax.set_ylabel(lab)
        fig.colorbar(im, ax=list(axes[r]), fraction=0.02)
    fig.suptitle(title)
    fig.savefig(path, dpi=120)


def view_curves(evaluation: dict) -> dict[str, list]:
    """``{"views", "iou", "fscore"}`` (ascending view counts) from an evaluation result."""
    per_view = evaluation["per_view"]
    v = sorted(per_view, key=int)
    return {"views": [int(x) for x in v], "iou": [per_view[x].get("iou") for x in v],
            "fscore": [per_view[x].get("fscore") for x in v]}


def plot_views(curves: dict[str, dict], path: Path, iou_references: dict[str, float] | None = None) -> None:
    """Overall IoU and F-Score@1% against the number of views, one line per model; ``iou_references``
    {label: IoU} draws dashed horizontal lines on the IoU panel (e.g. shape priors that ignore the images)."""
    fig = Figure(figsize=(10, 3.6))
    axes = fig.subplots(1, 2)
    colors = _colors(curves)
    for ax, key, name in ((axes[0], "iou", "IoU"), (axes[1], "fscore", "F-Score@1%")):
        for lab, c in curves.items():
            ax.plot(c["views"], c[key], marker="o", color=colors[lab], label=lab)
        for k, (lab, y) in enumerate((iou_references or {}).items() if key == "iou" else ()):
            ax.axhline(y, color="0.35", linestyle=("--", ":", "-.")[k % 3], linewidth=1.2, label=lab)
        ax.set_xlabel("number of views")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def plot_qualitative(rows: list[dict], path: Path, views: Sequence[int]) -> None:
    """One row per object: input view, ground truth, then each model's prediction at each view count.

    rows: ``{"name", "input" (H, W, 3), "gt" (32³), "pred": {label: {v: binary (32³)}}}``.
    """
    labels = list(rows[0]["pred"])
    cols = 2 + len(labels) * len(views)
    fig = Figure(figsize=(1.9 * cols, 2.0 * len(rows)))
    axes = fig.subplots(len(rows), cols, squeeze=False)
    for r, row in enumerate(rows):
        panels = [("input view", row["input"]), ("ground truth", render_voxels(row["gt"]))]
        panels += [(f"{lab}\n{v} view{'s' * (v != 1)}", render_voxels(row["pred"][lab][v]))
               for lab in labels for v in views]
        for c, (title, im) in enumerate(panels):
            ax = axes[r, c]
            ax.imshow(im)
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(title, fontsize=8)
        axes[r, 0].set_ylabel(row["name"], fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _input_view(root, taxonomy_id: str, model_id: str) -> np.ndarray:
    from volt3d.data.r2n2 import read_png_rgba, rendering_dir, rendering_names

    d = rendering_dir(root, taxonomy_id, model_id)
    rgba = read_png_rgba(d / rendering_names(d)[0], size=None).astype(np.float64) / 255
    return rgba[..., :3] * rgba[..., 3:] + (1 - rgba[..., 3:])


def analyze(models: Sequence[Model], data_root, out_dir, *, split_file=None, split: str = "test",
            n_objects: int = 100, n_views: int = 24, seed: int = 0,
            evaluations: dict[str, dict] | None = None,
            qualitative_objects: int = 3, qualitative_views: Sequence[int] = (12, 18, 24),
            batch_size: int = 4, device: str | torch.device = "cpu", categories=None,
            progress: bool = False) -> dict[str, Any]:
    """Write the figures and ``analysis.json`` (see the module docstring) into ``out_dir``; return the JSON.
    ``progress``: a progress bar per model and one for the qualitative figure.

    ``models``: ``(label, model, meta)``; meta gives ``preprocess``, ``threshold`` (default 0.3) and
    ``checkpoint``. ``evaluations``: label -> evaluation result for ``views.png``. The same
    ``n_objects`` random test objects (``seed``) are used for every model.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    datasets = {lab: model_dataset(data_root, m, meta, split_file=split_file, split=split, n_views=n_views,
                                   categories=categories) for lab, m, meta in models}
    first = next(iter(datasets.values()))
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(len(first), size=min(n_objects, len(first)), replace=False))
    objects = [dict(zip(("taxonomy_id", "model_id"), first.items[i], strict=True)) for i in idx]
    result: dict[str, Any] = {"data_root": str(data_root), "split": split, "n_views": n_views, "seed": seed,
                              "n_objects": len(idx), "objects": objects, "models": {}, "figures": []}
    d, terms, examples = {}, {}, {}
    for lab, model, meta in models:
        thr = float(meta.get("threshold", 0.3))
        c = collect(model, datasets[lab], idx, n_views=n_views, batch_size=batch_size, device=device,
                    threshold=thr, progress=f"{lab} @{n_views} views" if progress else None)
        entry = {"model": meta.get("model", getattr(model, "volt3d_spec", {})),
                 "checkpoint": meta.get("checkpoint"), "threshold": thr,
                 "iou_mean": float(c["iou"].mean()), "divergence": None}
        if c["D"] is not None:
            d[lab], terms[lab], examples[lab] = c["D"], c["terms"], c["example"]
            entry["divergence"] = {"mean": c["D"].mean(1).tolist(), "std": c["D"].std(1).tolist(),
                                   "row_terms_mean": c["terms"].mean((1, 2)).tolist(),
                                   "row_terms_std": c["terms"].std((1, 2)).tolist(),
                                   "per_object": c["D"].T.tolist()}
        result["models"][lab] = entry
    if d:
        plot_divergence(d, out / "divergence.png")
        plot_kde(terms, out / "divergence_kde.png")
        o = objects[0]
        plot_attention(examples, out / "attention.png",
                       f"{o['taxonomy_id']}/{o['model_id']}, {n_views} views")
        result["attention_object"] = o
        result["figures"] += ["divergence.png", "divergence_kde.png", "attention.png"]
    curves = {lab: view_curves(ev) for lab, ev in (evaluations or {}).items()}
    if curves:
        plot_views(curves, out / "views.png")
        result["figures"].append("views.png")
        for lab, c in curves.items():
            result["models"].setdefault(lab, {})["per_view"] = c
    views = [v for v in qualitative_views if v <= n_views]
    if qualitative_objects > 0 and views:
        rows = []
        for i in tqdm(idx[:qualitative_objects], desc="qualitative", unit="object", leave=False,
                      disable=not progress):
            t, m = first.items[i]
            item = first[(int(i), 1)]
            pred = {lab: {v: p >= float(meta.get("threshold", 0.3))
                          for v, p in predict(model, datasets[lab], i, views, device).items()}
                    for lab, model, meta in models}
            rows.append({"name": f"{t}/{m}", "input": _input_view(data_root, t, m),
                         "gt": item["voxels"].numpy(), "pred": pred})
        plot_qualitative(rows, out / "qualitative.png", views)
        result["figures"].append("qualitative.png")
    (out / "analysis.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def analysis_dir(checkpoints: Sequence[str | os.PathLike]) -> Path:
    """Where ``volt3d analyze`` writes by default: ``RUN/analysis`` beside ``RUN/eval`` for one checkpoint
    (``runs/pretrained/NAME/analysis`` for a shipped model), ``./analysis`` for several."""
    from volt3d.evaluation import eval_dir

    if len(checkpoints) == 1:
        return eval_dir(checkpoints[0]).parent / "analysis"
    return Path("analysis")


def analyze_checkpoints(checkpoints: Sequence[str | os.PathLike], data_root, out_dir=None, *,
                        eval_json: Sequence[str | os.PathLike] | None = None, device: str = "auto",
                        **kwargs) -> dict[str, Any]:
    """The ``volt3d analyze`` backend: load checkpoints, find their evaluations, run :func:`analyze`.

    ``out_dir``: default :func:`analysis_dir`. ``eval_json``: one evaluation JSON per checkpoint;
    otherwise the newest one in the checkpoint's run directory (the first parent holding
    ``metrics.jsonl`` or ``config.json``) is used, if any. ``device``: see
    ``volt3d.distributed.pick_device``.
    """
    from volt3d.distributed import resolve_device

    device = resolve_device(device)
    out_dir = analysis_dir(checkpoints) if out_dir is None else out_dir
    models = load_models(checkpoints, map_location=device)
    if eval_json is not None and len(eval_json) != len(models):
        raise ValueError(f"analyze: {len(eval_json)} evaluation files for {len(models)} checkpoints")
    evaluations = {}
    for i, (lab, _, meta) in enumerate(models):
        path = Path(eval_json[i]) if eval_json is not None else None
        if path is None:
            ck = Path(meta["checkpoint"]).resolve()
            run = next((p for p in [ck, *ck.parents] if (p / "metrics.jsonl").is_file()
                        or (p / "config.json").is_file()), None)
            path = find_evaluation(run) if run is not None else None
        if path is not None:
            evaluations[lab] = json.loads(Path(path).read_text())
    return analyze(models, data_root, out_dir, evaluations=evaluations, device=device, **kwargs)
