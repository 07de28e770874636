"""The field's preprocessing and augmentation (:mod:`volt3d.data.transforms`) as one pass per batch.

:class:`volt3d.data.transforms.Preprocess` turns one object's RGBA renders into model input in a dozen
passes over float images (composite, colour map, clamp, resize, normalise). From the pre-decoded store
(:mod:`volt3d.data.store`, views premultiplied by their alpha) every step up to the clamp is affine in a
pixel's (R, G, B, A), so one object's whole recipe folds into a 3 x 4 matrix and an offset per view:

    z = clamp(W [r_p, g_p, b_p, a] + c, lo, hi),   W = diag(1/std) A [I | -bg] / 255,
    c = (A bg + b + shift - mean) / std,   lo = (shift - mean) / std,   hi = (1 + shift - mean) / std,

with A, b the colour jitter (then greyscale and channel permutation) of ``color_jitter_affine``, bg the
background colour, shift the PCA lighting, mean/std the normalisation: compositing over bg is
``rgb_p + (1 - a) bg``, and clamping to [0, 1] before the shift and the normalisation is clamping to
[lo, hi] after them. The batch is then one batched matmul and one clamp (:func:`apply`), on the training
device, in buffers reused from step to step; a DataLoader worker only gathers uint8 views and draws each
object's parameters (:func:`draw`), with the same generator and in the same order as ``Preprocess``.

What is not affine stays a per-object pass, each off in the default recipe: image backgrounds
("gradient", "noise"), the Gaussian blur (applied before the clamp: the colour map commutes with a
normalised blur), pixel noise (after the clamp, then clamped again, as in ``Preprocess``). Resizing to a
larger input side (the paper's 224² from the stored 128² crop) comes last, after the clamp, as there.
Deviation: the contrast's mean grey is computed on the stored (not the 137² render's cropped) views.

Shapes: views uint8 (B, M, 4, S, S) -> float (B, M, 3, S_in, S_in) in the model's dtype.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
import torch.nn.functional as F

from volt3d.data.transforms import (
    _GREY,
    PCA_EIGVAL,
    PCA_EIGVEC,
    PreprocessConfig,
    background_image,
    gaussian_blur,
    hue_rotation,
)

_EIGVEC, _EIGVAL = np.array(PCA_EIGVEC), np.array(PCA_EIGVAL)


@dataclasses.dataclass
class ObjectDraw:
    """One object's random draws, in ``Preprocess.__call__``'s order: the background colour (3,) (or an
    image (3, S, S)), the flip, the blur sigma, the colour-jitter steps in their drawn order (name, factor),
    the greyscale coin, the lighting shift (3,), the channel permutation, the pixel-noise std and seed.
    ``train=False`` draws nothing: the evaluation composite on the grey background."""

    bg: np.ndarray
    image: torch.Tensor | None = None
    flip: bool = False
    blur_sigma: float = 0.0
    jitter: tuple[tuple[str, float], ...] = ()
    grey: bool = False
    shift: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    perm: np.ndarray = dataclasses.field(default_factory=lambda: np.arange(3))
    noise_std: float = 0.0
    noise_seed: int = 0


def _rand(g: torch.Generator | None) -> float:
    return float(torch.rand((), generator=g))


def draw(cfg: PreprocessConfig, train: bool, size: int, g: torch.Generator | None) -> ObjectDraw:
    """The draws of one object from its generator ``g`` (the same calls, in the same order, as
    ``Preprocess``: the same generator gives the same augmentation). ``size``: the stored side, for image
    backgrounds. Only the draws happen per object; :func:`collate` composes a batch's maps at once."""
    bg = np.full(3, cfg.test_background / 255.0)
    if not train:
        return ObjectDraw(bg=bg)
    if cfg.train_background is not None:
        lo, hi = cfg.train_background
        bg = torch.randint(lo, hi + 1, (3,), generator=g).double().numpy() / 255.0
    image = None
    if cfg.background_styles:
        style = cfg.background_styles[int(torch.randint(len(cfg.background_styles), (), generator=g))]
        if style != "flat":
            image = background_image(style, size, g)
            if image.ndim == 1:
                bg, image = image.double().numpy(), None
    d = ObjectDraw(bg=bg, image=image)
    d.flip = bool(cfg.horizontal_flip and _rand(g) < 0.5)
    d.blur_sigma = cfg.blur_sigma * _rand(g) if cfg.blur_sigma > 0 else 0.0
    strengths = (("brightness", cfg.brightness), ("contrast", cfg.contrast), ("saturation", cfg.saturation))
    steps = [(n, max(0.0, 1 - s) + (1 + s - max(0.0, 1 - s)) * _rand(g)) for n, s in strengths if s > 0]
    if cfg.hue > 0:
        steps.append(("hue", -cfg.hue + 2 * cfg.hue * _rand(g)))
    d.jitter = tuple(steps[i] for i in torch.randperm(len(steps), generator=g).tolist())
    d.grey = cfg.greyscale_probability > 0 and _rand(g) < cfg.greyscale_probability
    if cfg.lighting_std > 0:  # lighting_shift's draw and formula
        d.shift = _EIGVEC @ (torch.randn(3, generator=g).double().numpy() * cfg.lighting_std * _EIGVAL)
    if cfg.channel_permutation:
        d.perm = torch.randperm(3, generator=g).numpy()
    if cfg.pixel_noise_std > 0:
        d.noise_std = cfg.pixel_noise_std * _rand(g)
        d.noise_seed = int(torch.randint(0, 2**62, (), generator=g)) if d.noise_std > 0 else 0
    return d


def _jitter(draws: list[ObjectDraw], composited: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``color_jitter_affine`` of every object at once: A (B, 3, 3), b (B, M, 3). The objects' steps come
    in their own orders, so each position of the sequence applies each kind of step to the objects that
    drew it there; ``composited`` (B, M, 3) is each view's mean composited colour (for the contrast)."""
    n, m = composited.shape[:2]
    w = np.array(_GREY)
    A, b = np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, m, 3))
    for position in range(max((len(d.jitter) for d in draws), default=0)):
        at = [(i, *d.jitter[position]) for i, d in enumerate(draws) if len(d.jitter) > position]
        for kind in ("brightness", "contrast", "saturation", "hue"):
            idx = np.array([i for i, k, _ in at if k == kind], int)
            if not len(idx):
                continue
            f = np.array([x for _, k, x in at if k == kind])
            if kind == "brightness":
                A[idx], b[idx] = f[:, None, None] * A[idx], f[:, None, None] * b[idx]
            elif kind == "contrast":
                grey_mean = (np.einsum("bmj,bij->bmi", composited[idx], A[idx]) + b[idx]) @ w  # (B', M)
                A[idx] = f[:, None, None] * A[idx]
                b[idx] = f[:, None, None] * b[idx] + ((1 - f)[:, None] * grey_mean)[..., None]
            else:
                S = (np.stack([hue_rotation(x).double().numpy() for x in f]) if kind == "hue" else
                     f[:, None, None] * np.eye(3) + (1 - f)[:, None, None] * np.tile(w, (3, 1)))
                A[idx], b[idx] = S @ A[idx], b[idx] @ S.transpose(0, 2, 1)
    return A, b


def collate(cfg: PreprocessConfig, draws: list[ObjectDraw], means: np.ndarray) -> dict[str, torch.Tensor]:
    """A batch's fused maps from its draws and its views' mean premultiplied colour and alpha ``means``
    (B, M, 4) in [0, 1] (module docstring): weight (B, M, 3, 4), offset (B, M, 3), lo/hi (B, 3); and the
    extras: blur_sigma (B,), noise_scale (B, 3), noise_seed (B,) int64, and where any object has an image
    background, background (B, 3, S, S) (its (1 - a) A bg(x, y) / std term) with has_background (B,)."""
    means = np.asarray(means, np.float64)
    n, m = means.shape[:2]
    mean, std = np.array(cfg.mean), np.array(cfg.std)
    bg = np.stack([d.bg if d.image is None else d.image.double().mean(dim=(1, 2)).numpy() for d in draws])
    A, b = _jitter(draws, means[..., :3] + (1 - means[..., 3:]) * bg[:, None])
    grey = np.array([d.grey for d in draws])
    if grey.any():
        G = np.tile(np.array(_GREY), (3, 1))
        A[grey], b[grey] = G @ A[grey], b[grey] @ G.T
    perm = np.stack([d.perm for d in draws])
    shift = np.stack([d.shift[d.perm] for d in draws])
    A, b = np.take_along_axis(A, perm[:, :, None], 1), np.take_along_axis(b, perm[:, None, :], 2)
    flat = np.stack([d.bg if d.image is None else np.zeros(3) for d in draws])  # images: added per pixel
    a_bg = np.einsum("bij,bj->bi", A, flat)
    weight = np.empty((n, m, 3, 4), np.float32)
    weight[..., :3] = (A / (255.0 * std[:, None]))[:, None]  # on uint8 input
    weight[..., 3] = (-a_bg / (255.0 * std))[:, None]
    out = {"weight": torch.from_numpy(weight),
           "offset": torch.from_numpy(((a_bg[:, None] + b + shift[:, None] - mean) / std).astype(np.float32)),
           "lo": torch.from_numpy(((shift - mean) / std).astype(np.float32)),
           "hi": torch.from_numpy(((1 + shift - mean) / std).astype(np.float32)),
           "blur_sigma": torch.tensor([d.blur_sigma for d in draws]),
           "noise_scale": torch.from_numpy(np.outer([d.noise_std for d in draws], 1 / std)).float(),
           "noise_seed": torch.tensor([d.noise_seed for d in draws], dtype=torch.int64)}
    if any(d.image is not None for d in draws):
        size = next(d.image for d in draws if d.image is not None).shape[-1]
        inv = 1 / torch.tensor(cfg.std)[:, None, None]
        images = [torch.einsum("ij,jhw->ihw", torch.from_numpy(A[i]).float(), d.image) * inv
                  if d.image is not None else torch.zeros(3, size, size) for i, d in enumerate(draws)]
        out["background"] = torch.stack(images)
        out["has_background"] = torch.tensor([d.image is not None for d in draws])
    return out


class Augment:
    """Applies a batch's draws to its uint8 views on the views' device: ``augment(views, params)`` with
    views uint8 (B, M, 4, S, S) and ``params`` from :func:`collate` -> (B, M, 3, input_size, input_size) in
    ``dtype``. The float work buffers are kept per shape and reused: the returned tensor is valid until the
    next call (a training step's backward is done by then)."""

    def __init__(self, input_size: int, dtype: torch.dtype = torch.float32):
        self.input_size, self.dtype = input_size, dtype
        self._buffers: dict[torch.device, torch.Tensor] = {}

    def _work(self, views: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The input (B·M, 4, S²) and output (B·M, 3, S²) buffers: views into one flat buffer per device that
        grows to the largest batch seen, so a view count that changes every step allocates nothing."""
        b, m, _, s, _ = views.shape
        n = b * m * s * s
        flat = self._buffers.get(views.device)
        if flat is None or flat.numel() < 7 * n:
            flat = self._buffers[views.device] = torch.empty(7 * n, device=views.device)
        return flat[: 4 * n].view(b * m, 4, s * s), flat[4 * n : 7 * n].view(b * m, 3, s * s)

    def __call__(self, views: torch.Tensor, params: dict[str, torch.Tensor]) -> torch.Tensor:
        b, m, _, s, _ = views.shape
        dev = views.device
        x, z = self._work(views)
        x.copy_(views.view(b * m, 4, s * s))
        torch.bmm(params["weight"].to(dev).view(b * m, 3, 4), x, out=z)
        z.add_(params["offset"].to(dev).view(b * m, 3, 1))
        z = z.view(b, m, 3, s, s)
        lo, hi = params["lo"].to(dev)[:, None, :, None, None], params["hi"].to(dev)[:, None, :, None, None]
        _extras_before_clamp(z, views, params)
        torch.minimum(torch.maximum(z, lo, out=z), hi, out=z)
        _noise(z, params, lo, hi)
        if s != self.input_size:
            side = self.input_size
            z = F.interpolate(z.view(b * m, 3, s, s), size=(side, side), mode="bilinear", align_corners=False,
                              antialias=side < s).view(b, m, 3, side, side)
        return z if z.dtype == self.dtype else z.to(self.dtype)


def _extras_before_clamp(z: torch.Tensor, views: torch.Tensor, params: dict[str, torch.Tensor]) -> None:
    if "background" in params:
        for i in torch.nonzero(params["has_background"]).flatten().tolist():
            transparent = 1 - views[i, :, 3:].float() / 255.0  # (M, 1, S, S)
            z[i] += transparent * params["background"][i].to(z.device)
    for i, sigma in enumerate(params["blur_sigma"].tolist()):
        if sigma > 0:
            z[i] = gaussian_blur(z[i], sigma)


def _noise(z: torch.Tensor, params: dict[str, torch.Tensor], lo: torch.Tensor, hi: torch.Tensor) -> None:
    # Preprocess adds noise on the [0, 1] scale: std / channel std here, then clamps again.
    for i in torch.nonzero(params["noise_scale"].amax(dim=1) > 0).flatten().tolist():
        g = torch.Generator(device=z.device).manual_seed(int(params["noise_seed"][i]))
        scale = params["noise_scale"][i].to(z.device)[None, :, None, None]
        z[i] += torch.randn(z[i].shape, generator=g, device=z.device) * scale
        torch.minimum(torch.maximum(z[i], lo[i], out=z[i]), hi[i], out=z[i])
