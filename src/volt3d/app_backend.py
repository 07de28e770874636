"""The work of ``volt3d app``, free of Gradio (:class:`AppBackend`): checks and budgets, each upload beside
its mask, the masks the user gives, reconstruction and meshing; every file under the app's ``workdir``, each
request's in a folder of its own (``results/``, ``previews/``, ``masks/``). The page is ``volt3d.app_ui``, the
server ``volt3d.app`` (whose docstring says what runs at once and when each file goes)."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import threading
import time
import uuid
from pathlib import Path

import numpy as np

from volt3d.app_masks import beside, mask_layer, mask_note, short_names
from volt3d.domains import above, at_least, check_domains
from volt3d.images import (
    MAX_FILE_BYTES,
    MAX_PIXELS,
    ImageError,
    PreparedView,
    ReadView,
    open_image,
    read_view,
)
from volt3d.masking import finish_views

logger = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp", ".bmp", ".tif", ".tiff", ".gif")
MESH_RGBA = (150, 170, 200, 255)  # a light steel blue, so that the viewer's shading reads well


@dataclasses.dataclass(frozen=True)
class AppLimits:
    """What one request may upload and take (images, pixels and bytes per image, pixels and seconds per
    request), how many requests are worked on at once and wait, and how long served files stay."""

    max_images: int = 24
    max_pixels: int = MAX_PIXELS
    max_bytes: int = MAX_FILE_BYTES
    max_request_pixels: int = 100_000_000  # all images of one request together (24 × 4 MP)
    max_request_seconds: float = 60.0  # preparing one request's images (the model then runs in ~1 s)
    concurrency: int = 2  # requests prepared at once; the model runs one at a time
    queue_size: int = 64  # requests waiting beyond those; more are refused at once
    keep_seconds: int = 900  # uploads, drawn masks, the files sent back: removed this long after made

    def __post_init__(self):
        check_domains(self, APP_DOMAINS)


APP_DOMAINS = {"max_images": at_least(1), "max_pixels": at_least(1), "max_bytes": at_least(1),
               "max_request_pixels": at_least(1), "max_request_seconds": above(0), "concurrency": at_least(1),
               "queue_size": at_least(1), "keep_seconds": at_least(1)}
RESULT_GRACE_S = 30.0  # a request's own files outlive it this long: Gradio copies them as it replies


def image_pixels(path: str) -> int:
    """Width × height from the image header (nothing decoded); 0 where it cannot be read (the full read
    then says why)."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            return im.width * im.height
    except Exception:  # noqa: BLE001  (read_view reports the real problem with its file name)
        return 0


def example_objects(data_root: str | os.PathLike, split: str = "test",
                    limit: int = 40) -> dict[str, list[Path]]:
    """``{"taxonomy_name/model_id": [render paths]}`` for the first ``limit`` objects of ``split``
    in the ``ShapeNet.json`` under ``data_root``; FileNotFoundError naming what is missing."""
    root = Path(data_root)
    split_file = root / "ShapeNet.json"
    if not split_file.is_file():
        raise FileNotFoundError(f"--data {root}: no ShapeNet.json (expected a ShapeNet-R2N2 root)")
    out: dict[str, list[Path]] = {}
    for entry in json.loads(split_file.read_text()):
        for model_id in entry.get(split, []):
            folder = root / "ShapeNetRendering" / entry["taxonomy_id"] / model_id / "rendering"
            views = sorted(folder.glob("*.png"))
            if views:
                out[f"{entry['taxonomy_name']}/{model_id}"] = views
            if len(out) >= limit:
                return out
    return out


Masks = dict[str, str] | None  # an upload's path -> the path of the mask the user gave it


@dataclasses.dataclass
class Preview:
    """What an upload (or a change of mask) shows: one picture per image (:func:`beside`; None for a file
    that is not an image) and one note per image (:func:`mask_note`, or the error of an image that cannot
    be prepared, marked ⚠; ``errors`` holds those); the pictures in ``folder``, the request's own."""

    folder: Path
    pictures: list[Path | None]
    notes: list[str]
    errors: list[ValueError]


@dataclasses.dataclass
class Reply:
    """What one Reconstruct press returns: ``paths`` [.glb, .obj, .binvox], ``seen`` (the views as the model
    saw them, PNG), the grid and one note per view; all files in ``folder``, the request's own."""

    folder: Path
    paths: list[Path]
    seen: list[Path]
    grid: np.ndarray
    notes: list[str]


class AppBackend:
    """The app's work, free of Gradio: checks, reconstruction, meshing into ``workdir``. Safe to call from
    several threads at once: the model runs behind a lock, every request writes into a folder of its own."""

    def __init__(self, checkpoint: str | os.PathLike, *, workdir: Path, limits: AppLimits = AppLimits(),
                 device: str = "auto", fast: bool = True, compile: bool = False,
                 result_grace_s: float = RESULT_GRACE_S):
        from volt3d.inference import load

        self.model = load(checkpoint, device=device, max_views=limits.max_images, fast=fast, compile=compile)
        self.workdir = workdir
        self.limits = limits
        self.result_grace_s = result_grace_s
        self._model_lock = threading.Lock()

    def check_files(self, files: list[str] | None) -> list[str]:
        """The uploaded paths, or ValueError with the message to show."""
        files = [str(f) for f in (files or [])]
        if not files:
            raise ValueError(f"Upload 1 to {self.limits.max_images} images of one object first.")
        if len(files) > self.limits.max_images:
            raise ValueError(f"{len(files)} images uploaded; the limit is {self.limits.max_images}.")
        for f in files:
            if Path(f).suffix.lower() not in IMAGE_SUFFIXES:
                raise ValueError(f"{Path(f).name}: not an image (expected {' '.join(IMAGE_SUFFIXES)}).")
        for f in files:
            if not Path(f).exists():
                raise ValueError(f"{Path(f).name}: no longer on the server (uploads are kept "
                                 f"{self.limits.keep_seconds / 60:g} min): upload it again.")
        return files

    def prepare(self, files: list[str] | None, masks: Masks = None, *,
                keep_going: bool = False) -> tuple[list[str], list[PreparedView | ValueError]]:
        """The checked uploads and their views, each with the user's mask where ``masks`` (upload path -> mask
        path) gives one. ValueError with the message to show for a bad upload or mask, or a request over its
        pixel or time budget (the masks count towards the pixels); ``keep_going``: an image that cannot be
        prepared (no object found, not an image, ...) gets its ValueError in the list instead."""
        files = self.check_files(files)
        given = [(masks or {}).get(f) for f in files]
        for f, m in zip(files, given, strict=True):
            if m is not None and not Path(m).exists():
                raise ValueError(f"the mask of {Path(f).name} is no longer on the server (masks are kept "
                                 f"{self.limits.keep_seconds / 60:g} min): give it again.")
        named = files + [m for m in given if m]
        total = sum(image_pixels(f) for f in named)
        if total > self.limits.max_request_pixels:
            raise ValueError(f"{len(files)} images of {total / 1e6:.1f} MP in all; the limit per request is "
                             f"{self.limits.max_request_pixels / 1e6:.1f} MP: send fewer or smaller images.")
        deadline = time.monotonic() + self.limits.max_request_seconds
        reads: list[ReadView | ImageError] = []
        for i, (f, m) in enumerate(zip(files, given, strict=True)):
            try:
                reads.append(read_view(f, m, max_pixels=self.limits.max_pixels,
                                       max_bytes=self.limits.max_bytes))
            except ImageError as e:
                if not keep_going:
                    raise ValueError(short_names(str(e), named)) from e
                reads.append(e)
            if time.monotonic() > deadline and i + 1 < len(files):
                raise ValueError(f"preparing the images took longer than this request's "
                                 f"{self.limits.max_request_seconds:g} s budget ({i + 1} of {len(files)} "
                                 "done): send fewer or smaller images.")
        good = [r for r in reads if not isinstance(r, ImageError)]
        done = iter(finish_views(good, warn=False))  # the views of one object, segmented together
        views: list[PreparedView | ValueError] = []
        for r in reads:
            v = r if isinstance(r, ImageError) else next(done)
            if isinstance(v, ImageError):
                if not keep_going:
                    raise ValueError(short_names(str(v), named)) from v
                v = ValueError(short_names(str(v), named))
            views.append(v)
        return files, views

    def reconstruct(self, files: list[str] | None,
                    masks: Masks = None) -> tuple[np.ndarray, list[np.ndarray], list[str]]:
        """(grid (32, 32, 32), the M views as the model saw them, one note per view: :func:`mask_note`).
        ValueError as :meth:`prepare`."""
        files, views = self.prepare(files, masks)
        x = self.model.model_input(views)
        notes = [mask_note(v, Path(f).name, files) for f, v in zip(files, views, strict=True)]
        with self._model_lock:
            grid = self.model.predict(x)
        return grid, self.model.seen_images(x), notes

    def read(self, file: str) -> np.ndarray:
        """An upload as RGB uint8 (H, W, 3), at the size its mask is (transparency shown white)."""
        im = open_image(file, max_pixels=self.limits.max_pixels, max_bytes=self.limits.max_bytes)
        rgba = np.asarray(im.convert("RGBA"), dtype=np.float32)
        a = rgba[..., 3:] / 255.0
        return np.rint(rgba[..., :3] * a + 255.0 * (1.0 - a)).astype(np.uint8)

    def preview(self, files: list[str] | None, masks: Masks = None) -> Preview:
        """Each upload beside the mask it gets (:func:`beside`; an empty one where none was found) and one
        note per image (its error where it cannot be prepared); the pictures in a folder of this request's
        own, removed ``result_grace_s`` after it returns. ValueError as :meth:`prepare` for the whole
        request."""
        from PIL import Image

        files, views = self.prepare(files, masks, keep_going=True)
        folder = self._folder("previews")
        try:
            pictures = []
            for i, (f, v) in enumerate(zip(files, views, strict=True)):
                image = self._readable(f)
                pictures.append(None if image is None else folder / f"mask{i:02d}.png")
                if image is not None:
                    Image.fromarray(beside(image, self._mask(v, image))).save(pictures[-1])
        except BaseException:
            self.expire(folder, 0)
            raise
        self.expire(folder)
        notes = [f"⚠ {v}" if isinstance(v, ValueError) else mask_note(v, Path(f).name, files)
                 for f, v in zip(files, views, strict=True)]
        return Preview(folder, pictures, notes, [v for v in views if isinstance(v, ValueError)])

    def _readable(self, file: str) -> np.ndarray | None:
        try:
            return self.read(file)
        except ImageError:
            return None

    @staticmethod
    def _mask(view: PreparedView | ValueError, image: np.ndarray) -> np.ndarray:
        return np.zeros(image.shape[:2], np.float32) if isinstance(view, ValueError) else view.mask

    def editor_images(self, file: str, masks: Masks = None) -> tuple[Path, Path, tuple[int, int]]:
        """(the upload, the mask it gets as a translucent layer: :func:`mask_layer`, empty where none was
        found) as PNG files of one size, for the mask editor, and that size (W, H); in a folder removed
        ``result_grace_s`` after it returns."""
        from PIL import Image

        files, views = self.prepare([file], masks, keep_going=True)
        try:
            rgb = self.read(files[0])
        except ImageError as e:
            raise ValueError(short_names(str(e), files)) from None
        folder = self._folder("previews")
        try:
            image, layer = folder / "image.png", folder / "mask-layer.png"
            Image.fromarray(rgb).save(image)
            Image.fromarray(mask_layer(self._mask(views[0], rgb)), "RGBA").save(layer)
        except BaseException:
            self.expire(folder, 0)
            raise
        self.expire(folder)
        return image, layer, (rgb.shape[1], rgb.shape[0])

    def save_mask(self, mask: np.ndarray) -> Path:
        """A mask the user drew, float (H, W) in [0, 1], as a PNG kept ``keep_seconds`` as the uploads are."""
        from PIL import Image

        folder = self._folder("masks")
        path = folder / "drawn-mask.png"
        Image.fromarray(np.rint(np.clip(mask, 0, 1) * 255).astype(np.uint8), "L").save(path)
        self.expire(folder, self.limits.keep_seconds)
        return path

    def _folder(self, kind: str) -> Path:
        folder = self.workdir / kind / uuid.uuid4().hex
        folder.mkdir(parents=True)
        return folder

    def expire(self, folder: Path, delay: float | None = None) -> None:
        """Remove ``folder`` after ``delay`` s (default ``result_grace_s``; 0: now)."""
        delay = self.result_grace_s if delay is None else delay
        if delay <= 0:
            shutil.rmtree(folder, ignore_errors=True)
            return
        timer = threading.Timer(delay, shutil.rmtree, (folder,), {"ignore_errors": True})
        timer.daemon = True
        timer.start()

    def export(self, grid: np.ndarray, threshold: float, folder: Path | None = None) -> list[Path]:
        """Write ``[.glb, .obj, .binvox]`` of ``grid`` at ``threshold`` into ``folder`` (default: a fresh
        folder of workdir, removed after ``result_grace_s``)."""
        from volt3d.inference import save, to_mesh

        own = folder is None
        folder = self._folder("results") if own else folder
        try:
            mesh = to_mesh(grid, threshold)
            mesh.visual.face_colors = MESH_RGBA
            paths = [save(mesh, folder / "reconstruction.glb"), save(mesh, folder / "reconstruction.obj"),
                     save(grid, folder / "reconstruction.binvox", threshold=threshold)]
        except BaseException:
            if own:
                self.expire(folder, 0)
            raise
        if own:
            self.expire(folder)
        return paths

    def handle(self, files: list[str] | None, threshold: float, masks: Masks = None) -> Reply:
        """One Reconstruct press: :meth:`reconstruct`, :meth:`export`, and the views as PNG files, all in a
        folder of this request's own that is removed ``result_grace_s`` after it returns (at once when it
        fails)."""
        from PIL import Image

        grid, seen, notes = self.reconstruct(files, masks)
        folder = self._folder("results")
        try:
            paths = self.export(grid, threshold, folder)
            views = []
            for i, image in enumerate(seen):
                views.append(folder / f"view{i:02d}.png")
                Image.fromarray(image).save(views[-1])
        except BaseException:
            self.expire(folder, 0)
            raise
        self.expire(folder)
        return Reply(folder, paths, views, grid, notes)

    def stage_example(self, views: list[Path], n: int) -> list[str]:
        """Copy the first ``n`` views of an example into workdir (Gradio serves only its own files, and copies
        these into its cache as it replies: the folder goes after ``result_grace_s``)."""
        folder = self._folder("examples")
        staged = [str(shutil.copy2(v, folder / v.name)) for v in views[:n]]
        self.expire(folder)
        return staged
