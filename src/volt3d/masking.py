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
from volt3d.images import MIN_CONFIDENCE, ImageError, PreparedView, ReadView, estimate_mask, finish_view

PLAIN_CONFIDENCE = 0.9  # a border-colour estimate at least this sure is a plain background: it is used


SHARED = 1.0  # share of the object's colour model pooled over the views segmented together (segmenter.md)

Auto = tuple[np.ndarray, np.ndarray | None, float, str, str | None]


def auto_mask(rgb: np.ndarray, name: str, segmenter: Any = "shipped") -> Auto:
    """The mask of an image that has neither alpha nor a user mask: (alpha, background colour or None,
    confidence, mask source, the warning when it is unsure or None).

    The shipped segmenter (:mod:`volt3d.segment`; ``segmenter``: "shipped", a ``Segmenter``, or None for
    the border matting alone) finds the object, except where the border-colour estimate
    (:func:`estimate_mask`) is confident (a plain background, confidence >= ``PLAIN_CONFIDENCE``): there
    the estimate is used, since it knows the background colour, so its matte has no halo (on procedural
    objects on plain backgrounds its mask IoU is 0.921 against the segmenter's 0.870; in clutter it is
    never that confident: docs/photos.md). ImageError when neither finds an object."""
    out = auto_masks([rgb], [name], segmenter)[0]
    if isinstance(out, ImageError):
        raise out
    return out


def auto_masks(rgbs: list[np.ndarray], names: list[str], segmenter: Any = "shipped",
               shared: float | None = None) -> list[Auto | ImageError]:
    """:func:`auto_mask` for the views of one object: those the segmenter cuts out are segmented together
    (``Segmenter.views`` with ``shared``, default ``SHARED``: the object's colours pooled over them), the
    others alone. An image where no object is found gets its :class:`ImageError` in the list."""
    shared = SHARED if shared is None else shared
    seg = segment.shipped() if isinstance(segmenter, str) else segmenter
    ests = [estimate_mask(rgb) for rgb in rgbs]
    plain = [seg is not None and e.confidence >= PLAIN_CONFIDENCE and bool((e.alpha > 0.5).any())
             for e in ests]
    todo = [i for i, p in enumerate(plain) if seg is not None and not p]
    if len(todo) > 1 and hasattr(seg, "views"):
        found = dict(zip(todo, seg.views([rgbs[i] for i in todo], shared=shared), strict=True))
    else:
        found = {i: seg(rgbs[i]) for i in todo}
    return [_one(name, est, found.get(i), is_plain)
            for i, (name, est, is_plain) in enumerate(zip(names, ests, plain, strict=True))]


def _one(name: str, est: Any, seg_result: tuple | None, plain: bool) -> Auto | ImageError:
    """One view's :data:`Auto` (or its error) from its border-colour estimate and segmenter result."""
    if plain:
        return est.alpha, est.background, est.confidence, "estimated", None
    if seg_result is not None:
        alpha, confidence, reason = seg_result
        if not (alpha > 0.5).any():
            return ImageError(f"{name}: no object found: the segmenter sees none ({reason}), and the border "
                              f"colour estimate neither ({est.reason}); give a mask (--mask)")
        message = None
        if confidence < segment.MIN_CONFIDENCE:
            message = (f"{name}: the segmentation is unsure ({reason}; confidence {confidence:.2f}); check "
                       "the mask, or give one (--mask) or an RGBA image with alpha")
        return alpha, None, confidence, "segmented", message
    if not (est.alpha > 0.5).any():
        return ImageError(f"{name}: no object found against the background ({est.reason})")
    message = None
    if est.confidence < MIN_CONFIDENCE:
        message = (f"{name}: the background does not look plain ({est.reason}; confidence "
                   f"{est.confidence:.2f}); the estimated mask is probably wrong: give a mask (--mask) or "
                   "an RGBA image with alpha")
    return est.alpha, est.background, est.confidence, "estimated", message


def finish_views(reads: list[ReadView], *, segmenter: Any = "shipped", **frame: Any
                 ) -> list[PreparedView | ImageError]:
    """The :class:`ReadView` s of one object's views, masked (those without a mask of their own by
    :func:`auto_masks`, together), matted and framed (:func:`finish_view` with ``frame``); a view that
    cannot be gets its :class:`ImageError` in the list."""
    need = [i for i, r in enumerate(reads) if r.alpha is None]
    autos = dict(zip(need, auto_masks([reads[i].rgb for i in need], [reads[i].name for i in need],
                                      segmenter), strict=True))
    out: list[PreparedView | ImageError] = []
    for i, read in enumerate(reads):
        auto = autos.get(i)
        try:
            if isinstance(auto, ImageError):
                raise auto
            out.append(finish_view(read, auto, **frame))
        except ImageError as e:
            out.append(e)
    return out
