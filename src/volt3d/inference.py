"""Run a trained checkpoint on one's own images and export the result.

    import volt3d
    model = volt3d.load("runs/demo/evolt-small")           # model + preprocessing + threshold
    grid = model.reconstruct(["front.jpg", "side.png"])    # occupancy probabilities (32, 32, 32)
    mesh = volt3d.to_mesh(grid, model.threshold)           # trimesh.Trimesh, watertight
    volt3d.save(grid, "chair.glb", threshold=model.threshold)

Conventions: grids are float (D, D, D) indexed [x, y, z], +Y up (ShapeNetVox32 after the binvox
transpose). Meshes live in the unit cube [0, 1]³: voxel (i, j, k) spans [i/D, (i+1)/D] × ... and
mesh coordinates are (x, y, z) in that order, so glTF viewers (+Y up) show the object upright.
Sigmoid is applied here, at the edge: models return logits.
"""

from __future__ import annotations

import dataclasses
import io
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import trimesh
from PIL import Image

from volt3d import DEFAULT_MODEL
from volt3d.fileio import atomic_write_bytes
from volt3d.image_sources import ImageError, a_type, is_tensor
from volt3d.images import FRAME, MAX_PIXELS, OBJECT_FILL, ImageSource, PreparedView, read_view
from volt3d.masking import finish_views

MAX_VIEWS = 64
MESH_FORMATS = (".glb", ".obj", ".ply")
GRID_FORMATS = (".binvox", ".npy")
FORMATS = MESH_FORMATS + GRID_FORMATS
METHODS = ("marching_cubes", "cubes")
LEVEL_EPS = 1e-4  # probabilities this close to the threshold are moved off it (see to_mesh)
CUBE_UPSAMPLE = 3  # "cubes": samples per voxel side; edges are bevelled by half a sample


def check_output_path(path: str | os.PathLike) -> Path:
    """``path`` as a Path if its extension is one :func:`save` writes; ValueError otherwise.
    Called before any work so that a typo fails at once."""
    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise ValueError(f"output {path}: unknown extension {path.suffix or '(none)'!r}; "
                         f"expected one of {', '.join(FORMATS)}")
    if path.is_dir():
        raise ValueError(f"output {path} is a directory; expected a file name ending in {path.suffix}")
    return path


def _as_list(images: Any, what: str = "images") -> list:
    """The views of one object: one image source (a path, bytes, PIL image, (H, W[, C]) array or tensor)
    as a list of one, a stack (M, ...) of arrays or tensors as M views, a list or tuple as it is."""
    if isinstance(images, str | os.PathLike | bytes | bytearray | memoryview | Image.Image):
        return [images]
    if isinstance(images, np.ndarray) or is_tensor(images):
        paths = isinstance(images, np.ndarray) and images.ndim == 1 and images.dtype.kind in "OUS"
        return list(images) if images.ndim >= 4 or paths else [images]
    if images is None or isinstance(images, dict | set | frozenset) or not isinstance(images, Iterable):
        found = a_type(images)
        order = " (it has no order: use a list)" if isinstance(images, set | frozenset) else ""
        raise ValueError(f"{what}: expected an image or a list of images of one object, found {found}{order}")
    return list(images)


def _check_max_views(max_views: Any) -> int:
    if isinstance(max_views, bool) or not isinstance(max_views, int | np.integer) or max_views < 1:
        raise ValueError(f"max_views must be an integer >= 1 (the most views per object), "
                         f"found {max_views!r}")
    return int(max_views)


def prepare_views(images: ImageSource | Sequence[ImageSource],
                  masks: Sequence[ImageSource | None] | None = None, *, max_views: int = MAX_VIEWS,
                  framing: str = "auto", warn: bool = True,
                  max_pixels: int = MAX_PIXELS) -> list[PreparedView]:
    """The M views of one object framed as R2N2 renders: RGBA uint8 (137, 137, 4) each, with how
    each mask was obtained (:func:`volt3d.images.prepare_image`; the views that need segmenting are
    segmented together, :func:`volt3d.masking.auto_masks`). ``images``: one image source or a
    list of them (:mod:`volt3d.image_sources`; a stack (M, H, W, C) is M views). ValueError for no
    images, more than ``max_views``, or a mask count that does not match;
    :class:`volt3d.images.ImageError` naming the file (or, for an image that is not a file, its place
    in the list, type, shape and dtype) for a bad image; ``max_pixels`` bounds each image."""
    max_views = _check_max_views(max_views)
    images = _as_list(images)
    if not images:
        raise ValueError(f"no images given: expected 1 to {max_views} views of one object")
    if len(images) > max_views:
        raise ValueError(f"{len(images)} images given, the limit is {max_views} views per object")
    masks = [None] * len(images) if masks is None else _as_list(masks, "masks")
    if len(masks) != len(images):
        raise ValueError(f"{len(masks)} masks for {len(images)} images: one mask per image, in order")
    def named(e: ImageError, i: int) -> ImageError:
        single = len(images) == 1 or isinstance(images[i], str | os.PathLike)
        return e if single else ImageError(f"image {i + 1} of {len(images)}: {e}")

    reads = []
    for i, (im, m) in enumerate(zip(images, masks, strict=True)):
        try:
            reads.append(read_view(im, m, max_pixels=max_pixels))
        except ImageError as e:
            raise named(e, i) from None
    views = finish_views(reads, size=FRAME, fill=OBJECT_FILL, framing=framing, warn=warn)
    for i, v in enumerate(views):
        if isinstance(v, ImageError):
            raise named(v, i) from None
    return views


class Reconstructor:
    """A checkpoint's model with the preprocessing it was trained with and its chosen threshold.

    ``reconstruct(images)`` runs the whole path of :mod:`volt3d.images` (mask, matte, frame to
    137² as the R2N2 renders) and then the dataset's evaluation preprocessing
    (``volt3d.data.transforms.Preprocess(cfg, train=False)``), so a photo reaches the model the
    way a test render does. M = 1 .. ``max_views`` views, in any order.

    ``fast`` (default) runs :class:`volt3d.fast.FastInference`: bf16 weights and channels-last
    memory where the device has native bf16, several times faster than fp32 on CPU; probabilities
    then differ from fp32 by about 1e-2. ``fast=False`` runs the model in fp32 as it was trained.
    ``compile`` also compiles it (pays off in a long-running process only).
    """

    def __init__(self, model: torch.nn.Module, meta: dict[str, Any], *, device: str | torch.device = "cpu",
                 max_views: int = MAX_VIEWS, fast: bool = True, compile: bool = False,
                 max_pixels: int = MAX_PIXELS):
        from volt3d.config import apply_overrides
        from volt3d.data.transforms import Preprocess, PreprocessConfig
        from volt3d.fast import FastInference

        self.max_views, self.max_pixels = _check_max_views(max_views), max_pixels
        self.meta = meta
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.runner = FastInference(self.model, compile=compile) if fast else self.model
        self.threshold = float(meta.get("threshold") or 0.3)
        cfg = apply_overrides(PreprocessConfig(), dict(meta.get("preprocess") or {}))
        input_size = meta.get("input_size") or getattr(model, "input_size", None)
        if input_size and "input_size" not in (meta.get("preprocess") or {}):
            cfg = dataclasses.replace(cfg, input_size=int(input_size))
        self.preprocess_config = cfg
        self.preprocess = Preprocess(cfg, train=False)

    def __repr__(self) -> str:
        spec = self.meta.get("model", {})
        return (f"Reconstructor(model={spec.get('name')!r}, preset={spec.get('preset')!r}, "
                f"input_size={self.preprocess_config.input_size}, threshold={self.threshold})")

    def prepare(self, images: ImageSource | Sequence[ImageSource],
                masks: Sequence[ImageSource | None] | None = None, *,
                framing: str = "auto", warn: bool = True) -> list[PreparedView]:
        """:func:`prepare_views` with this reconstructor's ``max_views`` and ``max_pixels``."""
        return prepare_views(images, masks, max_views=self.max_views, framing=framing, warn=warn,
                             max_pixels=self.max_pixels)

    def model_input(self, views: Sequence[PreparedView]) -> torch.Tensor:
        """(1, M, 3, S, S), normalised: what the model sees."""
        rgba = np.stack([v.rgba for v in views])
        return self.preprocess(rgba).unsqueeze(0)

    def seen_images(self, x: torch.Tensor) -> list[np.ndarray]:
        """The model input (1, M, 3, S, S) de-normalised to M uint8 (S, S, 3) images, for display."""
        mean = torch.tensor(self.preprocess_config.mean).view(3, 1, 1)
        std = torch.tensor(self.preprocess_config.std).view(3, 1, 1)
        img = (x[0].cpu() * std + mean).clamp(0, 1).mul(255).round().byte()
        return list(img.permute(0, 2, 3, 1).numpy())

    @torch.inference_mode()
    def predict(self, x: torch.Tensor) -> np.ndarray:
        """Occupancy probabilities float32 (D, D, D) [x, y, z] of model input (1, M, 3, S, S)."""
        logits = self.runner(x.to(self.device))
        return torch.sigmoid(logits.float())[0].cpu().numpy()

    def reconstruct(self, images: ImageSource | Sequence[ImageSource],
                    masks: Sequence[ImageSource | None] | None = None, *,
                    framing: str = "auto") -> np.ndarray:
        """Images of one object (paths, bytes, PIL images, arrays or tensors: :mod:`volt3d.image_sources`;
        1 .. max_views) ->
        occupancy probabilities float32 (32, 32, 32) in [0, 1], indexed [x, y, z], +Y up.
        ``masks``: None or one per image (None entries allowed); ``framing``: see
        :func:`volt3d.images.prepare_image` (R2N2 renders are used as they are)."""
        return self.predict(self.model_input(self.prepare(images, masks, framing=framing)))


def load(checkpoint: str | os.PathLike = DEFAULT_MODEL, *, device: str | torch.device = "auto",
         max_views: int = MAX_VIEWS, fast: bool = True, compile: bool = False,
         max_pixels: int = MAX_PIXELS) -> Reconstructor:
    """The :class:`Reconstructor` of a checkpoint (directory, ``.safetensors`` + ``.json``, run
    directory, a legacy ``.pth`` read with ``weights_only=True``, or a shipped model's name such as
    ``evolt-small``). Everything needed (model name, preset, overrides, input size, preprocessing,
    threshold) comes from the checkpoint; ``device``: "auto" (a GPU where there is one), "cpu", "cuda",
    "cuda:K" (``volt3d.distributed.pick_device``); ``fast`` and ``compile``: see :class:`Reconstructor`;
    ``max_views`` (>= 1, checked before anything is loaded) and ``max_pixels`` bound each request."""
    from volt3d.checkpoint import load_model
    from volt3d.distributed import resolve_device

    _check_max_views(max_views)
    device = resolve_device(device)

    model, meta = load_model(checkpoint, map_location=device)
    return Reconstructor(model, meta, device=device, max_views=max_views, fast=fast, compile=compile,
                         max_pixels=max_pixels)


def _as_grid(grid: Any) -> np.ndarray:
    if isinstance(grid, torch.Tensor):
        grid = grid.detach().cpu().numpy()
    grid = np.asarray(grid)
    if grid.ndim == 4 and grid.shape[0] == 1:
        grid = grid[0]
    if grid.ndim != 3:
        raise ValueError(f"expected an occupancy grid (D, D, D), found shape {grid.shape}")
    return grid.astype(np.float32)


def to_mesh(grid: Any, threshold: float = 0.3, method: str = "marching_cubes",
            smooth: bool = False) -> trimesh.Trimesh:
    """Watertight surface of ``grid > threshold`` in the unit cube [0, 1]³ (+Y up).

    grid: (D, D, D) probabilities (or booleans) indexed [x, y, z]; voxel centres at (i + ½)/D.
    method "marching_cubes": the iso-surface at ``threshold`` of the probabilities (Lewiner's
    topologically consistent variant, scikit-image), interpolated between voxel centres.
    method "cubes": the voxels' own faces: marching cubes at ½ of the occupancy upsampled
    CUBE_UPSAMPLE× per axis, so each flat face lies exactly on a voxel boundary and only edges and
    corners are bevelled (by 1/(2·CUBE_UPSAMPLE) voxel); voxels touching along an edge then still
    form a 2-manifold, which exact cube faces would not. The grid is padded with empty voxels so
    that the surface is always closed. ``smooth`` applies Taubin smoothing (10 λ|μ steps: rounds
    edges without the shrinking of plain Laplacian smoothing).
    Normals point outwards. ValueError when no voxel exceeds ``threshold``.
    """
    from skimage.measure import marching_cubes

    grid = _as_grid(grid)
    if method not in METHODS:
        raise ValueError(f"unknown meshing method {method!r}; expected one of {', '.join(METHODS)}")
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"threshold must be in (0, 1), found {threshold}")
    occupied = grid > threshold
    if not occupied.any():
        raise ValueError(f"no voxel is above threshold {threshold} (highest probability {grid.max():.3f}); "
                         "lower the threshold")
    d = np.asarray(grid.shape, dtype=np.float32)
    if method == "marching_cubes":
        # Values within EPS of the level would put surface vertices within float noise of a voxel
        # centre, where merging duplicates would collapse triangles and tear the surface open.
        near = np.abs(grid - threshold) < LEVEL_EPS
        grid = np.where(near, np.where(grid > threshold, threshold + LEVEL_EPS, threshold - LEVEL_EPS), grid)
        volume, level, k = np.pad(grid, 1), threshold, 1
    else:
        k = CUBE_UPSAMPLE
        up = occupied.repeat(k, 0).repeat(k, 1).repeat(k, 2)
        volume, level = np.pad(up.astype(np.float32), 1), 0.5
    verts, faces, _, _ = marching_cubes(volume, level=level, method="lewiner")
    verts = (verts - 0.5) / (d * k)  # padded sample p has its centre at (p - 1 + ½) / (D·k)
    mesh = trimesh.Trimesh(vertices=verts, faces=faces, process=True)
    if mesh.volume < 0:
        mesh.invert()
    if smooth:
        trimesh.smoothing.filter_taubin(mesh, lamb=0.5, nu=-0.53, iterations=10)
    mesh.vertices = np.clip(mesh.vertices, 0.0, 1.0)
    return mesh


def save(grid_or_mesh: Any, path: str | os.PathLike, *, threshold: float = 0.3,
         method: str = "marching_cubes", smooth: bool = False) -> Path:
    """Write a grid or a mesh to ``path``, the format chosen by its extension.

    .glb / .obj / .ply: a mesh (a grid is meshed with :func:`to_mesh` at ``threshold``);
    .npy: the grid itself (float32 probabilities, [x, y, z]); .binvox: ``grid > threshold`` with
    header ``translate 0 0 0``, ``scale 1``, i.e. in the same unit cube as the meshes.
    The extension is checked before any work; the file is written atomically.
    """
    path = check_output_path(path)
    ext = path.suffix.lower()
    if isinstance(grid_or_mesh, trimesh.Scene):
        grid_or_mesh = grid_or_mesh.to_geometry()
    if ext in GRID_FORMATS:
        if isinstance(grid_or_mesh, trimesh.Trimesh):
            raise ValueError(f"output {path}: {ext} stores a voxel grid; save the grid, not a mesh")
        grid = _as_grid(grid_or_mesh)
        if ext == ".npy":
            buffer = io.BytesIO()
            np.save(buffer, grid)
            atomic_write_bytes(path, buffer.getvalue())
        else:
            from volt3d.data.binvox import binvox_bytes

            atomic_write_bytes(path, binvox_bytes(grid > threshold, scale=1.0, translate=(0.0, 0.0, 0.0)))
        return path
    mesh = grid_or_mesh if isinstance(grid_or_mesh, trimesh.Trimesh) else to_mesh(
        grid_or_mesh, threshold, method=method, smooth=smooth)
    payload = mesh.export(file_type=ext[1:])
    atomic_write_bytes(path, payload.encode() if isinstance(payload, str) else payload)
    return path


__all__ = ["FORMATS", "MAX_VIEWS", "Reconstructor", "check_output_path", "load", "prepare_views", "save",
           "to_mesh"]
