"""``volt3d app``: a local web page (Gradio) to reconstruct an object from uploaded images.

Upload 1–24 images of one object (or load an example object from a ShapeNet-R2N2-format root such
as the procedural test set), press *Reconstruct*: the page shows the views as the model saw them
after preprocessing, the mesh in a 3D viewer (``gr.Model3D``, .glb) and downloads (.glb, .obj,
.binvox); the threshold slider re-meshes the same prediction without running the model again.

Offline by construction: analytics off, no share link, no hub, no server-side rendering. Every
file the app writes (uploads, framed views, meshes) goes to one temporary directory of its own,
``volt3d-app-*`` under the system temp directory: Gradio's cache is its ``cache/`` (uploads, and the
copies of what the app returns, which Gradio serves), the app's own per-request files its ``results/``.

Under load (``benchmarks/bench_app_load.py``, ``docs/reliability.md``): ``AppLimits.concurrency`` requests
are prepared at once while the model runs one at a time behind a lock; each request has a pixel budget
(checked from the image headers, before anything is decoded) and a time budget, so one client cannot hold
the others up; the files a request writes (meshes, the views as the model saw them, each under a folder of
its own, so identical requests never write the same file) are removed ``result_grace_s`` after the reply
(Gradio copies them into its cache as it replies), and Gradio's copies and the uploads (shared by identical
uploads: content-addressed) ``keep_seconds`` after they were made (Gradio's ``delete_cache``). Two
work-arounds for Gradio (6.x): the views are handed to it as files, not arrays, because it writes arrays
into its cache under their content hash without a temporary name, so two identical requests rewrote one
file while it was being sent (a dropped response); and the upload box is ``gr.File`` with its own
preprocessing (:func:`uploaded_paths`), because the stock one leaves an empty ``tmp*`` file in the cache
for every file of every request (it makes a temporary file it never uses).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from volt3d.domains import above, at_least, check_domains
from volt3d.images import MAX_FILE_BYTES, MAX_PIXELS, ImageError, prepare_image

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
    keep_seconds: int = 900  # uploads and the files sent back are removed this long after they were made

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
    except Exception:  # noqa: BLE001  (prepare_image reports the real problem with its file name)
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


def _short(message: str, paths: list[str]) -> str:
    # Uploads live at <temp>/<hash>/<name>: show users the name they chose, not the server path.
    for p in paths:
        message = message.replace(str(p), Path(p).name)
    return message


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

    def reconstruct(self, files: list[str] | None) -> tuple[np.ndarray, list[np.ndarray], list[str]]:
        """(grid (32, 32, 32), the M views as the model saw them, one note per view). ValueError with the
        message to show for a bad upload or a request over its pixel or time budget."""
        files = self.check_files(files)
        total = sum(image_pixels(f) for f in files)
        if total > self.limits.max_request_pixels:
            raise ValueError(f"{len(files)} images of {total / 1e6:.1f} MP in all; the limit per request is "
                             f"{self.limits.max_request_pixels / 1e6:.1f} MP: send fewer or smaller images.")
        deadline = time.monotonic() + self.limits.max_request_seconds
        views = []
        for i, f in enumerate(files):
            try:
                views.append(prepare_image(f, max_pixels=self.limits.max_pixels,
                                           max_bytes=self.limits.max_bytes, warn=False))
            except ImageError as e:
                raise ValueError(_short(str(e), files)) from None
            if time.monotonic() > deadline and i + 1 < len(files):
                raise ValueError(f"preparing the images took longer than this request's "
                                 f"{self.limits.max_request_seconds:g} s budget ({i + 1} of {len(files)} "
                                 "done): send fewer or smaller images.")
        x = self.model.model_input(views)
        notes = []
        for f, v in zip(files, views, strict=True):
            name = Path(f).name
            if v.warning:
                notes.append(f"⚠ {_short(v.warning, files)}")
            elif v.mask_source == "estimated":
                notes.append(f"{name}: mask estimated from the background (confidence {v.confidence:.2f})")
            else:
                notes.append(f"{name}: mask from the alpha channel")
        with self._model_lock:
            grid = self.model.predict(x)
        return grid, self.model.seen_images(x), notes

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

    def handle(self, files: list[str] | None, threshold: float) -> Reply:
        """One Reconstruct press: :meth:`reconstruct`, :meth:`export`, and the views as PNG files, all in a
        folder of this request's own that is removed ``result_grace_s`` after it returns (at once when it
        fails)."""
        from PIL import Image

        grid, seen, notes = self.reconstruct(files)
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


def _gradio(workdir: Path):
    # Set before Gradio is imported (analytics) and before any Blocks exists (its cache directory).
    os.environ["GRADIO_ANALYTICS_ENABLED"] = "False"
    os.environ["GRADIO_TEMP_DIR"] = str(workdir / "cache")
    os.environ.setdefault("MPLCONFIGDIR", str(workdir / "matplotlib"))  # Gradio imports matplotlib
    try:
        import gradio as gr
    except ModuleNotFoundError as e:
        if e.name != "gradio":
            raise
        raise ModuleNotFoundError("the web app needs gradio, which is not installed: "
                                  "pip install 'volt3d[app]'", name="gradio") from None

    return gr


def uploaded_paths(payload: Any) -> list[str] | None:
    """The upload box's preprocessing: the uploaded paths as they are. It replaces ``gr.File``'s own on the
    instance, which (Gradio 6.x, ``components/file.py``) also opens an empty ``NamedTemporaryFile`` in the
    cache for every file of every request and never uses or removes it. (Not a subclass: Gradio writes a
    ``.pyi`` stub beside the source file of every component class defined.)"""
    if payload is None:
        return None
    items = getattr(payload, "root", payload)
    return [str(f.path) for f in (items if isinstance(items, list) else [items])]


def build_app(checkpoint: str | os.PathLike, *, workdir: Path, data_root: str | os.PathLike | None = None,
              limits: AppLimits = AppLimits(), device: str = "auto", fast: bool = True,
              compile: bool = False) -> Any:
    """The ``gr.Blocks`` page (not launched); all its files go under ``workdir``. ``fast`` and
    ``compile``: see :class:`volt3d.inference.Reconstructor`."""
    gr = _gradio(workdir)
    backend = AppBackend(checkpoint, workdir=workdir, limits=limits, device=device, fast=fast,
                         compile=compile)
    examples = example_objects(data_root) if data_root else {}
    spec = backend.model.meta.get("model", {})

    def run(files, threshold):
        try:
            reply = backend.handle(files, threshold)
        except ValueError as e:
            raise gr.Error(str(e)) from None
        grid = reply.grid
        status = f"Reconstructed from {len(reply.seen)} view(s); {int((grid > threshold).sum())} voxels " \
                 f"above {threshold:g}.\n\n" + "\n".join(f"- {n}" for n in reply.notes)
        return str(reply.paths[0]), [str(p) for p in reply.seen], [str(p) for p in reply.paths], status, grid

    def remesh(grid, threshold):
        if grid is None:
            return gr.skip(), gr.skip(), gr.skip()
        try:
            paths = backend.export(grid, threshold)
        except ValueError as e:
            return gr.skip(), gr.skip(), f"⚠ {e}"
        return str(paths[0]), [str(p) for p in paths], f"Re-meshed at threshold {threshold:g}: " \
            f"{int((grid > threshold).sum())} voxels."

    def use_example(label, n):
        if not label:
            raise gr.Error("Pick an example object first.")
        return backend.stage_example(examples[label], int(n))

    keep = limits.keep_seconds
    with gr.Blocks(title="volt3d: reconstruct an object from images", analytics_enabled=False,
                   delete_cache=(min(60, keep), keep)) as demo:
        gr.Markdown(f"## volt3d — multi-view 3D reconstruction\nModel **{spec.get('name')}** "
                    f"(preset {spec.get('preset')}). Upload 1–{limits.max_images} images of one object "
                    "(RGBA with transparent background, or a plain background), then press Reconstruct.")
        with gr.Row():
            with gr.Column():
                files = gr.File(label="Images of one object", file_count="multiple", file_types=["image"],
                                height=210, elem_id="volt3d-images")
                files.preprocess = uploaded_paths
                if examples:
                    with gr.Row():
                        pick = gr.Dropdown(choices=list(examples), label="…or an example object", scale=3,
                                           elem_id="volt3d-example")
                        n_views = gr.Slider(1, limits.max_images, value=3, step=1, label="views", scale=1)
                    use = gr.Button("Use example", elem_id="volt3d-use-example")
                    use.click(use_example, [pick, n_views], files)
                threshold = gr.Slider(0.05, 0.95, value=backend.model.threshold, step=0.05,
                                      label="Occupancy threshold", elem_id="volt3d-threshold")
                button = gr.Button("Reconstruct", variant="primary", elem_id="volt3d-run")
                seen = gr.Gallery(label="Views as the model saw them (framed, composited, resized)",
                                  columns=4,
                                  height=190, object_fit="contain", elem_id="volt3d-seen")
            with gr.Column():
                viewer = gr.Model3D(label="Reconstruction", clear_color=(0.97, 0.97, 0.97, 1.0), height=420,
                                    elem_id="volt3d-viewer")
                downloads = gr.File(label="Download", file_count="multiple", interactive=False, height=150,
                                    elem_id="volt3d-downloads")
                status = gr.Markdown(elem_id="volt3d-status")
        grid = gr.State(None)
        button.click(run, [files, threshold], [viewer, seen, downloads, status, grid])
        threshold.change(remesh, [grid, threshold], [viewer, downloads, status], trigger_mode="always_last")
    return demo


def launch_kwargs(host: str, port: int, limits: AppLimits) -> dict[str, Any]:
    """What ``Blocks.launch`` gets: local only, no share link, no server-side rendering, no MCP server, no
    PWA, no monitoring endpoint. ``mcp_server`` is the newest of these keywords (Gradio 5.28); the ``app``
    extra asks ``gradio>=6.4``, the first release whose viewer draws the mesh in ``tests/test_app_browser.py``
    (``tests/test_min_versions.py`` checks the installed Gradio)."""
    return dict(server_name=host, server_port=port, share=False, inbrowser=False,
                max_file_size=limits.max_bytes, ssr_mode=False, mcp_server=False, pwa=False,
                enable_monitoring=False, show_error=True)


def serve(checkpoint: str | os.PathLike, *, host: str = "127.0.0.1", port: int = 7860,
          data_root: str | os.PathLike | None = None, limits: AppLimits = AppLimits(),
          device: str = "auto", fast: bool = True, compile: bool = False) -> None:
    """Build the page and serve it until interrupted; the temporary directory is removed on exit."""
    workdir = Path(tempfile.mkdtemp(prefix="volt3d-app-"))
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # so that `finally` removes workdir
    try:
        demo = build_app(checkpoint, workdir=workdir, data_root=data_root, limits=limits, device=device,
                         fast=fast, compile=compile)
        logger.info(f"files go to {workdir}")
        demo.queue(default_concurrency_limit=limits.concurrency, max_size=limits.queue_size)
        demo.launch(**launch_kwargs(host, port, limits))
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
