"""The mask-noise augmentation (volt3d.data.mask_noise): each kind changes the mask as it says, the view is
then framed by the wrong mask, and the preprocessing applies it only when training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from volt3d.data.framing import frame_object
from volt3d.data.mask_noise import KINDS, corrupt, mask_noise


def _square_view(side: int = 137) -> np.ndarray:
    """A red block (50 x 60 px, off centre) on a thin leg (2 px wide, 20 long): 70 px tall, 60 wide."""
    view = np.zeros((side, side, 4), np.uint8)
    view[40:90, 30:90] = (200, 60, 40, 255)
    view[90:110, 58:60] = (200, 60, 40, 255)
    return view


def _box(view: np.ndarray) -> tuple[int, int, float, float]:
    ys, xs = np.nonzero(view[..., 3] > 127)
    return np.ptp(ys) + 1, np.ptp(xs) + 1, (ys.min() + ys.max()) / 2, (xs.min() + xs.max()) / 2


@pytest.mark.parametrize("kind", KINDS)
def test_each_kind_changes_the_mask_and_frames_the_view_by_it(kind):
    view = _square_view()
    out = corrupt(view, np.random.default_rng(3), kind, fill=(0.7, 0.7))
    assert out.shape == view.shape and out.dtype == np.uint8
    h, w, cy, cx = _box(out)
    assert max(h, w) == pytest.approx(0.7 * 137, abs=3)  # framed by the new mask: centred, 0.7 of the frame
    assert cy == pytest.approx(68, abs=3) and cx == pytest.approx(68, abs=3)
    opaque = out[..., 3] > 127
    red = (out[..., 0] > 150) & (out[..., 1] < 100) & opaque
    other = (opaque & ~red).sum()  # opaque pixels not of the object's colour
    plain = frame_object(view, size=137, fill=0.7)  # the true mask, framed the same way
    if kind == "shrink":
        assert h < w  # the leg is gone: the block alone, wider than tall (the view was 70 tall, 60 wide)
        assert other < 0.05 * opaque.sum()  # and nothing else came in
    elif kind == "hole":
        assert other < 0.05 * opaque.sum()  # what is left is the object, less a part
        assert not np.array_equal(out, plain)  # a part of the block or of the leg lost
    else:  # grow, blob: another texture stuck to the object
        assert other > 20
    assert (view == _square_view()).all()  # the input is kept
    assert (view == _square_view()).all()  # the input is kept


def test_an_empty_view_and_an_unknown_kind():
    empty = np.zeros((137, 137, 4), np.uint8)
    assert corrupt(empty, np.random.default_rng(0)) is empty
    with pytest.raises(ValueError, match="not one of"):
        corrupt(_square_view(), np.random.default_rng(0), "smudge")


def test_mask_noise_draws_views_independently_and_repeats_with_its_generator():
    views = torch.from_numpy(np.stack([_square_view()] * 8))
    assert mask_noise(views, 0.0, torch.Generator().manual_seed(0)) is views
    rgb = views[..., :3].contiguous()
    assert mask_noise(rgb, 1.0, None) is rgb
    a = mask_noise(views, 0.5, torch.Generator().manual_seed(1))
    b = mask_noise(views, 0.5, torch.Generator().manual_seed(1))
    assert torch.equal(a, b)
    changed = [not torch.equal(a[m], views[m]) for m in range(8)]
    assert 0 < sum(changed) < 8  # about half, each view on its own
    assert torch.equal(views, torch.from_numpy(np.stack([_square_view()] * 8)))  # the input is kept


def test_preprocess_makes_masks_wrong_only_when_training():
    from volt3d.data.transforms import Preprocess, PreprocessConfig

    views = np.stack([_square_view()] * 2)
    cfg = PreprocessConfig(input_size=64, mask_noise_probability=1.0, brightness=0, contrast=0, saturation=0,
                           lighting_std=0, horizontal_flip=False, channel_permutation=False,
                           train_background=(255, 255), test_background=255)
    plain = PreprocessConfig(**{**cfg.__dict__, "mask_noise_probability": 0.0})
    test = Preprocess(cfg, train=False)(views)
    assert torch.equal(test, Preprocess(plain, train=False)(views))  # evaluation: the true mask
    train = Preprocess(cfg, train=True)(views, generator=torch.Generator().manual_seed(0))
    clean = Preprocess(plain, train=True)(views, generator=torch.Generator().manual_seed(0))
    assert not torch.equal(train, clean)
    with pytest.raises(ValueError, match="mask_noise_probability"):
        PreprocessConfig(mask_noise_probability=1.5)
