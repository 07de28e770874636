"""The ShapeNet-R2N2 release on disk: split files, layout, and the dataset of (views, voxels).

Layout under ``root`` (the real release, unchanged, or ``volt3d data generate``'s output)::

    ShapeNetRendering/<taxonomy_id>/<model_id>/rendering/{00..23}.png, renderings.txt,
                                                          rendering_metadata.txt
    ShapeNetVox32/<taxonomy_id>/<model_id>/model.binvox

A split file is a JSON list of ``{"taxonomy_id", "taxonomy_name", "train": [...], "val": [...],
"test": [...]}``; the standard 13-category split of the Pix2Vox family ships with the package.

View protocol: evaluation uses the **first n** renderings (``view_selection="first"``), as the
field does; training draws a random subset (``"random"``), optionally with a random count
``n_views_range=(lo, hi)`` shared by every item of a batch (see ``SharedViewCountBatchSampler``).
"""

from __future__ import annotations

import importlib.resources
import io
import json
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image

from volt3d.data.binvox import read_binvox
from volt3d.data.transforms import Preprocess, PreprocessConfig
from volt3d.fileio import atomic_write_bytes, check_path

SPLITS = ("train", "val", "test")
RENDER_SIZE = 137


SPLIT_SCHEMA = ('a JSON list of {"taxonomy_id": "...", "taxonomy_name": "...", "train": [model ids], '
                '"val": [...], "test": [...]}, one per category')


def load_split(split_file: str | os.PathLike | None = None) -> list[dict[str, Any]]:
    """Read a ``ShapeNet.json``-format split file (:data:`SPLIT_SCHEMA`); None reads the packaged standard
    split. ValueError naming the file, the entry and the key for anything off the schema."""
    if split_file is None:
        source = importlib.resources.files("volt3d.data") / "splits" / "ShapeNet.json"
        name, text = "volt3d/data/splits/ShapeNet.json", source.read_text()
    else:
        path = check_path(split_file, "file", "split file")
        name = str(path)
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            raise ValueError(f"{name}: not text (expected {SPLIT_SCHEMA})") from None
    try:
        entries = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{name}: not valid JSON ({e})") from None
    if not isinstance(entries, list):
        raise ValueError(f"{name}: expected {SPLIT_SCHEMA}; found {_json_kind(entries)}")
    if not entries:
        raise ValueError(f"{name}: the split lists no categories (an empty list); expected {SPLIT_SCHEMA}")
    for i, entry in enumerate(entries):
        _check_entry(entry, f"{name}: entry {i}")
    return entries


def _json_kind(x: Any) -> str:
    # A JSON value as the reader wrote it: 'a number (3)', 'text ("abc")', 'a list of 2', ...
    kind = {dict: "an object", list: "a list", str: "text", bool: "a boolean", type(None): "null"}.get(
        type(x), "a number")
    shown = json.dumps(x)
    return f"{kind} ({shown[:40]}{'…' if len(shown) > 40 else ''})"


def _check_entry(entry: Any, where: str) -> None:
    if not isinstance(entry, dict):
        raise ValueError(f"{where} is {_json_kind(entry)}, expected an object "
                         '{"taxonomy_id", "taxonomy_name", "train", "val", "test"}')
    missing = [k for k in ("taxonomy_id", "taxonomy_name", *SPLITS) if k not in entry]
    if missing:
        raise ValueError(f"{where} lacks keys {missing} (has {sorted(entry)})")
    for key in ("taxonomy_id", "taxonomy_name"):
        if not isinstance(entry[key], str) or not entry[key]:
            raise ValueError(f"{where}: key {key!r}: expected text, found {_json_kind(entry[key])}")
    for split in SPLITS:
        ids = entry[split]
        if not isinstance(ids, list) or not all(isinstance(m, str) and m for m in ids):
            listed = isinstance(ids, list)
            bad = next(m for m in ids if not isinstance(m, str) or not m) if listed else ids
            what = " an item that is" if listed else ""
            raise ValueError(f"{where} ({entry['taxonomy_id']}): key {split!r}: expected a list of model ids "
                             f"(text), found{what} {_json_kind(bad)}")


def resolve_split_file(data_root: str | os.PathLike, split_file: str | os.PathLike | None) -> Path | None:
    """The split file of a root: ``split_file``, else ``ROOT/ShapeNet.json``, else None (the packaged
    split)."""
    if split_file is not None:
        return check_path(split_file, "file", "split file")
    own = Path(data_root) / "ShapeNet.json"
    return own if own.is_file() else None


def rendering_dir(root: str | os.PathLike, taxonomy_id: str, model_id: str) -> Path:
    return Path(root) / "ShapeNetRendering" / taxonomy_id / model_id / "rendering"


def voxel_path(root: str | os.PathLike, taxonomy_id: str, model_id: str) -> Path:
    return Path(root) / "ShapeNetVox32" / taxonomy_id / model_id / "model.binvox"


def split_items(
    entries: list[dict[str, Any]], split: str, categories: Sequence[str] | None = None
) -> list[tuple[str, str]]:
    """(taxonomy_id, model_id) of ``split``, restricted to ``categories`` (ids or names) if given."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, found {split!r}")
    if categories is not None:
        known = {e["taxonomy_id"] for e in entries} | {e["taxonomy_name"] for e in entries}
        unknown = sorted(set(categories) - known)
        if unknown:
            raise ValueError(f"unknown categories {unknown}; the split has {sorted(known)}")
    return [
        (e["taxonomy_id"], m)
        for e in entries
        if categories is None or e["taxonomy_id"] in categories or e["taxonomy_name"] in categories
        for m in e[split]
    ]


def rendering_names(directory: Path) -> list[str]:
    """PNG names of an object's views, from ``renderings.txt`` (or the sorted PNGs if it is absent)."""
    listing = directory / "renderings.txt"
    if listing.is_file():
        return [line.strip() for line in listing.read_text().splitlines() if line.strip()]
    return sorted(p.name for p in directory.glob("*.png"))


def read_png_rgba(path: Path, size: int | None = RENDER_SIZE) -> np.ndarray:
    """uint8 (H, W, 4) of an RGBA PNG; ValueError naming the file if corrupt, truncated, not RGBA or
    not ``size`` x ``size``."""
    try:
        with Image.open(path) as im:
            im.load()
            mode, shape = im.mode, im.size
            array = np.asarray(im)
    except FileNotFoundError:
        raise
    except (OSError, SyntaxError, ValueError) as e:
        raise ValueError(f"{path}: corrupt or truncated image ({e})") from None
    if mode != "RGBA":
        raise ValueError(f"{path}: expected an RGBA image, found mode {mode}")
    if size is not None and shape != (size, size):
        raise ValueError(f"{path}: expected {size}x{size} px, found {shape[0]}x{shape[1]}")
    return array


def _generator(*key: int) -> torch.Generator:
    g = torch.Generator()
    g.manual_seed(int(np.random.SeedSequence(list(key)).generate_state(1, dtype=np.uint64)[0] >> 1))
    return g


class ShapeNetR2N2(torch.utils.data.Dataset):
    """(views, voxels) of one split of a ShapeNet-R2N2 root.

    ``dataset[i]`` is a dict: ``images`` float32 (M, 3, S, S) (``preprocess`` output), ``voxels``
    float32 (32, 32, 32) in {0, 1} indexed [x, y, z], ``taxonomy_id``, ``model_id`` and ``view_ids``
    int64 (M,) (indices into the object's renderings). ``dataset[(i, m)]`` forces M = m and
    ``dataset[(i, m, epoch)]`` also the epoch of the random draws (what the batch sampler yields).

    n_views: M; with ``n_views_range=(lo, hi)`` M is drawn uniformly in [lo, hi] per batch, keyed on
        (seed, epoch, i // batch_size) (valid when batches are contiguous index ranges) or given by
        ``SharedViewCountBatchSampler`` for shuffled batches.
    view_selection: "first" (the evaluation protocol: views 0..M-1) or "random" (a random subset,
        keyed on (seed, epoch, i), so it is reproducible in any DataLoader worker).
    preprocess: a ``Preprocess``; default ``Preprocess(PreprocessConfig(), train=split == "train")``.
    cache_dir: if given, each object's decoded renders are kept as uint8 (V, 137, 137, 4) ``.npy``
        under it (written on first use, read memory-mapped afterwards); see ``build_cache``. It holds
        raw renders, so any preprocessing can share it; 1.8 MB per object (about 80 GB for the full
        release), so use it where PNG decoding limits loading and the disk allows.

    ``set_epoch`` changes the draws of integer keys; DataLoader workers hold a copy of the dataset,
    so with ``persistent_workers=True`` it reaches them only through the sampler's keys.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        split_file: str | os.PathLike | None = None,
        split: str = "test",
        n_views: int = 24,
        view_selection: str = "first",
        n_views_range: tuple[int, int] | None = None,
        batch_size: int = 1,
        preprocess: Preprocess | None = None,
        categories: Sequence[str] | None = None,
        cache_dir: str | os.PathLike | None = None,
        seed: int = 0,
    ):
        self.root = check_path(root, "directory", "dataset root")
        for sub in ("ShapeNetRendering", "ShapeNetVox32"):
            if not (self.root / sub).is_dir():
                raise FileNotFoundError(
                    f"{self.root} is not a ShapeNet-R2N2 root: {sub}/ is missing "
                    "(expected ShapeNetRendering/ and ShapeNetVox32/)"
                )
        if view_selection not in ("first", "random"):
            raise ValueError(f"view_selection must be 'first' or 'random', found {view_selection!r}")
        if n_views < 1:
            raise ValueError(f"n_views must be >= 1, found {n_views}")
        if n_views_range is not None and not (1 <= n_views_range[0] <= n_views_range[1]):
            raise ValueError(f"n_views_range must be (lo, hi) with 1 <= lo <= hi, found {n_views_range}")
        self.split_file = split_file
        self.split = split
        self.items = split_items(load_split(split_file), split, categories)
        if not self.items:
            where = split_file or "the packaged ShapeNet.json"
            cats = f" for categories {list(categories)}" if categories is not None else ""
            raise ValueError(f"split {split!r} of {where} is empty{cats}")
        missing = [
            f"{t}/{m}"
            for t, m in self.items
            if not rendering_dir(self.root, t, m).is_dir() or not voxel_path(self.root, t, m).is_file()
        ]
        if missing:
            more = f", ... ({len(missing) - 20} more)" if len(missing) > 20 else ""
            shown = ", ".join(missing[:20]) + more
            raise FileNotFoundError(
                f"{len(missing)} of {len(self.items)} {split!r} objects are not on disk under {self.root} "
                f"(no rendering/ directory or model.binvox): {shown}"
            )
        self.n_views = n_views
        self.view_selection = view_selection
        self.n_views_range = tuple(n_views_range) if n_views_range is not None else None
        self.batch_size = batch_size
        self.preprocess = preprocess or Preprocess(PreprocessConfig(), train=split == "train")
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.seed = seed
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.items)

    def set_epoch(self, epoch: int) -> None:
        """Change the random draws (view subsets, view counts, augmentations) for a new epoch."""
        self.epoch = int(epoch)

    def view_count(self, batch_index: int) -> int:
        """M of batch ``batch_index`` in the current epoch (``n_views`` without ``n_views_range``)."""
        if self.n_views_range is None:
            return self.n_views
        lo, hi = self.n_views_range
        g = _generator(self.seed, self.epoch, batch_index, 1)
        return int(torch.randint(lo, hi + 1, (), generator=g))

    def _load_all_views(self, taxonomy_id: str, model_id: str, names: list[str]) -> np.ndarray | None:
        if self.cache_dir is None:
            return None
        path = self.cache_dir / taxonomy_id / f"{model_id}.npy"
        if not path.is_file():
            directory = rendering_dir(self.root, taxonomy_id, model_id)
            buffer = io.BytesIO()
            np.save(buffer, np.stack([read_png_rgba(directory / n) for n in names]))
            atomic_write_bytes(path, buffer.getvalue())
        stack = np.load(path, mmap_mode="r")
        expected = (len(names), RENDER_SIZE, RENDER_SIZE, 4)
        if stack.shape != expected:
            raise ValueError(f"{path}: stale cache: shape {stack.shape}, expected {expected}; delete it")
        return stack

    def build_cache(self) -> None:
        """Decode every object's renders into ``cache_dir`` now (otherwise done on first access)."""
        if self.cache_dir is None:
            raise ValueError("build_cache needs a dataset created with cache_dir")
        for t, m in self.items:
            self._load_all_views(t, m, rendering_names(rendering_dir(self.root, t, m)))

    def __getitem__(self, key: int | tuple[int, int] | tuple[int, int, int]) -> dict[str, Any]:
        if isinstance(key, tuple):
            index, m, epoch = key if len(key) == 3 else (*key, self.epoch)
        else:
            index, m, epoch = key, self.view_count(key // self.batch_size), self.epoch
        taxonomy_id, model_id = self.items[index]
        directory = rendering_dir(self.root, taxonomy_id, model_id)
        names = rendering_names(directory)
        if m > len(names):
            raise ValueError(f"{directory}: {m} views requested, only {len(names)} renderings available")
        g = _generator(self.seed, epoch, index, 0)
        if self.view_selection == "first":
            view_ids = torch.arange(m)
        else:
            view_ids = torch.randperm(len(names), generator=g)[:m]
        cached = self._load_all_views(taxonomy_id, model_id, names)
        if cached is not None:
            views = np.asarray(cached[view_ids.numpy()])
        else:
            views = np.stack([read_png_rgba(directory / names[i]) for i in view_ids.tolist()])
        voxels = read_binvox(voxel_path(self.root, taxonomy_id, model_id)).occupancy
        return {
            "images": self.preprocess(views, generator=g),
            "voxels": torch.from_numpy(voxels.astype(np.float32)),
            "taxonomy_id": taxonomy_id,
            "model_id": model_id,
            "view_ids": view_ids.to(torch.int64),
        }


class SharedViewCountBatchSampler(torch.utils.data.Sampler):
    """Batches of ``(index, M, epoch)`` keys, one random M per batch, for shuffled multi-view training.

    Use as ``DataLoader(dataset, batch_sampler=SharedViewCountBatchSampler(len(dataset), ...))``.
    M is uniform in ``n_views_range`` and the order is a permutation, both keyed on (seed, epoch);
    call ``set_epoch`` each epoch; the epoch travels in the keys, so the dataset's view subsets and
    augmentations follow it even in persistent DataLoader workers.
    """

    def __init__(
        self,
        n_items: int,
        batch_size: int,
        n_views_range: tuple[int, int],
        shuffle: bool = True,
        drop_last: bool = True,
        seed: int = 0,
    ):
        self.n_items, self.batch_size = n_items, batch_size
        self.n_views_range, self.shuffle, self.drop_last = tuple(n_views_range), shuffle, drop_last
        self.seed, self.epoch = seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        full, rest = divmod(self.n_items, self.batch_size)
        return full + (0 if self.drop_last or rest == 0 else 1)

    def __iter__(self) -> Iterator[list[tuple[int, int, int]]]:
        g = _generator(self.seed, self.epoch, 2)
        order = torch.randperm(self.n_items, generator=g) if self.shuffle else torch.arange(self.n_items)
        lo, hi = self.n_views_range
        counts = torch.randint(lo, hi + 1, (len(self),), generator=g)
        for b in range(len(self)):
            batch = order[b * self.batch_size : (b + 1) * self.batch_size].tolist()
            yield [(i, int(counts[b]), self.epoch) for i in batch]
