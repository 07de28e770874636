"""volt3d.images: reading users' images, estimating the mask of plain-background photos, framing."""

from __future__ import annotations

import io
import os
import warnings

import numpy as np
import pytest
from PIL import Image, features

from volt3d.images import (
    FRAME,
    OBJECT_FILL,
    BackgroundWarning,
    ImageError,
    estimate_mask,
    open_image,
    prepare_image,
)


def photo(seed: int = 0, h: int = 300, w: int = 400, dark: bool = True, ss: int = 4):
    """A photo-like RGB image: a shaded, textured object with a hole and thin legs, anti-aliased,
    on a lit backdrop (a brightness gradient) with sensor noise. Returns (uint8 (h, w, 3), true mask)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0 : h * ss, 0 : w * ss] / np.array([h * ss, w * ss])[:, None, None]
    cx, cy = 0.5 + rng.uniform(-0.08, 0.08), 0.45 + rng.uniform(-0.05, 0.05)
    body = ((xx - cx) / 0.22) ** 2 + ((yy - cy) / 0.3) ** 2 < 1
    legs = (np.abs(yy - cy - 0.3) < 0.12) & (np.abs(np.abs(xx - cx) - 0.15) < 0.02)
    hole = ((xx - cx) / 0.08) ** 2 + ((yy - cy + 0.05) / 0.1) ** 2 < 1
    cover = ((body | legs) & ~hole).reshape(h, ss, w, ss).mean((1, 3))[..., None]
    y, x = np.mgrid[0:h, 0:w] / np.array([h, w])[:, None, None]
    base, backdrop = ((70, 50, 40), (225, 222, 215)) if dark else ((200, 190, 230), (60, 65, 70))
    shading = (0.6 + 0.6 * (1 - x) * (1 - 0.5 * y)) * (1 + 0.1 * np.sin(40 * x + 7 * y))
    fg = np.array(base) * shading[..., None]
    bg = np.array(backdrop) * (0.85 + 0.2 * x + 0.1 * y)[..., None]
    img = cover * fg + (1 - cover) * bg + rng.normal(0, 3, (h, w, 3))
    return np.clip(img, 0, 255).astype(np.uint8), cover[..., 0] > 0.5


def cluttered(seed: int = 0, h: int = 300, w: int = 400) -> np.ndarray:
    """A cluttered scene: a hundred overlapping coloured rectangles, no plain background."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w, 3)) + rng.uniform(0, 255, 3)
    for _ in range(120):
        x0, y0 = rng.integers(0, w), rng.integers(0, h)
        img[y0 : y0 + rng.integers(10, 90), x0 : x0 + rng.integers(10, 90)] = rng.uniform(0, 255, 3)
    return np.clip(img + rng.normal(0, 4, img.shape), 0, 255).astype(np.uint8)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def jpeg(rgb: np.ndarray, quality: int = 85) -> np.ndarray:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, "JPEG", quality=quality)
    return np.asarray(Image.open(buf))


def rgba_object(size: int = 64) -> np.ndarray:
    a = np.zeros((size, size, 4), np.uint8)
    a[size // 4 : 3 * size // 4, size // 3 : 2 * size // 3] = (200, 30, 30, 255)
    return a


# ---- bad input: each a clear error naming the file ------------------------------------------------

def test_missing_file(tmp_path):
    path = tmp_path / "nope.png"
    with pytest.raises(FileNotFoundError, match="nope.png: no such file"):
        open_image(path)


def test_directory(tmp_path):
    with pytest.raises(ImageError, match=f"{tmp_path.name}: is a directory"):
        open_image(tmp_path)


def test_empty_and_text_files(tmp_path):
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(ImageError, match="empty.png: empty file"):
        open_image(tmp_path / "empty.png")
    (tmp_path / "notes.png").write_text("this is a text file, not a picture\n")
    with pytest.raises(ImageError, match="notes.png: not an image"):
        open_image(tmp_path / "notes.png")


@pytest.mark.parametrize("fmt", ["PNG", "JPEG"])
def test_truncated_and_corrupt(tmp_path, fmt):
    buf = io.BytesIO()
    Image.fromarray(photo()[0]).save(buf, fmt)
    data = buf.getvalue()
    (tmp_path / "cut.img").write_bytes(data[: len(data) // 2])
    with pytest.raises(ImageError, match="cut.img: broken or truncated"):
        open_image(tmp_path / "cut.img")
    garbage = data[:64] + bytes(np.random.default_rng(0).integers(0, 256, len(data) - 64, dtype=np.uint8))
    (tmp_path / "garbage.img").write_bytes(garbage)
    with pytest.raises(ImageError, match="garbage.img"):
        open_image(tmp_path / "garbage.img")


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root reads files whatever their mode")
def test_unreadable(tmp_path):
    path = tmp_path / "locked.png"
    Image.fromarray(photo()[0]).save(path)
    path.chmod(0)
    with pytest.raises(ImageError, match="locked.png: cannot be read"):
        open_image(path)


def test_tiny_image(tmp_path):
    Image.new("RGB", (1, 1), "red").save(tmp_path / "dot.png")
    with pytest.raises(ImageError, match=r"dot.png: 1×1 px is too small"):
        open_image(tmp_path / "dot.png")


def test_all_transparent(tmp_path):
    Image.new("RGBA", (64, 48), (255, 0, 0, 0)).save(tmp_path / "clear.png")
    with pytest.raises(ImageError, match="clear.png: the image is fully transparent"):
        prepare_image(tmp_path / "clear.png")


def test_limits(tmp_path):
    Image.fromarray(photo()[0]).save(tmp_path / "big.png")
    with pytest.raises(ImageError, match=r"big.png: 400×300 = 0.12 MP, the limit is 0.1 MP"):
        open_image(tmp_path / "big.png", max_pixels=100_000)
    with pytest.raises(ImageError, match=r"big.png: file is .* MiB, the limit"):
        open_image(tmp_path / "big.png", max_bytes=1000)


def test_bad_arrays():
    with pytest.raises(ImageError, match=r"float images must hold values in \[0, 1\]"):
        open_image(np.full((32, 32, 3), 2.0))
    with pytest.raises(ImageError, match=r"found shape \(3, 32, 32\)"):
        open_image(np.zeros((3, 32, 32), np.uint8))


# ---- formats ------------------------------------------------------------------------------------

def test_exif_orientation(tmp_path):
    a = np.zeros((40, 60, 3), np.uint8)
    a[:10, :10] = (255, 0, 0)  # red marker in the stored top-left corner
    exif = Image.Exif()
    exif[0x0112] = 6  # "rotate 90° clockwise to display"
    Image.fromarray(a).save(tmp_path / "phone.jpg", quality=95, exif=exif)
    im = np.asarray(open_image(tmp_path / "phone.jpg"))
    assert im.shape == (60, 40, 3)
    assert im[:8, -8:, 0].mean() > 200 and im[:8, :8, 0].mean() < 50  # now top-right


def test_16bit_grey_png(tmp_path):
    ramp = np.tile(np.linspace(0, 65535, 64).astype(np.uint16), (32, 1))
    Image.fromarray(ramp).save(tmp_path / "deep.png")
    with Image.open(tmp_path / "deep.png") as stored:
        assert stored.mode.startswith("I")  # really a 16-bit file
    im = np.asarray(open_image(tmp_path / "deep.png"))
    assert im.shape == (32, 64, 3) and im.dtype == np.uint8
    np.testing.assert_allclose(im[0, :, 0], ramp[0] / 257.0, atol=1)


def test_palette_png(tmp_path):
    p = Image.fromarray(np.arange(64 * 64).reshape(64, 64).astype(np.uint8) % 4, "P")
    p.putpalette([0, 0, 0, 255, 0, 0, 0, 255, 0, 0, 0, 255] + [0] * 756)
    p.save(tmp_path / "opaque.png")
    assert open_image(tmp_path / "opaque.png").mode == "RGB"
    p.save(tmp_path / "keyed.png", transparency=0)
    im = np.asarray(open_image(tmp_path / "keyed.png"))
    assert im.shape[2] == 4 and (im[..., 3] == 0).mean() == pytest.approx(0.25)
    np.testing.assert_array_equal(im[0, 1], (255, 0, 0, 255))


def test_la_jpeg_webp(tmp_path):
    la = Image.fromarray(np.dstack([np.full((32, 32), 90, np.uint8), rgba_object(32)[..., 3]]), "LA")
    la.save(tmp_path / "grey_alpha.png")
    assert open_image(tmp_path / "grey_alpha.png").mode == "RGBA"
    rgb = photo()[0]
    Image.fromarray(rgb).save(tmp_path / "photo.jpg", quality=90)
    assert np.abs(np.asarray(open_image(tmp_path / "photo.jpg")).astype(int) - rgb).mean() < 4
    if not features.check("webp"):
        pytest.skip("this Pillow build has no WebP codec")
    Image.fromarray(rgba_object()).save(tmp_path / "cut.webp", lossless=True)
    view = prepare_image(tmp_path / "cut.webp")
    assert view.mask_source == "alpha"


# ---- masks, matting, framing --------------------------------------------------------------------

@pytest.mark.parametrize("dark", [True, False])
@pytest.mark.parametrize("compress", [False, True])
def test_estimated_mask_covers_object(dark, compress):
    rgb, truth = photo(seed=int(dark), dark=dark)
    est = estimate_mask(jpeg(rgb) if compress else rgb)
    assert iou(est.alpha > 0.5, truth) > 0.9
    assert est.confidence >= 0.5
    assert 0 < ((est.alpha > 0.05) & (est.alpha < 0.95)).mean() < 0.05  # soft edge, thin


def test_estimated_mask_on_real_renders(sample_root):
    """Real R2N2 views composited on white: the border estimate recovers their alpha."""
    paths = sorted((sample_root / "ShapeNetRendering").glob("*/*/rendering/0[0-5].png"))
    assert len(paths) == 12
    for path in paths:
        rgba = np.asarray(Image.open(path)).astype(np.float32)
        a = rgba[..., 3:] / 255
        est = estimate_mask((rgba[..., :3] * a + 255 * (1 - a)).astype(np.uint8))
        assert iou(est.alpha > 0.5, a[..., 0] > 0.5) > 0.9, path


def test_cluttered_photo_warns():
    with pytest.warns(BackgroundWarning, match="does not look plain"):
        view = prepare_image(cluttered(0), segmenter=None)  # the border matting alone
    assert view.mask_source == "estimated" and view.confidence < 0.5 and "--mask" in view.warning
    with pytest.warns(BackgroundWarning, match="the segmentation is unsure"):
        view = prepare_image(cluttered(0))  # the shipped segmenter: unsure of this clutter too
    assert view.mask_source == "segmented" and "--mask" in view.warning
    for seed in (1, 2):
        assert estimate_mask(cluttered(seed)).confidence < 0.5


def test_plain_photo_does_not_warn_and_is_framed():
    rgb, truth = photo(seed=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error", BackgroundWarning)
        view = prepare_image(rgb)
    assert view.rgba.shape == (FRAME, FRAME, 4) and view.rgba.dtype == np.uint8
    ys, xs = np.nonzero(view.rgba[..., 3] > 127)
    longest = max(xs.max() - xs.min() + 1, ys.max() - ys.min() + 1)
    assert abs(longest - OBJECT_FILL * FRAME) <= 2
    assert abs((xs.min() + xs.max()) / 2 - FRAME / 2) <= 2 and abs((ys.min() + ys.max()) / 2 - FRAME / 2) <= 2
    assert (view.rgba[..., 3] == 0).all(axis=1)[:10].all()  # margin above the object is transparent


def test_matting_removes_background_halo():
    h = w = 200
    yy, xx = np.mgrid[0 : 4 * h, 0 : 4 * w] / (4.0 * h)
    cover = ((((xx - 0.5) ** 2 + (yy - 0.5) ** 2) < 0.3**2).reshape(h, 4, w, 4).mean((1, 3)))[..., None]
    obj, back = np.array([40.0, 90.0, 200.0]), np.array([250.0, 250.0, 250.0])
    rgb = (cover * obj + (1 - cover) * back).astype(np.uint8)
    view = prepare_image(rgb, framing="keep", size=h)
    a = view.rgba[..., 3] / 255.0
    edge = (a > 0.25) & (a < 0.75)
    assert edge.sum() > 50
    assert np.abs(view.rgba[edge][:, :3] - obj).mean() < 25  # object colour, not a blend with white


def test_user_mask_and_opaque_alpha(tmp_path):
    rgb, truth = photo(seed=4)
    Image.fromarray(truth.astype(np.uint8) * 255).resize((200, 150)).save(tmp_path / "mask.png")
    view = prepare_image(rgb, tmp_path / "mask.png")
    assert view.mask_source == "mask" and view.confidence == 1.0
    Image.new("L", (100, 100)).save(tmp_path / "square.png")
    with pytest.raises(ImageError, match="square.png: mask is 100×100"):
        prepare_image(rgb, tmp_path / "square.png")
    opaque = np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)])
    assert prepare_image(opaque).mask_source == "estimated"


def test_r2n2_render_kept_as_is(sample_root):
    path = next((sample_root / "ShapeNetRendering").glob("*/*/rendering/00.png"))
    original = np.asarray(Image.open(path))
    view = prepare_image(path)
    assert view.mask_source == "alpha"
    np.testing.assert_array_equal(view.rgba[..., 3], original[..., 3])
    reframed = prepare_image(path, framing="crop").rgba
    ys, xs = np.nonzero(reframed[..., 3] > 127)
    assert abs(max(np.ptp(xs), np.ptp(ys)) + 1 - OBJECT_FILL * FRAME) <= 2
