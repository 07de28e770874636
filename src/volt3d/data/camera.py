"""The camera of the ShapeNet-R2N2 renders, relative to the ShapeNetVox32 grid.

Convention (fitted on real R2N2 objects, consistent with the Blender set-up of the original
rendering script; ``tests/test_data_camera.py`` checks it against every view of the real sample):

- voxels: binvox runs are x-z-y on disk, transposed to [x, y, z] = ShapeNet's model axes, +Y up,
  no mirroring. The grid is a cube of side ``scale`` (binvox header) centred on the origin; voxel
  i's centre is at ``scale * ((i + 0.5) / 32 - 0.5)``. The header's ``translate`` is not used.
- camera centre ``C = 1.75 * distance_ratio * (cos el cos az, sin el, cos el sin az)``, looking at
  the origin with up +Y and in-plane rotation 0.
- pinhole with focal length ``137 * 35 / 32 = 149.84`` px (Blender's default 35 mm lens on a 32 mm
  sensor, a 49.13° field of view; the metadata's ``25`` is not what the renderer used), principal
  point at the image centre, image x right and y down.

Pixel coordinates are continuous: pixel (row r, column c) covers [c, c+1) x [r, r+1), so its
centre is (c + 0.5, r + 0.5) and the image centre is (S/2, S/2) for an S x S image.
Camera coordinates are OpenCV's: x right, y down, z forward (depth).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
from scipy import ndimage

RENDER_SIZE = 137
FOCAL_MM, SENSOR_MM = 35.0, 32.0
DISTANCE_UNIT = 1.75
METADATA_FIELDS = ("azimuth", "elevation", "in_plane_rotation", "distance_ratio", "fov")


def read_metadata(path: str | os.PathLike) -> np.ndarray:
    """Read ``rendering_metadata.txt``: one line per view, ``az el inplane distance_ratio fov``.

    Returns float64 (V, 5) in file order (degrees for the angles). Blank lines are ignored; a line
    with fewer or more than 5 numbers, or with a non-number, raises ValueError naming file and line.
    """
    path = Path(path)
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 5:
            raise ValueError(
                f"{path}:{lineno}: expected 5 numbers ({' '.join(METADATA_FIELDS)}), "
                f"found {len(parts)}: {line!r}"
            )
        try:
            rows.append([float(p) for p in parts])
        except ValueError:
            raise ValueError(f"{path}:{lineno}: non-numeric value in {line!r}") from None
    if not rows:
        raise ValueError(f"{path}: no view lines (expected one line of 5 numbers per rendering)")
    return np.asarray(rows, dtype=np.float64)


@dataclasses.dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole camera: x_cam = R x_world + t, (u, v, 1) ~ K x_cam.

    K: (3, 3) intrinsics in pixels; R: (3, 3) world→camera rotation (rows: image right, image down,
    viewing direction); t: (3,) world→camera translation; center: (3,) camera centre in world.
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    center: np.ndarray
    image_size: int = RENDER_SIZE

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """points (P, 3) world -> uv (P, 2) continuous pixel coordinates (x right, y down), depth (P,)."""
        points = np.asarray(points, dtype=np.float64)
        cam = points @ self.R.T + self.t
        depth = cam[:, 2]
        uvw = cam @ self.K.T
        return uvw[:, :2] / depth[:, None], depth


def look_at(center: np.ndarray, target=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """World→camera rotation (3, 3) of a camera at ``center`` looking at ``target`` (OpenCV axes)."""
    forward = np.asarray(target, dtype=np.float64) - center
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    norm = np.linalg.norm(right)
    if norm < 1e-9:
        raise ValueError(f"camera at {center.tolist()} looks along the up vector {up}; orientation undefined")
    right /= norm
    down = np.cross(forward, right)
    return np.stack([right, down, forward])


def intrinsics(image_size: int = RENDER_SIZE) -> np.ndarray:
    """K (3, 3) of the R2N2 renders scaled to ``image_size``: f = S * 35/32 px, principal point (S/2, S/2)."""
    f = image_size * FOCAL_MM / SENSOR_MM
    c = image_size / 2.0
    return np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])


def camera_from_metadata(
    az: float,
    el: float,
    inplane: float,
    distance_ratio: float,
    fov: float,
    image_size: int = RENDER_SIZE,
) -> Camera:
    """The camera of one metadata line (degrees), in the convention of the module docstring.

    ``fov`` is accepted and ignored: the renderer used Blender's default 35 mm lens whatever the
    metadata says. ``inplane`` must be 0 (true of every R2N2 render): the sign convention of a
    non-zero roll cannot be fitted on the real data, so it is refused rather than guessed.
    """
    del fov
    if inplane != 0:
        raise ValueError(f"in-plane rotation {inplane}° is not supported: R2N2 renders all use 0")
    if distance_ratio <= 0:
        raise ValueError(f"distance_ratio must be > 0, found {distance_ratio}")
    a, e = np.deg2rad(az), np.deg2rad(el)
    direction = np.array([np.cos(e) * np.cos(a), np.sin(e), np.cos(e) * np.sin(a)])
    center = DISTANCE_UNIT * distance_ratio * direction
    R = look_at(center)
    return Camera(K=intrinsics(image_size), R=R, t=-R @ center, center=center, image_size=image_size)


def voxel_centers(scale: float, dims: int = 32) -> np.ndarray:
    """World coordinates (dims, dims, dims, 3) of the voxel centres, indexed [x, y, z]."""
    c = scale * ((np.arange(dims) + 0.5) / dims - 0.5)
    return np.stack(np.meshgrid(c, c, c, indexing="ij"), axis=-1)


def voxel_silhouette(
    occupancy: np.ndarray,
    scale: float,
    camera: Camera,
    image_size: int = RENDER_SIZE,
    shrink: float = 0.3,
) -> np.ndarray:
    """Silhouette bool (S, S) of an [x, y, z] occupancy grid seen by ``camera``.

    Each occupied voxel is drawn as the image bounding box of its cube shrunk to ``shrink`` of its
    side (every pixel that box touches), then the mask is closed with a 3x3 structuring element.
    Why: ShapeNetVox32 marks every voxel the surface passes through, so whole cubes overshoot the
    true surface by about half a voxel on each side, which swamps thin parts (legs, slats: mean IoU
    about 0.77 against the real alpha). Shrinking each cube towards its centre removes that
    overshoot; closing fills the gaps it leaves between neighbouring voxels.
    """
    occupancy = np.asarray(occupancy, dtype=bool)
    dims = occupancy.shape[0]
    centers = voxel_centers(scale, dims)[occupancy]
    half = 0.5 * shrink * scale / dims
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    pts = (centers[:, None, :] + half * corners[None]).reshape(-1, 3)
    uv, depth = camera.project(pts)
    uv = uv.reshape(-1, 8, 2)
    in_front = (depth.reshape(-1, 8) > 0).all(axis=1)
    lo = np.floor(uv.min(axis=1)[in_front]).astype(np.int64)
    hi = np.floor(uv.max(axis=1)[in_front]).astype(np.int64)
    mask = np.zeros((image_size, image_size), dtype=bool)
    if lo.shape[0] == 0:
        return mask
    span = int((hi - lo).max()) + 1
    offsets = np.arange(span)
    cols = lo[:, 0, None, None] + offsets[None, None, :]
    rows = lo[:, 1, None, None] + offsets[None, :, None]
    keep = (cols <= hi[:, 0, None, None]) & (rows <= hi[:, 1, None, None])
    rows, cols = np.broadcast_arrays(rows, cols)
    keep &= (rows >= 0) & (rows < image_size) & (cols >= 0) & (cols < image_size)
    mask[rows[keep], cols[keep]] = True
    # Pad before closing so that objects touching the image edge are not eroded there.
    padded = np.pad(mask, 1)
    return ndimage.binary_closing(padded, structure=np.ones((3, 3), dtype=bool))[1:-1, 1:-1]


def silhouette_iou(mask_a: np.ndarray, mask_b: np.ndarray) -> float:
    """Intersection over union of two bool masks of the same shape (1.0 when both are empty)."""
    mask_a, mask_b = np.asarray(mask_a, dtype=bool), np.asarray(mask_b, dtype=bool)
    if mask_a.shape != mask_b.shape:
        raise ValueError(f"mask shapes differ: {mask_a.shape} vs {mask_b.shape}")
    union = np.logical_or(mask_a, mask_b).sum()
    if union == 0:
        return 1.0
    return float(np.logical_and(mask_a, mask_b).sum() / union)
