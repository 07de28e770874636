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
qualitative and view-count figures. :mod:`volt3d.plots` draws the figures.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn
from tqdm.auto import tqdm

from volt3d import metrics
from volt3d.plots import plot_attention, plot_divergence, plot_kde, plot_qualitative, plot_views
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


def view_curves(evaluation: dict) -> dict[str, list]:
    """``{"views", "iou", "fscore"}`` (ascending view counts) from an evaluation result."""
    per_view = evaluation["per_view"]
    v = sorted(per_view, key=int)
    return {"views": [int(x) for x in v], "iou": [per_view[x].get("iou") for x in v],
            "fscore": [per_view[x].get("fscore") for x in v]}


def input_view(root, taxonomy_id: str, model_id: str) -> np.ndarray:
    """The object's first rendering over a white background, RGB floats in [0, 1] (H, W, 3)."""
    from volt3d.data.r2n2 import read_png_rgba, rendering_dir, rendering_names

    d = rendering_dir(root, taxonomy_id, model_id)
    rgba = read_png_rgba(d / rendering_names(d)[0], size=None).astype(np.float64) / 255
    return rgba[..., :3] * rgba[..., 3:] + (1 - rgba[..., 3:])


@contextlib.contextmanager
def _nothing_left_on_failure(out: Path):
    """Make directory ``out`` for the block; when the block fails, remove the files it wrote there and the
    directories made for it, so that a failed analysis leaves nothing behind."""
    made = [p for p in (out, *out.parents) if not p.exists()]  # deepest first
    before = set(out.iterdir()) if out.is_dir() else set()
    out.mkdir(parents=True, exist_ok=True)
    try:
        yield out
    except BaseException:
        for p in set(out.iterdir()) - before:
            if p.is_file():
                p.unlink()
        for d in made:
            try:
                d.rmdir()
            except OSError:
                break
        raise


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
    ``n_objects`` random test objects (``seed``) are used for every model. ValueError for a count below 1
    (``n_objects``, ``n_views``, ``batch_size``) before anything is read or made; a failure leaves nothing
    behind (the files written so far and the directories made for ``out_dir`` are removed).
    """
    for name, value in (("n_objects", n_objects), ("n_views", n_views), ("batch_size", batch_size)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise ValueError(f"analyze: {name} must be an integer >= 1, found {value!r}")
    if not models:
        raise ValueError("analyze: no models given: expected one or more (label, model, meta)")
    datasets = {lab: model_dataset(data_root, m, meta, split_file=split_file, split=split, n_views=n_views,
                                   categories=categories) for lab, m, meta in models}
    first = next(iter(datasets.values()))
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(len(first), size=min(n_objects, len(first)), replace=False))
    objects = [dict(zip(("taxonomy_id", "model_id"), first.items[i], strict=True)) for i in idx]
    result: dict[str, Any] = {"data_root": str(data_root), "split": split, "n_views": n_views, "seed": seed,
                              "n_objects": len(idx), "objects": objects, "models": {}, "figures": []}
    with _nothing_left_on_failure(Path(out_dir)) as out:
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
                rows.append({"name": f"{t}/{m}", "input": input_view(data_root, t, m),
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
