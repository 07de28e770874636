"""The pre-decoded store: a split's renders and voxels decoded once, memory-mapped for training.

Decoding PNGs and compositing them per sample cost a DataLoader worker about 5 ms per object of 8 views
(``benchmarks/README.md``, loading); from the store a batch is a gather of uint8 views, and the
augmentation runs once per batch on the training device (:mod:`volt3d.data.augment`).

A store directory holds, for the objects ``items`` of one split:

- ``renders.u8``: uint8 (N, V, 4, S, S): each view centre-cropped to S = ``crop`` px (128, the field's
  crop), its RGB premultiplied by its alpha (over a background ``bg`` the composited pixel is then
  ``rgb_p + (1 - a) bg``), channel-planar. Resizing to the model's side happens per batch, after the colour
  map and its clamp, as ``Preprocess`` orders them (resizing first differed by up to 0.5 in normalised
  units at edges, ``tests/test_data_augment.py``); so one store serves every model side;
- ``voxels.u8``: uint8 (N, 4096): the 32³ occupancy, ``np.packbits`` of the [x, y, z] grid;
- ``means.f32``: float32 (N, V, 4): each view's mean premultiplied RGB and alpha in [0, 1] (the colour
  jitter's contrast needs the mean grey of each composited view);
- ``index.json``, written last: the format, the items, and per object its source fingerprint (names, sizes
  and mtimes of its files), its number of renders, a CRC-32 of each view and of the voxels and, for an
  object that could not be read, the message naming the file.

Integrity: each view's and each voxel grid's CRC is checked the first time a process reads it
(:class:`CorruptStoreError` names the file and the object). Freshness: :func:`open_store` compares every
object's fingerprint with its files on disk and decodes again the objects whose files changed; a store of
other items or another crop is a different directory (its name hashes them), so stores of several splits
and presets live side by side.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import zlib
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from volt3d.data.binvox import read_binvox
from volt3d.data.r2n2 import read_png_rgba, rendering_dir, rendering_names, voxel_path
from volt3d.fileio import atomic_write_json

try:
    import fcntl
except ImportError:  # not POSIX: builds are not locked against each other
    fcntl = None

logger = logging.getLogger(__name__)

FORMAT = 2
VOXEL_BYTES = 32 * 32 * 32 // 8


class CorruptStoreError(ValueError):
    """An object's bytes in the store do not match the checksum written when it was decoded."""


def _fingerprint(root: Path, taxonomy_id: str, model_id: str) -> str:
    """Names, sizes and mtimes of an object's render and voxel files (a change to any of them changes it)."""
    parts = []
    folders = (rendering_dir(root, taxonomy_id, model_id), voxel_path(root, taxonomy_id, model_id).parent)
    for directory in folders:
        try:
            with os.scandir(directory) as it:
                entries = sorted((e.name, e.stat().st_size, e.stat().st_mtime_ns) for e in it if e.is_file())
        except OSError as e:
            entries = [("missing", e.errno or 0, 0)]
        parts.append(entries)
    return hashlib.sha256(json.dumps(parts).encode()).hexdigest()[:16]


def _message(e: Exception) -> str:
    named = isinstance(e, OSError) and e.filename and e.strerror
    return f"{e.filename}: {e.strerror}" if named else " ".join(str(e).split())


def _decode(root: Path, taxonomy_id: str, model_id: str, crop: int, views: int):
    """(renders (V, 4, S, S) uint8, voxels (4096,) uint8, means (V, 4) float32, n renders), or the message
    naming what could not be read. numpy only: it runs in processes forked from one whose OpenMP threads
    torch has started, where a torch kernel can deadlock."""
    directory = rendering_dir(root, taxonomy_id, model_id)
    try:
        names = rendering_names(directory)
        if not names:
            raise ValueError(f"{directory}: no renderings")
        if len(names) > views:
            raise ValueError(f"{directory}: {len(names)} renderings, the store holds at most {views}")
        rgba = np.stack([read_png_rgba(directory / n) for n in names])
        occupancy = read_binvox(voxel_path(root, taxonomy_id, model_id)).occupancy
    except (ValueError, OSError) as e:
        return _message(e)
    h, w = rgba.shape[1:3]
    top, left = (h - crop) // 2, (w - crop) // 2
    x = rgba[:, top : top + crop, left : left + crop].transpose(0, 3, 1, 2).astype(np.float32)
    x[:, :3] *= x[:, 3:] / 255.0
    u8 = np.rint(x).astype(np.uint8)
    out = np.zeros((views, 4, crop, crop), np.uint8)
    out[: len(names)] = u8
    means = np.zeros((views, 4), np.float32)
    means[: len(names)] = u8.mean(axis=(2, 3), dtype=np.float64) / 255.0
    return out, np.packbits(occupancy.reshape(-1)), means, len(names)


def _crc(renders: np.ndarray, voxels: np.ndarray) -> list[int]:
    """CRC-32 of each view, then of the voxels: a reader checks only what it reads."""
    return [zlib.crc32(np.ascontiguousarray(v)) for v in renders] + [zlib.crc32(voxels)]


class RenderStore:
    """An opened store: ``views(i, view_ids)`` -> uint8 (M, 4, S, S), ``voxels(i)`` -> bool (32, 32, 32),
    ``means(i, view_ids)`` -> (M, 4); ``bad(i)`` is the message of an object that could not be read, else
    None. Opened read-only and memory-mapped: DataLoader workers share the pages."""

    def __init__(self, directory: Path):
        self.directory = directory
        self.index = json.loads((directory / "index.json").read_text())
        n, v, s = len(self.index["items"]), self.index["views"], self.index["size"]
        self.items = [tuple(x) for x in self.index["items"]]
        self.size, self.max_views = s, v
        # Plain ndarray views of the maps: indexing a np.memmap costs ~0.1 ms a call in its subclass hooks.
        def mapped(name: str, dtype, shape: tuple) -> np.ndarray:
            return np.memmap(directory / name, dtype, "r", shape=shape).view(np.ndarray)

        self._renders = mapped("renders.u8", np.uint8, (n, v, 4, s, s))
        self._voxels = mapped("voxels.u8", np.uint8, (n, VOXEL_BYTES))
        self._means = mapped("means.f32", np.float32, (n, v, 4))
        self._checked = np.zeros((n, v + 1), bool)  # views, then the voxels

    def __len__(self) -> int:
        return len(self.items)

    def bad(self, i: int) -> str | None:
        return self.index["bad"].get(str(i))

    def n_renders(self, i: int) -> int:
        return self.index["n_renders"][i]

    def _check(self, i: int, parts: list[int]) -> None:
        """CRC-32 of each of ``parts`` (view indices; ``max_views`` for the voxels) of object ``i`` the first
        time this process reads it."""
        for p in parts:
            if self._checked[i, p]:
                continue
            data = self._voxels[i] if p == self.max_views else self._renders[i, p]
            if zlib.crc32(data) != self.index["crc"][i][p]:
                t, m = self.items[i]
                raise CorruptStoreError(f"{self.directory / 'renders.u8'}: object {t}/{m} does not match its "
                                        f"checksum (the store is damaged); delete {self.directory} to "
                                        "rebuild it")
            self._checked[i, p] = True

    def views(self, i: int, view_ids: np.ndarray) -> np.ndarray:
        self._check(i, view_ids.tolist())
        return self._renders[i][view_ids]

    def means(self, i: int, view_ids: np.ndarray) -> np.ndarray:
        return np.asarray(self._means[i][view_ids])

    def voxels(self, i: int) -> np.ndarray:
        self._check(i, [self.max_views])
        return np.unpackbits(self._voxels[i]).reshape(32, 32, 32)


def store_directory(parent: str | os.PathLike, root: str | os.PathLike, items: Sequence[tuple[str, str]],
                    crop: int) -> Path:
    """Where the store of ``items`` of ``root`` at ``crop`` lives under ``parent``."""
    key = json.dumps([FORMAT, str(Path(root).resolve()), crop, [list(x) for x in items]])
    digest = hashlib.sha256(key.encode()).hexdigest()[:12]
    return Path(parent) / f"{len(items)}-objects-{crop}-{digest}"


@contextlib.contextmanager
def _build_lock(directory: Path):
    directory.mkdir(parents=True, exist_ok=True)
    with open(directory / ".build.lock", "a") as f:
        if fcntl is not None:
            fcntl.lockf(f, fcntl.LOCK_EX)  # a second run building the same store waits, then finds it built
        yield


def _decode_into(args) -> tuple[int, str | None, int, int]:
    directory, root, (t, m), i, crop, views, n = args
    size = crop
    decoded = _decode(Path(root), t, m, crop, views)
    if isinstance(decoded, str):
        return i, decoded, 0, []
    renders, voxels, means, count = decoded
    np.memmap(directory / "renders.u8", np.uint8, "r+", shape=(n, views, 4, size, size))[i] = renders
    np.memmap(directory / "voxels.u8", np.uint8, "r+", shape=(n, VOXEL_BYTES))[i] = voxels
    np.memmap(directory / "means.f32", np.float32, "r+", shape=(n, views, 4))[i] = means
    return i, None, count, _crc(renders, voxels)


def open_store(parent: str | os.PathLike, root: str | os.PathLike, items: Sequence[tuple[str, str]], *,
               crop: int = 128, views: int = 24, workers: int = 1) -> RenderStore:
    """The store of ``items`` under ``parent``, built or brought up to date first: objects whose files
    changed since they were decoded (or that are not decoded yet) are decoded by ``workers`` processes."""
    root = Path(root)
    directory = store_directory(parent, root, items, crop)
    prints = [_fingerprint(root, t, m) for t, m in items]
    index_path = directory / "index.json"
    with _build_lock(directory):
        index = None
        if index_path.is_file():
            with contextlib.suppress(OSError, ValueError):
                index = json.loads(index_path.read_text())
        if index is not None and index.get("format") == FORMAT and index.get("views") == views:
            todo = [i for i, p in enumerate(prints) if index["fingerprints"][i] != p]
        else:
            index, todo = None, list(range(len(items)))
        if todo:
            _build(directory, root, items, todo, index, prints, crop=crop, views=views, workers=workers)
    return RenderStore(directory)


def _build(directory: Path, root: Path, items, todo: list[int], index: dict | None, prints: list[str], *,
           crop: int, views: int, workers: int) -> None:
    n, size = len(items), crop
    logger.info(f"decoding {len(todo)} of {n} objects into the store {directory}")
    shapes = {"renders.u8": n * views * 4 * size * size, "voxels.u8": n * VOXEL_BYTES,
              "means.f32": n * views * 16}
    if index is None:
        index_path = directory / "index.json"
        index_path.unlink(missing_ok=True)
        for name, nbytes in shapes.items():
            with open(directory / name, "wb") as f:
                f.truncate(nbytes)
        index = {"format": FORMAT, "root": str(root), "crop": crop, "size": crop, "views": views,
                 "items": [list(x) for x in items], "fingerprints": [None] * n, "crc": [[]] * n,
                 "n_renders": [0] * n, "bad": {}}
    jobs = [(directory, str(root), items[i], i, crop, views, n) for i in todo]
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(workers) as pool:
            results = list(pool.map(_decode_into, jobs, chunksize=max(1, len(jobs) // (8 * workers))))
    else:
        results = [_decode_into(job) for job in jobs]
    for i, message, count, crc in results:
        index["bad"].pop(str(i), None)
        if message is not None:
            index["bad"][str(i)] = message
        index["n_renders"][i], index["crc"][i], index["fingerprints"][i] = count, crc, prints[i]
    for name in shapes:
        with open(directory / name, "rb+") as f:
            os.fsync(f.fileno())
    atomic_write_json(directory / "index.json", index)
