"""Framing an RGBA view as the ShapeNet-R2N2 renders are framed: the object centred, its longest side
``OBJECT_FILL`` of a ``FRAME``-pixel square (the mean over real renders, ``../shared/data/README.md``).

The user's path (:mod:`volt3d.images`) and the generator's photo cameras
(:mod:`volt3d.data.procedural.photo`) frame with the same function, so that a model trained on framed
photo-camera renders sees at training time what a framed photo gives it.
"""

from __future__ import annotations

import numpy as np
from PIL import Image

FRAME = 137  # side of an R2N2 render, px
OBJECT_FILL = 93 / 137  # mean longest side of the object's bounding box over the frame side


def frame_object(rgba: np.ndarray, *, size: int = FRAME, fill: float = OBJECT_FILL) -> np.ndarray:
    """Crop RGBA uint8 (H, W, 4) to the bounding box of alpha > 0.5, pad square (transparent) so
    that the box's longest side is ``fill`` of the frame, centred, and resize to (size, size, 4).
    ValueError when no pixel is opaque."""
    opaque = rgba[..., 3] > 127
    if not opaque.any():
        raise ValueError("no object: the mask is empty")
    ys, xs = np.nonzero(opaque)
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    side = max(round(max(x1 - x0, y1 - y0) / fill), 1)
    left, top = round((x0 + x1 - side) / 2), round((y0 + y1 - side) / 2)
    crop = Image.fromarray(rgba, "RGBA").crop((left, top, left + side, top + side))  # outside: transparent
    return np.asarray(crop.resize((size, size), Image.LANCZOS))
