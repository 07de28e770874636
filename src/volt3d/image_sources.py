"""What a user may pass as an image, and the one message for what cannot be one.

An image source is one of

- a path (``str`` or ``os.PathLike``) to an image file;
- the contents of an encoded image file (``bytes``, ``bytearray``, ``memoryview``: PNG, JPEG, WebP, ...);
- a PIL image of any mode (:func:`volt3d.images.open_image` brings every mode to RGB or RGBA);
- a numpy array or a torch tensor: (H, W) grey, (H, W, C) with C = 1 (grey), 2 (grey + alpha), 3 (RGB)
  or 4 (RGBA), a tensor also channels-first (C, H, W) as torch stores images; dtype bool, uint8, uint16,
  another integer type holding values in [0, 255], or float (16, 32 or 64 bit) in [0, 1].

Anything else (None, a number, a list where one image is expected, a 1-D or 4-D array, complex or object
values, a float image in [0, 255], an empty array) is an :class:`ImageError` that names the type, shape
and dtype it was given and says what is expected. A stack of views, (M, H, W, C) or (M, C, H, W), is M
images to :func:`volt3d.inference.prepare_views`, not one.
"""

from __future__ import annotations

import io
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

EXPECTED = ("a path, the bytes of an image file, a PIL image, or an array/tensor (H, W) or (H, W, C) with 1 "
            "to 4 channels, a tensor also (C, H, W)")
EXPECTED_DTYPE = "bool, uint8, uint16, integers in [0, 255] or floats in [0, 1]"


class ImageError(ValueError):
    """An input image that cannot be used; the message names the file (or the array) and why."""


class MissingImageError(ImageError, FileNotFoundError):
    """The named image file does not exist."""


def is_tensor(x: Any) -> bool:
    """Whether ``x`` is a torch tensor (without importing torch where the caller has not)."""
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)


def describe(source: Any) -> str:
    """A short name for an image source, for messages: the path, or the type with its shape and dtype."""
    if isinstance(source, str | os.PathLike):
        return str(source)
    if isinstance(source, Image.Image):
        return getattr(source, "filename", "") or f"<PIL image {source.mode} {source.width}×{source.height}>"
    if isinstance(source, np.ndarray):
        return f"<array {source.dtype} {tuple(source.shape)}>"
    if is_tensor(source):
        return f"<tensor {str(source.dtype).removeprefix('torch.')} {tuple(source.shape)}>"
    if isinstance(source, bytes | bytearray | memoryview):
        return f"<{len(source)} bytes>"
    if isinstance(source, list | tuple):
        return f"<{type(source).__name__} of {len(source)}>"
    return "None" if source is None else f"<{type(source).__name__}>"


def a_type(x: Any) -> str:
    """``x``'s type for a message: "None", "an int", "a dict"."""
    name = type(x).__name__
    return "None" if x is None else f"{'an' if name[0] in 'aeiou' else 'a'} {name}"


def wrong_type(source: Any, name: str) -> ImageError:
    """The error for a source that is none of the kinds above."""
    found = a_type(source)
    hint = ""
    if isinstance(source, list | tuple):
        found += f" of {len(source)}"
        hint = ": give the images of one object as one flat list, one image per item"
    return ImageError(f"{name}: expected one image ({EXPECTED}), found {found}{hint}")


def check_file(path: Path, max_bytes: int, given: str | None = None) -> None:
    """An image file that exists, is a file, can be read and holds 1 to ``max_bytes`` bytes; ImageError
    (MissingImageError when it does not exist) naming it otherwise. ``given``: the text the path was given
    as (a URL is told apart)."""
    if not path.exists():
        if (given or "").startswith(("http://", "https://")):
            raise MissingImageError(f"{given}: no such file (URLs are not fetched: download the image first)")
        raise MissingImageError(f"{path}: no such file")
    if path.is_dir():
        raise ImageError(f"{path}: is a directory, expected an image file")
    try:
        size = path.stat().st_size
        with open(path, "rb"):
            pass
    except OSError as e:
        raise ImageError(f"{path}: cannot be read ({e.strerror or e})") from None
    if size == 0:
        raise ImageError(f"{path}: empty file, expected an image")
    if size > max_bytes:
        raise ImageError(f"{path}: file is {size / 2**20:.1f} MiB, the limit is {max_bytes / 2**20:.0f} MiB")


def encoded(data: bytes | bytearray | memoryview, name: str, max_bytes: int) -> io.BytesIO:
    """The bytes of an encoded image file as a file object for ``Image.open``; ImageError when they are
    empty or more than ``max_bytes``."""
    data = bytes(data)
    if not data:
        raise ImageError(f"{name}: no bytes, expected the contents of an image file (PNG, JPEG, ...)")
    if len(data) > max_bytes:
        raise ImageError(f"{name}: {len(data) / 2**20:.1f} MiB, the limit is {max_bytes / 2**20:.0f} MiB")
    return io.BytesIO(data)


def _tensor_array(t: Any) -> np.ndarray:
    """A torch tensor as a numpy array in (H, W[, C]) order; a channels-first (C, H, W) one is moved."""
    t = t.detach().cpu()
    if t.is_floating_point() and t.dtype not in (sys.modules["torch"].float32, sys.modules["torch"].float64):
        t = t.float()  # float16 and bfloat16: numpy has no bfloat16
    if t.ndim == 3 and t.shape[0] in (1, 2, 3, 4) and t.shape[-1] not in (1, 2, 3, 4):
        t = t.permute(1, 2, 0)
    return t.numpy()


def _check_shape(a: np.ndarray, name: str) -> np.ndarray:
    """``a`` as (H, W) or (H, W, C) with C = 2, 3 or 4; ImageError saying what the shape is otherwise."""
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim == 2 or (a.ndim == 3 and a.shape[2] in (2, 3, 4)):
        if a.size == 0:
            raise ImageError(f"{name}: empty array (shape {a.shape}), expected an image (H, W) or (H, W, C)")
        return a
    expected = "expected an array (H, W) or (H, W, C), C = 1 (grey), 2 (grey + alpha), 3 (RGB) or 4 (RGBA)"
    if a.ndim == 0:
        found = f"a 0-D array (one value, {a.item()!r})"
    elif a.ndim == 1:
        found = f"a 1-D array of {a.shape[0]} values"
    elif a.ndim == 3 and a.shape[0] in (1, 2, 3, 4):
        found = (f"shape {a.shape}, which looks channels-first: transpose it to (H, W, C), e.g. "
                 "a.transpose(1, 2, 0)")
    elif a.ndim >= 4:
        found = (f"shape {a.shape}: a stack of images is several views; pass it to prepare_views or "
                 "reconstruct (M, H, W, C), or one image of it")
    else:
        found = f"shape {a.shape}"
    raise ImageError(f"{name}: {expected}, found {found}")


def _as_uint8(a: np.ndarray, name: str) -> np.ndarray:
    """The values of ``a`` as uint8, by its dtype: bool ×255, 16-bit /257, integers as they are (in [0, 255]),
    floats ×255 (in [0, 1]); ImageError naming the dtype and the range found otherwise."""
    kind = a.dtype.kind
    if kind == "b":
        return a.astype(np.uint8) * 255
    if kind == "u" and a.dtype.itemsize == 1:
        return a
    if kind == "u" and a.dtype.itemsize == 2:
        return np.rint(a / 257.0).astype(np.uint8)
    if kind in "iu":
        lo, hi = int(a.min()), int(a.max())
        if lo < 0 or hi > 255:
            raise ImageError(f"{name}: {a.dtype} images must hold values in [0, 255], found [{lo}, {hi}]; "
                             "convert 16-bit images to uint16")
        return a.astype(np.uint8)
    if kind == "f":
        if not np.isfinite(a).all():
            raise ImageError(f"{name}: float image with NaN or infinite values; expected floats in [0, 1]")
        lo, hi = float(a.min()), float(a.max())
        if lo < 0 or hi > 1:
            hint = "; divide a 0..255 image by 255" if hi <= 255 and lo >= 0 else ""
            raise ImageError(f"{name}: float images must hold values in [0, 1], found [{lo:g}, {hi:g}]{hint}")
        return np.rint(a.astype(np.float64) * 255).astype(np.uint8)
    what = {"c": "complex values", "O": "Python objects (a list of arrays of different shapes?)",
            "U": "text", "S": "bytes"}.get(kind, "values")
    raise ImageError(f"{name}: dtype {a.dtype} holds {what}; expected {EXPECTED_DTYPE}")


def from_array(a: Any, name: str) -> Image.Image:
    """A PIL image (L, LA, RGB or RGBA) of a numpy array or torch tensor (see the module docstring)."""
    a = _tensor_array(a) if is_tensor(a) else a
    a = _check_shape(a, name)
    return Image.fromarray(np.ascontiguousarray(_as_uint8(a, name)))  # L, LA, RGB or RGBA by the shape
