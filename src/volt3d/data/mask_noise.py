"""Training augmentation: a view's mask made wrong the ways a segmenter's masks are, then framed by it.

A photo reaches the model through a segmenter (:mod:`volt3d.segment`) whose masks are good, not exact: on
the procedural photo split its mask IoU is 0.82, and the same photos with their true masks give the
default 0.67 IoU against 0.56 through the segmenter (docs/photos.md). Renders have exact masks, so a model
trained on them never sees what a segmented photo looks like. :func:`corrupt` gives it that: the mask
grows (a ring of the background leaks in), shrinks, loses a part (a hole, a leg cut off) or gains one (a
blob of background stuck to the object), and the view is then framed by the wrong mask, as
``volt3d reconstruct`` frames a photo by its mask (:func:`volt3d.data.framing.frame_object`).
``PreprocessConfig.mask_noise_probability`` applies it to each training view with that probability.
Measured once (docs/photos.md, finding 11): on half the views of the photo-camera fine-tune it changed
no val figure by more than 0.001, so the shipped models trained without it.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy import ndimage

from volt3d.data.framing import REFRAME_FILL, frame_object

KINDS = ("grow", "shrink", "hole", "blob")


def _texture(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """Smooth random colour blotches uint8 (H, W, 3): a stand-in for the background a wrong mask lets in."""
    k = int(rng.integers(2, 9))
    grid = rng.random((k, k, 3))
    zoom = (shape[0] / k, shape[1] / k, 1)
    return (np.clip(ndimage.zoom(grid, zoom, order=1)[: shape[0], : shape[1]], 0, 1) * 255).astype(np.uint8)


def _ellipse(shape: tuple[int, int], cy: float, cx: float, ry: float, rx: float) -> np.ndarray:
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    return ((yy - cy) / max(ry, 1.0)) ** 2 + ((xx - cx) / max(rx, 1.0)) ** 2 <= 1.0


def corrupt(view: np.ndarray, rng: np.random.Generator, kind: str | None = None,
            fill: tuple[float, float] = REFRAME_FILL) -> np.ndarray:
    """``view`` (uint8 (S, S, 4), square, RGBA) with its mask made wrong one way of ``KINDS`` (random when
    ``kind`` is None), then framed by the new mask (its box centred, its longest side ``fill`` of the
    frame, drawn uniformly):

    - ``grow``: dilated by 1-4 px; the ring that joins it shows a random colour texture (the background);
    - ``shrink``: eroded by 1-3 px (the object's rim lost);
    - ``hole``: an ellipse of 10-35 % of the object's box, centred in the object, cut out (a part lost);
    - ``blob``: an ellipse of 10-35 % of the box, centred on the box's edge, added, textured.

    A view with no opaque pixel, or one the change would empty, comes back as it was."""
    kind = str(rng.choice(KINDS)) if kind is None else kind
    if kind not in KINDS:
        raise ValueError(f"mask noise: kind {kind!r} is not one of {KINDS}")
    alpha = view[..., 3] > 127
    if not alpha.any():
        return view
    out = view.copy()
    ys, xs = np.nonzero(alpha)
    h, w = ys.max() - ys.min() + 1, xs.max() - xs.min() + 1
    if kind == "grow":
        ring = ndimage.binary_dilation(alpha, iterations=int(rng.integers(1, 5))) & ~alpha
        out[ring, :3] = _texture(rng, alpha.shape)[ring]
        out[ring, 3] = 255
    elif kind == "shrink":
        kept = ndimage.binary_erosion(alpha, iterations=int(rng.integers(1, 4)))
        out[~kept, 3] = 0  # the soft rim outside the mask too, or it stays as a faint outline
    else:
        ry, rx = h * rng.uniform(0.1, 0.35), w * rng.uniform(0.1, 0.35)
        if kind == "hole":
            i = int(rng.integers(len(ys)))
            out[_ellipse(alpha.shape, ys[i], xs[i], ry, rx), 3] = 0
        else:
            side = int(rng.integers(4))
            t = rng.uniform(0, 1)
            cy = [ys.min(), ys.max(), ys.min() + t * h, ys.min() + t * h][side]
            cx = [xs.min() + t * w, xs.min() + t * w, xs.min(), xs.max()][side]
            blob = _ellipse(alpha.shape, cy, cx, ry, rx) & ~alpha
            out[blob, :3] = _texture(rng, alpha.shape)[blob]
            out[blob, 3] = 255
    if not (out[..., 3] > 127).any():
        return view
    return frame_object(out, size=view.shape[0], fill=float(rng.uniform(*fill)))


def mask_noise(views: torch.Tensor, probability: float, generator: torch.Generator | None) -> torch.Tensor:
    """Each view of ``views`` (uint8 (M, S, S, 4), square) through :func:`corrupt` with probability
    ``probability``, independently per view (each photo of an object is segmented on its own). RGB views
    and ``probability`` 0 leave ``views`` as they are. Returns a new tensor where any view changed."""
    if probability <= 0 or views.shape[-1] != 4 or views.shape[1] != views.shape[2]:
        return views
    draws = torch.rand(views.shape[0], generator=generator)
    seed = int(torch.randint(0, 2**62, (), generator=generator))
    rng = np.random.default_rng(seed)
    out = views
    for m in np.nonzero((draws < probability).numpy())[0]:
        view = views[m].numpy()
        changed = corrupt(view, rng)
        if changed is not view:
            out = out.clone() if out is views else out
            out[m] = torch.from_numpy(np.array(changed))
    return out
