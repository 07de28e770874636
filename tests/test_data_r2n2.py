"""The R2N2 dataset over the real sample: samples, view protocols, batching, cache, clear errors."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from volt3d.data.binvox import read_binvox
from volt3d.data.r2n2 import (
    ShapeNetR2N2,
    SharedViewCountBatchSampler,
    load_split,
    read_png_rgba,
    rendering_dir,
    voxel_path,
)
from volt3d.data.transforms import Preprocess, PreprocessConfig

SMALL = Preprocess(PreprocessConfig(input_size=32), train=False)


def _replicate(sample_root, dst, copies: int):
    """A root holding ``copies`` copies of each real object under new ids, and its split file."""
    entries = []
    for e in json.loads((sample_root / "ShapeNet.json").read_text()):
        t, m = e["taxonomy_id"], e["test"][0]
        ids = [f"{m}-{k}" for k in range(copies)]
        for new in ids:
            shutil.copytree(rendering_dir(sample_root, t, m).parent, dst / "ShapeNetRendering" / t / new)
            shutil.copytree(voxel_path(sample_root, t, m).parent, dst / "ShapeNetVox32" / t / new)
        entries.append({**e, "train": ids, "val": [], "test": ids})
    split = dst / "ShapeNet.json"
    split.write_text(json.dumps(entries))
    return split


def test_packaged_split():
    entries = load_split()
    assert len(entries) == 13
    assert [sum(len(e[s]) for e in entries) for s in ("train", "val", "test")] == [30643, 4371, 8770]


def test_sample_item_matches_files(sample_root):
    ds = ShapeNetR2N2(sample_root, sample_root / "ShapeNet.json", split="test", n_views=5, preprocess=SMALL)
    assert len(ds) == 2
    item = ds[1]
    assert (item["taxonomy_id"], item["model_id"]) == ("03001627", "sample-chair")
    assert item["images"].shape == (5, 3, 32, 32) and item["images"].dtype == torch.float32
    assert item["view_ids"].dtype == torch.int64 and item["view_ids"].tolist() == [0, 1, 2, 3, 4]
    vox = read_binvox(voxel_path(sample_root, "03001627", "sample-chair")).occupancy
    assert item["voxels"].dtype == torch.float32 and torch.equal(
        item["voxels"], torch.from_numpy(vox).float()
    )
    directory = rendering_dir(sample_root, "03001627", "sample-chair")
    pngs = np.stack([read_png_rgba(directory / f"{i:02d}.png") for i in range(5)])
    assert torch.equal(item["images"], SMALL(pngs))
    assert ShapeNetR2N2(sample_root, sample_root / "ShapeNet.json", categories=["chair"]).items == [
        ("03001627", "sample-chair")
    ]


def test_random_views_reproducible_and_change_per_epoch(sample_root):
    kw = dict(split="test", n_views=8, view_selection="random", preprocess=SMALL, seed=3)
    ds = ShapeNetR2N2(sample_root, sample_root / "ShapeNet.json", **kw)
    a = ds[0]["view_ids"]
    assert len(set(a.tolist())) == 8 and a.min() >= 0 and a.max() < 24
    assert torch.equal(a, ShapeNetR2N2(sample_root, sample_root / "ShapeNet.json", **kw)[0]["view_ids"])
    ds.set_epoch(1)
    assert not torch.equal(a, ds[0]["view_ids"])
    assert torch.equal(ds[(0, 8, 0)]["view_ids"], a), "an epoch in the key overrides set_epoch"
    assert ds[(0, 3)]["images"].shape[0] == 3


def test_view_count_shared_within_batches(sample_root, tmp_path):
    split = _replicate(sample_root, tmp_path, 6)
    kw = dict(split="train", view_selection="random", n_views_range=(1, 6), preprocess=SMALL)
    ds = ShapeNetR2N2(tmp_path, split, batch_size=4, **kw)
    for epoch in range(3):
        ds.set_epoch(epoch)
        loader = torch.utils.data.DataLoader(ds, batch_size=4, shuffle=False)
        counts = [batch["images"].shape[1] for batch in loader]
        assert len(counts) == 3
    ds.set_epoch(0)
    assert len({ds.view_count(b) for b in range(40)}) > 3, "M must vary between batches"
    sampler = SharedViewCountBatchSampler(len(ds), batch_size=5, n_views_range=(2, 6), seed=1)
    loader = torch.utils.data.DataLoader(ds, batch_sampler=sampler)
    seen = []
    for batch in loader:
        assert batch["images"].shape[0] == 5 and 2 <= batch["images"].shape[1] <= 6
        seen += batch["model_id"]
    assert len(seen) == 10 and len(set(seen)) == 10, "a permutation, last partial batch dropped"


def test_cache_gives_identical_samples(sample_root, tmp_path):
    kw = dict(split="test", n_views=6, view_selection="random", preprocess=SMALL, seed=5)
    plain = ShapeNetR2N2(sample_root, sample_root / "ShapeNet.json", **kw)
    cached = ShapeNetR2N2(sample_root, sample_root / "ShapeNet.json", cache_dir=tmp_path / "cache", **kw)
    cached.build_cache()
    files = sorted((tmp_path / "cache").rglob("*.npy"))
    assert [f.name for f in files] == ["sample-bench.npy", "sample-chair.npy"]
    assert np.load(files[0], mmap_mode="r").shape == (24, 137, 137, 4)
    for i in range(2):
        a, b = plain[i], cached[i]
        assert torch.equal(a["view_ids"], b["view_ids"]) and torch.equal(a["images"], b["images"])


def test_clear_errors(sample_root, tmp_path):
    split = sample_root / "ShapeNet.json"
    with pytest.raises(FileNotFoundError, match="does not exist"):
        ShapeNetR2N2(tmp_path / "nowhere", split)
    (tmp_path / "ShapeNetRendering").mkdir()
    with pytest.raises(FileNotFoundError, match="ShapeNetVox32/ is missing"):
        ShapeNetR2N2(tmp_path, split)
    with pytest.raises(ValueError, match="split 'train' .* is empty"):
        ShapeNetR2N2(sample_root, split, split="train")
    with pytest.raises(ValueError, match="unknown categories"):
        ShapeNetR2N2(sample_root, split, categories=["spaceship"])
    entries = json.loads(split.read_text())
    entries[0]["test"] += ["ghost-1", "ghost-2"]
    bad_split = tmp_path / "split.json"
    bad_split.write_text(json.dumps(entries))
    with pytest.raises(
        FileNotFoundError, match=r"2 of 4 'test' objects .*02828884/ghost-1, 02828884/ghost-2"
    ):
        ShapeNetR2N2(sample_root, bad_split)
    with pytest.raises(ValueError, match="25 views requested, only 24"):
        ShapeNetR2N2(sample_root, split, n_views=25, preprocess=SMALL)[0]
    bad_split.write_text("[{]")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_split(bad_split)
    bad_split.write_text(json.dumps([{"taxonomy_id": "1"}]))
    with pytest.raises(ValueError, match="entry 0 lacks keys"):
        load_split(bad_split)
