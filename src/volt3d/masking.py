"""Which mask an image gets when it has neither alpha nor a user mask (:func:`auto_mask`).

Two estimates: the shipped segmenter (:mod:`volt3d.segment`), trained on procedural clutter, and the
border-colour matting of :func:`volt3d.images.estimate_mask`, which only holds on plain backgrounds but
knows the background's colour there, so its matte carries no halo. The segmenter decides unless the
background is plain; docs/photos.md has the measurements behind the rule.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from volt3d import segment
from volt3d.images import MIN_CONFIDENCE, ImageError, estimate_mask

PLAIN_CONFIDENCE = 0.9  # a border-colour estimate at least this sure is a plain background: it is used


def auto_mask(rgb: np.ndarray, name: str, segmenter: Any = "shipped"
              ) -> tuple[np.ndarray, np.ndarray | None, float, str, str | None]:
    """The mask of an image that has neither alpha nor a user mask: (alpha, background colour or None,
    confidence, mask source, the warning when it is unsure or None).

    The shipped segmenter (:mod:`volt3d.segment`; ``segmenter``: "shipped", a ``Segmenter``, or None for
    the border matting alone) finds the object, except where the border-colour estimate
    (:func:`estimate_mask`) is confident (a plain background, confidence >= ``PLAIN_CONFIDENCE``): there
    the estimate is used, since it knows the background colour, so its matte has no halo (on procedural
    objects on plain backgrounds its mask IoU is 0.921 against the segmenter's 0.870; in clutter it is
    never that confident: docs/photos.md). ImageError when neither finds an object."""
    est = estimate_mask(rgb)
    seg = segment.shipped() if isinstance(segmenter, str) else segmenter
    if seg is not None and est.confidence >= PLAIN_CONFIDENCE and (est.alpha > 0.5).any():
        return est.alpha, est.background, est.confidence, "estimated", None
    if seg is not None:
        alpha, confidence, reason = seg(rgb)
        if not (alpha > 0.5).any():
            raise ImageError(f"{name}: no object found: the segmenter sees none ({reason}), and the border "
                             f"colour estimate neither ({est.reason}); give a mask (--mask)")
        message = None
        if confidence < segment.MIN_CONFIDENCE:
            message = (f"{name}: the segmentation is unsure ({reason}; confidence {confidence:.2f}); check "
                       "the mask, or give one (--mask) or an RGBA image with alpha")
        return alpha, None, confidence, "segmented", message
    if not (est.alpha > 0.5).any():
        raise ImageError(f"{name}: no object found against the background ({est.reason})")
    message = None
    if est.confidence < MIN_CONFIDENCE:
        message = (f"{name}: the background does not look plain ({est.reason}; confidence "
                   f"{est.confidence:.2f}); the estimated mask is probably wrong: give a mask (--mask) or "
                   "an RGBA image with alpha")
    return est.alpha, est.background, est.confidence, "estimated", message
