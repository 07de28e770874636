"""The pre-decoded store and the per-batch augmentation give what the per-sample ``Preprocess`` gives."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from test_engine import toy_root

from volt3d.data import augment
from volt3d.data.batching import StoreBatches
from volt3d.data.r2n2 import read_png_rgba, rendering_dir
from volt3d.data.store import CorruptStoreError, open_store, store_directory
from volt3d.data.transforms import Preprocess, PreprocessConfig

SAMPLE = Path(__file__).resolve().parents[2] / "shared" / "data" / "shapenet-r2n2-sample"


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return toy_root(tmp_path_factory.mktemp("toy"), {"train": 4, "val": 1, "test": 1}, views=5)


def _items(root: Path, split: str = "train") -> list[tuple[str, str]]:
    return [(e["taxonomy_id"], m) for e in json.loads((root / "ShapeNet.json").read_text()) for m in e[split]]


def _renders(root: Path, item) -> np.ndarray:
    d = rendering_dir(root, *item)
    return np.stack([read_png_rgba(d / f"{v:02d}.png") for v in range(5)])


CONFIGS = {
    "evaluation": (PreprocessConfig(input_size=128), False),
    "recipe": (PreprocessConfig(input_size=128, horizontal_flip=False), True),
    "field (flip, jitter, lighting, permutation)": (PreprocessConfig(input_size=128), True),
    "hue, greyscale, colour backgrounds": (
        PreprocessConfig(input_size=128, hue=0.3, greyscale_probability=0.5,
                         background_styles=("flat", "colour")),
        True),
    "paper side 224 from the 128 crop": (PreprocessConfig(input_size=224), False),
    "side 64 from the 128 crop": (PreprocessConfig(input_size=64), True),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_one_batch_pass_matches_preprocess(root, tmp_path, name):
    """Same draws (one generator per object, the same order), same images: within 0.035 in normalised units
    (about 2 grey levels: the store's premultiplied uint8 rounds, Preprocess resizes in uint8); where the
    model's side is not the crop's, the mean error (the two resize in float and in uint8)."""
    cfg, train = CONFIGS[name]
    items = _items(root)
    size = cfg.crop_size
    store = open_store(tmp_path, root, items, crop=cfg.crop_size, views=5)
    ids = np.array([0, 2, 3])
    for i, item in enumerate(items):
        for seed in range(4):
            g1, g2 = torch.Generator().manual_seed(seed), torch.Generator().manual_seed(seed)
            expected = Preprocess(cfg, train=train)(_renders(root, item)[ids], generator=g1)
            d = augment.draw(cfg, train, size, g2)
            views = store.views(i, ids)
            views = views[..., ::-1] if d.flip else views
            got = augment.Augment(cfg.input_size)(torch.from_numpy(np.ascontiguousarray(views))[None],
                                                  augment.collate(cfg, [d], store.means(i, ids)[None]))[0]
            assert got.shape == expected.shape == (3, 3, cfg.input_size, cfg.input_size)
            err = (got - expected).abs()
            assert float(err.max()) < 0.035 if cfg.input_size == 128 else float(err.mean()) < 0.01, \
                f"{item} seed {seed}: max {float(err.max()):.3f}, mean {float(err.mean()):.4f}"


def test_the_store_matches_its_files_and_follows_them(root, tmp_path):
    """Voxels and views as the files hold them; a changed render is decoded again on the next open (and only
    that object); damaged bytes are refused with the file and the object named."""
    work = Path(shutil.copytree(root, tmp_path / "root"))
    items = _items(work)
    store = open_store(tmp_path / "s", work, items, crop=128, views=5)
    from volt3d.data.binvox import read_binvox
    from volt3d.data.r2n2 import voxel_path

    for i, item in enumerate(items):
        assert np.array_equal(store.voxels(i), read_binvox(voxel_path(work, *item)).occupancy)
        rgba = _renders(work, item)[:, 4:132, 4:132].astype(np.float32)
        premultiplied = np.round(rgba[..., :3] * rgba[..., 3:] / 255.0)
        np.testing.assert_allclose(store.views(i, np.arange(5))[:, :3].transpose(0, 2, 3, 1), premultiplied,
                                   atol=1)
    png = rendering_dir(work, *items[1]) / "03.png"
    before = store.views(1, np.array([3])).copy()
    from PIL import Image

    Image.fromarray(np.full((137, 137, 4), 255, np.uint8), "RGBA").save(png)
    os.utime(png, ns=(1, 1))
    again = open_store(tmp_path / "s", work, items, crop=128, views=5)
    assert not np.array_equal(before, again.views(1, np.array([3])))
    assert int(again.views(1, np.array([3])).min()) == 255
    assert again.index["crc"][0] == store.index["crc"][0]
    directory = store_directory(tmp_path / "s", work, items, 128)
    with open(directory / "renders.u8", "r+b") as f:
        f.seek(10)
        f.write(b"\x07\x07\x07")
    damaged = open_store(tmp_path / "s", work, items, crop=128, views=5)
    with pytest.raises(CorruptStoreError, match=f"object {items[0][0]}/{items[0][1]} does not match"):
        damaged.views(0, np.array([0]))


def test_an_unreadable_object_is_replaced_by_the_next(root, tmp_path):
    work = Path(shutil.copytree(root, tmp_path / "root"))
    items = _items(work)
    png = rendering_dir(work, *items[2]) / "01.png"
    png.write_bytes(png.read_bytes()[:50])
    store = open_store(tmp_path / "s", work, items, crop=128, views=5)
    assert str(png) in store.bad(2) and store.bad(0) is None
    batches = StoreBatches(store, PreprocessConfig(input_size=128), train=True, view_selection="random")
    batch = batches[[(2, 3, 0), (0, 3, 0)]]
    assert batch["model_id"] == [items[3][1], items[0][1]]
    assert str(png) in batch["skipped"][0] and batch["skipped"][1] == ""
    assert batch["views"].shape == (2, 3, 4, 128, 128) and batch["views"].dtype == torch.uint8


@pytest.mark.skipif(not SAMPLE.is_dir(), reason="../shared/data/shapenet-r2n2-sample is not beside the "
                    "checkout")
def test_real_renders_through_the_store_match_preprocess(tmp_path):
    """On the two real ShapeNet objects (evaluation composite, 24 views, the paper's 224² input)."""
    items = _items(SAMPLE, "test")
    cfg = PreprocessConfig(input_size=224)
    store = open_store(tmp_path, SAMPLE, items, crop=128)
    for i, item in enumerate(items):
        d = rendering_dir(SAMPLE, *item)
        renders = np.stack([read_png_rgba(d / f"{v:02d}.png") for v in range(24)])
        expected = Preprocess(cfg, train=False)(renders)
        views = torch.from_numpy(store.views(i, np.arange(24)))[None]
        means = store.means(i, np.arange(24))[None]
        params = augment.collate(cfg, [augment.draw(cfg, False, 128, None)], means)
        got = augment.Augment(224)(views, params)[0]
        assert float((got - expected).abs().mean()) < 0.01
