"""How ``volt3d app`` shows masks: each upload beside its mask, a note on how the mask was obtained, the mask
as a translucent layer of the editor, and the mask read back from what the user drew over it. Free of
Gradio; images uint8 (H, W, C), masks float32 (H, W) in [0, 1] as in :mod:`volt3d.images`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from volt3d.images import PreparedView

MASK_SOURCES = {"alpha": "mask from the alpha channel", "mask": "mask given by you",
                "segmented": "mask from the segmenter", "estimated": "mask estimated from the background"}
PREVIEW_SIDE = 320  # px, the longest side of an upload (and of its mask) on the page
LAYER_RGB, LAYER_ALPHA = (255, 40, 100), 128  # the mask as the editor shows it: translucent pink


def mask_note(view: PreparedView, name: str, paths: list[str]) -> str:
    """One line on how ``view``'s mask was obtained, its confidence where it was segmented or estimated; the
    warning, marked ⚠, where that mask is unsure."""
    if view.warning:
        return f"⚠ {short_names(view.warning, paths)}"
    how = MASK_SOURCES.get(view.mask_source, f"mask: {view.mask_source}")
    sure = "" if view.mask_source in ("alpha", "mask") else f" (confidence {view.confidence:.2f})"
    return f"{name}: {how}{sure}"


def beside(rgb: np.ndarray, mask: np.ndarray, side: int = PREVIEW_SIDE) -> np.ndarray:
    """RGB uint8 (H, W, 3) and its mask (H, W) in [0, 1] side by side (the mask white on black), shrunk to
    ``side`` on the longest side of each: uint8 (h, 2w + 8, 3)."""
    from PIL import Image

    h, w = mask.shape
    scale = min(1.0, side / max(h, w))
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    image = np.asarray(Image.fromarray(rgb).resize(size, Image.LANCZOS))
    grey = np.asarray(Image.fromarray(np.rint(mask * 255).astype(np.uint8)).resize(size, Image.BILINEAR))
    gap = np.full((size[1], 8, 3), 255, np.uint8)
    return np.concatenate([image, gap, np.repeat(grey[..., None], 3, axis=2)], axis=1)


def mask_layer(mask: np.ndarray) -> np.ndarray:
    """A mask (H, W) in [0, 1] as the editor's layer: RGBA uint8 (H, W, 4), ``LAYER_RGB`` at ``LAYER_ALPHA``
    times the mask (the brush paints the same colour at the same opacity)."""
    out = np.empty((*mask.shape, 4), np.uint8)
    out[..., :3] = LAYER_RGB
    out[..., 3] = np.rint(np.clip(mask, 0, 1) * LAYER_ALPHA)
    return out


def mask_from_layers(layers: list[np.ndarray], size: tuple[int, int]) -> np.ndarray:
    """The mask drawn in the editor: the opacity of its layers (RGBA uint8 (H, W, 4)) over ``LAYER_ALPHA``,
    clipped to [0, 1], resized to ``size`` = (W, H) (the image's); ValueError when nothing is drawn."""
    from PIL import Image

    alpha = [np.asarray(Image.fromarray(np.asarray(x, np.uint8)).convert("RGBA").resize(size, Image.BILINEAR))
             [..., 3] for x in layers if x is not None]
    mask = np.clip(np.max(alpha, axis=0) / LAYER_ALPHA, 0.0, 1.0) if alpha else np.zeros(size[::-1])
    if not (mask > 0.5).any():
        raise ValueError("the drawn mask is empty: paint the object with the brush, then use it")
    return mask.astype(np.float32)


def short_names(message: str, paths: list[str]) -> str:
    """``message`` with each of ``paths`` replaced by its file name: uploads live at <temp>/<hash>/<name>, and
    users see the name they chose, not the server path."""
    for p in paths:
        message = message.replace(str(p), Path(p).name)
    return message
