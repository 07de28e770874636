"""Photos with ground truth: the two evaluation sets of docs/photos.md, scored through the user's path.

1. **Real objects on real photographs** (:func:`make_real_set`): views of the real ShapeNet objects of
   an R2N2-layout root (``../shared/data/shapenet-r2n2-real``), each pasted at a random position and
   scale (its longest side ``FILL`` of the frame: about half) onto a random crop of one of the
   photographs bundled with scikit-image (``PHOTOGRAPHS``), saved as RGB JPEG without alpha, with the
   pasted coverage as the ground-truth mask. **Evaluation only**: no training, tuning or checkpoint
   choice of this project reads these photographs or this set.
2. **The procedural photo split** (``volt3d data generate --cameras photo``, :mod:`volt3d.data.procedural
   .photo`): procedural objects from elevation 0–60° in procedural clutter, with voxels.

:func:`score_objects` reconstructs each object from its photos through :meth:`Reconstructor.reconstruct`
(no mask, no alpha: the shipped segmenter cuts the object out) and from the same views as clean renders,
and scores both against the voxels, with the segmentation's mask IoU per view.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from volt3d import metrics
from volt3d.data.binvox import read_binvox
from volt3d.data.procedural import clutter
from volt3d.data.r2n2 import load_split, split_items, voxel_path
from volt3d.fileio import atomic_write_json

PHOTOGRAPHS = ("astronaut", "coffee", "chelsea", "rocket", "camera", "motorcycle_left", "motorcycle_right",
               "clock", "coins", "brick", "grass", "gravel", "hubble_deep_field", "immunohistochemistry")
FILL = (0.4, 0.6)
MANIFEST = "manifest.json"


def photographs() -> dict[str, np.ndarray]:
    """scikit-image's bundled photographs (``PHOTOGRAPHS``) as RGB uint8. For evaluation only."""
    from skimage import data as skdata  # evaluation only: never for training or for choosing

    out = {}
    for name in PHOTOGRAPHS:
        if name.startswith("motorcycle_"):
            left, right, _ = skdata.stereo_motorcycle()
            a = left if name.endswith("left") else right
        else:
            a = getattr(skdata, name)()
        a = np.asarray(a)
        if a.dtype != np.uint8:
            a = (255 * (a - a.min()) / max(float(a.max() - a.min()), 1e-8)).astype(np.uint8)
        out[name] = np.repeat(a[..., None], 3, 2) if a.ndim == 2 else a[..., :3]
    return out


def paste_on_photo(rgba: np.ndarray, photo: np.ndarray, rng: np.random.Generator,
                   fill: tuple[float, float] = FILL) -> tuple[np.ndarray, np.ndarray]:
    """A render (uint8 RGBA) pasted on a random square crop of ``photo`` whose side makes the object's
    longest side ``fill`` of it: (rgb uint8, coverage float32), at the crop's size (at most the photo's
    shorter side; the object is scaled down if the photo is too small)."""
    ys, xs = np.nonzero(rgba[..., 3] > 8)
    longest = max(np.ptp(ys), np.ptp(xs)) + 1
    side = int(min(round(longest / rng.uniform(*fill)), min(photo.shape[:2])))
    obj = clutter.scaled(rgba, min(longest, side * fill[1]))
    top = int(rng.integers(0, photo.shape[0] - side + 1))
    left = int(rng.integers(0, photo.shape[1] - side + 1))
    canvas = photo[top:top + side, left:left + side].astype(np.float32) / 255.0
    oy = int(rng.integers(0, side - obj.shape[0] + 1))
    ox = int(rng.integers(0, side - obj.shape[1] + 1))
    cover = clutter.paste(canvas, obj, oy, ox)
    return (np.clip(canvas, 0, 1) * 255 + 0.5).astype(np.uint8), cover


def make_real_set(real_root: str | Path, out: str | Path, *, views: int = 3, seed: int = 0,
                  quality: int = 90, photos: dict[str, np.ndarray] | None = None,
                  splits: Sequence[str] = ("test",)) -> Path:
    """Write the set of real objects on real photographs under ``out``: ``<tax>-<id>/NN.jpg`` and
    ``NN_mask.png`` for ``views`` random views of each object of ``splits`` of ``real_root``, and
    ``manifest.json``. ``photos`` ({name: RGB uint8}): the photographs, by default scikit-image's
    (:func:`photographs`, evaluation only); other photographs make a development set of the same kind
    (``experiments/photo_proxy.py``)."""
    real_root, out = Path(real_root), Path(out)
    photos = photographs() if photos is None else photos
    if not photos:
        raise ValueError(f"{out}: no photographs to paste the objects on")
    names = sorted(photos)
    rng = np.random.default_rng(seed)
    objects = []
    entries = load_split(real_root / "ShapeNet.json")
    for tax, mid in [item for split in splits for item in split_items(entries, split)]:
        folder = out / f"{tax}-{mid}"
        folder.mkdir(parents=True, exist_ok=True)
        render_dir = real_root / "ShapeNetRendering" / tax / mid / "rendering"
        picked = sorted(int(v) for v in rng.choice(24, views, replace=False))
        entry = {"taxonomy_id": tax, "model_id": mid, "views": picked, "photographs": []}
        for v in picked:
            rgba = np.asarray(Image.open(render_dir / f"{v:02d}.png").convert("RGBA"))
            name = names[int(rng.integers(len(names)))]
            rgb, cover = paste_on_photo(rgba, photos[name], rng)
            Image.fromarray(rgb, "RGB").save(folder / f"{v:02d}.jpg", quality=quality)
            Image.fromarray((cover * 255 + 0.5).astype(np.uint8), "L").save(folder / f"{v:02d}_mask.png")
            entry["photographs"].append(name)
        objects.append(entry)
    atomic_write_json(out / MANIFEST, {"source": str(real_root), "seed": seed, "views": views,
                                       "fill": list(FILL), "jpeg_quality": quality, "objects": objects})
    return out


def mask_iou(predicted: np.ndarray, truth_png: Path) -> float:
    """IoU of a mask (float, any size) at 0.5 against a ground-truth mask file, at the file's size."""
    truth = np.asarray(Image.open(truth_png).convert("L")) > 127
    pred = np.asarray(Image.fromarray((predicted * 255).astype(np.uint8)).resize(truth.shape[::-1])) > 127
    return float((pred & truth).sum() / max((pred | truth).sum(), 1))


def score_objects(reconstructor, objects: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per object ({"taxonomy_id", "photos": [jpg paths], "masks": [png paths], "clean": [png paths],
    "voxels": path}): IoU at the reconstructor's threshold and F-Score@1 % from the photos and from
    the clean views, and the mean mask IoU of the segmentation of its photos; ``iou_photo_true_masks``:
    the photos with their true masks given (``--mask``), which parts the segmentation's cost from the
    camera's."""
    from volt3d.images import ImageError

    rows = []
    thr = reconstructor.threshold
    for obj in objects:
        gt = read_binvox(obj["voxels"]).occupancy
        clean = reconstructor.reconstruct(obj["clean"])
        row = {"taxonomy_id": obj["taxonomy_id"], "model_id": obj.get("model_id"),
               "iou_clean": float(metrics.iou(clean, gt, [thr])[0]),
               "fscore_clean": float(metrics.fscore(clean >= thr, gt > 0.5)),
               "iou_photo_true_masks": _with_true_masks(reconstructor, obj, gt)}
        try:
            views = reconstructor.prepare(obj["photos"], warn=False)
        except ImageError as e:  # the user gets no reconstruction: it scores 0
            rows.append({**row, "iou_photo": 0.0, "fscore_photo": 0.0, "mask_iou": 0.0, "error": str(e),
                         "mask_sources": [], "unsure": len(obj["photos"])})
            continue
        probs = reconstructor.predict(reconstructor.model_input(views))
        masks = [mask_iou(v.mask, Path(m)) for v, m in zip(views, obj["masks"], strict=True)]
        rows.append({**row, "iou_photo": float(metrics.iou(probs, gt, [thr])[0]),
                     "fscore_photo": float(metrics.fscore(probs >= thr, gt > 0.5)),
                     "mask_iou": float(np.mean(masks)),
                     "mask_sources": sorted({v.mask_source for v in views}),
                     "unsure": sum(v.warning is not None for v in views)})
    return rows


def _with_true_masks(reconstructor, obj: dict[str, Any], gt: np.ndarray) -> float:
    """IoU of the reconstruction from the photos given their true masks; 0 where the tool refuses them."""
    from volt3d.images import ImageError

    try:
        probs = reconstructor.reconstruct(obj["photos"], obj["masks"])
    except ImageError:
        return 0.0
    return float(metrics.iou(probs, gt, [reconstructor.threshold])[0])


def real_set_objects(set_dir: str | Path, real_root: str | Path | None = None) -> list[dict[str, Any]]:
    """The objects of a set written by :func:`make_real_set`, in the form :func:`score_objects` takes."""
    set_dir = Path(set_dir)
    manifest = json.loads((set_dir / MANIFEST).read_text())
    root = Path(real_root or manifest["source"])
    out = []
    for o in manifest["objects"]:
        folder = set_dir / f"{o['taxonomy_id']}-{o['model_id']}"
        render_dir = root / "ShapeNetRendering" / o["taxonomy_id"] / o["model_id"] / "rendering"
        out.append({"taxonomy_id": o["taxonomy_id"], "model_id": o["model_id"],
                    "photos": [folder / f"{v:02d}.jpg" for v in o["views"]],
                    "masks": [folder / f"{v:02d}_mask.png" for v in o["views"]],
                    "clean": [render_dir / f"{v:02d}.png" for v in o["views"]],
                    "voxels": voxel_path(root, o["taxonomy_id"], o["model_id"])})
    return out


def photo_split_objects(photo_root: str | Path, r2n2_root: str | Path | None = None, *, views: int = 24,
                        per_category: int | None = None, split: str = "test") -> list[dict[str, Any]]:
    """The ``split`` objects of a photo-camera root (``per_category`` first of each category), their first
    ``views`` photos; "clean" is the same object's R2N2-camera views from ``r2n2_root`` (the same
    generator and seed with ``--cameras r2n2``) when given, else its own framed photo-camera renders."""
    photo_root = Path(photo_root)
    out, seen = [], {}
    for tax, mid in split_items(load_split(photo_root / "ShapeNet.json"), split):
        seen[tax] = seen.get(tax, 0) + 1
        if per_category is not None and seen[tax] > per_category:
            continue
        folder = photo_root / "ShapeNetRendering" / tax / mid
        clean_root = Path(r2n2_root) if r2n2_root is not None else photo_root
        clean = clean_root / "ShapeNetRendering" / tax / mid / "rendering"
        out.append({"taxonomy_id": tax, "model_id": mid,
                    "photos": [folder / "photos" / f"{v:02d}.jpg" for v in range(views)],
                    "masks": [folder / "photos" / f"{v:02d}_mask.png" for v in range(views)],
                    "clean": [clean / f"{v:02d}.png" for v in range(views)],
                    "voxels": voxel_path(photo_root, tax, mid)})
    return out


def summary(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Means over objects of every figure of :func:`score_objects`."""
    keys = ("iou_photo", "iou_clean", "fscore_photo", "fscore_clean", "mask_iou")
    out = {k: float(np.mean([r[k] for r in rows])) for k in keys}
    if all("iou_photo_true_masks" in r for r in rows):
        out["iou_photo_true_masks"] = float(np.mean([r["iou_photo_true_masks"] for r in rows]))
    out["photo_over_clean"] = out["iou_photo"] / max(out["iou_clean"], 1e-8)
    out["objects"] = len(rows)
    out["unsure_views"] = int(sum(r["unsure"] for r in rows))
    out["refused"] = sum("error" in r for r in rows)
    return out
