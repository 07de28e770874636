"""``volt3d data gap``: the procedural-to-real domain gap, measured per object and per category.

Each statistic is a pure function of an object's renders or voxels. The image figures follow the
definitions behind the table of real R2N2 renders in ``../shared/data/README.md``, so the numbers
compare with it: an *object pixel* has alpha > 0, an *opaque* pixel alpha = 255, grey is
0.299 R + 0.587 G + 0.114 B (0-255), and an object's figure is the mean over its views.

Image (per view, then averaged over the object's views):
    side_px         longest side of the bounding box of the object pixels, px (of 137)
    coverage        object pixels / all pixels
    grey_mean       mean grey of the opaque pixels
    grey_std        std of the grey of the opaque pixels (shading spread inside the object)
    colour_fraction opaque pixels whose channel spread max(RGB) - min(RGB) exceeds 20
    texture         mean |grad grey| (central differences, grey levels / px) over opaque pixels whose
                    four neighbours are opaque too: shading and texture, not the silhouette edge
    partial_alpha   pixels with 0 < alpha < 255 / object pixels (antialiased edge)
Silhouette (the mask alpha >= 128):
    compactness     perimeter² / (4π area): about 1.1 for a disc, large for thin or ragged outlines
    solidity        area / area of its convex hull: 1 for convex shapes, low for legs, wings, holes
Voxels (32³ occupancy):
    occupancy       occupied / all voxels
    extent_x/y/z    span of the occupied voxels along each axis / grid side (y is up)
    thin_fraction   occupied voxels removed by one binary erosion (6-neighbourhood) / occupied:
                    1 for parts one voxel thick, small for bulky solids

The scale of a difference is the *real range*: max - min of the statistic over the real objects
(what real data spans across categories; with one real object per category there is no range
within one). A difference is *large* when it reaches ``LARGE_FRACTION`` (half) of the real range,
and the real object is *uncovered* when its value lies outside the range of the procedural objects
of its category (the generator makes nothing like it in that respect).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage
from skimage.measure import perimeter, regionprops

from volt3d.data.binvox import read_binvox
from volt3d.data.check import default_split_file
from volt3d.data.r2n2 import load_split, read_png_rgba, rendering_dir, rendering_names, voxel_path

COLOUR_SPREAD = 20
LARGE_FRACTION = 0.5
SILHOUETTE_ALPHA = 128
_GREY = np.array([0.299, 0.587, 0.114])
IMAGE_STATS = ("side_px", "coverage", "grey_mean", "grey_std", "colour_fraction", "texture", "partial_alpha")
SILHOUETTE_STATS = ("compactness", "solidity")
VOXEL_STATS = ("occupancy", "extent_x", "extent_y", "extent_z", "thin_fraction")
STATS = IMAGE_STATS + SILHOUETTE_STATS + VOXEL_STATS
LABELS = {
    "side_px": "bbox longest side, px", "coverage": "coverage", "grey_mean": "grey mean (opaque)",
    "grey_std": "grey std (opaque)", "colour_fraction": "coloured fraction", "texture": "texture |∇grey|",
    "partial_alpha": "partial-alpha fraction", "compactness": "silhouette P²/4πA",
    "solidity": "silhouette solidity", "occupancy": "voxel occupancy", "extent_x": "extent x",
    "extent_y": "extent y (up)", "extent_z": "extent z", "thin_fraction": "thin fraction (1 erosion)",
}


def _nan_mean(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per-view weighted mean over (H, W); NaN for a view with no weight."""
    total = weights.sum(axis=(1, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, (values * weights).sum(axis=(1, 2)) / total, np.nan)


def image_stats(views: np.ndarray) -> dict[str, np.ndarray]:
    """Image statistics of renders uint8 (V, H, W, 4), straight alpha -> {name: (V,)} (module docstring).

    A view without object (or opaque) pixels gives NaN for the figures it has no pixels for.
    """
    views = np.asarray(views)
    if views.ndim != 4 or views.shape[-1] != 4:
        raise ValueError(f"views must be uint8 (V, H, W, 4) RGBA, found shape {views.shape}")
    rgb, alpha = views[..., :3].astype(np.float64), views[..., 3]
    obj, opaque = alpha > 0, alpha == 255
    rows, cols = obj.any(axis=2), obj.any(axis=1)

    def span(hit: np.ndarray) -> np.ndarray:
        first, last = hit.argmax(axis=1), hit.shape[1] - hit[:, ::-1].argmax(axis=1)
        return np.where(hit.any(axis=1), last - first, 0)

    side = np.maximum(span(rows), span(cols)).astype(np.float64)
    n_obj = obj.sum(axis=(1, 2))
    grey = rgb @ _GREY
    grey_mean = _nan_mean(grey, opaque)
    grey_sq = _nan_mean(grey**2, opaque)
    coloured = (rgb.max(axis=-1) - rgb.min(axis=-1)) > COLOUR_SPREAD
    cross = ndimage.generate_binary_structure(2, 1)[None]  # erode each view alone, never across views
    interior = ndimage.binary_erosion(opaque, structure=cross, border_value=0)
    gy, gx = np.gradient(grey, axis=(1, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        partial = np.where(n_obj > 0, (obj & ~opaque).sum(axis=(1, 2)) / n_obj, np.nan)
    return {
        "side_px": np.where(n_obj > 0, side, np.nan),
        "coverage": n_obj / (alpha.shape[1] * alpha.shape[2]),
        "grey_mean": grey_mean,
        "grey_std": np.sqrt(np.maximum(grey_sq - grey_mean**2, 0.0)),
        "colour_fraction": _nan_mean(coloured, opaque),
        "texture": _nan_mean(np.hypot(gx, gy), interior),
        "partial_alpha": partial,
    }


def silhouette_stats(mask: np.ndarray) -> dict[str, float]:
    """compactness and solidity of one binary silhouette (H, W); NaN for an empty mask.

    The perimeter is scikit-image's 4-neighbourhood estimate: 1.05 x 2πr for a disc of radius r, so a
    disc scores about 1.1 (the ideal 1 only in the continuum).
    """
    mask = np.asarray(mask, dtype=bool)
    area = int(mask.sum())
    if area == 0:
        return {"compactness": math.nan, "solidity": math.nan}
    (region,) = regionprops(mask.astype(np.uint8))
    return {
        "compactness": float(perimeter(mask, neighborhood=4) ** 2 / (4 * math.pi * area)),
        "solidity": float(region.solidity),
    }


def voxel_stats(occupancy: np.ndarray) -> dict[str, float]:
    """Shape statistics of a bool (D, D, D) grid indexed [x, y, z] (module docstring); NaN if empty."""
    occ = np.asarray(occupancy, dtype=bool)
    n = int(occ.sum())
    if n == 0:
        return dict.fromkeys(VOXEL_STATS, math.nan)
    out = {"occupancy": n / occ.size}
    for axis, name in enumerate(("extent_x", "extent_y", "extent_z")):
        hit = np.flatnonzero(occ.any(axis=tuple(a for a in range(3) if a != axis)))
        out[name] = (hit[-1] - hit[0] + 1) / occ.shape[axis]
    eroded = ndimage.binary_erosion(occ, structure=ndimage.generate_binary_structure(3, 1), border_value=0)
    out["thin_fraction"] = 1.0 - eroded.sum() / n
    return out


def object_stats(root: str | os.PathLike, taxonomy_id: str, model_id: str) -> dict[str, float]:
    """Every statistic of one object: image and silhouette figures averaged over its views (NaN-aware),
    plus ``side_px_min`` / ``side_px_max`` over the views, and its voxel figures."""
    directory = rendering_dir(root, taxonomy_id, model_id)
    views = np.stack([read_png_rgba(directory / n) for n in rendering_names(directory)])
    per_view = image_stats(views)
    # skimage measures one mask at a time; 24 small masks per object.
    sil = [silhouette_stats(a >= SILHOUETTE_ALPHA) for a in views[..., 3]]
    per_view.update({k: np.array([s[k] for s in sil]) for k in SILHOUETTE_STATS})
    out = {k: float(np.nanmean(v)) if np.isfinite(v).any() else math.nan for k, v in per_view.items()}
    sides = per_view["side_px"][np.isfinite(per_view["side_px"])]
    out["side_px_min"] = float(sides.min()) if sides.size else math.nan
    out["side_px_max"] = float(sides.max()) if sides.size else math.nan
    out.update(voxel_stats(read_binvox(voxel_path(root, taxonomy_id, model_id)).occupancy))
    return out


def list_objects(
    root: str | os.PathLike, per_category: int | None = None, categories: list[str] | None = None
) -> list[tuple[str, str, str]]:
    """(taxonomy_id, taxonomy_name, model_id) of the complete objects on disk under ``root``.

    Objects are taken in sorted order per taxonomy, at most ``per_category`` of each, so a large root
    is never scanned whole; an object counts once its binvox and every listed PNG exist. Names come
    from ``root/ShapeNet.json`` if present, else the packaged split. ``categories`` (ids or names)
    restricts the taxonomies.
    """
    rendering = Path(root) / "ShapeNetRendering"
    if not rendering.is_dir():
        raise FileNotFoundError(f"{root} is not a ShapeNet-R2N2 root: {rendering} is missing")
    names = {e["taxonomy_id"]: e["taxonomy_name"] for e in load_split(default_split_file(root))}
    out = []
    for tax_dir in sorted(p for p in rendering.iterdir() if p.is_dir()):
        tax, name = tax_dir.name, names.get(tax_dir.name, tax_dir.name)
        if categories is not None and tax not in categories and name not in categories:
            continue
        taken = 0
        for obj in sorted(p.name for p in tax_dir.iterdir() if p.is_dir()):
            if per_category is not None and taken >= per_category:
                break
            directory = rendering_dir(root, tax, obj)
            listing = directory / "renderings.txt"
            if not (voxel_path(root, tax, obj).is_file() and listing.is_file()):
                continue
            if all((directory / n).is_file() for n in rendering_names(directory)):
                out.append((tax, name, obj))
                taken += 1
    if not out:
        raise ValueError(f"{root}: no complete objects found (categories {categories})")
    return out


def measure_dataset(
    root: str | os.PathLike, per_category: int | None = None, categories: list[str] | None = None
) -> list[dict[str, Any]]:
    """One record per object of ``list_objects``: ids, name and ``object_stats``."""
    return [
        {"taxonomy_id": t, "taxonomy_name": n, "model_id": m, **object_stats(root, t, m)}
        for t, n, m in list_objects(root, per_category, categories)
    ]


def summarise(records: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per taxonomy id: name, n and {stat: {mean, min, max}} over its objects (NaN-aware)."""
    out: dict[str, dict[str, Any]] = {}
    for tax in sorted({r["taxonomy_id"] for r in records}):
        group = [r for r in records if r["taxonomy_id"] == tax]
        entry: dict[str, Any] = {"taxonomy_name": group[0]["taxonomy_name"], "n": len(group)}
        for k in STATS:
            v = np.array([r[k] for r in group], dtype=np.float64)
            v = v[np.isfinite(v)]
            entry[k] = (
                {"mean": float(v.mean()), "min": float(v.min()), "max": float(v.max())}
                if v.size else {"mean": math.nan, "min": math.nan, "max": math.nan}
            )
        out[tax] = entry
    return out


def compare(real: list[dict[str, Any]], procedural: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (category present in both, stat): real and procedural means, the difference
    (procedural - real), the real range over all real objects, ``relative`` = |difference| / real
    range, and the flags ``large`` (relative >= ``LARGE_FRACTION``) and ``uncovered`` (real mean
    outside the procedural objects' [min, max])."""
    real_sum, proc_sum = summarise(real), summarise(procedural)
    real_range = {}
    for k in STATS:
        v = np.array([r[k] for r in real], dtype=np.float64)
        v = v[np.isfinite(v)]
        real_range[k] = float(v.max() - v.min()) if v.size else math.nan
    rows = []
    for tax in sorted(set(real_sum) & set(proc_sum)):
        for k in STATS:
            r, p = real_sum[tax][k], proc_sum[tax][k]
            diff = p["mean"] - r["mean"]
            relative = abs(diff) / real_range[k] if real_range[k] > 0 else math.nan
            rows.append({
                "taxonomy_id": tax, "taxonomy_name": real_sum[tax]["taxonomy_name"], "stat": k,
                "real": r["mean"], "procedural": p["mean"], "procedural_min": p["min"],
                "procedural_max": p["max"], "difference": diff, "real_range": real_range[k],
                "relative": relative, "large": bool(relative >= LARGE_FRACTION),
                "uncovered": bool(not p["min"] <= r["mean"] <= p["max"]),
            })
    return rows


def _fmt(x: float) -> str:
    if not math.isfinite(x):
        return "–"
    return f"{x:.0f}" if abs(x) >= 10 else f"{x:.2f}" if abs(x) >= 0.1 else f"{x:.3f}"


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """Stats down, categories across; each cell ``real → procedural (difference)``, the difference in
    **bold** when large and the cell marked † when the real object is uncovered (``compare``)."""
    cats = sorted({(r["taxonomy_name"], r["taxonomy_id"]) for r in rows})
    cell = {(r["taxonomy_id"], r["stat"]): r for r in rows}
    lines = ["| statistic | " + " | ".join(n for n, _ in cats) + " |", "|---" * (len(cats) + 1) + "|"]
    for k in STATS:
        cells = []
        for _, tax in cats:
            r = cell[(tax, k)]
            sign = "+" if r["difference"] >= 0 else "−"
            d = f"{sign}{_fmt(abs(r['difference']))}"
            cells.append(f"{_fmt(r['real'])} → {_fmt(r['procedural'])} ({f'**{d}**' if r['large'] else d})"
                         + (" †" if r["uncovered"] else ""))
        label = LABELS[k].replace("|", "\\|")  # a bare | would end the cell
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def large_differences(rows: list[dict[str, Any]]) -> dict[str, list[str]]:
    """Per category name, the stats flagged large (``compare``)."""
    out: dict[str, list[str]] = {}
    for r in rows:
        out.setdefault(r["taxonomy_name"], [])
        if r["large"]:
            out[r["taxonomy_name"]].append(r["stat"])
    return out


def _finite(x: Any) -> Any:
    """NaN -> None throughout, so the JSON is strict."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return None if isinstance(x, float) and not math.isfinite(x) else x


def gap_report(
    real_root: str | os.PathLike,
    procedural_roots: list[str | os.PathLike],
    out_dir: str | os.PathLike,
    per_category: int | None = None,
    categories: list[str] | None = None,
    figure_views: tuple[int, ...] = (0, 8, 16),
    figure_objects: int = 3,
) -> dict[str, Path]:
    """Measure ``real_root`` and each procedural root; write ``gap.json`` (every figure),
    ``gap.md`` (one table per procedural root) and ``gap.png`` (``gap_figure`` against the first
    procedural root) under ``out_dir``. ``per_category`` limits the objects read per category of
    each procedural root (the real root is read whole)."""
    from volt3d.data.gap_figure import gap_figure

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    real = measure_dataset(real_root, None, categories)
    real_cats = sorted({r["taxonomy_id"] for r in real})
    report: dict[str, Any] = {
        "real": {"root": str(real_root), "objects": real, "categories": summarise(real)},
        "procedural": [],
    }
    md = []
    for root in procedural_roots:
        proc = measure_dataset(root, per_category, real_cats)
        rows = compare(real, proc)
        report["procedural"].append({"root": str(root), "objects": proc, "categories": summarise(proc),
                                     "comparison": rows, "large": large_differences(rows)})
        md += [f"## {root} ({len(proc)} objects) vs {real_root} ({len(real)} objects)", "",
               markdown_table(rows), ""]
    paths = {"json": out_dir / "gap.json", "markdown": out_dir / "gap.md", "figure": out_dir / "gap.png"}
    paths["json"].write_text(json.dumps(_finite(report), indent=1, allow_nan=False))
    paths["markdown"].write_text("\n".join(md))
    first = report["procedural"][0]["objects"]
    gap_figure(real_root, real, procedural_roots[0], first, paths["figure"], figure_views, figure_objects)
    return paths
