"""Preprocessing: compositing, crop/resize, each training augmentation, determinism, user images."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from volt3d.data.transforms import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    Preprocess,
    PreprocessConfig,
    hue_rotation,
    preprocess_image,
)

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


RANDOMISATION_OFF = dict(hue=0.0, greyscale_probability=0.0, background_styles=(), blur_sigma=0.0,
                         pixel_noise_std=0.0)
RANDOMISATION = [
    {"hue": 0.3},
    {"greyscale_probability": 1.0},
    {"background_styles": ("colour",)},
    {"background_styles": ("gradient",)},
    {"background_styles": ("noise",)},
    {"blur_sigma": 2.0},
    {"pixel_noise_std": 0.05},
]


def _seeded(pre: Preprocess, views: np.ndarray, seed: int) -> torch.Tensor:
    return pre(views, generator=torch.Generator().manual_seed(seed))


def test_domain_randomisation_is_off_by_default():
    default = PreprocessConfig(input_size=32)
    assert all(getattr(default, k) == v for k, v in RANDOMISATION_OFF.items())
    off = Preprocess(PreprocessConfig(input_size=32, **RANDOMISATION_OFF), train=True)
    views = _views(3)
    for seed in range(3):
        assert torch.equal(_seeded(Preprocess(default, train=True), views, seed), _seeded(off, views, seed))


@pytest.mark.parametrize("option", RANDOMISATION, ids=lambda o: "-".join(f"{k}={v}" for k, v in o.items()))
def test_each_randomisation_changes_train_pixels_only(option):
    base = PreprocessConfig(input_size=64, **OFF)
    cfg = dataclasses.replace(base, **option)
    views = _views(2)
    train, plain = Preprocess(cfg, train=True), Preprocess(base, train=True)
    # strengths are drawn per object (a blur sigma near 0 changes nothing): most draws must show
    changed = [(_seeded(train, views, s) - _seeded(plain, views, s)).abs().max() > 0.05 for s in range(8)]
    assert sum(changed) >= 5, changed
    assert torch.equal(_seeded(train, views, 5), _seeded(train, views, 5)), "seeded draws reproduce"
    assert not torch.equal(_seeded(train, views, 5), _seeded(train, views, 6))
    assert torch.equal(Preprocess(cfg, train=False)(views), Preprocess(base, train=False)(views))


def test_hue_rotation_keeps_greys_and_cycles_channels():
    assert torch.allclose(hue_rotation(1 / 3), torch.eye(3)[[2, 0, 1]], atol=1e-6), "1/3 turn: (b, r, g)"
    assert torch.allclose(hue_rotation(0.17) @ torch.ones(3), torch.ones(3), atol=1e-6)
    grey = np.zeros((2, 137, 137, 4), dtype=np.uint8)
    grey[..., :3], grey[..., 3] = 90, 255
    pre = Preprocess(PreprocessConfig(input_size=32, **{**OFF, "hue": 0.5}, train_background=None), True)
    rgb = _unnormalise(_seeded(pre, grey, 0))
    assert torch.allclose(rgb, torch.full_like(rgb, 90 / 255), atol=1e-5)


def test_greyscale_gives_equal_channels():
    cfg = PreprocessConfig(input_size=32, crop_size=32, **{**OFF, "greyscale_probability": 1.0},
                           train_background=None)
    rgb = _unnormalise(_seeded(Preprocess(cfg, train=True), _views(2), 0))
    assert torch.allclose(rgb[:, 0], rgb[:, 1], atol=1e-5) and torch.allclose(rgb[:, 1], rgb[:, 2], atol=1e-5)
    half = dataclasses.replace(cfg, greyscale_probability=0.5)
    grey = [torch.allclose(*_unnormalise(_seeded(Preprocess(half, True), _views(1), s))[0, :2], atol=1e-5)
            for s in range(16)]
    assert any(grey) and not all(grey)


def test_random_backgrounds():
    empty = np.zeros((2, 137, 137, 4), dtype=np.uint8)
    base = PreprocessConfig(input_size=64, crop_size=64, **OFF)
    colours = []
    for s in range(12):
        rgb = _unnormalise(_seeded(Preprocess(dataclasses.replace(base, background_styles=("colour",)), True),
                                   empty, s))
        assert torch.allclose(rgb, rgb[:1, :, :1, :1].expand_as(rgb), atol=1e-5), "flat, shared by views"
        colours.append(rgb[0, :, 0, 0] * 255)
    assert torch.stack(colours).min() < 200, "beyond the 225..255 grey range"
    for style in ("gradient", "noise"):
        rgb = _unnormalise(_seeded(Preprocess(dataclasses.replace(base, background_styles=(style,)), True),
                                   empty, 3))
        assert torch.allclose(rgb[0], rgb[1], atol=1e-5), "one background image per object"
        assert rgb.amax(dim=(-2, -1)).sub(rgb.amin(dim=(-2, -1))).max() > 0.1, f"{style} varies in space"
        step = (rgb[..., 1:] - rgb[..., :-1]).abs().max()
        assert step < 0.1, f"{style} is smooth: largest neighbour step {step:.3f}"
    views = _views(1)
    views[0, :, :, 3] = 255  # opaque everywhere: no background shows
    noisy = Preprocess(dataclasses.replace(base, background_styles=("noise",)), True)
    assert torch.allclose(_seeded(noisy, views, 0), _seeded(Preprocess(base, True), views, 0), atol=1e-5)
    with pytest.raises(ValueError, match="background_styles"):
        Preprocess(dataclasses.replace(base, background_styles=("sun397",)))


def test_blur_and_pixel_noise():
    step = np.zeros((2, 137, 137, 4), dtype=np.uint8)
    step[..., 3] = 255
    step[:, :, 68:, :3] = 200
    base = PreprocessConfig(input_size=64, crop_size=64, **OFF, train_background=None)
    sharp = _unnormalise(Preprocess(base, True)(step))[:, 0, 32] * 255
    blurred = _unnormalise(_seeded(Preprocess(dataclasses.replace(base, blur_sigma=3.0), True), step, 0))
    row = blurred[:, 0, 32] * 255
    assert ((row > 20) & (row < 180)).sum() > ((sharp > 20) & (sharp < 180)).sum() + 2, "edge is softened"
    assert torch.allclose(row[:, :10], sharp[:, :10], atol=1), "flat parts stay flat"
    assert torch.allclose(row[:, -10:], sharp[:, -10:], atol=1)
    flat = np.full((3, 137, 137, 4), 128, dtype=np.uint8)
    flat[..., 3] = 255
    noise = Preprocess(dataclasses.replace(base, pixel_noise_std=0.1), True)
    rgb = _unnormalise(_seeded(noise, flat, 0)) * 255
    assert rgb.std() > 1 and abs(rgb.mean() - 128) < 1
    assert not torch.allclose(rgb[0], rgb[1]), "independent noise per view"
    with pytest.raises(ValueError, match="blur_sigma"):
        Preprocess(dataclasses.replace(base, blur_sigma=-1.0))


def test_all_randomisation_seeded_and_shared_by_views():
    cfg = PreprocessConfig(input_size=32, hue=0.1, greyscale_probability=0.2, blur_sigma=1.0,
                           background_styles=("flat", "colour", "gradient", "noise"))
    pre = Preprocess(cfg, train=True)
    views = np.repeat(_views(1), 3, axis=0)
    for s in range(4):
        a = _seeded(pre, views, s)
        assert torch.equal(a, _seeded(pre, views, s)), "seeded draws reproduce"
        assert torch.allclose(a, a[:1].expand_as(a), atol=1e-6), "one draw per object, shared by its views"


def test_randomisation_through_the_training_config():
    from volt3d.recipe import load_train_config, preprocess_config

    cfg = load_train_config(overrides=["preprocess.background_styles=[flat,noise]", "preprocess.hue=0.05",
                                       "preprocess.blur_sigma=1", "preprocess.pixel_noise_std=0.02",
                                       "preprocess.greyscale_probability=0.1"])
    pre = preprocess_config(cfg, 64)
    assert pre.background_styles == ("flat", "noise") and pre.hue == 0.05 and pre.blur_sigma == 1.0
    assert pre.pixel_noise_std == 0.02 and pre.greyscale_probability == 0.1
    assert pre.horizontal_flip is False, "the preset's own preprocess keys are kept"
    Preprocess(pre, train=True)(_views(2), generator=torch.Generator().manual_seed(0))
