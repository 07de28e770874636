"""The page of ``volt3d app`` (Gradio): its components, what each event does, and nothing else; the work is
:class:`volt3d.app_backend.AppBackend`'s.

The flow: the user uploads images (or loads an example object); the page shows each image beside its mask
(*Each image beside its mask*: a gallery, captioned with how the mask was obtained), one note per image and
a warning (⚠) where a mask is unsure, and then opens *Replace a mask*: pick an image, paint the object with
the brush and remove with the eraser over it (``gr.ImageEditor``, the current mask as a translucent layer)
and use the drawn mask, or upload a mask image (white = object), or go back to the automatic mask. The masks
given are kept per upload (``masks``, a ``gr.State``: upload path -> mask path) and *Reconstruct* uses them.
Every event that prepares images shares one concurrency group (``prepare``): ``AppLimits.concurrency`` of
them run at once, whichever they are. A rejected request is one line in the server's log (``volt3d.app_ui``,
info) and a message on the page; ``debug`` logs its traceback too.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from volt3d.app_backend import AppBackend, AppLimits, Masks, Preview, example_objects
from volt3d.app_masks import LAYER_ALPHA, LAYER_RGB, mask_from_layers

logger = logging.getLogger(__name__)

PREPARE = "prepare"  # the concurrency group of the events that prepare images


def import_gradio(workdir: Path):
    """Gradio, imported with its analytics off and its cache in ``workdir``; ModuleNotFoundError naming the
    extra where it is not installed."""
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
    """The upload boxes' preprocessing: the uploaded paths as they are. It replaces ``gr.File``'s own on the
    instance, which (Gradio 6.x, ``components/file.py``) also opens an empty ``NamedTemporaryFile`` in the
    cache for every file of every request and never uses or removes it. (Not a subclass: Gradio writes a
    ``.pyi`` stub beside the source file of every component class defined.)"""
    if payload is None:
        return None
    items = getattr(payload, "root", payload)
    return [str(f.path) for f in (items if isinstance(items, list) else [items])]


class Page:
    """The page's event handlers, each taking and returning component values; the backend, the example
    objects and ``debug`` are the only state, the rest lives in the page's components."""

    def __init__(self, gr, backend: AppBackend, examples: dict[str, list[Path]], *, debug: bool = False):
        self.gr, self.backend, self.examples, self.debug = gr, backend, examples, debug

    def rejected(self, e: Exception, what: str = "a request") -> str:
        """The message of a rejected request (or image) on one line, logged as one line (with its traceback if
        debug)."""
        message = " ".join(str(e).split())
        logger.info(f"rejected {what}: {message}", exc_info=e if self.debug else None)
        return message

    def error(self, e: Exception):
        """The ``gr.Error`` showing ``e`` on the page; Gradio prints no traceback (:meth:`rejected` logs)."""
        return self.gr.Error(self.rejected(e), print_exception=False)

    def run(self, files, threshold, masks):
        try:
            reply = self.backend.handle(files, threshold, masks)
        except ValueError as e:
            raise self.error(e) from None
        grid = reply.grid
        status = f"Reconstructed from {len(reply.seen)} view(s); {int((grid > threshold).sum())} voxels " \
                 f"above {threshold:g}.\n\n" + "\n".join(f"- {n}" for n in reply.notes)
        return str(reply.paths[0]), [str(p) for p in reply.seen], [str(p) for p in reply.paths], status, grid

    def remesh(self, grid, threshold):
        if grid is None:
            return self.gr.skip(), self.gr.skip(), self.gr.skip()
        try:
            paths = self.backend.export(grid, threshold)
        except ValueError as e:
            return self.gr.skip(), self.gr.skip(), f"⚠ {e}"
        return str(paths[0]), [str(p) for p in paths], f"Re-meshed at threshold {threshold:g}: " \
            f"{int((grid > threshold).sum())} voxels."

    def use_example(self, label, n):
        if not label:
            raise self.error(ValueError("Pick an example object first."))
        return self.backend.stage_example(self.examples[label], int(n))

    def show_masks(self, files, masks):
        """After an upload: each image beside its mask, the notes, the images to pick from (the first unsure
        one picked, and in the editor), the masks of these uploads; *Replace a mask* opened where one is
        unsure."""
        gr = self.gr
        masks = {f: m for f, m in (masks or {}).items() if f in (files or [])}
        if not files:
            return [], "", gr.Dropdown(choices=[], value=None), masks, gr.skip(), None
        try:
            preview = self.backend.preview(files, masks)
        except ValueError as e:
            return [], f"⚠ {self.rejected(e)}", gr.Dropdown(choices=[], value=None), masks, gr.skip(), None
        for e in preview.errors:
            self.rejected(e, "an image")
        unsure = [i for i, n in enumerate(preview.notes) if n.startswith("⚠")]
        first = (unsure or [0])[0]
        try:
            editor = self._editor(files[first], masks)
        except ValueError:  # a file that is not an image: nothing to draw on (its note says so)
            editor = None
        choices = [(f"{i + 1}. {Path(f).name}", i) for i, f in enumerate(files)]
        return (*self._shown(preview), gr.Dropdown(choices=choices, value=first), masks,
                gr.Accordion(open=True) if unsure else gr.skip(), editor)

    def edit(self, files, pick, masks):
        """The picked image in the editor, with the mask it gets as the layer to paint and erase."""
        if pick is None or not files or pick >= len(files):
            return None
        try:
            return self._editor(files[pick], masks)
        except ValueError as e:
            raise self.error(e) from None

    def use_drawn(self, files, pick, masks, drawn):
        try:
            layers = (drawn or {}).get("layers") or []
            background = (drawn or {}).get("background")
            shape = (background if background is not None else (layers or [None])[0])
            if shape is None:
                raise ValueError("nothing drawn: pick an image, paint the object with the brush, then use it")
            path = self.backend.save_mask(mask_from_layers(layers, shape.shape[1::-1]))
        except ValueError as e:
            raise self.error(e) from None
        return self._set_mask(files, pick, masks, str(path))

    def use_uploaded(self, files, pick, masks, upload):
        try:
            mask = self.backend.check_files(upload)[0]
        except ValueError as e:
            raise self.error(e) from None
        return (*self._set_mask(files, pick, masks, mask), None)

    def use_automatic(self, files, pick, masks):
        return self._set_mask(files, pick, masks, None)

    def _set_mask(self, files, pick, masks, mask: str | None):
        """Give the picked upload ``mask`` (None: the automatic one): the pictures, notes, masks and editor
        after it; the mask is checked by preparing the images with it, and refused with the reason."""
        if pick is None or not files or pick >= len(files):
            raise self.error(ValueError("Upload images first, then pick the one whose mask to replace."))
        new = {f: m for f, m in (masks or {}).items() if f != files[pick]}
        if mask is not None:
            new[files[pick]] = mask
        try:
            preview = self.backend.preview(files, new)
            editor = self._editor(files[pick], new)
        except ValueError as e:
            raise self.error(e) from None
        return (*self._shown(preview), new, editor)

    def _editor(self, file: str, masks: Masks):
        """The editor showing ``file`` and its mask as the layer; its canvas the image's size, since Gradio
        places a given layer centred on the canvas (on the default 800×800 one it lands off the image)."""
        image, layer, size = self.backend.editor_images(file, masks)
        value = {"background": str(image), "layers": [str(layer)], "composite": None}
        return self.gr.ImageEditor(value=value, canvas_size=size)

    @staticmethod
    def _shown(preview: Preview) -> tuple[list, str]:
        gallery = [(str(p), n) for p, n in zip(preview.pictures, preview.notes, strict=True) if p is not None]
        return gallery, "\n".join(f"- {n}" for n in preview.notes)


def _inputs(gr, page: Page, limits: AppLimits) -> SimpleNamespace:
    """The upload box, the example picker, the masks and the mask editor: the left column's top half."""
    c = SimpleNamespace()
    c.files = gr.File(label="Images of one object", file_count="multiple", file_types=["image"], height=210,
                      elem_id="volt3d-images")
    c.files.preprocess = uploaded_paths
    if page.examples:
        with gr.Row():
            c.pick_example = gr.Dropdown(choices=list(page.examples), label="…or an example object", scale=3,
                                         elem_id="volt3d-example")
            c.n_views = gr.Slider(1, limits.max_images, value=3, step=1, label="views", scale=1)
        c.use_example = gr.Button("Use example", elem_id="volt3d-use-example")
    c.gallery = gr.Gallery(label="Each image beside its mask (white: object)", columns=3, height=260,
                           object_fit="contain", elem_id="volt3d-masks")
    c.notes = gr.Markdown(elem_id="volt3d-mask-notes")
    with gr.Accordion("Replace a mask", open=False, elem_id="volt3d-fix") as c.fix:
        c.pick = gr.Dropdown(choices=[], label="Image", elem_id="volt3d-mask-pick")
        colour = "#{:02x}{:02x}{:02x}".format(*LAYER_RGB)
        c.editor = gr.ImageEditor(
            label="Paint the object with the brush, remove with the eraser", type="numpy", image_mode="RGBA",
            sources=(), transforms=(), layers=False, format="png", height=420, elem_id="volt3d-mask-editor",
            brush=gr.Brush(colors=[(colour, LAYER_ALPHA / 255)], color_mode="fixed"), eraser=gr.Eraser())
        with gr.Row():
            c.apply = gr.Button("Use the drawn mask", elem_id="volt3d-mask-apply")
            c.reset = gr.Button("Back to the automatic mask", elem_id="volt3d-mask-reset")
        c.upload = gr.File(label="…or upload a mask (white: object; the image's aspect ratio)", height=120,
                           file_count="single", file_types=["image"], elem_id="volt3d-mask-upload")
        c.upload.preprocess = uploaded_paths
    return c


def _wire(page: Page, c: SimpleNamespace) -> None:
    """What each event of the page calls, with which components in and out."""
    shown = [c.gallery, c.notes, c.masks, c.editor]
    if page.examples:
        c.use_example.click(page.use_example, [c.pick_example, c.n_views], c.files)
    c.files.change(page.show_masks, [c.files, c.masks],
                   [c.gallery, c.notes, c.pick, c.masks, c.fix, c.editor], concurrency_id=PREPARE)
    c.pick.input(page.edit, [c.files, c.pick, c.masks], c.editor, concurrency_id=PREPARE)
    c.apply.click(page.use_drawn, [c.files, c.pick, c.masks, c.editor], shown, concurrency_id=PREPARE)
    c.reset.click(page.use_automatic, [c.files, c.pick, c.masks], shown, concurrency_id=PREPARE)
    c.upload.upload(page.use_uploaded, [c.files, c.pick, c.masks, c.upload], [*shown, c.upload],
                    concurrency_id=PREPARE)
    c.run.click(page.run, [c.files, c.threshold, c.masks], [c.viewer, c.seen, c.downloads, c.status, c.grid],
                concurrency_id=PREPARE)
    c.threshold.change(page.remesh, [c.grid, c.threshold], [c.viewer, c.downloads, c.status],
                       trigger_mode="always_last")


def build_app(checkpoint: str | os.PathLike, *, workdir: Path, data_root: str | os.PathLike | None = None,
              limits: AppLimits | None = None, device: str = "auto", fast: bool = True,
              compile: bool = False, debug: bool = False) -> Any:
    """The ``gr.Blocks`` page (not launched); all its files go under ``workdir``. ``limits``: default
    :class:`AppLimits`; ``fast`` and ``compile``: see :class:`volt3d.inference.Reconstructor`; ``debug``: see
    :class:`Page`."""
    gr = import_gradio(workdir)
    limits = limits or AppLimits()
    backend = AppBackend(checkpoint, workdir=workdir, limits=limits, device=device, fast=fast,
                         compile=compile)
    page = Page(gr, backend, example_objects(data_root) if data_root else {}, debug=debug)
    spec = backend.model.meta.get("model", {})
    keep = limits.keep_seconds
    with gr.Blocks(title="volt3d: reconstruct an object from images", analytics_enabled=False,
                   delete_cache=(min(60, keep), keep)) as demo:
        gr.Markdown(f"## volt3d — multi-view 3D reconstruction\nModel **{spec.get('name')}** "
                    f"(preset {spec.get('preset')}). Upload 1–{limits.max_images} images of one object "
                    "(photos are cut out by the segmenter; RGBA images use their alpha), check their masks "
                    "and replace any that is wrong, then press Reconstruct.")
        with gr.Row():
            with gr.Column():
                c = _inputs(gr, page, limits)
                c.threshold = gr.Slider(0.05, 0.95, value=backend.model.threshold, step=0.05,
                                        label="Occupancy threshold", elem_id="volt3d-threshold")
                c.run = gr.Button("Reconstruct", variant="primary", elem_id="volt3d-run")
                c.seen = gr.Gallery(label="Views as the model saw them (framed, composited, resized)",
                                    columns=4, height=190, object_fit="contain", elem_id="volt3d-seen")
            with gr.Column():
                c.viewer = gr.Model3D(label="Reconstruction", clear_color=(0.97, 0.97, 0.97, 1.0), height=420,
                                      elem_id="volt3d-viewer")
                c.downloads = gr.File(label="Download", file_count="multiple", interactive=False, height=150,
                                      elem_id="volt3d-downloads")
                c.status = gr.Markdown(elem_id="volt3d-status")
        c.grid, c.masks = gr.State(None), gr.State({})
        _wire(page, c)
    return demo
