"""Users' own pictures → RGBA views framed as the ShapeNet-R2N2 renders are.

The models were trained on 137×137 RGBA renders with a transparent background in which the
object's longest side spans about 93 px (mean over real objects; ``../shared/data/README.md``
beside the checkout). A photo is turned into such a view in four steps:

1. **Read** (:func:`open_image`): any PIL format (PNG 8/16-bit, palette, L/LA/RGB/RGBA, JPEG,
   WebP, ...), from a file, its bytes, a PIL image, an array or a tensor (:mod:`volt3d.image_sources`),
   EXIF orientation applied, file size and pixel count limited, every failure an
   :class:`ImageError` naming the file (or the type, shape and dtype given).
2. **Mask**: a user mask if one is given; else the alpha channel if it has one that is not fully
   opaque; else :func:`estimate_mask` from the colour statistics of the image border (plain
   backgrounds only, with a confidence that warns when the background is not plain).
3. **Matte** (:func:`matte`): background colour removed from the soft edge pixels.
4. **Frame** (:func:`frame_object`): crop to the mask's bounding box, pad square so the longest
   side fills ``fill`` (93/137) of the frame, resize to 137×137.

Images: uint8 (H, W, C), C = 3 or 4; masks and alpha: float32 (H, W) in [0, 1].
"""

from __future__ import annotations

import dataclasses
import io
import os
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError
from scipy import ndimage

from volt3d.data.framing import FRAME, OBJECT_FILL
from volt3d.data.framing import frame_object as _frame_object
from volt3d.image_sources import (  # the errors are re-exported: volt3d.images.ImageError
    ImageError,
    MissingImageError,  # noqa: F401
    check_file,
    describe,
    encoded,
    from_array,
    is_tensor,
    wrong_type,
)

MAX_PIXELS = 50_000_000
MAX_FILE_BYTES = 64 * 2**20
MIN_SIDE = 16
WORK_SIDE = 1024  # images are shrunk to this longest side before masking; the output is 137 px
MIN_CONFIDENCE = 0.5  # below this, estimate_mask's result is reported as unreliable

# What a user may pass as an image (volt3d.image_sources): a path, an encoded file's bytes, a PIL image of
# any mode, a numpy array or torch tensor.
ImageSource = str | os.PathLike | bytes | bytearray | memoryview | Image.Image | np.ndarray | Any
PIXELS_HINT = " (max_pixels; volt3d reconstruct --max-pixels N or VOLT3D_MAX_PIXELS=N raises it)"


class BackgroundWarning(UserWarning):
    """The background of an RGB image does not look plain: the estimated mask may be wrong."""


@dataclasses.dataclass(frozen=True)
class MaskEstimate:
    """alpha: float32 (H, W) in [0, 1]; background: the fitted background colour at every pixel,
    float32 (H, W, 3); confidence in [0, 1] and the reason when it is low."""

    alpha: np.ndarray
    background: np.ndarray
    confidence: float
    reason: str


@dataclasses.dataclass(frozen=True)
class PreparedView:
    """One input image after :func:`prepare_image`: ``rgba`` uint8 (137, 137, 4), transparent
    background. ``mask_source`` is "alpha", "mask", "segmented" or "estimated"; ``confidence`` is 1
    unless the mask was segmented or estimated; ``warning`` is the message given when that mask is
    unsure. ``mask``: the mask that was used, float32 (H, W) in [0, 1] at the size the image was
    read at (its longest side at most ``WORK_SIDE``), for showing beside the image."""

    name: str
    rgba: np.ndarray
    mask_source: str
    confidence: float = 1.0
    warning: str | None = None
    mask: np.ndarray | None = None


def _normalise_mode(im: Image.Image, name: str) -> Image.Image:
    """RGB or RGBA, 8 bit, whatever the source mode (16-bit and float grey, palette, LA, CMYK...)."""
    if im.mode in ("I;16", "I;16L", "I;16B", "I;16N", "I", "F"):
        a = np.asarray(im).astype(np.float64)
        if im.mode == "F" and a.max(initial=0) <= 1.0:
            a = a * 255.0
        elif im.mode.startswith("I;16") or a.max(initial=0) > 255:
            a = a / 257.0
        im = Image.fromarray(np.clip(np.rint(a), 0, 255).astype(np.uint8), "L")
    if im.mode == "P":
        return im.convert("RGBA" if im.has_transparency_data else "RGB")
    keyed = im.mode in ("L", "RGB") and "transparency" in im.info  # a colour key in a PNG tRNS chunk
    if im.mode in ("RGBA", "LA", "La", "PA", "RGBa") or keyed:
        return im.convert("RGBA")
    try:
        return im.convert("RGB")
    except (ValueError, OSError) as e:
        raise ImageError(f"{name}: unsupported image mode {im.mode!r} ({e})") from None


def open_image(
    source: ImageSource,
    *,
    max_pixels: int = MAX_PIXELS,
    max_bytes: int = MAX_FILE_BYTES,
    work_side: int | None = WORK_SIDE,
) -> Image.Image:
    """Read ``source`` (any kind of :mod:`volt3d.image_sources`: a path, an encoded file's bytes, a PIL
    image of any mode, an array or tensor) as an RGB or RGBA PIL image, EXIF orientation applied, shrunk
    to ``work_side`` on its longest side. Raises :class:`ImageError` naming the file (or the type, shape
    and dtype given) for a directory, a missing, unreadable, empty, truncated or non-image file, too many
    pixels (``max_pixels``), too many bytes, a side shorter than ``MIN_SIDE``, or a source that is no
    image."""
    name = describe(source)
    if isinstance(source, np.ndarray) or is_tensor(source):
        return _decode(from_array(source, name), name, max_pixels, work_side, from_file=False)
    if isinstance(source, Image.Image):
        return _decode(source, name, max_pixels, work_side, from_file=False)
    if isinstance(source, bytes | bytearray | memoryview):
        return _read(encoded(source, name, max_bytes), name, max_pixels, work_side)
    if not isinstance(source, str | os.PathLike):
        raise wrong_type(source, name)
    path = Path(source)
    check_file(path, max_bytes, given=name)
    return _read(path, name, max_pixels, work_side)


def _read(file: Path | io.BytesIO, name: str, max_pixels: int, work_side: int | None) -> Image.Image:
    """:func:`_decode` of an image file. PIL's own pixel limit is silenced (``max_pixels`` is ours) and its
    refusal past twice that limit is told in our terms."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(file) as im:
                return _decode(im, name, max_pixels, work_side, from_file=True)
    except UnidentifiedImageError:
        raise ImageError(f"{name}: not an image (the contents are not in any format PIL reads)") from None
    except Image.DecompressionBombError as e:
        found = re.search(r"\((\d+) pixels\)", str(e))
        size = _mp(int(found.group(1))) if found else "too many pixels"
        pil = 2 * (Image.MAX_IMAGE_PIXELS or 0)
        limit = f"the limit is {_mp(max_pixels)}{PIXELS_HINT}" if max_pixels < pil else \
            f"more than PIL opens ({_mp(pil)})"
        raise ImageError(f"{name}: {size}, {limit}") from None
    except ImageError:
        raise
    except OSError as e:
        raise ImageError(f"{name}: cannot be read ({e})") from None


def _mp(pixels: float) -> str:
    mp = pixels / 1e6
    return f"{mp:,.0f} MP" if mp >= 100 else f"{mp:.3g} MP"


def _decode(im: Image.Image, name: str, max_pixels: int, work_side: int | None, *,
            from_file: bool) -> Image.Image:
    """Size checks, then decode, EXIF transpose, mode normalisation and shrinking; a new image."""
    w, h = im.size
    if w * h > max_pixels:
        raise ImageError(f"{name}: {w}×{h} = {_mp(w * h)}, the limit is {_mp(max_pixels)}{PIXELS_HINT}")
    if min(w, h) < MIN_SIDE:
        raise ImageError(f"{name}: {w}×{h} px is too small, each side needs at least {MIN_SIDE} px")
    if from_file and work_side and im.format == "JPEG" and max(w, h) > 2 * work_side:
        im.draft("RGB", (work_side, work_side))  # decode JPEG at a reduced scale: much faster
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # max_pixels is checked above
            im.load()
            im = ImageOps.exif_transpose(im)
    except (OSError, SyntaxError, ValueError) as e:
        raise ImageError(f"{name}: broken or truncated image data ({e})") from None
    im = _normalise_mode(im, name)
    if work_side and max(im.size) > work_side:
        scale = work_side / max(im.size)
        im = im.resize((max(1, round(im.width * scale)), max(1, round(im.height * scale))), Image.LANCZOS)
    return im


def open_mask(source: ImageSource, size: tuple[int, int], *, image_name: str = "") -> np.ndarray:
    """A user mask (white = object) as float32 (H, W) in [0, 1], resized to ``size`` = (W, H).
    Its aspect ratio must match the image's (within 1%); EXIF orientation is applied."""
    name = describe(source)
    im = open_image(source, work_side=None)
    if abs(im.width / im.height - size[0] / size[1]) > 0.01 * size[0] / size[1]:
        raise ImageError(f"{name}: mask is {im.width}×{im.height}, its image {image_name} is "
                         f"{size[0]}×{size[1]}: expected the same aspect ratio")
    m = im.getchannel("A") if im.mode == "RGBA" and im.getextrema()[3][0] < 255 else im.convert("L")
    return np.asarray(m.resize(size, Image.BILINEAR), dtype=np.float32) / 255.0


def _border(h: int, w: int, width: int) -> np.ndarray:
    b = np.zeros((h, w), bool)
    b[:width], b[-width:], b[:, :width], b[:, -width:] = True, True, True, True
    return b


def estimate_mask(rgb: np.ndarray) -> MaskEstimate:
    """Soft object mask of an RGB image with a plain background, from its border statistics.

    The background is modelled as a bilinear colour field B(x, y) (a lit backdrop: uniform or a
    smooth gradient), fitted robustly to a 2%-wide strip along the border (object pixels that
    touch the border are trimmed as outliers). A pixel is object where its colour distance to B
    exceeds max(5σ, 12) grey levels, σ the robust per-channel spread of the border residuals; specks are
    removed and pinholes filled. Alpha is soft in a 2-pixel band around the boundary: the distance
    to B over the local object contrast, i.e. the mixing weight of a linear blend of object and
    background colours.

    Confidence (min of three terms) falls when the border is not plain: a large σ, a large
    fraction of border pixels far from B (clutter, or an object cut by the frame), or a mask that
    covers nearly all or nothing of the image.
    """
    rgb = np.asarray(rgb, dtype=np.float32)
    h, w = rgb.shape[:2]
    width = max(2, round(0.02 * min(h, w)))
    border = _border(h, w, width)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    xs, ys = 2 * xs / max(w - 1, 1) - 1, 2 * ys / max(h - 1, 1) - 1
    design = np.stack([np.ones_like(xs), xs, ys, xs * ys], -1)  # bilinear colour field
    a_b, c_b = design[border], rgb[border]
    keep = np.ones(len(c_b), bool)
    for _ in range(4):  # trimmed least squares: refit on the pixels close to the current fit
        coef, *_ = np.linalg.lstsq(a_b[keep], c_b[keep], rcond=None)
        res = np.linalg.norm(c_b - a_b @ coef, axis=1)
        sigma = max(float(np.median(res[keep])) / 1.538, 0.5)  # per channel: median of a χ₃ is 1.538σ
        keep = res < max(4.0 * sigma, 6.0)
    background = (design @ coef).astype(np.float32)
    dist = np.linalg.norm(rgb - background, axis=-1)
    thresh = max(5.0 * sigma, 12.0)

    hard = dist > thresh
    labels, n = ndimage.label(hard)
    if n:
        areas = ndimage.sum(hard, labels, index=np.arange(1, n + 1))
        small = areas < max(0.02 * areas.max(), 5e-4 * h * w)
        hard[np.isin(labels, np.flatnonzero(small) + 1)] = False
    holes = ndimage.binary_fill_holes(hard) & ~hard
    hl, hn = ndimage.label(holes)
    if hn:
        hole_areas = ndimage.sum(holes, hl, index=np.arange(1, hn + 1))
        hard |= np.isin(hl, np.flatnonzero(hole_areas < 1e-3 * h * w) + 1)

    inner = ndimage.binary_erosion(hard, iterations=1)
    band = ndimage.binary_dilation(hard, iterations=2) & ~inner
    win = 7
    weight = ndimage.uniform_filter(inner.astype(np.float32), win)
    contrast = ndimage.uniform_filter(dist * inner, win) / np.maximum(weight, 1e-6)
    contrast = np.where(weight > 0, contrast, thresh * 2)
    floor = 2.0 * sigma
    soft = np.clip((dist - floor) / np.maximum(contrast - floor, 1.0), 0.0, 1.0)
    alpha = np.where(inner, 1.0, np.where(band, soft, 0.0)).astype(np.float32)

    outliers = 1.0 - float(keep.mean())
    coverage = float(hard.mean())
    c_noise = float(np.clip(1.0 - (sigma - 5.0) / 10.0, 0.0, 1.0))
    c_border = float(np.clip(1.0 - (outliers - 0.05) / 0.25, 0.0, 1.0))
    c_cover = float(np.clip(min((0.9 - coverage) / 0.2, coverage / 0.002), 0.0, 1.0))
    confidence = min(c_noise, c_border, c_cover)
    return MaskEstimate(alpha, background, confidence, _mask_reason(sigma, outliers, coverage,
                                                                    (c_noise, c_border, c_cover)))


def _mask_reason(sigma: float, outliers: float, coverage: float, terms: tuple[float, float, float]) -> str:
    """The criteria of :func:`estimate_mask` that lowered its confidence, the weakest first, each with the
    value found and what a plain background gives; the three values when none did."""
    failing = sorted((t, i) for i, t in enumerate(terms) if t < 1.0)
    texts = (f"the border's colour varies by {sigma:.1f} grey levels (a plain background: 5 or less)",
             f"{100 * outliers:.0f}% of the border is not background-coloured (plain: 5% or less; clutter "
             "or an object cut by the frame)",
             f"the mask covers {100 * coverage:.1f}% of the image (expected 0.2% to 70%)")
    if failing:
        return "; ".join(texts[i] for _, i in failing)
    return (f"plain background: colour noise {sigma:.1f} grey levels, {100 * outliers:.0f}% of the border "
            f"off it, the mask covers {100 * coverage:.1f}% of the image")


def matte(rgb: np.ndarray, alpha: np.ndarray, background: np.ndarray | None = None) -> np.ndarray:
    """RGBA uint8 (H, W, 4) from RGB uint8 (H, W, 3) and alpha (H, W) in [0, 1].

    Edge pixels are modelled as C = a·F + (1 − a)·B; with the background colour B known, the
    object colour F = (C − (1 − a)·B) / a is recovered so the edges carry no background halo.
    Fully transparent pixels are black, as in the R2N2 renders.
    """
    rgb = np.asarray(rgb, dtype=np.float32)
    a = np.asarray(alpha, dtype=np.float32)[..., None]
    if background is not None:
        fg = (rgb - (1.0 - a) * background) / np.maximum(a, 1e-3)
        rgb = np.where(a > 0.05, np.clip(fg, 0, 255), rgb)
    rgb = np.where(a > 0, rgb, 0.0)
    out = np.concatenate([rgb, a * 255.0], axis=-1)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def frame_object(rgba: np.ndarray, *, size: int = FRAME, fill: float = OBJECT_FILL,
                 name: str = "") -> np.ndarray:
    """:func:`volt3d.data.framing.frame_object`, its error an :class:`ImageError` naming the image."""
    try:
        return _frame_object(rgba, size=size, fill=fill)
    except ValueError as e:
        raise ImageError(f"{name}: {e}") from None


def keep_frame(rgba: np.ndarray, *, size: int = FRAME, name: str = "") -> np.ndarray:
    """RGBA uint8 (H, W, 4) padded square (transparent, centred) and resized to (size, size, 4)."""
    if not (rgba[..., 3] > 127).any():
        raise ImageError(f"{name}: no object: the mask is empty")
    h, w = rgba.shape[:2]
    side = max(h, w)
    im = Image.fromarray(rgba, "RGBA")
    if h != w:
        im = im.crop(((w - side) // 2, (h - side) // 2, (w - side) // 2 + side, (h - side) // 2 + side))
    return np.asarray(im.resize((size, size), Image.LANCZOS)) if side != size else np.asarray(im)


@dataclasses.dataclass(frozen=True)
class ReadView:
    """An image read for :func:`finish_view`: name, RGB uint8 (H, W, 3), size, and its own mask with where
    it came from ("mask" or "alpha"), or None (it then needs :func:`volt3d.masking.auto_mask`)."""

    name: str
    rgb: np.ndarray
    size: tuple[int, int]
    alpha: np.ndarray | None
    mask_source: str | None


def read_view(source: ImageSource, mask: ImageSource | None = None, *, max_pixels: int = MAX_PIXELS,
              max_bytes: int = MAX_FILE_BYTES) -> ReadView:
    """Read one view and its mask (the given one, else the image's alpha, else none yet)."""
    name = describe(source)
    im = open_image(source, max_pixels=max_pixels, max_bytes=max_bytes)
    arr = np.asarray(im)
    alpha, mask_source = None, None
    if mask is not None:
        alpha, mask_source = open_mask(mask, im.size, image_name=name), "mask"
        if alpha.max() <= 0.5:
            raise ImageError(f"{describe(mask)}: the mask of {name} is empty (no pixel above 0.5)")
    elif arr.shape[2] == 4 and arr[..., 3].min() < 250:
        alpha, mask_source = arr[..., 3].astype(np.float32) / 255.0, "alpha"
        if not (arr[..., 3] > 127).any():
            raise ImageError(f"{name}: the image is fully transparent (alpha is 0 everywhere): no object")
    return ReadView(name, arr[..., :3], im.size, alpha, mask_source)


def finish_view(view: ReadView, auto: tuple | None = None, *, size: int = FRAME, fill: float = OBJECT_FILL,
                framing: str = "auto", warn: bool = True) -> PreparedView:
    """Matte and frame a :class:`ReadView`; ``auto``: the result of :func:`volt3d.masking.auto_mask` for
    a view without a mask of its own (its warning is issued here with ``warn``)."""
    if framing not in ("auto", "crop", "keep"):
        raise ValueError(f"framing must be 'auto', 'crop' or 'keep', found {framing!r}")
    alpha, background, confidence, mask_source, message = (
        (view.alpha, None, 1.0, view.mask_source, None) if view.alpha is not None else auto)
    if message is not None and warn:
        warnings.warn(message, BackgroundWarning, stacklevel=3)
    rgba = matte(view.rgb, alpha, background)
    if framing == "keep" or (framing == "auto" and mask_source == "alpha" and view.size == (size, size)):
        rgba = keep_frame(rgba, size=size, name=view.name)
    else:
        rgba = frame_object(rgba, size=size, fill=fill, name=view.name)
    return PreparedView(view.name, rgba, mask_source, confidence, message, alpha)


def prepare_image(
    source: ImageSource,
    mask: ImageSource | None = None,
    *,
    size: int = FRAME,
    fill: float = OBJECT_FILL,
    max_pixels: int = MAX_PIXELS,
    max_bytes: int = MAX_FILE_BYTES,
    framing: str = "auto",
    warn: bool = True,
    segmenter: Any = "shipped",
) -> PreparedView:
    """Read, mask, matte and frame one view (see the module docstring): :func:`read_view`, then
    :func:`volt3d.masking.auto_mask` where it has no mask of its own, then :func:`finish_view`. An
    unreliable mask estimate issues a :class:`BackgroundWarning` (``warn``) and is reported in the result.
    Several views of one object: :func:`volt3d.inference.prepare_views`, which segments them together.

    framing: "crop" frames the object as described above; "keep" keeps the image's own framing
    (padded square, resized to ``size``); "auto" keeps it for an image that already is a
    ``size``×``size`` render with alpha (an R2N2 view: it then reaches the model exactly as in
    the dataset) and crops otherwise.
    """
    view = read_view(source, mask, max_pixels=max_pixels, max_bytes=max_bytes)
    from volt3d.masking import auto_mask

    auto = auto_mask(view.rgb, view.name, segmenter) if view.alpha is None else None
    return finish_view(view, auto, size=size, fill=fill, framing=framing, warn=warn)
