"""The picture of the domain gap: per category, a real object beside procedural ones, same views."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from volt3d.data.binvox import read_binvox
from volt3d.data.r2n2 import read_png_rgba, rendering_dir, rendering_names, voxel_path

CELL = 96  # px per thumbnail; 3 x 32, so a voxel projection scales by whole pixels
BACKGROUND = 240  # the evaluation background of ``PreprocessConfig.test_background``
_VOXEL_RGB = np.array([52, 84, 140], dtype=np.uint8)


def _view_cell(rgba: np.ndarray) -> np.ndarray:
    alpha = rgba[..., 3:].astype(np.float32) / 255.0
    rgb = (rgba[..., :3] * alpha + BACKGROUND * (1.0 - alpha)).round().astype(np.uint8)
    return np.asarray(Image.fromarray(rgb).resize((CELL, CELL), Image.LANCZOS))


def voxel_projections(occupancy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Side (x right, y up) and top (x right, z down) silhouettes of an [x, y, z] grid, uint8 (C, C, 3)."""
    occ = np.asarray(occupancy, dtype=bool)
    side, top = occ.any(axis=2).T[::-1], occ.any(axis=1).T
    cells = []
    for proj in (side, top):
        rep = CELL // proj.shape[0]
        big = np.kron(proj, np.ones((rep, rep), dtype=bool))
        img = np.full((CELL, CELL, 3), BACKGROUND, dtype=np.uint8)
        img[: big.shape[0], : big.shape[1]][big] = _VOXEL_RGB
        cells.append(img)
    return cells[0], cells[1]


def _object_cells(root: str | os.PathLike, taxonomy_id: str, model_id: str, views: tuple[int, ...]) -> list:
    directory = rendering_dir(root, taxonomy_id, model_id)
    names = rendering_names(directory)
    cells = [_view_cell(read_png_rgba(directory / names[i])) for i in views if i < len(names)]
    return cells + list(voxel_projections(read_binvox(voxel_path(root, taxonomy_id, model_id)).occupancy))


def gap_figure(
    real_root: str | os.PathLike,
    real: list[dict[str, Any]],
    procedural_root: str | os.PathLike,
    procedural: list[dict[str, Any]],
    out_png: str | os.PathLike,
    views: tuple[int, ...] = (0, 8, 16),
    n_procedural: int = 3,
) -> Path:
    """One row per real category: the first real object's ``views`` (on the grey evaluation
    background) and its voxels seen along z (x-y, y up) and from the top (x-z), then the same for the first
    ``n_procedural`` procedural objects of that category. ``real`` / ``procedural`` are records of
    ``volt3d.data.gap.measure_dataset``; each block is titled with the object's grey mean and
    coloured fraction."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cats = sorted({(r["taxonomy_name"], r["taxonomy_id"]) for r in real})
    per_block = len(views) + 2
    blocks = 1 + n_procedural
    gap, left, top = 8, 110, 44
    row_h = CELL + 18
    width = left + blocks * (per_block * CELL + gap)
    height = top + len(cats) * row_h
    canvas = np.full((height, width, 3), 255, dtype=np.uint8)
    labels = []
    for row, (name, tax) in enumerate(cats):
        chosen = [next(r for r in real if r["taxonomy_id"] == tax)]
        chosen += [r for r in procedural if r["taxonomy_id"] == tax][:n_procedural]
        y = top + row * row_h + 14
        for b, rec in enumerate(chosen):
            root = real_root if b == 0 else procedural_root
            x0 = left + b * (per_block * CELL + gap)
            for c, cell in enumerate(_object_cells(root, tax, rec["model_id"], views)):
                canvas[y : y + CELL, x0 + c * CELL : x0 + (c + 1) * CELL] = cell
            labels.append((x0, y - 3, f"{rec['model_id'][:14]}  grey {rec['grey_mean']:.0f}, "
                                      f"colour {rec['colour_fraction']:.2f}"))
        labels.append((6, y + CELL / 2, name))
    dpi = 100
    fig = plt.figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.imshow(canvas, interpolation="nearest")
    ax.axis("off")
    for x, y, text in labels:
        ax.text(x, y, text, fontsize=7 if x > left / 2 else 10, va="bottom" if x > left / 2 else "center")
    columns = [f"view {v:02d}" for v in views] + ["voxels x–y", "voxels x–z"]
    for b in range(blocks):
        x0 = left + b * (per_block * CELL + gap)
        ax.text(x0, 14, "real (ShapeNet)" if b == 0 else f"procedural {b}", fontsize=10, weight="bold")
        for c, column in enumerate(columns):
            ax.text(x0 + c * CELL + 2, 34, column, fontsize=7, color="#555555")
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=dpi)
    plt.close(fig)
    return out_png
