"""Photos: procedural clutter, photo cameras and the photo split, the segmenter, the automatic mask, and the
evaluation sets of docs/photos.md."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from volt3d import masking, photos, segment
from volt3d.data.binvox import read_binvox
from volt3d.data.camera import silhouette_iou, voxel_silhouette
from volt3d.data.procedural import clutter, photo
from volt3d.data.procedural import generate as gen
from volt3d.data.procedural.render import Renderer, render_shape
from volt3d.data.procedural.shapes import build_shape
from volt3d.data.procedural.voxelize import voxelize
from volt3d.images import ImageError, frame_object, prepare_image


def _render(sample_root: Path, view: int = 0) -> np.ndarray:
    folder = next((sample_root / "ShapeNetRendering").glob("*/*/rendering"))
    return np.asarray(Image.open(folder / f"{view:02d}.png").convert("RGBA"))


def test_compose_places_the_object_about_half_the_frame_and_returns_its_coverage(sample_root):
    rgba = _render(sample_root)
    rng = np.random.default_rng(0)
    for _ in range(6):
        rgb, cover = clutter.compose(rgba, rng, 160, [rgba], fill=(0.4, 0.6))
        assert rgb.shape == (160, 160, 3) and rgb.dtype == np.uint8 and cover.shape == (160, 160)
        ys, xs = np.nonzero(cover > 0.5)
        longest = max(np.ptp(ys), np.ptp(xs)) + 1
        assert 0.35 * 160 <= longest <= 0.62 * 160
        # the object's pixels are its own colours, not the scene's: covered pixels differ from an empty scene
        assert cover.max() == pytest.approx(1.0, abs=0.01) and 0 < (cover > 0.5).mean() < 0.5


def test_compose_is_reproducible_from_its_generator(sample_root):
    rgba = _render(sample_root)
    a = clutter.compose(rgba, np.random.default_rng(7), 128)
    b = clutter.compose(rgba, np.random.default_rng(7), 128)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_photo_cameras_span_the_elevations_and_lenses_and_keep_the_object_in_frame():
    rows = photo.sample_photo_views(np.random.default_rng(0), 500)
    el, fov = rows[:, 1], rows[:, 4]
    assert el.min() < 5 and el.max() > 55 and (el >= 0).all() and (el < 60).all()
    assert set(np.unique(fov)) <= set(range(25, 66)) and fov.min() < 30 and fov.max() > 60
    reach = rows[:, 3] * 1.75 * np.tan(np.deg2rad(rows[:, 4]) / 2)
    assert reach.min() >= 0.55 - 1e-9 and reach.max() < 0.85


def test_a_photo_camera_render_lines_up_with_the_voxels():
    """The lens of the metadata's fov column is the one rendered: the voxel silhouette matches the render."""
    shape = build_shape("03001627", np.random.default_rng(3), "v2", "v2", np.random.default_rng(4))
    occupancy, scale, _ = voxelize(shape)
    rows = np.array([[30.0, 5.0, 0, 0.9, 60.0], [200.0, 50.0, 0, 2.0, 28.0]])
    renderer = Renderer()
    try:
        images = render_shape(renderer, shape, [photo.photo_camera(r) for r in rows])
    finally:
        renderer.release()
    for row, image in zip(rows, images, strict=True):
        sil = voxel_silhouette(occupancy, scale, photo.photo_camera(row))
        assert silhouette_iou(sil, image[..., 3] > 127) > 0.75


def test_the_photo_split_writes_framed_renders_and_photos_for_val_and_test_objects_only(tmp_path):
    root = gen.generate_dataset(tmp_path / "p", per_category=5, seed=1, categories=["car"], progress=False,
                                config=gen.GeneratorConfig(cameras="photo"))
    meta = json.loads((root / "generator.json").read_text())
    assert meta["cameras"] == "photo" and gen.read_generator(root).cameras == "photo"
    split = json.loads((root / "ShapeNet.json").read_text())[0]
    for part in ("train", "val", "test"):
        for mid in split[part]:
            folder = root / "ShapeNetRendering" / "02958343" / mid
            view = np.asarray(Image.open(folder / "rendering" / "00.png"))
            ys, xs = np.nonzero(view[..., 3] > 127)
            assert max(np.ptp(ys), np.ptp(xs)) + 1 == pytest.approx(93, abs=2)  # framed as reconstruct frames
            assert (folder / "photos").is_dir() == (part != "train")
    mid = split["test"][0]
    folder = root / "ShapeNetRendering" / "02958343" / mid / "photos"
    jpg = Image.open(folder / "05.jpg")
    assert jpg.mode == "RGB" and jpg.size == (photo.PHOTO_SIZE, photo.PHOTO_SIZE)
    mask = np.asarray(Image.open(folder / "05_mask.png")) > 127
    assert 0.05 < mask.mean() < 0.5
    read_binvox(root / "ShapeNetVox32" / "02958343" / mid / "model.binvox")
    with pytest.raises(ValueError, match="cameras=photo"):
        gen.generate_dataset(root, per_category=5, seed=1, categories=["car"], progress=False)


def test_an_r2n2_root_records_no_cameras_so_its_generator_json_is_unchanged(tmp_path):
    root = gen.generate_dataset(tmp_path / "r", per_category=1, seed=0, categories=["car"], progress=False)
    assert json.loads((root / "generator.json").read_text()) == {
        "generator": "volt3d.data.procedural", "shapes": "v2", "materials": "v2"}


def test_frame_object_still_names_the_image_when_the_mask_is_empty():
    with pytest.raises(ImageError, match="photo.jpg: no object"):
        frame_object(np.zeros((20, 20, 4), np.uint8), name="photo.jpg")


def test_segnet_is_fully_convolutional_and_survives_a_save_and_load(tmp_path):
    torch.manual_seed(0)
    net = segment.SegNet().eval()
    x = torch.randn(1, 3, 96, 160)
    with torch.no_grad():
        y = net(x)
    assert y.shape == (1, 1, 96, 160)
    segment.save(net, tmp_path / "seg.safetensors", {"note": "test"})
    back = segment.load(tmp_path / "seg.safetensors")
    with torch.no_grad():
        assert torch.allclose(back.net(x), y, atol=0.05)  # fp16 weights
    assert json.loads((tmp_path / "seg.json").read_text()) == {"note": "test"}
    assert (tmp_path / "seg.safetensors").stat().st_size < 10 * 2**20
    alpha, conf, reason = back(np.zeros((50, 70, 3), np.uint8))
    assert alpha.shape == (50, 70) and 0.0 <= conf <= 1.0 and reason


def test_confidence_is_high_for_one_sharp_blob_and_low_for_fragments_or_blur():
    sharp = np.zeros((64, 64), np.float32)
    sharp[20:44, 16:48] = 1.0
    assert segment.confidence(sharp)[0] > 0.9
    pieces = np.zeros((64, 64), np.float32)
    pieces[::8, ::8] = 1.0
    score, reason = segment.confidence(pieces)
    assert score < 0.3 and "pieces" in reason
    blur = np.full((64, 64), 0.55, np.float32)
    score, reason = segment.confidence(blur)
    assert score < 0.3 and "unsure" in reason
    assert segment.confidence(np.zeros((8, 8), np.float32)) == (0.0, "no object found")


def test_clean_drops_small_fragments_and_keeps_the_object():
    prob = np.zeros((64, 64), np.float32)
    prob[10:40, 10:40] = 0.9
    prob[55:58, 55:58] = 0.9
    out = segment.clean(prob)
    assert out[20, 20] == pytest.approx(0.9) and out[56, 56] == 0.0


def test_refine_draws_in_the_missed_part_of_an_object_of_the_same_colour():
    """The network found the left half of a red object on a blue and green scene and was unsure of its
    right half: the image's colour model lifts the right half over 0.5 and keeps the scene below it;
    with weight 0 the map is the network's, smoothed, and the right half stays out."""
    rgb = np.zeros((64, 64, 3), np.uint8)
    rgb[:, :32] = (30, 60, 200)
    rgb[:, 32:] = (40, 170, 60)
    rgb[16:48, 16:48] = (200, 30, 30)
    prob = np.full((64, 64), 0.05, np.float32)
    prob[16:48, 16:32] = 0.9
    prob[16:48, 32:48] = 0.3
    out = segment.refine(rgb, prob)
    assert out.shape == prob.shape and out.dtype == np.float32
    assert out[20:44, 36:44].min() > 0.5 and out[20:44, 20:28].min() > 0.8
    assert out[:10].max() < 0.2 and out[54:].max() < 0.2
    plain = segment.refine(rgb, prob, weight=0.0)
    assert plain[20:44, 36:44].max() < 0.5 and plain[:10].max() < 0.1
    seg = segment.Segmenter(segment.SegNet().eval(), side=64, colour=0.0)
    assert seg.colour == 0.0 and segment.Segmenter(seg.net).colour == segment.COLOUR > 0


def test_refine_views_lets_the_other_views_colours_push_out_a_wrong_find():
    """Three views of a red object over different backgrounds, each with a yellow prop beside it: in two
    the network found the object; in the third it took the prop for it and was unsure of the object.
    Alone, the third view's colour model keeps the prop; refined together (shared 1), the red of the other
    views lifts the object over the prop there. Shared 0 is refine() view by view."""
    rgbs, probs = [], []
    for k, back in enumerate([(30, 60, 200), (40, 170, 60), (90, 90, 90)]):
        rgb = np.zeros((64, 64, 3), np.uint8)
        rgb[:] = back
        rgb[8:30, 8:30] = (200, 30, 30)
        rgb[36:60, 36:60] = (220, 210, 40)
        prob = np.full((64, 64), 0.05, np.float32)
        prob[8:30, 8:30] = 0.9 if k < 2 else 0.45
        prob[36:60, 36:60] = 0.1 if k < 2 else 0.55
        rgbs.append(rgb)
        probs.append(prob)
    alone = segment.refine_views(rgbs, probs, shared=0.0)
    for a, rgb, prob in zip(alone, rgbs, probs, strict=True):
        np.testing.assert_allclose(a, segment.refine(rgb, prob), atol=1e-6)
    together = segment.refine_views(rgbs, probs, shared=1.0)
    obj, prop = (slice(12, 26), slice(12, 26)), (slice(40, 56), slice(40, 56))
    assert alone[2][obj].mean() < alone[2][prop].mean()
    assert together[2][obj].mean() > together[2][prop].mean()
    assert together[2][obj].mean() > alone[2][obj].mean() and together[2][prop].mean() < alone[2][prop].mean()
    with pytest.raises(ValueError, match="2 images for 3 probability maps"):
        segment.refine_views(rgbs[:2], probs)


class _Fixed:
    """A segmenter that returns a given mask."""

    def __init__(self, alpha, conf=0.95):
        self.alpha, self.conf = alpha, conf

    def __call__(self, rgb):
        return self.alpha, self.conf, "test"


class _Joint(_Fixed):
    """A segmenter that returns a given mask and records how it was asked."""

    def __init__(self, alpha, conf=0.95):
        super().__init__(alpha, conf)
        self.calls = []

    def __call__(self, rgb):
        self.calls.append(("alone", 1, None))
        return super().__call__(rgb)

    def views(self, rgbs, shared=0.0):
        self.calls.append(("together", len(rgbs), shared))
        return [super(_Joint, self).__call__(rgb) for rgb in rgbs]


def test_the_views_of_one_object_are_segmented_together_and_a_plain_one_alone(tmp_path, monkeypatch):
    """prepare_views (the user's path) hands the views without masks to the segmenter together, with the
    shared colour model of masking.SHARED; a view on a plain background keeps the border matting, and a
    view with its own mask is not segmented; a single view is segmented alone. The real Segmenter with
    shared 0 gives each view what it gives it alone."""
    from volt3d.inference import prepare_views

    rng = np.random.default_rng(0)
    noisy = [rng.integers(0, 256, (96, 96, 3), dtype=np.uint8) for _ in range(2)]
    rgba = np.zeros((96, 96, 4), np.uint8)
    rgba[24:72, 30:66] = (200, 40, 40, 255)
    plain, _ = _on_plain(rgba)
    cover = np.zeros((96, 96), np.float32)
    cover[20:76, 20:76] = 1.0
    fake = _Joint(cover)
    monkeypatch.setattr(segment, "shipped", lambda: fake)
    Image.fromarray((cover * 255).astype(np.uint8)).save(tmp_path / "m.png")
    views = prepare_views([noisy[0], plain, noisy[1], noisy[0]], [None, None, None, tmp_path / "m.png"])
    assert [v.mask_source for v in views] == ["segmented", "estimated", "segmented", "mask"]
    assert fake.calls == [("together", 2, masking.SHARED)] and masking.SHARED > 0
    fake.calls.clear()
    assert prepare_views(noisy[0])[0].mask_source == "segmented" and fake.calls == [("alone", 1, None)]
    seg = segment.Segmenter(segment.SegNet().eval(), side=64)
    for (a, c, r), rgb in zip(seg.views(noisy, shared=0.0), noisy, strict=True):
        alone = seg(rgb)
        np.testing.assert_allclose(a, alone[0], atol=1e-6)
        assert (c, r) == alone[1:]


def _on_plain(rgba: np.ndarray, grey: int = 240) -> tuple[np.ndarray, np.ndarray]:
    a = rgba[..., 3:].astype(np.float32) / 255
    rgb = (rgba[..., :3] * a + grey * (1 - a)).astype(np.uint8)
    return rgb, a[..., 0]


def test_the_mirror_image_average_is_mirror_equivariant():
    """segment.predict(flip=True) of a mirrored image is the mirrored prediction (it is the mean of the
    image's and its mirror's); an untrained network, not symmetric itself, gives another map without it."""
    torch.manual_seed(0)
    net = segment.SegNet().eval()
    x = torch.randn(2, 3, 64, 96)
    with torch.inference_mode():
        both, mirrored = segment.predict(net, x, flip=True), segment.predict(net, x.flip(-1), flip=True)
        plain = segment.predict(net, x)
    torch.testing.assert_close(mirrored, both.flip(-1), rtol=0, atol=1e-6)
    assert both.shape == plain.shape == (2, 1, 64, 96) and (both - plain).abs().max() > 1e-4
    seg = segment.Segmenter(net, side=96, flip=True)
    rgb = np.random.default_rng(0).integers(0, 256, (64, 96, 3), dtype=np.uint8)
    np.testing.assert_allclose(seg.probabilities(rgb[:, ::-1]), seg.probabilities(rgb)[:, ::-1], atol=1e-5)


def test_auto_mask_keeps_the_border_matting_on_a_plain_background(sample_root):
    rgb, alpha = _on_plain(_render(sample_root))
    wrong = np.zeros_like(alpha)
    wrong[:10, :10] = 1.0  # a segmenter that is wrong is not asked: the plain background decides
    got, background, conf, source, message = masking.auto_mask(rgb, "x.png", _Fixed(wrong))
    assert source == "estimated" and message is None and conf >= masking.PLAIN_CONFIDENCE
    assert background is not None and ((got > 0.5) == (alpha > 0.5)).mean() > 0.99


def test_auto_mask_uses_the_segmenter_in_clutter_and_says_when_it_is_unsure(sample_root):
    rgb, cover = clutter.compose(_render(sample_root), np.random.default_rng(1), 160)
    got, background, conf, source, message = masking.auto_mask(rgb, "x.jpg", _Fixed(cover))
    assert source == "segmented" and background is None and message is None and np.array_equal(got, cover)
    *_, message = masking.auto_mask(rgb, "x.jpg", _Fixed(cover, conf=0.2))
    assert message.startswith("x.jpg: the segmentation is unsure") and "--mask" in message
    with pytest.raises(ImageError, match="x.jpg: no object found"):
        masking.auto_mask(rgb, "x.jpg", _Fixed(np.zeros_like(cover)))


def test_a_user_mask_wins_over_the_segmenter(sample_root, tmp_path):
    rgb, cover = clutter.compose(_render(sample_root), np.random.default_rng(2), 160)
    Image.fromarray(rgb).save(tmp_path / "p.jpg")
    box = np.zeros((160, 160), np.uint8)
    box[40:120, 40:120] = 255
    Image.fromarray(box).save(tmp_path / "m.png")
    view = prepare_image(tmp_path / "p.jpg", tmp_path / "m.png", segmenter=_Fixed(cover))
    assert view.mask_source == "mask" and view.mask[80, 80] == 1.0 and view.mask[10, 10] == 0.0


def test_the_real_photo_set_pastes_each_view_on_a_photograph(sample_root, tmp_path):
    out = photos.make_real_set(sample_root, tmp_path / "set", views=1, seed=0)
    manifest = json.loads((out / photos.MANIFEST).read_text())
    assert len(manifest["objects"]) == 2
    objects = photos.real_set_objects(out, sample_root)
    for o in objects:
        jpg = Image.open(o["photos"][0])
        assert jpg.mode == "RGB"
        mask = np.asarray(Image.open(o["masks"][0])) > 127
        ys, xs = np.nonzero(mask)
        assert 0.35 <= (max(np.ptp(ys), np.ptp(xs)) + 1) / jpg.size[0] <= 0.65
    truth = objects[0]["masks"][0]
    assert photos.mask_iou(np.asarray(Image.open(truth)) / 255.0, truth) == 1.0


def test_the_real_photo_set_takes_other_photographs_and_splits(sample_root, tmp_path):
    plain = {"red": np.full((300, 400, 3), (200, 20, 20), np.uint8)}
    split = json.loads((sample_root / "ShapeNet.json").read_text())
    assert not any(e["val"] for e in split)
    out = photos.make_real_set(sample_root, tmp_path / "set", views=2, seed=1, photos=plain,
                               splits=("val", "test"))
    manifest = json.loads((out / photos.MANIFEST).read_text())
    assert len(manifest["objects"]) == 2
    assert all(o["photographs"] == ["red", "red"] for o in manifest["objects"])
    o = photos.real_set_objects(out, sample_root)[0]
    rgb = np.asarray(Image.open(o["photos"][0])).astype(int)
    outside = np.asarray(Image.open(o["masks"][0])) == 0
    assert np.abs(rgb[outside] - (200, 20, 20)).max(1).mean() < 12  # the photograph given, not skimage's
    with pytest.raises(ValueError, match="no photographs"):
        photos.make_real_set(sample_root, tmp_path / "none", photos={})


def test_score_objects_scores_photos_and_clean_views_and_a_refusal_scores_zero(sample_root, tmp_path):
    from volt3d.inference import load

    out = photos.make_real_set(sample_root, tmp_path / "set", views=1, seed=0)
    objects = photos.real_set_objects(out, sample_root)
    rec = load("evolt-small", device="cpu")
    noise = tmp_path / "flat.jpg"
    Image.fromarray(np.full((64, 64, 3), 128, np.uint8)).save(noise)
    objects[1] = {**objects[1], "photos": [noise]}
    rows = photos.score_objects(rec, objects)
    assert 0.0 <= rows[0]["iou_photo"] <= 1.0 and rows[0]["iou_clean"] > 0.2
    assert rows[0]["iou_photo_true_masks"] > 0.15  # the true mask given: the object is there to see
    assert rows[1]["iou_photo"] == 0.0 and "flat.jpg" in rows[1]["error"]
    s = photos.summary(rows)
    assert s["objects"] == 2 and s["refused"] == 1
    assert s["iou_photo_true_masks"] == pytest.approx(np.mean([r["iou_photo_true_masks"] for r in rows]))


def test_segment_train_writes_a_loadable_segmenter_with_its_curve(tmp_path):
    from volt3d.segment_train import sample, train, view_files

    root = gen.generate_dataset(tmp_path / "d", per_category=5, seed=2, categories=["chair"], progress=False)
    files = view_files([root], "train")
    assert len(files) == 3 * 24
    rgb, cover = sample(files, np.random.default_rng(0))
    assert rgb.shape == (segment.SIDE, segment.SIDE, 3) and cover.max() > 0.9
    card = train([root], tmp_path / "seg.safetensors", steps=3, batch=2, workers=0, val_every=2,
                 val_samples=4)
    assert [c["step"] for c in card["curve"]] == [2, 3] and 0.0 <= card["val_mask_iou"] <= 1.0
    assert json.loads((tmp_path / "seg.json").read_text())["curve"] == card["curve"]
    alpha, conf, _ = segment.load(tmp_path / "seg.safetensors")(rgb)
    assert alpha.shape == cover.shape


def test_photo_crop_takes_a_part_of_the_photograph_at_the_scene_size():
    photo = np.zeros((300, 400, 3), np.uint8)
    photo[:, :200] = 255  # left half white, right half black
    rng = np.random.default_rng(0)
    crops = [clutter.photo_crop(photo, rng, 96, 128) for _ in range(20)]
    assert all(c.shape == (96, 128, 3) and c.dtype == np.float32 for c in crops)
    assert all(0 <= c.min() <= c.max() <= 1 for c in crops)
    means = [float(c.mean()) for c in crops]
    assert min(means) < 0.4 and max(means) > 0.6  # different parts of the photograph, not one fixed frame


def test_a_close_up_crop_takes_at_most_a_third_of_the_photograph_and_close_0_changes_nothing():
    y, x = np.mgrid[0:900, 0:1200]
    photo = np.stack([x * 255 // 1199, y * 255 // 899, np.zeros_like(x)], -1).astype(np.uint8)
    spans = []
    for close in (0.0, 1.0):
        rng = np.random.default_rng(3)
        crops = [clutter.photo_crop(photo, rng, 96, 96, close) for _ in range(30)]
        spans.append([float(np.ptp(c[..., 1])) * 899 for c in crops])  # the crop's height in photo pixels
    assert min(spans[0]) > 0.35 * 900 - 10 and max(spans[1]) < 0.35 * 900 + 10  # close-ups: at most 0.35
    assert np.median(spans[1]) < 0.25 * 900 < np.median(spans[0])
    assert min(spans[1]) > clutter.CLOSE_PIXELS * 96 - 10  # never enlarged much more than 1 / CLOSE_PIXELS
    old, new = np.random.default_rng(5), np.random.default_rng(5)  # close = 0: the stream of before
    assert np.array_equal(clutter.photo_crop(photo, old, 64, 64), clutter.photo_crop(photo, new, 64, 64, 0.0))
    assert old.random() == new.random()


def test_segment_train_validates_on_close_ups_too_and_keeps_the_other_sets(tmp_path):
    from volt3d.segment_train import validation_sets

    for split, colour in (("train", (200, 30, 30)), ("val", (30, 30, 200))):
        (tmp_path / "bg" / split).mkdir(parents=True)
        Image.new("RGB", (400, 300), colour).save(tmp_path / "bg" / split / "a.jpg")
    root = gen.generate_dataset(tmp_path / "d", per_category=5, seed=2, categories=["chair"], progress=False)
    before = validation_sets([root], 0, 3, tmp_path / "bg")
    after = validation_sets([root], 0, 3, tmp_path / "bg", close=0.5)
    assert set(after) == set(before) | {"val_close_mask_iou"}
    for k in before:
        assert all(torch.equal(a, b) for a, b in zip(before[k], after[k], strict=True))
    rgb, cover = after["val_close_mask_iou"]
    assert rgb.shape == (3, segment.SIDE, segment.SIDE, 3) and float(cover.max()) > 0.9
    greys = validation_sets([root], 0, 3, tmp_path / "bg", close=0.5, grey_pairs=0.5)
    assert list(greys) == [*after, "val_grey_mask_iou"]
    assert all(torch.equal(a, b) for a, b in zip(after["val_close_mask_iou"], greys["val_close_mask_iou"],
                                                 strict=True))
    for key, low in (("val_close_mask_iou", False), ("val_grey_mask_iou", True)):
        rgb, cover = greys[key]
        spread = (rgb.float() - rgb.float().mean(-1, keepdim=True)).abs().amax(-1)
        background = float(spread[cover < 0.01].median())  # the blue photograph, or it made grey
        assert (background < 20) if low else (background > 60), (key, background)


def test_compose_over_a_photograph_keeps_the_photograph_where_the_object_is_not(sample_root):
    rgba = _render(sample_root)
    photo = np.full((200, 200, 3), (10, 200, 30), np.uint8)  # a green photograph
    rgb, cover = clutter.compose(rgba, np.random.default_rng(1), 128, background=photo, shadow=0.0)
    outside = rgb[cover < 0.01].astype(float)
    assert outside[:, 1].mean() > 120 and outside[:, 0].mean() < 60  # still green, under light and noise
    assert (cover > 0.5).mean() > 0.05


def test_props_go_behind_the_object_and_stay_out_of_its_coverage(sample_root):
    rgba = _render(sample_root)
    photo = np.full((200, 200, 3), 128, np.uint8)  # a grey photograph
    prop = np.zeros((60, 60, 4), np.uint8)
    prop[..., 0], prop[..., 3] = 255, 255  # an opaque red square
    plain, cover = clutter.compose(rgba, np.random.default_rng(3), 128, background=photo, shadow=0.0)
    rgb, cover_p = clutter.compose(rgba, np.random.default_rng(3), 128, background=photo, shadow=0.0,
                                   props=[prop, prop, prop])
    np.testing.assert_array_equal(cover_p, cover)  # the props are not the object
    red = (rgb[..., 0].astype(int) - rgb[..., 1] > 80) & (cover < 0.01)
    assert red.sum() > 0.5 * 0.3 ** 2 * cover.size * 0.3  # some of a square of >= 0.3 of the object's size
    assert not ((plain[..., 0].astype(int) - plain[..., 1] > 80) & (cover < 0.01)).any()
    inside = cover > 0.99  # pasted behind the object: none of the red shows through it
    assert ((rgb[..., 0].astype(int) - rgb[..., 1] > 80) & inside).sum() <= \
        ((plain[..., 0].astype(int) - plain[..., 1] > 80) & inside).sum()


def test_segment_train_reads_props_and_greys_some_photographs(tmp_path):
    from volt3d.segment_train import read_props, sample, view_files

    assert read_props(tmp_path / "missing") == []
    (tmp_path / "props").mkdir()
    Image.new("RGBA", (40, 30), (0, 0, 255, 255)).save(tmp_path / "props" / "a.png")
    props = read_props(tmp_path / "props")
    assert len(props) == 1 and props[0].shape == (30, 40, 4)
    root = gen.generate_dataset(tmp_path / "d", per_category=5, seed=2, categories=["chair"], progress=False)
    files, rng = view_files([root], "train"), np.random.default_rng(0)
    green = [np.full((150, 150, 3), (20, 220, 20), np.uint8)]
    scenes = [sample(files, rng, photos=green, photo_share=1.0, props=props) for _ in range(40)]
    blue = [((s[..., 2].astype(int) - s[..., 0] > 80) & (c < 0.01)).any() for s, c in scenes]
    grey = [np.abs(s[c < 0.01] - s[c < 0.01].mean(-1, keepdims=True)).mean() < 12 for s, c in scenes]
    assert 0 < sum(blue) < 40 and 0 < sum(grey) < 40  # props in some scenes, grey photographs in some


def test_recolour_keeps_the_alpha_and_the_shading_and_changes_the_colours(sample_root):
    rgba = _render(sample_root).copy()
    rgba[..., 1] //= 2  # a purple object: a hue to turn
    inside = rgba[..., 3] > 8
    lum = rgba[..., :3].astype(float) @ [0.299, 0.587, 0.114]
    photo = np.zeros((64, 64, 3), np.uint8)
    photo[..., 2] = 230  # a blue photograph: its texture makes the object blue
    for kind in clutter.RECOLOURS:
        out = clutter.recolour(rgba, np.random.default_rng(4), [photo], kind=kind)
        assert out.shape == rgba.shape and out.dtype == np.uint8
        np.testing.assert_array_equal(out[..., 3], rgba[..., 3])
        new = out[..., :3].astype(float)
        assert np.abs(new[inside] - rgba[..., :3][inside]).mean() > 3, kind  # new colours
        if kind != "hue":  # the shading stays: bright parts of the render stay the brighter
            assert np.corrcoef(new[inside].mean(-1), lum[inside])[0, 1] > 0.5, kind
    blue = clutter.recolour(rgba, np.random.default_rng(4), [photo], kind="texture")[..., :3][inside]
    assert (blue[:, 2].astype(int) - blue[:, 0]).mean() > 30
    grey = clutter.recolour(rgba, np.random.default_rng(4), kind="grey")[..., :3][inside].astype(int)
    assert np.abs(grey - grey.mean(-1, keepdims=True)).max() <= 1
    with pytest.raises(ValueError, match="not one of"):
        clutter.recolour(rgba, np.random.default_rng(0), kind="paint")


def test_segment_train_recolours_a_share_of_the_objects(tmp_path):
    from volt3d.segment_train import sample, view_files

    root = gen.generate_dataset(tmp_path / "d", per_category=5, seed=2, categories=["chair"], progress=False)
    files = view_files([root], "train")
    for i in range(4):  # the same scene with the object's own colours (share ~0) and recoloured (share 1)
        (own, cover), (new, cover_new) = (sample(files, np.random.default_rng(i), recolour=share)
                                          for share in (1e-9, 1.0))
        np.testing.assert_array_equal(cover_new, cover)
        inside = cover > 0.99
        assert np.abs(own[inside].astype(int) - new[inside]).mean() > 3
        assert np.abs(own[cover < 0.01].astype(int) - new[cover < 0.01]).mean() < \
            np.abs(own[inside].astype(int) - new[inside]).mean()


def test_segment_train_reads_background_photographs_and_validates_on_the_held_out_ones(tmp_path):
    from volt3d.segment_train import read_backgrounds, train

    with pytest.raises(ValueError, match="no .jpg photographs"):
        read_backgrounds(tmp_path)
    for split, colour in (("train", (200, 30, 30)), ("val", (30, 30, 200))):
        (tmp_path / "bg" / split).mkdir(parents=True)
        Image.new("RGB", (160, 120), colour).save(tmp_path / "bg" / split / "a.jpg")
    assert read_backgrounds(tmp_path / "bg" / "train")[0].shape == (120, 160, 3)
    root = gen.generate_dataset(tmp_path / "d", per_category=5, seed=2, categories=["chair"], progress=False)
    card = train([root], tmp_path / "seg.safetensors", steps=2, batch=2, workers=0, val_every=2,
                 val_samples=4, backgrounds=tmp_path / "bg")
    assert {"val_mask_iou", "val_photo_mask_iou", "val_recolour_mask_iou"} <= set(card["curve"][-1])
    assert card["photo_share"] > 0
    from volt3d.segment_train import score  # the saved weights score what the run measured, on its sets

    again = score(tmp_path / "seg.safetensors", [root], 0, 4, tmp_path / "bg")
    assert again == pytest.approx({k: card[k] for k in again}, abs=0.02)


def test_reframe_frames_the_chosen_views_like_a_photo_and_leaves_the_others(sample_root):
    from volt3d.data.framing import reframe

    views = torch.from_numpy(np.stack([_render(sample_root, v) for v in range(4)]))
    assert reframe(views, 0.0, torch.Generator().manual_seed(0)) is views
    out = reframe(views, 1.0, torch.Generator().manual_seed(0), fill=(0.7, 0.7))
    assert out.shape == views.shape and not torch.equal(out, views)
    for view in out.numpy():
        ys, xs = np.nonzero(view[..., 3] > 127)
        longest = max(np.ptp(ys), np.ptp(xs)) + 1
        assert longest == pytest.approx(0.7 * 137, abs=3)
        assert (xs.min() + xs.max()) / 2 == pytest.approx(68, abs=3)
        assert (ys.min() + ys.max()) / 2 == pytest.approx(68, abs=3)
    assert torch.equal(views[0], torch.from_numpy(np.array(_render(sample_root, 0))))  # the input is kept
    rgb = views[..., :3].contiguous()
    assert reframe(rgb, 1.0, None) is rgb


def test_preprocess_reframes_only_when_training():
    from volt3d.data.transforms import Preprocess, PreprocessConfig

    views = np.zeros((2, 137, 137, 4), np.uint8)
    views[:, 10:40, 10:40] = (200, 50, 50, 255)  # a small square in the top-left corner
    cfg = PreprocessConfig(input_size=64, reframe_probability=1.0, brightness=0, contrast=0, saturation=0,
                           lighting_std=0, horizontal_flip=False, channel_permutation=False,
                           train_background=(255, 255))
    test = Preprocess(cfg, train=False)(views)
    train = Preprocess(cfg, train=True)(views, generator=torch.Generator().manual_seed(0))
    red = lambda x: (x[:, 0] > x[:, 1] + 1).float().mean(0)  # noqa: E731 - where the square is
    assert red(test)[:32, :32].mean() > red(test)[32:, 32:].mean()  # as rendered: top-left
    assert red(train)[24:40, 24:40].mean() > 0.9  # framed: centred and large


def _fake_root(root: Path, objects: int, views: int = 4) -> Path:
    """An R2N2-layout root of one category whose renders are empty files (view_files only lists them)."""
    ids = [f"o{i:03d}" for i in range(objects)]
    for mid in ids:
        folder = root / "ShapeNetRendering" / "03001627" / mid / "rendering"
        folder.mkdir(parents=True)
        for v in range(views):
            (folder / f"{v:02d}.png").touch()
    split = [{"taxonomy_id": "03001627", "taxonomy_name": "chair", "train": ids, "val": [], "test": []}]
    (root / "ShapeNet.json").write_text(json.dumps(split))
    return root


def test_view_files_gives_each_root_as_many_renders_as_the_first(tmp_path):
    from volt3d.segment_train import view_files

    small, mid, large = (_fake_root(tmp_path / k, n) for k, n in (("a", 3), ("m", 10), ("b", 30)))
    files = view_files([mid, large, small], "train")
    from_large = [f for f in files if f.is_relative_to(large)]
    from_small = [f for f in files if f.is_relative_to(small)]
    assert len(files) == 120 and len(from_large) == 40 and len(set(from_large)) == 40
    assert len({f.parent.parent.name for f in from_large}) > 10  # drawn over the objects, not the first ten
    assert len(from_small) == 40 and len(set(from_small)) == 12  # repeated: 3 times and 4 of 12 once more
    assert files[:40] == view_files([mid], "train") and files == view_files([mid, large, small], "train")
    assert len(view_files([large], "train")) == 120
