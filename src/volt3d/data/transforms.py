"""Image preprocessing of the field (Pix2Vox / 3D-R2N2 recipe), vectorised over the M views.

R2N2 renders are 137x137 RGBA with a transparent background. Per object:

1. centre crop ``crop_size`` (128) of 137;
2. composite the (straight) alpha on a background: a random RGB colour, each channel uniform in
   ``train_background`` (225..255), when training; the grey ``test_background`` (240) otherwise.
   Compositing happens before resizing so that the black RGB of transparent pixels never bleeds
   into the object's edge;
3. training only, each optional: colour jitter (brightness, contrast, saturation and hue in a random
   order, then greyscale, composed into one affine colour map: ``color_jitter_affine``), PCA lighting
   noise (AlexNet, Krizhevsky et al. 2012), horizontal flip, RGB channel permutation;
   domain randomisation for training on procedural renders (off by default): backgrounds of random
   colours, gradients or smooth noise (``background_styles``), Gaussian blur, additive pixel noise;
4. resize to ``input_size`` (bilinear, antialiased);
5. normalise with the ImageNet mean and std (the contract every volt3d model is written to).

Resizing after the colour steps is equivalent to the field's resize-first order (each of them is
per pixel and affine, up to the jitter's clamping) and keeps the per-pixel work at the 128² crop.

As in Pix2Vox, random parameters are drawn once per object and shared by its M views, so the views
stay consistent with each other. The horizontal flip mirrors the images but not the voxels, exactly
as the field's training code does; disable it with ``horizontal_flip=False`` for a geometrically
faithful variant.

Shapes: views uint8 (M, 137, 137, 4) -> float32 (M, 3, S, S), S = ``input_size``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch
import torch.nn.functional as F

from volt3d.data.framing import reframe
from volt3d.data.mask_noise import mask_noise
from volt3d.domains import ConfigError, above, at_least, between, check_domains

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# AlexNet's PCA of ImageNet RGB (images in [0, 1]): eigenvalues and eigenvectors (columns).
PCA_EIGVAL = (0.2175, 0.0188, 0.0045)
PCA_EIGVEC = ((-0.5675, 0.7192, 0.4009), (-0.5808, -0.0045, -0.8140), (-0.5836, -0.6948, 0.4203))
_GREY = (0.299, 0.587, 0.114)


@dataclasses.dataclass(frozen=True)
class PreprocessConfig:
    """Preprocessing settings; the defaults are the Pix2Vox training recipe at the paper's 224².

    Augmentations apply only when ``Preprocess(cfg, train=True)``; each is off at 0 / False / None.

    input_size: side S of the model input (the paper trains at 224).
    crop_size: centre crop taken from the 137² render before resizing (128, as the field does).
    train_background: (lo, hi) inclusive range of each channel of the random training background;
        None composites on ``test_background`` when training too.
    test_background: grey level of the evaluation background.
    brightness, contrast, saturation: colour-jitter strengths (factor uniform in [1-s, 1+s]).
    lighting_std: std of the AlexNet PCA lighting noise (0.1 as in Pix2Vox).
    horizontal_flip: flip all views of an object left-right with probability 0.5.
    channel_permutation: apply one random RGB permutation to all views of an object.
    mean, std: normalisation (ImageNet statistics).

    Domain randomisation (training only; each off by default, leaving the recipe above unchanged):

    hue: hue-jitter strength h in [0, 0.5]: the colours turn about the grey axis of RGB by an angle
        uniform in [-h, h] turns (torchvision's range; a rotation in RGB, not its HSV shift, so it
        stays in the one affine colour map; greys stay grey).
    greyscale_probability: probability that an object's views become grey (luma 0.299/0.587/0.114
        in all three channels), after the colour jitter.
    background_styles: background kinds drawn uniformly per object, replacing ``train_background``'s
        colour unless the draw is "flat": "flat" (``train_background`` as above), "colour" (any RGB,
        each channel uniform in 0..255), "gradient" (a linear ramp between two random colours in a
        random direction), "noise" (random colours on a 2x2 to 8x8 grid, bicubically upsampled:
        smooth blotches). Empty: ``train_background`` only, as before.
    blur_sigma: Gaussian blur of the composited crop with sigma uniform in [0, blur_sigma] px (of the
        137² render), one sigma per object.
    pixel_noise_std: additive Gaussian pixel noise (independent per pixel, channel and view) with a
        std uniform in [0, pixel_noise_std] per object, on the [0, 1] scale, after the colour steps.
    reframe_probability: probability, per view, of framing the render as ``volt3d reconstruct`` frames a
        photo (:func:`volt3d.data.framing.reframe`: the object's box centred, its longest side 0.58-0.78
        of the frame), before the crop: a model trained with it reads framed photos as it reads renders.
    mask_noise_probability: probability, per view, of making its mask wrong the ways a segmenter's are
        (:func:`volt3d.data.mask_noise.corrupt`: grown with background let in, shrunk, a part cut out
        or a blob added) and framing the view by it, after ``reframe_probability``'s step.
    """

    input_size: int = 224
    crop_size: int = 128
    train_background: tuple[int, int] | None = (225, 255)
    test_background: int = 240
    brightness: float = 0.4
    contrast: float = 0.4
    saturation: float = 0.4
    lighting_std: float = 0.1
    horizontal_flip: bool = True
    channel_permutation: bool = True
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD
    hue: float = 0.0
    greyscale_probability: float = 0.0
    background_styles: tuple[str, ...] = ()
    blur_sigma: float = 0.0
    pixel_noise_std: float = 0.0
    reframe_probability: float = 0.0
    mask_noise_probability: float = 0.0

    def __post_init__(self):
        check_domains(self, PREPROCESS_DOMAINS)
        if self.train_background is not None and self.train_background[0] > self.train_background[1]:
            raise ConfigError("train_background", "[lo, hi] with lo <= hi", list(self.train_background))


# The domain of every number of PreprocessConfig (``volt3d.domains.check_domains``), checked when one is made.
PREPROCESS_DOMAINS = {
    "input_size": at_least(1), "crop_size": at_least(1), "train_background": between(0, 255),
    "test_background": between(0, 255), "brightness": between(0, 1), "contrast": between(0, 1),
    "saturation": between(0, 1), "lighting_std": at_least(0), "mean": between(0, 1), "std": above(0),
    "hue": between(0, 0.5), "greyscale_probability": between(0, 1), "blur_sigma": at_least(0),
    "pixel_noise_std": at_least(0), "reframe_probability": between(0, 1),
    "mask_noise_probability": between(0, 1),
}


BACKGROUND_STYLES = ("flat", "colour", "gradient", "noise")


def _check_views(views: np.ndarray | torch.Tensor) -> torch.Tensor:
    x = views if isinstance(views, torch.Tensor) else torch.from_numpy(np.asarray(views))
    if x.dtype != torch.uint8:
        raise ValueError(f"views must be uint8 (M, H, W, 4), found dtype {x.dtype}")
    if x.ndim != 4 or x.shape[-1] not in (3, 4):
        raise ValueError(f"views must be (M, H, W, 4) RGBA (or RGB), found shape {tuple(x.shape)}")
    return x


def composite(views: torch.Tensor, background: torch.Tensor) -> torch.Tensor:
    """Straight-alpha over: uint8 (M, H, W, 4|3), background (3,) or (3, H, W) (one image shared by the
    views) in [0, 1] -> float (M, 3, H, W) in [0, 1].

    RGB inputs are taken as opaque.
    """
    # One contiguous uint8 plane per channel, then three per-plane passes: about 3x faster on CPU
    # than broadcasting over a channels-last float copy.
    planes = views.permute(3, 0, 1, 2).contiguous()
    m, h, w = planes.shape[1:]
    out = torch.empty((m, 3, h, w), dtype=torch.float32)
    if planes.shape[0] == 3:
        return out.copy_(planes.permute(1, 0, 2, 3)).mul_(1 / 255.0)
    alpha = planes[3].float().mul_(1 / 255.0)
    for c in range(3):
        bg = float(background[c]) if background.ndim == 1 else background[c].float()
        torch.mul(planes[c].float(), 1 / 255.0, out=out[:, c])
        out[:, c].sub_(bg).mul_(alpha).add_(bg)
    return out


def _resize_u8(x: torch.Tensor, size: int) -> torch.Tensor:
    """Bilinear, antialiased resize of float (M, 3, H, W) in [0, 1] -> uint8 (M, 3, size, size).

    Runs on 8-bit values (a rounding of at most half a grey level, as any image library's resize):
    torch's uint8 channels-last kernel is several times faster on CPU than its float kernel.
    """
    u8 = x.mul(255.0).round_().to(torch.uint8).contiguous(memory_format=torch.channels_last)
    out = F.interpolate(u8, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
    return out.contiguous()


def _uniform(g: torch.Generator, lo: float, hi: float) -> float:
    return lo + (hi - lo) * float(torch.rand((), generator=g))


def color_jitter_affine(
    mean_rgb: torch.Tensor, cfg: PreprocessConfig, g: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Colour jitter as one affine colour map per object: y = A x + b, A (3, 3), b (M, 3).

    Brightness (x·f), contrast (blend with the image's mean grey) and saturation (blend with the
    pixel's grey) follow torchvision's definitions, each factor uniform in [1-s, 1+s], composed in a
    random order with the hue rotation (``hue_rotation``, angle uniform in [-h, h] turns). All of them
    are affine in the colour, so their composition is one 3x3 map plus a per-view offset (contrast's
    mean grey depends on the view): one pass over the pixels instead of nine. Deviation from
    torchvision: the result is clamped to [0, 1] once, after the composition, not after each step.
    ``mean_rgb`` (M, 3) is the per-view mean colour of the input.
    """
    w = torch.tensor(_GREY)
    A, b = torch.eye(3), torch.zeros_like(mean_rgb)
    steps = []
    for name, strength in (
        ("brightness", cfg.brightness),
        ("contrast", cfg.contrast),
        ("saturation", cfg.saturation),
    ):
        if strength > 0:
            steps.append((name, _uniform(g, max(0.0, 1 - strength), 1 + strength)))
    if cfg.hue > 0:
        steps.append(("hue", _uniform(g, -cfg.hue, cfg.hue)))
    for i in torch.randperm(len(steps), generator=g).tolist():
        name, f = steps[i]
        if name == "brightness":
            A, b = f * A, f * b
        elif name == "contrast":
            grey_mean = (mean_rgb @ A.T + b) @ w
            A, b = f * A, f * b + (1 - f) * grey_mean[:, None]
        elif name == "hue":
            R = hue_rotation(f)
            A, b = R @ A, b @ R.T
        else:
            S = f * torch.eye(3) + (1 - f) * w.expand(3, 3)
            A, b = S @ A, b @ S.T
    return A, b


def hue_rotation(turns: float) -> torch.Tensor:
    """The (3, 3) rotation of RGB about the grey axis (1, 1, 1)/√3 by ``turns`` x 360° (Rodrigues'
    formula): a hue change that keeps greys and the channel mean, affine so it composes with the jitter.
    """
    theta = 2 * math.pi * turns
    cross = torch.tensor([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]]) / math.sqrt(3)  # [u]x
    cos, sin = math.cos(theta), math.sin(theta)
    return cos * torch.eye(3) + sin * cross + (1 - cos) * torch.full((3, 3), 1 / 3)  # u uᵀ = 1/3


def greyscale_matrix() -> torch.Tensor:
    """(3, 3) map putting the luma 0.299 R + 0.587 G + 0.114 B in all three channels."""
    return torch.tensor(_GREY).expand(3, 3).clone()


def background_image(style: str, size: int, g: torch.Generator) -> torch.Tensor:
    """One random training background of ``style`` (``PreprocessConfig.background_styles``) in [0, 1]:
    (3,) for "colour", (3, size, size) for "gradient" and "noise"."""
    if style == "colour":
        return torch.randint(0, 256, (3,), generator=g).float() / 255.0
    if style == "gradient":
        c0, c1 = torch.rand(3, generator=g), torch.rand(3, generator=g)
        theta = 2 * math.pi * float(torch.rand((), generator=g))
        ramp = torch.linspace(0.0, 1.0, size)
        t = math.cos(theta) * ramp[None, :] + math.sin(theta) * ramp[:, None]
        t = (t - t.min()) / (t.max() - t.min())
        return c0[:, None, None] + t * (c1 - c0)[:, None, None]
    if style == "noise":
        k = int(torch.randint(2, 9, (), generator=g))
        grid = torch.rand((1, 3, k, k), generator=g)
        return F.interpolate(grid, size=(size, size), mode="bicubic", align_corners=True)[0].clamp_(0.0, 1.0)
    raise ValueError(f"background style {style!r} unknown; expected one of {BACKGROUND_STYLES}")


def gaussian_blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian blur of float (M, 3, H, W), radius ceil(3 sigma) px, reflected at the border."""
    r = max(1, math.ceil(3 * sigma))
    k = torch.exp(-0.5 * (torch.arange(-r, r + 1, dtype=torch.float32) / sigma) ** 2)
    k = k / k.sum()
    x = F.conv2d(F.pad(x, (r, r, 0, 0), mode="reflect"), k.view(1, 1, 1, -1).expand(3, 1, 1, -1), groups=3)
    return F.conv2d(F.pad(x, (0, 0, r, r), mode="reflect"), k.view(1, 1, -1, 1).expand(3, 1, -1, 1), groups=3)


def lighting_shift(std: float, g: torch.Generator) -> torch.Tensor:
    """AlexNet PCA lighting: the colour shift (3,) eigvec @ (alpha * eigval), alpha ~ N(0, std²)."""
    alpha = torch.randn(3, generator=g) * std
    return torch.tensor(PCA_EIGVEC) @ (alpha * torch.tensor(PCA_EIGVAL))


def normalize(
    x: torch.Tensor, cfg: PreprocessConfig, size: int | None = None, shift: torch.Tensor | None = None
) -> torch.Tensor:
    """x float (M, 3, H, W) in [0, 1] -> ((resize(x) + shift) - mean) / std, float32 (M, 3, S, S).

    ``size`` None (or equal to H = W) keeps the size; ``shift`` (3,) is the lighting shift.
    """
    m, _, h, w = x.shape
    scale = 1.0
    if size is not None and (h, w) != (size, size):
        x, scale, h, w = _resize_u8(x, size), 1 / 255.0, size, size
    mean = torch.tensor(cfg.mean, dtype=torch.float64)
    if shift is not None:
        mean = mean - shift.double()
    std = torch.tensor(cfg.std, dtype=torch.float64)
    out = torch.empty((m, 3, h, w), dtype=torch.float32)
    for ch in range(3):  # contiguous planes: one fused pass each (3 channels, not views)
        torch.mul(x[:, ch], float(scale / std[ch]), out=out[:, ch]).sub_(float(mean[ch] / std[ch]))
    return out


class Preprocess:
    """Callable turning the RGBA renders of one object into model input.

    ``Preprocess(cfg, train)(views, generator=None)``: views uint8 (M, H, W, 4) with H, W ≥ crop_size
    -> float32 (M, 3, S, S). ``generator`` (a ``torch.Generator``) makes the training draws
    reproducible; without one the global torch RNG is used. ``train=False`` is deterministic.
    """

    def __init__(self, cfg: PreprocessConfig | None = None, train: bool = False):
        self.cfg = cfg or PreprocessConfig()
        self.train = train
        if self.cfg.crop_size <= 0 or self.cfg.input_size <= 0:
            raise ValueError(f"crop_size and input_size must be positive, found {self.cfg}")
        cfg = self.cfg
        unknown = [s for s in cfg.background_styles if s not in BACKGROUND_STYLES]
        if unknown:
            raise ValueError(f"background_styles {unknown} unknown; expected some of {BACKGROUND_STYLES}")
        if not (0.0 <= cfg.hue <= 0.5 and 0.0 <= cfg.greyscale_probability <= 1.0):
            raise ValueError(f"hue must be in [0, 0.5] and greyscale_probability in [0, 1], found "
                             f"{cfg.hue} and {cfg.greyscale_probability}")
        if cfg.blur_sigma < 0 or cfg.pixel_noise_std < 0:
            raise ValueError(f"blur_sigma and pixel_noise_std must be >= 0, found "
                             f"{cfg.blur_sigma} and {cfg.pixel_noise_std}")

    def __repr__(self) -> str:
        return f"Preprocess(train={self.train}, cfg={self.cfg})"

    def background(self, g: torch.Generator | None) -> torch.Tensor:
        """The background colour (3,) in [0, 1] for one object."""
        cfg = self.cfg
        if self.train and cfg.train_background is not None:
            lo, hi = cfg.train_background
            return torch.randint(lo, hi + 1, (3,), generator=g).float() / 255.0
        return torch.full((3,), cfg.test_background / 255.0)

    def __call__(
        self, views: np.ndarray | torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        cfg = self.cfg
        x = _check_views(views)
        if self.train and cfg.reframe_probability > 0:
            x = reframe(x, cfg.reframe_probability, generator)
        if self.train and cfg.mask_noise_probability > 0:
            x = mask_noise(x, cfg.mask_noise_probability, generator)
        h, w = x.shape[1:3]
        c = cfg.crop_size
        if h < c or w < c:
            raise ValueError(f"views of {h}x{w} px are smaller than crop_size {c}")
        top, left = (h - c) // 2, (w - c) // 2
        x = x[:, top : top + c, left : left + c]
        if not self.train:
            return normalize(composite(x, self.background(None)), cfg, cfg.input_size)
        g = generator if generator is not None else torch.default_generator
        background = self.background(g)
        if cfg.background_styles:
            style = cfg.background_styles[int(torch.randint(len(cfg.background_styles), (), generator=g))]
            if style != "flat":
                background = background_image(style, c, g)
        if cfg.horizontal_flip and float(torch.rand((), generator=g)) < 0.5:
            x = x.flip(2)  # on the uint8 (M, H, W, C) crop: every later step is per pixel
        x = composite(x, background)
        if cfg.blur_sigma > 0:
            sigma = _uniform(g, 0.0, cfg.blur_sigma)
            if sigma > 0:
                x = gaussian_blur(x, sigma)
        A, b = color_jitter_affine(x.mean(dim=(-2, -1)), cfg, g)
        if cfg.greyscale_probability > 0 and float(torch.rand((), generator=g)) < cfg.greyscale_probability:
            G = greyscale_matrix()
            A, b = G @ A, b @ G.T
        shift = lighting_shift(cfg.lighting_std, g) if cfg.lighting_std > 0 else torch.zeros(3)
        if cfg.channel_permutation:
            perm = torch.randperm(3, generator=g)
            A, b, shift = A[perm], b[:, perm], shift[perm]
        if not torch.equal(A, torch.eye(3)) or b.abs().max() > 0:
            y = torch.empty_like(x)
            for ch in range(3):  # y_ch = sum_j A[ch, j] x_j, one plane at a time (3 channels, not views)
                torch.mul(x[:, 0], float(A[ch, 0]), out=y[:, ch])
                y[:, ch].add_(x[:, 1], alpha=float(A[ch, 1])).add_(x[:, 2], alpha=float(A[ch, 2]))
            x = y.add_(b[:, :, None, None]).clamp_(0.0, 1.0)
        if cfg.pixel_noise_std > 0:
            std = _uniform(g, 0.0, cfg.pixel_noise_std)
            x = (x + std * torch.randn(x.shape, generator=g)).clamp_(0.0, 1.0)
        return normalize(x, cfg, cfg.input_size, shift)


def preprocess_image(image: np.ndarray, cfg: PreprocessConfig | None = None) -> torch.Tensor:
    """One already-cropped photo or render, uint8 (H, W, 4) RGBA or (H, W, 3) RGB, any size -> (3, S, S).

    The evaluation path for user images: composite on ``test_background``, pad the shorter side with
    the same background to a square (keeping the aspect ratio), resize to ``input_size``, normalise.
    No centre crop: the caller has framed the object already.
    """
    cfg = cfg or PreprocessConfig()
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[-1] not in (3, 4):
        raise ValueError(f"image must be (H, W, 4) RGBA or (H, W, 3) RGB, found shape {image.shape}")
    bg = torch.full((3,), cfg.test_background / 255.0)
    x = composite(_check_views(image[None]), bg)
    h, w = x.shape[-2:]
    side = max(h, w)
    if h != w:
        canvas = bg.view(1, 3, 1, 1).expand(1, 3, side, side).clone()
        top, left = (side - h) // 2, (side - w) // 2
        canvas[:, :, top : top + h, left : left + w] = x
        x = canvas
    return normalize(x, cfg, cfg.input_size)[0]
