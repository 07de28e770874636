"""Shape priors that ignore the images: the floor a reconstruction has to clear to show it read the views.

- global mean shape: the mean occupancy of every training grid, one prediction for every object;
- category mean shape: the mean occupancy of the training grids of the object's own category (the
  category is given, which no model here is told).

Each prior is thresholded like a model (the threshold chosen on val by the sample-weighted mean IoU,
applied to test; from a finer grid than the models', which can only make the prior stronger) and scored
by the same IoU (:func:`volt3d.metrics.iou_batch`). A system at or below the category prior has at most
recognised the category.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from volt3d import metrics
from volt3d.data.binvox import read_binvox
from volt3d.data.r2n2 import load_split, split_items, voxel_path

PRIOR_THRESHOLDS = tuple(round(0.05 * k, 2) for k in range(1, 20))  # 0.05 ... 0.95
PRIOR_NAMES = {"global": "global mean shape", "category": "category mean shape (category given)"}


def _grids(root: Path, entries: list[dict], split: str) -> tuple[list[str], np.ndarray]:
    items = split_items(entries, split)
    grids = np.stack([read_binvox(voxel_path(root, t, m)).occupancy for t, m in items]) if items else None
    return [t for t, _ in items], grids


def prior_baselines(data_root: str | Path, thresholds: tuple[float, ...] = PRIOR_THRESHOLDS,
                    split_file: str | Path | None = None,
                    eval_root: str | Path | None = None) -> dict[str, Any]:
    """{"global" | "category": {"threshold", "val_iou", "iou" (test, sample-weighted), "iou_class_mean",
    "per_category": {taxonomy_id: iou}}} for the R2N2-layout root ``data_root`` and its ``ShapeNet.json``
    (or ``split_file``: the means come from its train objects, the threshold from its val objects).
    ``eval_root``: score those priors on the test objects of another root instead (e.g. real objects)."""
    root = Path(data_root)
    split_file = Path(split_file) if split_file is not None else root / "ShapeNet.json"
    entries = load_split(split_file)
    grids = {s: _grids(root, entries, s) for s in ("train", "val", "test")}
    if eval_root is not None:
        grids["test"] = _grids(Path(eval_root), load_split(Path(eval_root) / "ShapeNet.json"), "test")
    tax_train, train = grids["train"]
    if train is None or grids["val"][1] is None or grids["test"][1] is None:
        raise ValueError(f"{split_file}: the priors need train, val and test objects")
    ids = np.asarray(tax_train)
    overall = train.mean(0)
    means = {"global": {}, "category": {t: train[ids == t].mean(0) for t in set(ids)}}
    out = {}
    for name, mean in means.items():
        def predict(tax: list[str], _mean=mean) -> np.ndarray:  # a category without training objects: global
            return np.stack([_mean.get(t, overall) for t in tax]).astype(np.float32)

        val_ious = metrics.iou_batch(predict(grids["val"][0]), grids["val"][1], thresholds)
        t = metrics.choose_threshold(val_ious, thresholds)
        tax_test, test = grids["test"]
        test_iou = metrics.iou_batch(predict(tax_test), test, [t])[:, 0]
        s = metrics.summarize(test_iou, tax_test)
        out[name] = {"threshold": t, "val_iou": float(val_ious.mean(0).max()), "iou": s["overall"],
                     "iou_class_mean": s["class_mean"],
                     "per_category": {c: d["mean"] for c, d in s["per_category"].items()}}
    return out
