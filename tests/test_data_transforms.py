"""Preprocessing: compositing, crop/resize, each training augmentation, determinism, user images."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from volt3d.data.transforms import IMAGENET_MEAN, IMAGENET_STD, Preprocess, PreprocessConfig, preprocess_image

OFF = dict(
    brightness=0.0,
    contrast=0.0,
    saturation=0.0,
    lighting_std=0.0,
    horizontal_flip=False,
    channel_permutation=False,
)


def _unnormalise(x: torch.Tensor) -> torch.Tensor:
    return x * torch.tensor(IMAGENET_STD).view(1, 3, 1, 1) + torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)


def _views(m: int = 3, seed: int = 0) -> np.ndarray:
    """(M, 137, 137, 4): random opaque colours on the left, transparent black on the right."""
    rng = np.random.default_rng(seed)
    v = np.zeros((m, 137, 137, 4), dtype=np.uint8)
    v[:, :, :60, :3] = rng.integers(0, 256, (m, 137, 60, 3))
    v[:, :, :60, 3] = 255
    v[:, :, 60, :3] = 200
    v[:, :, 60, 3] = 128
    return v


def test_eval_composites_on_grey_and_crops_centre():
    cfg = PreprocessConfig(input_size=128)
    views = _views()
    out = Preprocess(cfg, train=False)(views)
    assert out.shape == (3, 3, 128, 128) and out.dtype == torch.float32
    rgb = _unnormalise(out)
    # column c of the output is column c + 4 of the render (centre crop 128 of 137).
    assert torch.allclose(
        rgb[:, :, :, :56], torch.from_numpy(views[:, 4:132, 4:60, :3]).permute(0, 3, 1, 2) / 255, atol=1e-5
    )
    assert torch.allclose(rgb[:, :, :, 60:], torch.full_like(rgb[:, :, :, 60:], 240 / 255), atol=1e-5)
    a = 128 / 255
    assert torch.allclose(
        rgb[:, :, :, 56], torch.full_like(rgb[:, :, :, 56], (200 * a + 240 * (1 - a)) / 255), atol=1e-5
    )
    assert torch.equal(out, Preprocess(cfg, train=False)(views)), "evaluation must be deterministic"


def test_resize_and_vectorised_equals_per_view():
    views = _views(4)
    pre = Preprocess(PreprocessConfig(input_size=224), train=False)
    out = pre(views)
    assert out.shape == (4, 3, 224, 224)
    assert torch.allclose(out, torch.cat([pre(views[i : i + 1]) for i in range(4)]), atol=1e-6)
    small = Preprocess(PreprocessConfig(input_size=64), train=False)(views)
    assert small.shape == (4, 3, 64, 64)


def test_train_background_range_and_shared_by_views():
    cfg = PreprocessConfig(input_size=32, **OFF)
    empty = np.zeros((2, 137, 137, 4), dtype=np.uint8)
    colours = []
    for seed in range(20):
        rgb = _unnormalise(Preprocess(cfg, train=True)(empty, generator=torch.Generator().manual_seed(seed)))
        assert torch.allclose(rgb, rgb[:1, :, :1, :1].expand_as(rgb), atol=1e-5), "one background per object"
        colours.append(rgb[0, :, 0, 0] * 255)
    colours = torch.stack(colours)
    assert colours.min() >= 225 - 1e-3 and colours.max() <= 255 + 1e-3
    assert colours.std(dim=0).min() > 3, "backgrounds must vary"
    fixed = Preprocess(dataclasses.replace(cfg, train_background=None), train=True)(empty)
    assert torch.allclose(_unnormalise(fixed), torch.full_like(fixed, 240 / 255), atol=1e-5)


def test_flip_and_channel_permutation():
    views = _views(2)
    ref = _unnormalise(Preprocess(PreprocessConfig(input_size=32, crop_size=32), train=False)(views))
    flip = Preprocess(
        PreprocessConfig(
            input_size=32, crop_size=32, **{**OFF, "horizontal_flip": True}, train_background=None
        ),
        True,
    )
    outs = [_unnormalise(flip(views, generator=torch.Generator().manual_seed(s))) for s in range(16)]
    flipped = [torch.allclose(o, ref.flip(-1), atol=1e-5) for o in outs]
    same = [torch.allclose(o, ref, atol=1e-5) for o in outs]
    assert all(f or s for f, s in zip(flipped, same, strict=True)) and any(flipped) and any(same)
    perm = Preprocess(
        PreprocessConfig(
            input_size=32, crop_size=32, **{**OFF, "channel_permutation": True}, train_background=None
        ),
        True,
    )
    seen = set()
    for s in range(30):
        out = _unnormalise(perm(views, generator=torch.Generator().manual_seed(s)))
        match = [
            next(j for j in range(3) if torch.allclose(out[:, i], ref[:, j], atol=1e-5)) for i in range(3)
        ]
        assert sorted(match) == [0, 1, 2]
        seen.add(tuple(match))
    assert len(seen) > 2


def test_colour_jitter_and_lighting():
    views = _views(2)
    kw = dict(input_size=32, crop_size=32, train_background=None)
    ref = Preprocess(PreprocessConfig(**kw, **OFF), train=True)(views)
    light = Preprocess(PreprocessConfig(**kw, **{**OFF, "lighting_std": 0.1}), train=True)
    diff = _unnormalise(light(views, generator=torch.Generator().manual_seed(3))) - _unnormalise(ref)
    shift = diff[0, :, 0, 0]
    assert shift.abs().max() > 1e-4 and torch.allclose(
        diff, shift.view(1, 3, 1, 1).expand_as(diff), atol=1e-5
    )
    jitter = Preprocess(
        PreprocessConfig(**kw, **{**OFF, "brightness": 0.4, "contrast": 0.4, "saturation": 0.4}), True
    )
    outs = [jitter(views, generator=torch.Generator().manual_seed(s)) for s in range(4)]
    assert all((o - ref).abs().max() > 1e-3 for o in outs)
    rgb = _unnormalise(outs[0])
    assert rgb.min() >= -1e-5 and rgb.max() <= 1 + 1e-5
    full = Preprocess(PreprocessConfig(input_size=32, crop_size=32), train=True)
    a = full(views, generator=torch.Generator().manual_seed(7))
    assert torch.equal(a, full(views, generator=torch.Generator().manual_seed(7))), "seeded draws reproduce"
    same = full(np.repeat(views[:1], 3, axis=0), generator=torch.Generator().manual_seed(1))
    assert torch.allclose(same, same[:1].expand_as(same)), "one augmentation per object, shared by views"


def test_preprocess_image_user_photo():
    rgb = np.full((50, 100, 3), 10, dtype=np.uint8)
    out = preprocess_image(rgb, PreprocessConfig(input_size=64))
    assert out.shape == (3, 64, 64)
    back = _unnormalise(out[None])[0] * 255
    assert torch.allclose(back[:, 32, 32], torch.full((3,), 10.0), atol=0.5)
    assert torch.allclose(back[:, 2, 32], torch.full((3,), 240.0), atol=0.5), "padded with the background"
    rgba = np.zeros((40, 40, 4), dtype=np.uint8)
    assert torch.allclose(_unnormalise(preprocess_image(rgba)[None]) * 255, torch.tensor(240.0), atol=0.5)


def test_bad_inputs():
    pre = Preprocess(PreprocessConfig(), train=False)
    with pytest.raises(ValueError, match="uint8"):
        pre(np.zeros((1, 137, 137, 4), dtype=np.float32))
    with pytest.raises(ValueError, match=r"\(M, H, W, 4\)"):
        pre(np.zeros((137, 137, 4), dtype=np.uint8))
    with pytest.raises(ValueError, match="smaller than crop_size"):
        pre(np.zeros((1, 100, 100, 4), dtype=np.uint8))
    with pytest.raises(ValueError, match="RGBA"):
        preprocess_image(np.zeros((10, 10), dtype=np.uint8))
