"""Training the shipped segmenter (:mod:`volt3d.segment`) on procedural objects in procedural clutter.

    python -m volt3d.segment_train --data ROOT [ROOT ...] --out FILE.safetensors --steps 3000

Each sample is one view of a training object of the roots (``rendering/NN.png``, RGBA) placed by
:func:`volt3d.data.procedural.clutter.compose` into a random scene with two other objects' views as
clutter; a share ``PLAIN`` of samples get a plain background instead (a colour, a gradient, noise),
so that the segmenter also cuts out objects on plain backgrounds. Then a horizontal flip and a JPEG
round trip. The target is the object's coverage. Validation: ``VAL_SAMPLES`` fixed composites of the
roots' val objects, mask IoU at 0.5; the best of the validations is saved.

``--backgrounds DIR`` (optional) adds photographs: ``DIR/train/*.jpg`` replace the procedural scene in a
share ``PHOTO`` of the cluttered samples (a random crop, :func:`clutter.photo_crop`; the other objects and
the shadow are still added), and ``DIR/val/*.jpg`` make a second validation set of as many composites;
the checkpoint is then the best mean of the two (``--score WEIGHTS`` prints another segmenter's IoU on
the same validation sets). A share ``GREY`` of those photographs is made grey (the
object keeps its colours). When the folder has ``props/train/*.png`` (RGBA cut-outs of things that are not
objects to reconstruct: animals, food, signs), up to ``MAX_PROPS`` of them are pasted behind the object of
every cluttered sample (``clutter.compose(props=)``), and ``props/val`` go into the second validation.
``experiments/backgrounds.py`` makes such a folder from the wallpapers, textures, stamps and sample
pictures of some packages; the photographs the photo evaluation uses (``volt3d.photos``) must never be
among them.

``--widths`` sets the net's channels per stage; with ``--init`` the given segmenter is widened to them
first by :func:`widen`, which keeps what it computes, so a wider net starts where the shipped one is.

Loss: BCE + soft Dice. AdamW, linear warm-up then cosine decay, batch ``--batch`` at ``SIDE``².
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from torch import nn

from volt3d.data.procedural import clutter
from volt3d.data.r2n2 import load_split, read_png_rgba
from volt3d.segment import SIDE, WIDTHS, SegNet, load, normalise, predict, save

PLAIN = 0.15
PHOTO = 0.6
GREY = 0.3
MAX_PROPS = 3
VAL_SAMPLES = 256


def read_backgrounds(folder: Path) -> list[np.ndarray]:
    """The photographs (uint8 RGB) of ``folder/*.jpg``; ValueError naming the folder when there are none."""
    files = sorted(Path(folder).glob("*.jpg"))
    if not files:
        raise ValueError(f"{folder}: no .jpg photographs to use as backgrounds")
    return [np.asarray(Image.open(f).convert("RGB")) for f in files]


def read_props(folder: Path) -> list[np.ndarray]:
    """The RGBA cut-outs (uint8) of ``folder/*.png``; none when the folder does not exist."""
    return [np.asarray(Image.open(f).convert("RGBA")) for f in sorted(Path(folder).glob("*.png"))]


def view_files(roots: list[Path], split: str) -> list[Path]:
    """The render files of every ``split`` object of ``roots`` (R2N2 layout). Each further root gives as
    many as the first: a larger one's are a fixed random draw over all of its objects' views, a smaller
    one's are repeated (the last time, a fixed random draw of them), so that a large set of R2N2-camera
    objects does not outweigh the first root's photo cameras, nor a small set of real meshes vanish."""
    per_root: list[list[Path]] = []
    for root in roots:
        files: list[Path] = []
        for entry in load_split(root / "ShapeNet.json"):
            for mid in entry[split]:
                folder = root / "ShapeNetRendering" / entry["taxonomy_id"] / mid / "rendering"
                files += sorted(folder.glob("*.png"))
        per_root.append(files)
    if not any(per_root):
        raise ValueError(f"no {split} renders under {', '.join(map(str, roots))}")
    want = len(per_root[0]) or max(len(f) for f in per_root)
    rng, out = np.random.default_rng(0), list(per_root[0])
    for files in per_root[1:]:
        if files:
            repeats, rest = divmod(want, len(files))
            draw = np.sort(rng.choice(len(files), rest, replace=False))
            out += files * repeats + [files[int(i)] for i in draw]
    return out


def plain_scene(rgba: np.ndarray, rng: np.random.Generator, side: int) -> tuple[np.ndarray, np.ndarray]:
    """The object on a plain background: one colour, a soft gradient and a little noise."""
    canvas = np.zeros((side, side, 3), np.float32)
    obj = clutter.scaled(rgba, rng.uniform(*clutter.FILL) * side)
    top, left = (int(rng.uniform(0, side - s + 1)) for s in obj.shape[:2])
    base = rng.uniform(0.3, 1.0, 3) if rng.random() < 0.5 else np.full(3, rng.uniform(0.5, 1.0))
    ramp = np.linspace(-1, 1, side)[:, None, None] * rng.uniform(-0.08, 0.08)
    canvas[:] = base + ramp + rng.normal(0, 0.01, canvas.shape)
    full = clutter.paste(canvas, obj, top, left)
    return (np.clip(canvas, 0, 1) * 255 + 0.5).astype(np.uint8), full


def grey(photo: np.ndarray) -> np.ndarray:
    """A photograph (uint8 (H, W, 3)) made grey: the mean of its channels in all three."""
    return np.repeat(photo.mean(-1, keepdims=True), 3, -1).astype(np.uint8)


def sample(files: list[Path], rng: np.random.Generator, side: int = SIDE,
           photos: list[np.ndarray] = (), photo_share: float = PHOTO,
           props: list[np.ndarray] = (), recolour: float = 0.0,
           close: float = 0.0, grey_pairs: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """One training composite: (rgb uint8 (side, side, 3), coverage float32 (side, side)); over one of
    ``photos`` with probability ``photo_share`` of the cluttered ones, when there are photos (grey with
    probability ``GREY``), with 0 to ``MAX_PROPS`` of ``props`` behind the object. With probability
    ``recolour`` each of the object, the other objects and the props gets new colours of its own
    (:func:`clutter.recolour`, textures cropped from ``photos``), drawn from a generator of their own: for
    one ``rng`` state every ``recolour`` > 0 makes the same scene and coverage. ``close``: the share of
    photographs cropped close (:func:`clutter.photo_crop`); ``grey_pairs``: the share of those over a
    photograph where both are made grey (the object by :func:`clutter.recolour`'s ``grey``): untextured
    white and grey models in a grey photograph, the hardest pairing."""
    pick = rng.choice(len(files), 3, replace=False)
    obj, *others = (read_png_rgba(files[int(i)]) for i in pick)
    paint = np.random.default_rng(int(rng.integers(2**63))) if recolour > 0 else None  # the scene stays
    if paint is not None:
        obj, *others = (clutter.recolour(x, paint, photos) if paint.random() < recolour else x
                        for x in [obj, *others])
    if rng.random() < PLAIN:
        rgb, cover = plain_scene(obj, rng, side)
    else:
        photo = photos[int(rng.integers(len(photos)))] if photos and rng.random() < photo_share else None
        if photo is not None and rng.random() < GREY:
            photo = grey(photo)
        if photo is not None and grey_pairs > 0 and rng.random() < grey_pairs:
            photo, obj = grey(photo), clutter.recolour(obj, rng, kind="grey")
        extra = [props[int(i)] for i in rng.integers(len(props), size=rng.integers(MAX_PROPS + 1))] \
            if len(props) else []
        if paint is not None:
            extra = [clutter.recolour(x, paint, photos) if paint.random() < recolour else x for x in extra]
        rgb, cover = clutter.compose(obj, rng, side, others, background=photo, props=extra, close=close)
    if rng.random() < 0.5:
        rgb, cover = rgb[:, ::-1], cover[:, ::-1]
    if rng.random() < 0.7:
        rgb = clutter.jpeg(np.ascontiguousarray(rgb), int(rng.integers(50, 96)))
    return np.ascontiguousarray(rgb), np.ascontiguousarray(cover)


class Composites(torch.utils.data.IterableDataset):
    """An endless stream of batches of :func:`sample`, seeded per worker."""

    def __init__(self, files: list[Path], batch: int, seed: int, photos: list[np.ndarray] = (),
                 props: list[np.ndarray] = (), recolour: float = 0.0, close: float = 0.0,
                 grey_pairs: float = 0.0):
        self.files, self.batch, self.seed, self.photos, self.props = files, batch, seed, photos, props
        self.recolour, self.close, self.grey_pairs = recolour, close, grey_pairs

    def __iter__(self):
        info = torch.utils.data.get_worker_info()
        rng = np.random.default_rng([self.seed, info.id if info else 0])
        while True:
            yield _stack([sample(self.files, rng, photos=self.photos, props=self.props,
                                 recolour=self.recolour, close=self.close, grey_pairs=self.grey_pairs)
                          for _ in range(self.batch)])


def _stack(pairs: list[tuple[np.ndarray, np.ndarray]]) -> tuple[torch.Tensor, torch.Tensor]:
    """(rgb, coverage) pairs stacked into two tensors (N, H, W, 3) and (N, H, W)."""
    return tuple(torch.from_numpy(np.stack([p[k] for p in pairs])) for k in (0, 1))


def _card(init: Path | None) -> dict | None:
    return json.loads(Path(init).with_suffix(".json").read_text()) if init is not None else None


def loss_fn(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """BCE + soft Dice of logits (B, 1, H, W) against coverage (B, H, W)."""
    target = target[:, None]
    bce = F.binary_cross_entropy_with_logits(logits, target)
    p = torch.sigmoid(logits)
    dice = 1 - (2 * (p * target).sum((1, 2, 3)) + 1) / (p.sum((1, 2, 3)) + target.sum((1, 2, 3)) + 1)
    return bce + dice.mean()


@torch.inference_mode()
def mask_iou(net: SegNet, rgb: torch.Tensor, cover: torch.Tensor, batch: int = 32,
             flip: bool = False) -> np.ndarray:
    """Per-image IoU of (probability > 0.5; ``flip``: averaged with the mirror image's) against
    (coverage > 0.5)."""
    net.eval()
    out = []
    for i in range(0, len(rgb), batch):
        pred = predict(net, normalise(rgb[i:i + batch]), flip)[:, 0] > 0.5
        truth = cover[i:i + batch] > 0.5
        inter, union = (pred & truth).sum((1, 2)), (pred | truth).sum((1, 2))
        out.append((inter.float() / union.clamp(min=1).float()).numpy())
    net.train()
    return np.concatenate(out)


def validation_sets(roots: list[Path], seed: int, samples: int = VAL_SAMPLES,
                    backgrounds: Path | None = None, close: float = 0.0,
                    grey_pairs: float = 0.0) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """The fixed validation composites of a run of ``seed``: ``val_mask_iou`` (procedural scenes) and,
    with ``backgrounds``, ``val_photo_mask_iou`` (over its held-out photographs, with its held-out props)
    and ``val_recolour_mask_iou`` (the same, every object and prop recoloured with textures of the
    held-out photographs: objects that do not look procedural); with ``close`` > 0 too,
    ``val_close_mask_iou`` (over close-ups of the held-out photographs, with props; drawn after the
    others, which stay as they were); with ``grey_pairs`` > 0, ``val_grey_mask_iou`` (grey objects over
    grey held-out photographs, half of them close-ups, with props; drawn last)."""
    val_files, rng = view_files(roots, "val"), np.random.default_rng([seed, 99])
    vals = {"val_mask_iou": _stack([sample(val_files, rng) for _ in range(samples)])}
    if backgrounds is not None:
        held_out = read_backgrounds(Path(backgrounds) / "val")
        props_out = read_props(Path(backgrounds) / "props" / "val")
        vals["val_photo_mask_iou"] = _stack([sample(val_files, rng, photos=held_out, photo_share=1.0,
                                                    props=props_out) for _ in range(samples)])
        vals["val_recolour_mask_iou"] = _stack([
            sample(val_files, rng, photos=held_out, photo_share=1.0, props=props_out, recolour=1.0)
            for _ in range(samples)])
        if close > 0:
            vals["val_close_mask_iou"] = _stack([
                sample(val_files, rng, photos=held_out, photo_share=1.0, props=props_out, recolour=0.5,
                       close=1.0) for _ in range(samples)])
        if grey_pairs > 0:
            vals["val_grey_mask_iou"] = _stack([
                sample(val_files, rng, photos=held_out, photo_share=1.0, props=props_out, close=0.5,
                       grey_pairs=1.0) for _ in range(samples)])
    return vals


def score(weights: Path, roots: list[Path], seed: int, samples: int = VAL_SAMPLES,
          backgrounds: Path | None = None, flip: bool = False, close: float = 0.0,
          grey_pairs: float = 0.0) -> dict[str, float]:
    """The mean mask IoU of the segmenter ``weights`` (``flip``: with the mirror-image average) on the
    validation sets of a run of ``seed``: how a shipped segmenter compares with a new run on the new
    run's own validation."""
    net = load(weights).net
    return {k: round(float(mask_iou(net, *v, flip=flip).mean()), 4)
            for k, v in validation_sets(roots, seed, samples, backgrounds, close, grey_pairs).items()}


def _grow(old: int, new: int, rng: np.random.Generator) -> np.ndarray:
    """Which old channel each of ``new`` channels copies: the ``old`` ones, then random repeats."""
    if new < old:
        raise ValueError(f"cannot widen {old} channels to {new}")
    return np.concatenate([np.arange(old), rng.integers(old, size=new - old)])


@torch.no_grad()
def widen(net: SegNet, widths: tuple[int, ...], seed: int = 0, noise: float = 0.01) -> SegNet:
    """A wider :class:`SegNet` that computes what ``net`` does (Net2WiderNet, Chen et al. 2016): each new
    channel copies an old one (its convolution's output row, its batch norm), and every consumer's input
    weights of a copied channel are divided by its number of copies, across the skip connections too.
    ``noise`` (relative to each weight's std) breaks the copies' symmetry, so the output moves a little."""
    if len(widths) != len(net.widths):
        raise ValueError(f"widths {widths}: need {len(net.widths)} stages, as the net has")
    rng, wide = np.random.default_rng(seed), SegNet(widths)

    def conv(src: nn.Conv2d, dst: nn.Conv2d, rows: np.ndarray, inputs: list[tuple[np.ndarray, int]]) -> None:
        cols = np.concatenate([m + off for m, off in inputs])
        scale = np.concatenate([1.0 / np.bincount(m)[m] for m, _ in inputs])
        w = src.weight[torch.as_tensor(rows)][:, torch.as_tensor(cols)]
        w = w * torch.as_tensor(scale, dtype=w.dtype)[None, :, None, None]
        dst.weight.copy_(w + noise * w.std() * torch.randn(w.shape, generator=gen))
        if src.bias is not None:
            dst.bias.copy_(src.bias[torch.as_tensor(rows)])

    def norm(src: nn.BatchNorm2d, dst: nn.BatchNorm2d, rows: np.ndarray) -> None:
        for name in ("weight", "bias", "running_mean", "running_var"):
            getattr(dst, name).copy_(getattr(src, name)[torch.as_tensor(rows)])

    def block(src: nn.Sequential, dst: nn.Sequential, inputs: list[tuple[np.ndarray, int]], old: int,
              new: int) -> np.ndarray:
        mid, out = _grow(old, new, rng), _grow(old, new, rng)
        conv(src[0], dst[0], mid, inputs)
        norm(src[1], dst[1], mid)
        conv(src[3], dst[3], out, [(mid, 0)])
        norm(src[4], dst[4], out)
        return out

    gen = torch.Generator().manual_seed(seed)
    old_w, skips, h = net.widths, [], np.arange(3)
    for i, stage in enumerate(net.down):
        h = block(stage, wide.down[i], [(h, 0)], old_w[i], widths[i])
        skips.append(h)
    h = block(net.context, wide.context, [(h, 0)], old_w[-1], widths[-1])
    for i in range(len(net.up) - 1, -1, -1):
        rows = _grow(old_w[i], widths[i], rng)
        conv(net.up[i][0], wide.up[i][0], rows, [(h, 0), (skips[i], old_w[i + 1])])
        norm(net.up[i][1], wide.up[i][1], rows)
        h = rows
    conv(net.head, wide.head, np.arange(1), [(h, 0)])
    return wide.train(net.training)


def train(roots: list[Path], out: Path, *, steps: int, batch: int = 16, lr: float = 2e-3, seed: int = 0,
          workers: int = 1, minutes: float | None = None, val_every: int = 250,
          val_samples: int = VAL_SAMPLES, init: Path | None = None,
          backgrounds: Path | None = None, recolour: float = 0.0,
          widths: tuple[int, ...] | None = None, close: float = 0.0, grey_pairs: float = 0.0) -> dict:
    """Train a :class:`SegNet` (from the weights of ``init`` if given, widened to ``widths`` by
    :func:`widen` if given; else of ``widths``); save the best validation's weights
    to ``out``; returns its card (with ``init``'s card as ``started_from``)."""
    torch.manual_seed(seed)
    train_files = view_files(roots, "train")
    photos = read_backgrounds(Path(backgrounds) / "train") if backgrounds is not None else []
    props = read_props(Path(backgrounds) / "props" / "train") if backgrounds is not None else []
    vals = validation_sets(roots, seed, val_samples, backgrounds, close, grey_pairs)
    net = load(init).net.train() if init is not None else SegNet(widths or WIDTHS)
    widened_from = None
    if init is not None and widths is not None and tuple(widths) != net.widths:
        widened_from, net = list(net.widths), widen(net, tuple(widths), seed)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    loader = torch.utils.data.DataLoader(Composites(train_files, batch, seed, photos, props, recolour, close,
                                                    grey_pairs),
                                         batch_size=None,
                                         num_workers=workers, persistent_workers=workers > 0)
    best, curve, start = -1.0, [], time.time()
    for step, (rgb, cover) in enumerate(loader, 1):
        frac = (time.time() - start) / (minutes * 60) if minutes else 0.0
        progress = max(step / steps, frac)
        for g in opt.param_groups:
            g["lr"] = lr * min(1.0, step / 100) * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0)))
        loss = loss_fn(net(normalise(rgb)), cover)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        done = step >= steps or progress >= 1.0
        if step % val_every == 0 or done:
            ious = {k: round(float(mask_iou(net, *v).mean()), 4) for k, v in vals.items()}
            iou = float(np.mean(list(ious.values())))
            curve.append({"step": step, "minutes": round((time.time() - start) / 60, 2),
                          "loss": round(loss.item(), 4), **ious})
            print(json.dumps(curve[-1]), flush=True)
            if iou > best:
                best = iou
                card = {"format": "volt3d-segmenter", "side": SIDE, "widths": list(net.widths),
                        "parameters": sum(p.numel() for p in net.parameters()), "step": step,
                        **ious, "val_samples": val_samples, "batch": batch, "lr": lr,
                        "seed": seed, "data": [str(r) for r in roots], "curve": curve,
                        "backgrounds": None if backgrounds is None else str(backgrounds),
                        "photo_share": PHOTO if photos else 0.0, "grey_share": GREY if photos else 0.0,
                        "props": len(props), "recolour_share": recolour, "close_share": close,
                        "grey_pair_share": grey_pairs,
                        "widened_from": widened_from,
                        "started_from": _card(init)}
                save(net, out, card)
        if done:
            break
    card["curve"] = curve
    out.with_suffix(".json").write_text(json.dumps(card, indent=1) + "\n")
    return card


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m volt3d.segment_train", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", nargs="+", type=Path, required=True, help="generated dataset roots")
    p.add_argument("--out", type=Path, required=True, help="the .safetensors file to write (and its .json)")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--minutes", type=float, default=None, help="stop (on the cosine's end) after this long")
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--init", type=Path, default=None, help="start from these segmenter weights")
    p.add_argument("--backgrounds", type=Path, default=None,
                   help="a folder of photographs: train/*.jpg behind some samples, val/*.jpg validate")
    p.add_argument("--recolour", type=float, default=0.0,
                   help="the share of objects and props given new colours (clutter.recolour)")
    p.add_argument("--widths", type=int, nargs="+", default=None,
                   help="the net's channels per stage; with --init, that net widened to them (widen)")
    p.add_argument("--close", type=float, default=0.0,
                   help="the share of photographs cropped close (clutter.photo_crop); > 0 adds a validation "
                        "set of close-ups")
    p.add_argument("--grey-pairs", type=float, default=0.0,
                   help="the share of samples over a photograph where object and photograph are both made "
                        "grey; > 0 adds a validation set of such pairs")
    p.add_argument("--score", type=Path, default=None,
                   help="train nothing: print these weights' IoU on the validation sets of --seed")
    p.add_argument("--flip", action="store_true", help="with --score: average with the mirror images")
    a = p.parse_args(argv)
    if a.score is not None:
        print(json.dumps(score(a.score, a.data, a.seed, backgrounds=a.backgrounds, flip=a.flip,
                               close=a.close, grey_pairs=a.grey_pairs)))
        return 0
    train(a.data, a.out, steps=a.steps, batch=a.batch, lr=a.lr, seed=a.seed, workers=a.workers,
          minutes=a.minutes, init=a.init, backgrounds=a.backgrounds, recolour=a.recolour,
          widths=None if a.widths is None else tuple(a.widths), close=a.close, grey_pairs=a.grey_pairs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
