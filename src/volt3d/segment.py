"""Foreground segmentation of photos without a download: a small U-Net shipped in the package.

A photo given to ``volt3d reconstruct`` with neither alpha nor mask has to be cut out before it looks
like an R2N2 render. The border-colour matting of :func:`volt3d.images.estimate_mask` works on plain
backgrounds only; :class:`Segmenter` finds the object in clutter. It was trained here on procedural
objects composited into procedural scenes and over crops of wallpapers and sample pictures of other
packages (:mod:`volt3d.data.procedural.clutter`, training in :mod:`volt3d.segment_train`), never on the
photographs the photo evaluation uses; its figures are in ``docs/segmenter.md``.

The network (:class:`SegNet`) is a U-Net of five stride-2 stages (batch norm, ReLU; the shipped file's
channels are in its metadata: 24–144 since stage 7, which widened stage 6's 16–96, ``WIDTHS``, by
:func:`volt3d.segment_train.widen`): it trains on ``SIDE``² composites and reads a photo with its longest
side at ``READ_SIDE`` px (both sides rounded to multiples of 32; the training side: reading at 256 gave
better masks on the development set of real meshes over held-out photographs,
``experiments/photo_proxy.py``, but not better reconstructions from them) and returns logits at half
that resolution, resized bilinearly.
The mean of the image's and its mirror image's maps is then refined by a colour model of the image's
own object and background (:func:`refine`).

Confidence (:func:`confidence`): the share of the predicted object that is not in the unsure band
(0.2 < p < 0.8), times the share of it in its largest connected part, times the share of its outline
that does not run along the image border. Below ``MIN_CONFIDENCE`` the tool says the mask is unsure.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from scipy import ndimage
from torch import nn

SIDE = 192  # the side of the composites it trains on (volt3d.segment_train)
READ_SIDE = 192  # the longest side it reads a photo at (256 was measured and not taken: docs/segmenter.md)
WIDTHS = (16, 32, 48, 64, 96)
SHIPPED = Path(__file__).resolve().parent / "pretrained" / "segmenter.safetensors"
MIN_CONFIDENCE = 0.6
FLIP = True  # average each image's probabilities with its mirror image's (docs/segmenter.md)
COLOUR = 0.8  # weight of the image's own colour model in refine() (docs/segmenter.md); 0: none
COLOUR_LEVELS, COLOUR_ROUNDS, COLOUR_BLUR = 8, 2, 1.0
KEEP = 1.0  # clean(): parts at least this share of the largest are kept: 1, the largest alone (segmenter.md)
JUDGE_KEEP = 0.2  # the confidence is judged on the maps cleaned as when its rule was set
MEAN, STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)


def _block(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
    )


class SegNet(nn.Module):
    """U-Net: encoder stages at 1/2 … 1/32 of the input (two 3×3 convolutions each, the first of stride
    2), a dilated context block, decoder stages with skip connections back to 1/2 (one 3×3 convolution
    each), logits at 1/2 resolution resized bilinearly to the input's."""

    def __init__(self, widths: tuple[int, ...] = WIDTHS):
        super().__init__()
        self.widths = tuple(widths)
        chans = (3, *widths)
        self.down = nn.ModuleList(_block(chans[i], chans[i + 1], stride=2) for i in range(len(widths)))
        self.context = _block(widths[-1], widths[-1], dilation=2)
        self.up = nn.ModuleList(
            nn.Sequential(nn.Conv2d(widths[i + 1] + widths[i], widths[i], 3, padding=1, bias=False),
                          nn.BatchNorm2d(widths[i]), nn.ReLU(inplace=True))
            for i in range(len(widths) - 1))
        self.head = nn.Conv2d(widths[0], 1, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, 3, H, W) normalised, H and W multiples of 32 → logits (B, 1, H, W)."""
        skips, h = [], x
        for stage in self.down:
            h = stage(h)
            skips.append(h)
        h = self.context(h)
        for i in range(len(self.up) - 1, -1, -1):
            h = F.interpolate(h, size=skips[i].shape[-2:], mode="bilinear", align_corners=False)
            h = self.up[i](torch.cat([h, skips[i]], 1))
        return F.interpolate(self.head(h), size=x.shape[-2:], mode="bilinear", align_corners=False)


def normalise(rgb: torch.Tensor) -> torch.Tensor:
    """uint8 (B, H, W, 3) → float (B, 3, H, W), ImageNet mean and spread."""
    x = rgb.permute(0, 3, 1, 2).float() / 255.0
    mean = torch.tensor(MEAN, device=x.device).view(1, 3, 1, 1)
    return (x - mean) / torch.tensor(STD, device=x.device).view(1, 3, 1, 1)


def maps(net: SegNet, x: torch.Tensor, flip: bool = False) -> torch.Tensor:
    """Object probabilities (k, B, 1, h, w) of normalised images ``x``: k = 1, or with ``flip`` k = 2, the
    second those of the mirror images (mirrored back), in one batch."""
    if not flip:
        return torch.sigmoid(net(x))[None]
    p = torch.sigmoid(net(torch.cat([x, x.flip(-1)]))).unflatten(0, (2, len(x)))
    return torch.stack([p[0], p[1].flip(-1)])


def predict(net: SegNet, x: torch.Tensor, flip: bool = False) -> torch.Tensor:
    """Object probabilities (B, 1, h, w) of normalised images ``x``; ``flip``: averaged with those of the
    mirror images (mirrored back), a test-time augmentation."""
    return maps(net, x, flip).mean(0)


def confidence(prob: np.ndarray) -> tuple[float, str]:
    """How sure a probability map (H, W) is of its object, in [0, 1], and why when it is not."""
    core = prob >= 0.5
    n = int(core.sum())
    if n == 0:
        return 0.0, "no object found"
    sharp = 1.0 - min(1.0, float(((prob > 0.2) & (prob < 0.8)).sum()) / n)
    labels, count = ndimage.label(core)
    largest = float(np.bincount(labels.ravel())[1:].max()) / n if count else 0.0
    edge = core ^ ndimage.binary_erosion(core)
    rim = np.zeros_like(core)
    rim[0, :] = rim[-1, :] = rim[:, 0] = rim[:, -1] = True
    inside = 1.0 - float((edge & rim).sum()) / max(int(edge.sum()), 1)
    score = sharp * largest * inside
    reasons = [f"{100 * (1 - sharp):.0f} % of the object is unsure" if sharp < 0.85 else "",
               f"the object is in {count} pieces" if largest < 0.9 else "",
               f"{100 * (1 - inside):.0f} % of its outline is on the image border" if inside < 0.9 else ""]
    return score, "; ".join(r for r in reasons if r) or "sharp, in one piece, inside the frame"


def clean(prob: np.ndarray, keep_share: float | None = None) -> np.ndarray:
    """Keep the largest connected part of the object and the parts at least ``keep_share`` (default
    ``KEEP``) of its size; holes stay. The framing follows the kept parts' box."""
    keep_share = KEEP if keep_share is None else keep_share
    labels, count = ndimage.label(prob >= 0.5)
    if count <= 1:
        return prob
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    keep = sizes >= keep_share * sizes.max()
    keep[0] = False
    near = ndimage.binary_dilation(keep[labels], iterations=2)
    return np.where(near, prob, 0.0).astype(np.float32)


def _colour_index(rgb: np.ndarray) -> np.ndarray:
    """Each pixel's colour bin (``COLOUR_LEVELS`` levels a channel), flat."""
    levels = COLOUR_LEVELS
    q = rgb.astype(np.int32) * levels // 256
    return ((q[..., 0] * levels + q[..., 1]) * levels + q[..., 2]).ravel()


def refine(rgb: np.ndarray, prob: np.ndarray, weight: float = COLOUR, rounds: int = COLOUR_ROUNDS
           ) -> np.ndarray:
    """``prob`` (H, W), the network's object probabilities for the image ``rgb`` (uint8 (H, W, 3)), with a
    colour model of this image's own object and background added, in the manner of GrabCut's iterations
    (without its graph cut). Each round: colour histograms (``COLOUR_LEVELS`` levels a channel, one count
    of prior in every bin) of the object and of the background, each pixel weighted by the current
    probability and by its complement; then ``logit = logit(prob) + weight · log(h_object(c) /
    h_background(c))`` for each pixel's colour c, smoothed by a Gaussian of ``COLOUR_BLUR`` px. Where the
    network found part of an object, the rest of it, in the same colours, is drawn in, and background
    colours it took for the object are pushed out. Chosen on the segmenter's validation composites
    (``experiments/segmenter_refine.py``), never on the photo evaluation. One view of
    :func:`refine_views`."""
    return refine_views([rgb], [prob], weight, rounds=rounds)[0]


def refine_views(rgbs: list[np.ndarray], probs: list[np.ndarray], weight: float = COLOUR,
                 shared: float = 0.0, rounds: int = COLOUR_ROUNDS) -> list[np.ndarray]:
    """:func:`refine` for the M views of one object together: the object looks the same in every view and
    the backgrounds need not, so each view's object histogram is ``(1 - shared)`` of its own and
    ``shared`` of the mean of all views' (each normalised first, so that every view counts alike); the
    background histogram stays each view's own. ``shared = 0`` refines each view alone; with one view it
    is :func:`refine`. Where the network finds the object in most views and something else in one, the
    colours of the others push the wrong find out."""
    if len(rgbs) != len(probs):
        raise ValueError(f"{len(rgbs)} images for {len(probs)} probability maps")
    bins = COLOUR_LEVELS ** 3
    idx = [_colour_index(rgb) for rgb in rgbs]
    base, cur = [], []
    for prob in probs:
        p = np.clip(prob.astype(np.float64), 1e-4, 1 - 1e-4)
        base.append(np.log(p / (1 - p)))
        cur.append(p)
    for _ in range(rounds):
        fg = [np.bincount(i, c.ravel(), bins) + 1.0 for i, c in zip(idx, cur, strict=True)]
        fg = [f / f.sum() for f in fg]
        pooled = np.mean(fg, axis=0)
        nxt = []
        for i, b, c, f in zip(idx, base, cur, fg, strict=True):
            bg = np.bincount(i, (1 - c).ravel(), bins) + 1.0
            ratio = np.log((1 - shared) * f + shared * pooled) - np.log(bg / bg.sum())
            logit = ndimage.gaussian_filter(b + weight * ratio[i].reshape(b.shape), COLOUR_BLUR)
            nxt.append(1.0 / (1.0 + np.exp(-logit)))
        cur = nxt
    return [c.astype(np.float32) for c in cur]


class Segmenter:
    """``Segmenter()(rgb)`` → (alpha float32 (H, W) in [0, 1], confidence, reason) for an RGB uint8 image."""

    def __init__(self, net: SegNet, side: int = READ_SIDE, flip: bool = FLIP, colour: float = COLOUR):
        self.net = net.eval()
        self.side = int(side)
        self.flip = bool(flip)
        self.colour = float(colour)

    def resized(self, rgb: np.ndarray) -> torch.Tensor:
        """The image (H, W, 3) uint8 as the network reads it: float (1, 3, h, w) in [0, 1], its longest side
        ``side``, both sides rounded to multiples of 32."""
        h, w = rgb.shape[:2]
        k = self.side / max(h, w)
        sh, sw = max(32, round(h * k / 32) * 32), max(32, round(w * k / 32) * 32)
        x = torch.from_numpy(np.array(rgb, dtype=np.uint8, copy=True))[None].permute(0, 3, 1, 2) / 255.0
        return F.interpolate(x, size=(sh, sw), mode="bilinear", antialias=True, align_corners=False)

    @torch.inference_mode()
    def passes(self, rgb: np.ndarray, small: torch.Tensor | None = None) -> np.ndarray:
        """Object probabilities (k, h, w) at the network's resolution (:meth:`resized`, or ``small`` when
        given): the image's, and with ``flip`` its mirror image's (mirrored back)."""
        x = self.resized(rgb) if small is None else small
        mean, std = (torch.tensor(v).view(1, 3, 1, 1) for v in (MEAN, STD))
        return maps(self.net, (x - mean) / std, self.flip)[:, 0, 0].numpy()

    def probabilities(self, rgb: np.ndarray) -> np.ndarray:
        """Object probabilities (h, w) at the network's resolution: the mean of :meth:`passes`."""
        return self.passes(rgb).mean(0)

    def __call__(self, rgb: np.ndarray) -> tuple[np.ndarray, float, str]:
        """(alpha float32 (H, W) in [0, 1], confidence, reason) of an RGB uint8 image (H, W, 3): the mean
        of the passes, refined by the image's colours (:func:`refine`, with ``colour``) and cleaned at the
        network's resolution, then resized to the image's. Confidence is judged on each pass, unrefined
        (averaging blurs the edges the rule was set on): their mean, with the reason of the less sure one."""
        return self.views([rgb])[0]

    def views(self, rgbs: list[np.ndarray], shared: float = 0.0) -> list[tuple[np.ndarray, float, str]]:
        """:meth:`__call__` for several views of one object, their colour models refined together
        (:func:`refine_views` with ``shared``; 0: each alone, as :meth:`__call__`)."""
        smalls = [self.resized(rgb) for rgb in rgbs]
        passes = [self.passes(rgb, x) for rgb, x in zip(rgbs, smalls, strict=True)]
        probs = [m.mean(0) for m in passes]
        if self.colour > 0:
            pixels = [(x[0].permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8) for x in smalls]
            probs = refine_views(pixels, probs, self.colour, shared)
        out = []
        for rgb, maps, prob in zip(rgbs, passes, probs, strict=True):
            judged = [confidence(clean(m, JUDGE_KEEP)) for m in maps]
            alpha = F.interpolate(torch.from_numpy(clean(prob))[None, None], size=rgb.shape[:2],
                                  mode="bilinear", align_corners=False)[0, 0].numpy()
            out.append((alpha, float(np.mean([c for c, _ in judged])), min(judged)[1]))
        return out


def save(net: SegNet, path: str | Path, card: dict) -> None:
    """Weights as safetensors (fp16: half the size, the same masks) and ``card`` as the JSON beside it."""
    from safetensors.torch import save_file

    path = Path(path)
    state = net.state_dict()
    tensors = {k: (v.half() if v.is_floating_point() else v).contiguous() for k, v in state.items()}
    save_file(tensors, str(path), metadata={"widths": json.dumps(list(net.widths))})
    path.with_suffix(".json").write_text(json.dumps(card, indent=1) + "\n")


def load(path: str | Path = SHIPPED) -> Segmenter:
    """A :class:`Segmenter` from a safetensors file written by :func:`save` (default: the shipped one)."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no segmenter weights there")
    with safe_open(str(path), "pt") as f:
        widths = tuple(json.loads(f.metadata()["widths"]))
        state = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (safe_open has no iteration)
    net = SegNet(widths)
    net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state.items()})
    return Segmenter(net)


@lru_cache(maxsize=1)
def shipped() -> Segmenter | None:
    """The shipped segmenter, loaded once; None if the package has none (then the border matting is used)."""
    return load(SHIPPED) if SHIPPED.is_file() else None
