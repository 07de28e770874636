"""Framing an RGBA view as the ShapeNet-R2N2 renders are framed: the object centred, its longest side
``OBJECT_FILL`` of a ``FRAME``-pixel square (the mean over real renders, ``../shared/data/README.md``).

The user's path (:mod:`volt3d.images`) and the generator's photo cameras
(:mod:`volt3d.data.procedural.photo`) frame with the same function, so that a model trained on framed
photo-camera renders sees at training time what a framed photo gives it.
"""

from __future__ import annotations

import numpy as np
import torch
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


REFRAME_FILL = (0.58, 0.78)  # the training draw of ``fill`` around OBJECT_FILL: masks and boxes vary


def reframe(views: torch.Tensor, probability: float, generator: torch.Generator | None,
            fill: tuple[float, float] = REFRAME_FILL) -> torch.Tensor:
    """Training augmentation: each view of ``views`` (uint8 (M, S, S, 4), square) framed as a photo is
    (:func:`frame_object`, ``fill`` uniform in ``fill``) with probability ``probability``, independently
    per view, as each photo of an object is framed on its own. Views with no opaque pixel, and RGB
    views, stay as they are. Returns a new tensor where any view changed, else ``views``."""
    if probability <= 0 or views.shape[-1] != 4 or views.shape[1] != views.shape[2]:
        return views
    draws = torch.rand(views.shape[0], generator=generator)
    fills = torch.empty(views.shape[0]).uniform_(*fill, generator=generator)
    out = views
    for m in np.nonzero((draws < probability).numpy())[0]:
        view = views[m].numpy()
        if (view[..., 3] > 127).any():
            out = out.clone() if out is views else out
            out[m] = torch.from_numpy(np.array(frame_object(view, size=view.shape[0], fill=float(fills[m]))))
    return out
