"""``volt3d data show``: a contact sheet of one object's renders beside its voxels."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.collections import PolyCollection

from volt3d.data.binvox import read_binvox
from volt3d.data.camera import camera_from_metadata, read_metadata, silhouette_iou, voxel_silhouette
from volt3d.data.r2n2 import read_png_rgba, rendering_dir, rendering_names, voxel_path


def find_object(root: str | os.PathLike, model_id: str) -> tuple[str, str]:
    """(taxonomy_id, model_id) of ``model_id`` (or ``"taxonomy_id/model_id"``) under ``root``."""
    rendering = Path(root) / "ShapeNetRendering"
    if "/" in model_id:
        taxonomy_id, model_id = model_id.split("/", 1)
        hits = [taxonomy_id] if (rendering / taxonomy_id / model_id).is_dir() else []
    else:
        hits = sorted(p.parent.name for p in rendering.glob(f"*/{model_id}") if p.is_dir())
    if not hits:
        raise FileNotFoundError(f"no object {model_id!r} under {rendering}")
    if len(hits) > 1:
        raise ValueError(f"{model_id!r} exists in several taxonomies {hits}; pass TAXONOMY_ID/MODEL_ID")
    return hits[0], model_id


def voxel_faces(occupancy: np.ndarray, scale: float, camera) -> tuple[np.ndarray, np.ndarray]:
    """The visible voxel faces seen by ``camera``, far to near: polygons (F, 4, 2) in pixels, shades (F,).

    A face is drawn when its neighbour is empty and it faces the camera; painting far to near
    resolves occlusion. Shade is Lambertian with the light at the camera.
    """
    occ = np.asarray(occupancy, dtype=bool)
    n = occ.shape[0]
    padded = np.pad(occ, 1)
    step = scale / n
    polys, normals, centers = [], [], []
    for axis in range(3):
        for sign in (-1, 1):
            shifted = np.roll(padded, -sign, axis=axis)[1:-1, 1:-1, 1:-1]
            idx = np.argwhere(occ & ~shifted)
            if idx.size == 0:
                continue
            normal = np.zeros(3)
            normal[axis] = sign
            u, v = np.eye(3)[(axis + 1) % 3], np.eye(3)[(axis + 2) % 3]
            center = scale * ((idx + 0.5) / n - 0.5) + 0.5 * step * normal
            corners = np.stack(
                [center + 0.5 * step * (a * u + b * v) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))], 1
            )
            polys.append(corners)
            normals.append(np.broadcast_to(normal, center.shape))
            centers.append(center)
    if not polys:
        return np.zeros((0, 4, 2)), np.zeros(0)
    corners, normal, center = np.concatenate(polys), np.concatenate(normals), np.concatenate(centers)
    to_camera = camera.center - center
    facing = (normal * to_camera).sum(1) > 0
    corners, normal, center, to_camera = corners[facing], normal[facing], center[facing], to_camera[facing]
    uv, _ = camera.project(corners.reshape(-1, 3))
    _, depth = camera.project(center)
    order = np.argsort(-depth)
    shade = (normal * to_camera).sum(1) / np.linalg.norm(to_camera, axis=1)
    return uv.reshape(-1, 4, 2)[order], shade[order]


def contact_sheet(root: str | os.PathLike, model_id: str, out_png: str | os.PathLike) -> Path:
    """Draw the object's renders (on white) beside a shaded voxel rendering, and write ``out_png``.

    The voxels are drawn (visible faces, shaded) with the camera of view 00, and view 00 is repeated
    with the outline of the projected voxels (``volt3d.data.camera``) and its silhouette IoU: a visual
    check of the convention.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    taxonomy_id, model_id = find_object(root, model_id)
    directory = rendering_dir(root, taxonomy_id, model_id)
    names = rendering_names(directory)
    views = np.stack([read_png_rgba(directory / n) for n in names])
    alpha = views[..., 3:].astype(np.float32) / 255.0
    on_white = (views[..., :3] * alpha + 255.0 * (1.0 - alpha)).astype(np.uint8)
    vox = read_binvox(voxel_path(root, taxonomy_id, model_id))
    meta = read_metadata(directory / "rendering_metadata.txt")

    cols = 6
    rows = -(-len(names) // cols)
    fig = plt.figure(figsize=(cols * 1.6 + 6.4, max(rows, 4) * 1.6))
    grid = fig.add_gridspec(max(rows, 4), cols + 4)
    for i, image in enumerate(on_white):
        ax = fig.add_subplot(grid[i // cols, i % cols])
        ax.imshow(image)
        ax.set_title(f"{i:02d}  az {meta[i, 0]:.0f}°" if i < len(meta) else names[i], fontsize=7)
        ax.axis("off")

    camera = camera_from_metadata(*meta[0], image_size=512)
    ax3 = fig.add_subplot(grid[: max(rows, 4) // 2 + 1, cols:])
    polygons, shades = voxel_faces(vox.occupancy, vox.scale, camera)
    ax3.add_collection(
        PolyCollection(
            polygons, facecolors=plt.cm.Blues(0.35 + 0.6 * shades), edgecolors="#1c2a44", linewidths=0.15
        )
    )
    ax3.set(xlim=(0, 512), ylim=(512, 0), aspect="equal")
    ax3.axis("off")
    ax3.set_title(
        f"{taxonomy_id}/{model_id}: {int(vox.occupancy.sum())} voxels of 32³ (camera of view 00)", fontsize=8
    )

    camera = camera_from_metadata(*meta[0])
    mask = voxel_silhouette(vox.occupancy, vox.scale, camera)
    iou = silhouette_iou(mask, views[0, ..., 3] > 0)
    ax2 = fig.add_subplot(grid[max(rows, 4) // 2 + 1 :, cols + 1 : cols + 3])
    ax2.imshow(on_white[0])
    ax2.contour(mask.astype(float), levels=[0.5], colors="red", linewidths=0.8)
    ax2.set_title(f"view 00 + projected voxels, IoU {iou:.2f}", fontsize=8)
    ax2.axis("off")

    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out_png
