"""32³ occupancy of a procedural object in the R2N2 (ShapeNetVox32) convention.

Grid: a cube of side ``scale`` centred on the origin, indexed [x, y, z]; voxel i's centre is at
``scale * ((i + 0.5) / 32 - 0.5)`` (see ``volt3d.data.camera``). As binvox does for ShapeNet
models, ``scale`` is the longest side of the object's bounding box, so the object touches two
opposite faces of the grid, and the header's ``translate`` is the bounding box's minimum corner.

Occupancy definition: a voxel is occupied if any of its k³ sub-samples (the centres of a regular
k x k x k subdivision, k = 4 by default) lies inside any part. That is "the voxel meets the solid"
up to a quarter of a voxel, which is what ShapeNetVox32 stores (every voxel the surface passes
through, plus the filled interior). Thin parts are kept: a part that contains a ball of diameter
``sqrt(3) * scale / (32 k)`` (0.012 for a unit-diagonal object at k = 4), or a slab a sub-sample
spacing thick, contains a sub-sample, and ``shapes.normalise`` makes every part at least
``MIN_WIDTH = 0.03`` across (about one voxel, as the thinnest parts of ShapeNetVox32). The union
over parts is taken voxel by voxel, so overlapping parts are exact (ray parity on the concatenated
mesh would carve holes where parts overlap).
"""

from __future__ import annotations

import numpy as np

from .shapes import Shape

DIMS = 32


def grid_scale(shape: Shape) -> float:
    """Side of the voxel cube: the longest side of the object's mesh bounding box (binvox's choice),
    to the 6 significant digits that the binvox header keeps."""
    lo, hi = shape.bounds()
    return float(f"{(hi - lo).max():.6g}")


def _window(part, scale: float, dims: int) -> tuple[np.ndarray, np.ndarray]:
    """Index range [i0, i1) per axis of the voxels that can meet the part's bounding box."""
    lo, hi = part.bounds()
    i0 = np.clip(np.floor((lo / scale + 0.5) * dims).astype(int) - 1, 0, dims)
    i1 = np.clip(np.floor((hi / scale + 0.5) * dims).astype(int) + 2, 0, dims)
    return i0, i1


def _subsample_offsets(scale: float, dims: int, k: int) -> np.ndarray:
    sub = scale / dims * ((np.arange(k) + 0.5) / k - 0.5)
    return np.stack(np.meshgrid(sub, sub, sub, indexing="ij"), axis=-1).reshape(-1, 3)


def part_occupancy_bruteforce(part, scale: float, dims: int = DIMS, k: int = 4) -> np.ndarray:
    """The definition, evaluated literally: every sub-sample of every voxel near the part is tested."""
    occ = np.zeros((dims, dims, dims), dtype=bool)
    i0, i1 = _window(part, scale, dims)
    if (i1 <= i0).any():
        return occ
    axes = [scale * ((np.arange(i0[a], i1[a]) + 0.5) / dims - 0.5) for a in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 1, 3)
    pts = (centres + _subsample_offsets(scale, dims, k)[None]).reshape(-1, 3)
    inside = part.contains(pts).reshape(-1, k**3).any(axis=1)
    occ[i0[0] : i1[0], i0[1] : i1[1], i0[2] : i1[2]] = inside.reshape(i1 - i0)
    return occ


def _box_occupancy(box: np.ndarray, scale: float, dims: int, k: int) -> np.ndarray:
    """Exact sub-sample occupancy of an axis-aligned box: both the box and each voxel's sub-sample
    grid are products over the axes, so a voxel is occupied iff every axis has a sub-sample
    coordinate inside the box's interval on that axis."""
    sub = scale / dims * ((np.arange(k) + 0.5) / k - 0.5)
    centres = scale * ((np.arange(dims) + 0.5) / dims - 0.5)
    coords = centres[:, None] + sub[None, :]
    hit = [((coords >= box[0, a] - 1e-9) & (coords <= box[1, a] + 1e-9)).any(axis=1) for a in range(3)]
    return hit[0][:, None, None] & hit[1][None, :, None] & hit[2][None, None, :]


def part_occupancy(
    part, scale: float, dims: int = DIMS, k: int = 4, skip: np.ndarray | None = None
) -> np.ndarray:
    """bool (dims, dims, dims) [x, y, z]: voxels with at least one of k³ sub-samples inside ``part``.

    Same result as ``part_occupancy_bruteforce``, faster. Axis-aligned boxes are separable. Other
    parts have a 1-Lipschitz ``bound`` (<= 0 exactly inside), so a block of sub-samples whose centre
    has bound <= -h, with h the block's half-diagonal, lies inside, and one with bound > h outside:
    blocks are refined (the voxel's k³ sub-samples, then octants of them, down to single
    sub-samples) only in the band between, near the part's surface. Voxels set in ``skip`` (already
    occupied by another part) are not refined; their value here is then only the certain part.
    """
    if getattr(part, "axis_box", None) is not None:
        return _box_occupancy(part.axis_box, scale, dims, k)
    occ = np.zeros((dims, dims, dims), dtype=bool)
    i0, i1 = _window(part, scale, dims)
    if (i1 <= i0).any():
        return occ
    axes = [scale * ((np.arange(i0[a], i1[a]) + 0.5) / dims - 0.5) for a in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = np.zeros(centres.shape[0], dtype=bool)
    cell = np.arange(centres.shape[0])
    if skip is not None:
        keep = ~skip[i0[0] : i1[0], i0[1] : i1[1], i0[2] : i1[2]].ravel()
        cell, centres = cell[keep], centres[keep]
    delta = scale / dims / k
    block = k
    while cell.size:
        g = part.bound(centres)
        if block == 1:
            inside[cell[g <= 0.0]] = True
            break
        h = np.sqrt(3.0) * 0.5 * delta * (block - 1)
        inside[cell[g <= -h]] = True
        band = (np.abs(g) <= h) & ~inside[cell]
        cell, centres = cell[band], centres[band]
        if block % 2:
            offsets = delta * (np.arange(block) - (block - 1) / 2)
            block = 1
        else:
            offsets = delta * block / 4 * np.array([-1.0, 1.0])
            block //= 2
        child = np.stack(np.meshgrid(offsets, offsets, offsets, indexing="ij"), axis=-1).reshape(-1, 3)
        cell = np.repeat(cell, child.shape[0])
        centres = (centres[:, None, :] + child[None]).reshape(-1, 3)
    occ[i0[0] : i1[0], i0[1] : i1[1], i0[2] : i1[2]] = inside.reshape(i1 - i0)
    return occ


def voxelize(
    shape: Shape, dims: int = DIMS, k: int = 4
) -> tuple[np.ndarray, float, tuple[float, float, float]]:
    """Occupancy bool (dims, dims, dims) [x, y, z], binvox ``scale`` and ``translate`` of ``shape``.

    The union of ``part_occupancy`` over the parts (see the module docstring for the definition).
    """
    scale = grid_scale(shape)
    occ = np.zeros((dims, dims, dims), dtype=bool)
    for part in shape.parts:
        occ |= part_occupancy(part, scale, dims, k, skip=occ)
    lo, _ = shape.bounds()
    return occ, scale, tuple(float(v) for v in lo)


def mesh_occupancy(
    triangles: np.ndarray, dims: int = DIMS, k: int = 4
) -> tuple[np.ndarray, float, tuple[float, float, float]]:
    """Occupancy bool (dims, dims, dims) [x, y, z], binvox ``scale`` and ``translate`` of a triangle
    soup (float (T, 3, 3)), in the convention of :func:`voxelize`: the cube's side is the longest side
    of the mesh's box, centred on the box.

    For meshes that are not made of parts with an inside test (real models, rarely watertight): every
    voxel the surface passes through (sampled on each triangle at a quarter of a voxel, ``k`` = 4, as
    :func:`voxelize` samples solids), then every voxel the outside cannot reach through empty voxels
    (``scipy.ndimage.binary_fill_holes``), which is what ShapeNetVox32's binvox grids store: the
    surface and the filled interior. A mesh open by more than a voxel is left hollow there.
    """
    from scipy import ndimage

    tri = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
    if not len(tri):
        raise ValueError("mesh_occupancy: the mesh has no triangles")
    lo, hi = tri.reshape(-1, 3).min(0), tri.reshape(-1, 3).max(0)
    scale = float(f"{(hi - lo).max():.6g}")
    centre, step = (lo + hi) / 2, scale / dims / k
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(1)
    steps = np.maximum(1, np.ceil(edges / step)).astype(int)
    occ = np.zeros((dims, dims, dims), dtype=bool)
    for n in np.unique(steps):
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        a, b = i[keep] / n, j[keep] / n  # barycentric weights of a regular grid on the triangle
        t = tri[steps == n]
        for chunk in range(0, len(t), max(1, 2_000_000 // len(a))):
            c = t[chunk:chunk + max(1, 2_000_000 // len(a))]
            pts = (c[:, None, 0] * (1 - a - b)[None, :, None] + c[:, None, 1] * a[None, :, None]
                   + c[:, None, 2] * b[None, :, None]).reshape(-1, 3)
            # a point on a face between two voxels goes to the inner one (1 - 1e-9: towards the centre)
            u = (pts - centre) / scale * (1 - 1e-9) + 0.5
            idx = np.clip(np.floor(u * dims).astype(int), 0, dims - 1)
            occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    return ndimage.binary_fill_holes(occ), scale, tuple(float(v) for v in lo)
