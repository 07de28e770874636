"""``volt3d app``: a local web page (Gradio) to reconstruct an object from uploaded images.

Upload 1–24 images of one object (or load an example object from a ShapeNet-R2N2-format root such
as the procedural test set), press *Reconstruct*: the page shows the views as the model saw them
after preprocessing, the mesh in a 3D viewer (``gr.Model3D``, .glb) and downloads (.glb, .obj,
.binvox); the threshold slider re-meshes the same prediction without running the model again.

Offline by construction: analytics off, no share link, no hub, no server-side rendering. Every
file the app writes (uploads, framed views, meshes) goes to one temporary directory of its own,
``volt3d-app-*`` under the system temp directory, which Gradio is pointed at as its cache.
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
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from volt3d.images import MAX_FILE_BYTES, MAX_PIXELS, ImageError, prepare_image

logger = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp", ".bmp", ".tif", ".tiff", ".gif")
MESH_RGBA = (150, 170, 200, 255)  # a light steel blue, so that the viewer's shading reads well


@dataclasses.dataclass(frozen=True)
class AppLimits:
    """What one request may upload: images per reconstruction, pixels and bytes per image."""

    max_images: int = 24
    max_pixels: int = MAX_PIXELS
    max_bytes: int = MAX_FILE_BYTES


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


class AppBackend:
    """The app's work, free of Gradio: checks, reconstruction, meshing into ``workdir``."""

    def __init__(self, checkpoint: str | os.PathLike, *, workdir: Path, limits: AppLimits = AppLimits(),
                 device: str = "auto", fast: bool = True, compile: bool = False):
        from volt3d.inference import load

        self.model = load(checkpoint, device=device, max_views=limits.max_images, fast=fast, compile=compile)
        self.workdir = workdir
        self.limits = limits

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
        return files

    def reconstruct(self, files: list[str] | None) -> tuple[np.ndarray, list[np.ndarray], list[str]]:
        """(grid (32, 32, 32), the M views as the model saw them, one note per view)."""
        files = self.check_files(files)
        try:
            views = [prepare_image(f, max_pixels=self.limits.max_pixels, max_bytes=self.limits.max_bytes,
                                   warn=False) for f in files]
        except ImageError as e:
            raise ValueError(_short(str(e), files)) from None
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
        return self.model.predict(x), self.model.seen_images(x), notes

    def export(self, grid: np.ndarray, threshold: float) -> list[Path]:
        """Write ``[.glb, .obj, .binvox]`` of ``grid`` at ``threshold`` into a fresh folder of workdir."""
        from volt3d.inference import save, to_mesh

        mesh = to_mesh(grid, threshold)
        mesh.visual.face_colors = MESH_RGBA
        folder = self.workdir / "results" / uuid.uuid4().hex[:12]
        folder.mkdir(parents=True)
        return [save(mesh, folder / "reconstruction.glb"), save(mesh, folder / "reconstruction.obj"),
                save(grid, folder / "reconstruction.binvox", threshold=threshold)]

    def stage_example(self, views: list[Path], n: int) -> list[str]:
        """Copy the first ``n`` views of an example into workdir (Gradio serves only its own files)."""
        folder = self.workdir / "examples" / uuid.uuid4().hex[:12]
        folder.mkdir(parents=True)
        return [str(shutil.copy2(v, folder / v.name)) for v in views[:n]]


def _gradio(workdir: Path):
    # Set before Gradio is imported (analytics) and before any Blocks exists (its cache directory).
    os.environ["GRADIO_ANALYTICS_ENABLED"] = "False"
    os.environ["GRADIO_TEMP_DIR"] = str(workdir)
    os.environ.setdefault("MPLCONFIGDIR", str(workdir / "matplotlib"))  # Gradio imports matplotlib
    try:
        import gradio as gr
    except ModuleNotFoundError as e:
        if e.name != "gradio":
            raise
        raise ModuleNotFoundError("the web app needs gradio, which is not installed: "
                                  "pip install 'volt3d[app]'", name="gradio") from None

    return gr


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
            grid, seen, notes = backend.reconstruct(files)
            paths = backend.export(grid, threshold)
        except ValueError as e:
            raise gr.Error(str(e)) from None
        status = f"Reconstructed from {len(seen)} view(s); {int((grid > threshold).sum())} voxels above " \
                 f"{threshold:g}.\n\n" + "\n".join(f"- {n}" for n in notes)
        return str(paths[0]), seen, [str(p) for p in paths], status, grid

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

    with gr.Blocks(title="volt3d: reconstruct an object from images", analytics_enabled=False) as demo:
        gr.Markdown(f"## volt3d — multi-view 3D reconstruction\nModel **{spec.get('name')}** "
                    f"(preset {spec.get('preset')}). Upload 1–{limits.max_images} images of one object "
                    "(RGBA with transparent background, or a plain background), then press Reconstruct.")
        with gr.Row():
            with gr.Column():
                files = gr.File(label="Images of one object", file_count="multiple", file_types=["image"],
                                height=210, elem_id="volt3d-images")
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
    PWA, no monitoring endpoint. ``mcp_server`` is the newest of these keywords (Gradio 5.28), hence the
    ``gradio>=5.28`` of the ``app`` extra (``tests/test_min_versions.py`` checks the installed Gradio)."""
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
        demo.queue(default_concurrency_limit=1).launch(**launch_kwargs(host, port, limits))
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
