"""Procedural clutter: an object's RGBA render composited into a photo-like RGB scene, with its mask.

What a photo adds to a render, drawn from a numpy Generator, in numpy only (or, given one, over a crop of
a photograph: :func:`photo_crop`):

- **a scene behind the object**: a room (a wall and a floor meeting at a horizon, the floor in
  perspective with tiles, planks or a rug-like noise), an outdoor ground under a sky gradient, a
  "dead leaves" collage of overlapping shapes, or coloured 1/f noise;
- **other objects**: distractor renders pasted smaller, beside or behind the object, often cut by the
  frame, and flat 2-D shapes (boxes, discs, bars);
- **a ground shadow** under the object (its own silhouette squashed onto the floor and blurred);
- **light**: a smooth illumination gradient and a colour cast over the whole frame;
- **a camera**: blur, sensor noise and JPEG compression (:func:`jpeg`).

The object covers about half the frame (its longest side ``fill`` of the frame side, ``fill`` drawn in
``FILL``) at a random position. :func:`compose` returns the RGB uint8 scene and the object's coverage
(float32 in [0, 1]: the ground truth of a segmenter, :mod:`volt3d.segmentation`). It serves the
segmenter's training stream and the generator's procedural photo split
(:mod:`volt3d.data.procedural.photo`).
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np
from PIL import Image
from scipy import ndimage

FILL = (0.35, 0.7)
SCENES = ("room", "outdoor", "leaves", "noise")
CLOSE_PIXELS = 0.75  # a close-up crop's shorter side, at least, as a share of the output's (photo_crop)


def _colour(rng: np.random.Generator, grey: float | None = None) -> np.ndarray:
    """A random colour (3,) in [0, 1]: mostly muted, like walls, floors and furniture."""
    c = rng.uniform(0.1, 0.95, 3)
    mix = rng.uniform(0.3, 1.0) if grey is None else grey
    return mix * c.mean() + (1 - mix) * c if rng.random() < 0.7 else c


def pink_noise(rng: np.random.Generator, h: int, w: int, channels: int = 1, beta: float = 2.0) -> np.ndarray:
    """1/f^(beta/2)-amplitude noise, (h, w, channels) normalised to zero mean and unit spread."""
    fy, fx = np.fft.fftfreq(h)[:, None], np.fft.rfftfreq(w)[None, :]
    f = np.sqrt(fx * fx + fy * fy)
    f[0, 0] = 1.0
    amp = f ** (-beta / 2)
    amp[0, 0] = 0.0
    spec = amp[..., None] * (rng.standard_normal((h, w // 2 + 1, channels))
                             + 1j * rng.standard_normal((h, w // 2 + 1, channels)))
    out = np.fft.irfftn(spec, s=(h, w), axes=(0, 1))
    return ((out - out.mean()) / (out.std() + 1e-8)).astype(np.float32)


def _texture(rng: np.random.Generator, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A surface pattern (H, W, 3) on plane coordinates u, v: tiles, planks, stripes, noise or plain."""
    a, b = _colour(rng), _colour(rng)
    kind = rng.choice(["tiles", "planks", "stripes", "noise", "plain"], p=[0.25, 0.25, 0.15, 0.2, 0.15])
    scale = rng.uniform(2.0, 10.0)
    if kind == "tiles":
        t = ((np.floor(u * scale) + np.floor(v * scale)) % 2)[..., None]
        grout = ((np.abs((u * scale) % 1 - 0.5) > 0.46) | (np.abs((v * scale) % 1 - 0.5) > 0.46))[..., None]
        out = a * t + b * (1 - t)
        out = np.where(grout, 0.5 * out + 0.5 * rng.uniform(0.2, 0.9), out)
    elif kind == "planks":
        plank = np.floor(u * scale)
        shade = (np.sin(plank * 12.9898) * 43758.5453) % 1.0
        grain = 0.5 + 0.5 * np.sin(v * scale * rng.uniform(8, 30) + np.sin(u * 40) * 2)
        out = a * (0.75 + 0.25 * shade[..., None]) * (0.85 + 0.15 * grain[..., None])
    elif kind == "stripes":
        t = (0.5 + 0.5 * np.sign(np.sin(u * scale * np.pi * 2)))[..., None]
        out = a * t + b * (1 - t)
    elif kind == "noise":
        n = pink_noise(rng, *u.shape, 1, beta=rng.uniform(1.5, 3.0))
        t = 1 / (1 + np.exp(-n * rng.uniform(0.5, 2.5)))
        out = a * t + b * (1 - t)
    else:
        out = np.broadcast_to(a, (*u.shape, 3))
    return np.asarray(out, np.float32)


def _room(rng: np.random.Generator, h: int, w: int, horizon: float) -> np.ndarray:
    """A wall above row ``horizon * h`` and a floor below it, the floor's pattern in perspective."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    hz = horizon * h
    depth = 1.0 / np.maximum(y - hz, 1.0) * h * rng.uniform(0.3, 1.0)
    ang = rng.uniform(0, np.pi)
    gx, gz = (x - w / 2) / h * depth, depth
    u, v = gx * np.cos(ang) - gz * np.sin(ang), gx * np.sin(ang) + gz * np.cos(ang)
    floor = _texture(rng, u / 4, v / 4)
    fog = np.clip(depth / depth.max(), 0, 1)[..., None] ** 0.5  # far floor fades to the wall's light
    wall = _texture(rng, x / w * rng.uniform(0.3, 2), y / h * rng.uniform(0.3, 2))
    floor = floor * (1 - 0.3 * fog) + 0.3 * fog * wall.mean((0, 1))
    out = np.where((y > hz)[..., None], floor, wall)
    edge = np.abs(y - hz) < max(1.0, h / 150)
    out[edge] *= rng.uniform(0.5, 0.9)  # a skirting line where they meet
    return out


def _outdoor(rng: np.random.Generator, h: int, w: int, horizon: float) -> np.ndarray:
    y = np.linspace(0, 1, h, dtype=np.float32)[:, None, None]
    top, low = _colour(rng, 0.2), _colour(rng, 0.1)
    sky = top * (1 - y) + low * y + np.zeros((1, w, 1), np.float32)
    ground = _texture(rng, *np.mgrid[0:h, 0:w].astype(np.float32) / h * rng.uniform(1, 6))
    ground = ground * (0.8 + 0.2 * pink_noise(rng, h, w, 1)).clip(0.4, 1.4)
    return np.where((np.arange(h) > horizon * h)[:, None, None], ground, sky)


def _leaves(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """The dead-leaves model: discs and rectangles of power-law sizes painted over each other."""
    out = np.broadcast_to(_colour(rng), (h, w, 3)).copy()
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    for _ in range(int(rng.integers(20, 80))):
        r = max(h, w) * 0.4 * rng.uniform(0.02, 1.0) ** 2.5 + 2
        cy, cx = rng.uniform(-0.1, 1.1) * h, rng.uniform(-0.1, 1.1) * w
        if rng.random() < 0.5:
            inside = (y - cy) ** 2 + (x - cx) ** 2 < r * r
        else:
            inside = (np.abs(y - cy) < r * rng.uniform(0.2, 1)) & (np.abs(x - cx) < r * rng.uniform(0.2, 1))
        shade = 1 + 0.15 * (y - cy) / (r + 1)
        out[inside] = (_colour(rng) * shade[inside][:, None]).clip(0, 1)
    return out


def scene(rng: np.random.Generator, h: int, w: int, horizon: float | None = None) -> np.ndarray:
    """A background, float32 (h, w, 3) in [0, 1], of one of ``SCENES``; ``horizon`` (a fraction of the
    height) places the floor's edge of a room or the ground's (random when None)."""
    horizon = rng.uniform(0.15, 0.75) if horizon is None else horizon
    kind = rng.choice(SCENES, p=[0.45, 0.15, 0.25, 0.15])
    if kind == "room":
        out = _room(rng, h, w, horizon)
    elif kind == "outdoor":
        out = _outdoor(rng, h, w, horizon)
    elif kind == "leaves":
        out = _leaves(rng, h, w)
    else:
        out = 0.5 + 0.18 * pink_noise(rng, h, w, 3, beta=rng.uniform(1.5, 3.0))
    return np.clip(out, 0, 1).astype(np.float32)


def scaled(rgba: np.ndarray, longest: float) -> np.ndarray:
    """RGBA uint8 cropped to its alpha's box and resized so that the box's longest side is ``longest`` px."""
    ys, xs = np.nonzero(rgba[..., 3] > 8)
    if ys.size == 0:
        raise ValueError("the render is empty (alpha is 0 everywhere)")
    crop = rgba[ys.min():ys.max() + 1, xs.min():xs.max() + 1]
    k = longest / max(crop.shape[:2])
    size = (max(1, round(crop.shape[1] * k)), max(1, round(crop.shape[0] * k)))
    return np.asarray(Image.fromarray(crop, "RGBA").resize(size, Image.BILINEAR))


def paste(canvas: np.ndarray, rgba: np.ndarray, top: int, left: int) -> np.ndarray:
    """Alpha-blend ``rgba`` (uint8) onto ``canvas`` (float, in place) at (top, left), clipped to the frame;
    returns the pasted alpha as a full-frame float32 map."""
    h, w = canvas.shape[:2]
    full = np.zeros((h, w), np.float32)
    y0, x0 = max(top, 0), max(left, 0)
    y1, x1 = min(top + rgba.shape[0], h), min(left + rgba.shape[1], w)
    if y1 <= y0 or x1 <= x0:
        return full
    part = rgba[y0 - top:y1 - top, x0 - left:x1 - left].astype(np.float32) / 255.0
    a = part[..., 3:]
    canvas[y0:y1, x0:x1] = canvas[y0:y1, x0:x1] * (1 - a) + part[..., :3] * a
    full[y0:y1, x0:x1] = a[..., 0]
    return full


def _shadow(canvas: np.ndarray, alpha: np.ndarray, rng: np.random.Generator) -> None:
    """Darken the ground under an object: its silhouette squashed to a thin band at its base, blurred."""
    ys = np.nonzero(alpha.max(1) > 0.5)[0]
    if ys.size == 0:
        return
    squash = rng.uniform(0.08, 0.3)
    shadow = ndimage.zoom(alpha, (squash, 1.0), order=1)
    band = np.zeros_like(alpha)
    base = int(ys.max() - shadow.shape[0] * rng.uniform(0.4, 0.8))
    shift = int(rng.uniform(-0.15, 0.15) * alpha.shape[1])
    y0, y1 = max(base, 0), min(base + shadow.shape[0], alpha.shape[0])
    if y1 > y0:
        band[y0:y1] = np.roll(shadow[y0 - base:y1 - base], shift, axis=1)
    band = ndimage.gaussian_filter(band, rng.uniform(1.5, 5.0) * alpha.shape[0] / 200)
    canvas *= 1 - rng.uniform(0.25, 0.6) * np.clip(band, 0, 1)[..., None]


def _flat_shapes(canvas: np.ndarray, rng: np.random.Generator) -> None:
    """A few opaque 2-D shapes (boxes, discs, bars) standing in for furniture and frames on the wall."""
    h, w = canvas.shape[:2]
    y, x = np.mgrid[0:h, 0:w]
    for _ in range(int(rng.integers(0, 4))):
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        ry, rx = rng.uniform(0.03, 0.25) * h, rng.uniform(0.03, 0.25) * w
        inside = (np.abs(y - cy) < ry) & (np.abs(x - cx) < rx) if rng.random() < 0.6 else \
            ((y - cy) / ry) ** 2 + ((x - cx) / rx) ** 2 < 1
        canvas[inside] = _colour(rng) * rng.uniform(0.7, 1.1)


def photo_crop(photo: np.ndarray, rng: np.random.Generator, h: int, w: int,
               close: float = 0.0) -> np.ndarray:
    """A random crop of ``photo`` (uint8 (H, W, 3)), 0.35-1 of its shorter side, maybe mirrored, resized
    to (h, w): float32 in [0, 1]. With probability ``close``, a close-up instead: the crop's shorter side
    drawn log-uniformly from ``CLOSE_PIXELS`` of the output's (at most that much enlarged) up to 0.35 of
    the photo's, so that the photograph's own things (a wall's bricks, a table's coins) come at the size of
    the object or larger, as in a photo taken from near. ``close = 0`` draws nothing more from ``rng``."""
    ph, pw = photo.shape[:2]
    side = rng.uniform(0.35, 1.0) * min(ph, pw)
    if close > 0 and rng.random() < close:
        low, high = CLOSE_PIXELS * min(h, w), 0.35 * min(ph, pw)
        side = float(np.exp(rng.uniform(np.log(low), np.log(high)))) if low < high else min(low, ph, pw)
    ch, cw = (side, side * w / h) if w <= h else (side * h / w, side)
    ch, cw = min(ch, ph), min(cw, pw)
    y0, x0 = rng.uniform(0, ph - ch), rng.uniform(0, pw - cw)
    crop = Image.fromarray(photo).crop((round(x0), round(y0), round(x0 + cw), round(y0 + ch)))
    out = np.asarray(crop.resize((w, h), Image.BILINEAR), np.float32) / 255.0
    return np.ascontiguousarray(out[:, ::-1] if rng.random() < 0.5 else out)


def compose(rgba: np.ndarray, rng: np.random.Generator, size: int | tuple[int, int] = 192,
            distractors: Sequence[np.ndarray] = (), *, fill: tuple[float, float] = FILL,
            shadow: float = 0.7, background: np.ndarray | None = None,
            props: Sequence[np.ndarray] = (), close: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The object render ``rgba`` (uint8 (H, W, 4)) in a random scene of ``size`` (side or (h, w)):
    returns (rgb uint8 (h, w, 3), coverage float32 (h, w) in [0, 1]). ``distractors``: other RGBA renders
    placed smaller around it (each used with probability 0.6); ``shadow``: the probability of a ground
    shadow. The object's longest side is ``fill`` of the frame's shorter side, drawn uniformly.
    ``background``: a photograph (uint8 (H', W', 3)) to crop the scene from instead of a procedural one
    (:func:`photo_crop`). ``props``: cut-outs of things that are not the object (RGBA uint8: animals, food,
    signs), each pasted behind it anywhere in the frame at 0.3-1.2 of its size, maybe cut by the frame:
    the salient things of a photograph, which a segmenter must leave out. ``close``: the probability of a
    close-up crop of ``background`` (:func:`photo_crop`)."""
    h, w = (size, size) if isinstance(size, int) else size
    longest = rng.uniform(*fill) * min(h, w)
    obj = scaled(rgba, longest)
    oh, ow = obj.shape[:2]
    top = int(rng.uniform(0.02 * h, max(0.02 * h, 0.98 * h - oh) + 1))
    left = int(rng.uniform(0.02 * w, max(0.02 * w, 0.98 * w - ow) + 1))
    horizon = (top + oh * rng.uniform(0.3, 0.95)) / h
    if background is None:
        canvas = scene(rng, h, w, horizon)
        _flat_shapes(canvas, rng)
    else:
        canvas = photo_crop(background, rng, h, w, close)
    for prop in props:
        cut = scaled(prop, longest * rng.uniform(0.3, 1.2))
        paste(canvas, cut, int(rng.uniform(-0.3, 1.0) * h - 0.35 * cut.shape[0]),
              int(rng.uniform(-0.3, 1.0) * w - 0.35 * cut.shape[1]))
    for d in distractors:
        if rng.random() < 0.6:
            small = scaled(d, longest * rng.uniform(0.3, 0.9))
            side = rng.choice([-1, 1])
            sw = small.shape[1]
            dx = left + ow / 2 + side * (ow / 2 + sw * rng.uniform(-0.2, 0.6)) - sw / 2
            dy = top + oh - small.shape[0] * rng.uniform(0.7, 1.3)
            paste(canvas, small, int(dy), int(dx))
    if rng.random() < shadow:
        _shadow(canvas, paste(np.zeros_like(canvas), obj, top, left), rng)
    full = paste(canvas, obj, top, left)
    light = 1 + rng.uniform(-0.25, 0.25) * (np.linspace(-1, 1, w)[None, :] * np.cos(rng.uniform(0, 6.3))
                                            + np.linspace(-1, 1, h)[:, None] * np.sin(rng.uniform(0, 6.3)))
    canvas = canvas * light[..., None] * rng.uniform(0.85, 1.15, 3)
    if rng.random() < 0.5:
        canvas = ndimage.gaussian_filter(canvas, (rng.uniform(0, 1.0), rng.uniform(0, 1.0), 0))
    canvas = canvas + rng.normal(0, rng.uniform(0, 0.025), canvas.shape)
    return (np.clip(canvas, 0, 1) * 255 + 0.5).astype(np.uint8), full


RECOLOURS = ("texture", "tint", "hue", "grey")


def recolour(rgba: np.ndarray, rng: np.random.Generator, textures: Sequence[np.ndarray] = (),
             kind: str | None = None) -> np.ndarray:
    """``rgba`` (uint8 (H, W, 4)) with new surface colours and the same alpha and shading: so that a
    segmenter cannot tell the object from the rest by the look of procedural renders (muted flat
    materials), only by its shape. ``kind`` (random when None) is one of ``RECOLOURS``:

    - ``texture``: the render's shading (its luminance over its mean) times a crop of one of ``textures``
      (uint8 RGB photographs), or of a procedural surface pattern when there are none: wood, fabric,
      print;
    - ``tint``: the shading times one random colour, saturated or not;
    - ``hue``: the colours turned about the grey axis (YIQ) by a random angle and their saturation scaled;
    - ``grey``: the luminance only, maybe brightened: the untextured white and grey of many models."""
    kind = str(rng.choice(RECOLOURS)) if kind is None else kind
    if kind not in RECOLOURS:
        raise ValueError(f"recolour: kind {kind!r} is not one of {RECOLOURS}")
    rgb = rgba[..., :3].astype(np.float32) / 255.0
    lum = rgb @ np.array([0.299, 0.587, 0.114], np.float32)
    inside = rgba[..., 3] > 8
    shade = lum / max(float(lum[inside].mean()) if inside.any() else 0.5, 1e-3)
    h, w = lum.shape
    if kind == "texture":
        surface = photo_crop(textures[int(rng.integers(len(textures)))], rng, h, w) if len(textures) else \
            _texture(rng, *np.mgrid[0:h, 0:w].astype(np.float32) / max(h, w) * rng.uniform(0.3, 2.0))
        out = surface * shade[..., None] * rng.uniform(0.6, 1.0)
    elif kind == "tint":
        out = _colour(rng, grey=rng.uniform(0.0, 0.8))[None, None] * shade[..., None] * rng.uniform(0.4, 0.9)
    elif kind == "hue":
        yiq = np.array([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]], np.float32)
        a, sat = rng.uniform(0, 2 * np.pi), rng.uniform(0.3, 2.5)
        turn = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]], np.float32)
        turn[1:] *= sat
        out = rgb @ (np.linalg.inv(yiq) @ turn @ yiq).T
    else:
        out = np.repeat(lum[..., None], 3, -1) ** rng.uniform(0.5, 1.2)
    out = (np.clip(out, 0, 1) * 255 + 0.5).astype(np.uint8)
    return np.concatenate([out, rgba[..., 3:]], -1)


def jpeg(rgb: np.ndarray, quality: int) -> np.ndarray:
    """``rgb`` (uint8) after a round trip through JPEG at ``quality``: the blocks and ringing of a photo."""
    buf = io.BytesIO()
    Image.fromarray(rgb, "RGB").save(buf, format="JPEG", quality=int(quality))
    return np.asarray(Image.open(io.BytesIO(buf.getvalue())).convert("RGB"))
