"""Batches for training and validation: which objects and how many views each step, and the DataLoader.

- :class:`TrainBatches`: the order of one rank's training batches (DistributedSampler's), one view count
  M per optimiser step, resumable in the middle of an epoch.
- :class:`StoreBatches`: a batch from the pre-decoded store (:mod:`volt3d.data.store`): uint8 views and
  each object's augmentation draws (:mod:`volt3d.data.augment`), which the training step applies on its
  device in one pass. What a DataLoader worker does per batch is a gather and a few scalar draws.
- :class:`KeyedSamples`: the same keys on a :class:`volt3d.data.r2n2.ShapeNetR2N2` (PNG decoding and
  ``Preprocess`` per sample): the path of ``store=off`` and of the evaluation protocol.

Both replace an object that cannot be read (a corrupt, truncated or missing render or voxel file, too few
renders) by the next readable object of the split, the same one on every run and resume; a batch's
``skipped`` holds one message per object replaced, which the trainer logs and counts against
``max_bad_samples``. Draws are keyed on (seed, epoch, object), so they do not depend on which worker
loads a batch, or on how many there are.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np
import torch

from volt3d.data import augment
from volt3d.data.r2n2 import ShapeNetR2N2
from volt3d.data.store import RenderStore
from volt3d.data.transforms import PreprocessConfig

MAX_REPLACEMENTS = 16  # unreadable objects in a row before a batch gives up


class BadDataError(ValueError):
    """More unreadable samples than ``max_bad_samples``, or too many in a row to fill a batch."""


_MASK = (1 << 64) - 1


def key_seed(*key: int) -> int:
    """A 63-bit seed for the integer ``key``: each part folded in by splitmix64's finaliser, so nearby keys
    give unrelated streams (what SeedSequence does, at a fiftieth of its cost: one is drawn per object)."""
    h = 0x9E3779B97F4A7C15
    for k in key:
        h = (h ^ (int(k) & _MASK)) * 0xBF58476D1CE4E5B9 & _MASK
        h = (h ^ (h >> 31)) * 0x94D049BB133111EB & _MASK
        h ^= h >> 29
    return h >> 1


def generator(*key: int) -> torch.Generator:
    return torch.Generator().manual_seed(key_seed(*key))


class TrainBatches(torch.utils.data.Sampler):
    """Batches of ``(index, M, epoch)`` keys for one rank.

    The order is DistributedSampler's (a permutation keyed on (seed, epoch); rank r takes positions
    r, r + W, ...; the tail that does not fill every rank's batches is dropped), so one process with
    batch W·b sees the same objects per step as W processes with batch b. M is one count per optimiser
    step, keyed on (seed, epoch, step), shared by ranks and accumulated micro-batches. ``set_epoch(e,
    skip)`` starts epoch e at batch ``skip``: how a resumed run continues in the middle of an epoch.
    """

    def __init__(self, n_items: int, batch_size: int, *, n_views: int, n_views_range: tuple[int, int] | None,
                 accum: int = 1, rank: int = 0, world: int = 1, seed: int = 0):
        self.n_items, self.batch_size, self.accum = n_items, batch_size, accum
        self.n_views, self.n_views_range = n_views, n_views_range
        self.rank, self.world, self.seed = rank, world, seed
        self.epoch, self.skip = 0, 0
        self.batches = (n_items // world) // batch_size // accum * accum
        if self.batches == 0:
            raise ValueError(f"{n_items} training objects cannot fill one step of batch_size {batch_size} × "
                             f"grad_accum {accum} × {world} processes; lower batch_size")

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        self.epoch, self.skip = int(epoch), int(skip)

    def view_count(self, step_in_epoch: int) -> int:
        if self.n_views_range is None:
            return self.n_views
        lo, hi = self.n_views_range
        g = generator(self.seed, self.epoch, step_in_epoch, 7)
        return int(torch.randint(lo, hi + 1, (), generator=g))

    def __len__(self) -> int:
        return max(0, self.batches - self.skip)

    def __iter__(self) -> Iterator[list[tuple[int, int, int]]]:
        g = generator(self.seed, self.epoch, 3)
        used = (self.n_items // self.world) * self.world
        order = torch.randperm(self.n_items, generator=g)[self.rank : used : self.world].tolist()
        for b in range(self.skip, self.batches):
            m = self.view_count(b // self.accum)
            yield [(i, m, self.epoch) for i in order[b * self.batch_size : (b + 1) * self.batch_size]]


class EvalBatches(torch.utils.data.Sampler):
    """Batches of ``(index, M, 0)`` keys over ``indices`` in order: validation's first-M views."""

    def __init__(self, indices: Sequence[int], batch_size: int, n_views: int):
        self.indices, self.batch_size, self.n_views = list(indices), batch_size, n_views

    def __len__(self) -> int:
        return -(-len(self.indices) // self.batch_size)

    def __iter__(self) -> Iterator[list[tuple[int, int, int]]]:
        for b in range(0, len(self.indices), self.batch_size):
            yield [(i, self.n_views, 0) for i in self.indices[b : b + self.batch_size]]


def _first_readable(n: int, index: int, read) -> tuple[int, object, list[str]]:
    """(j, read(j), messages): the first object from ``index`` on that ``read`` does not refuse."""
    skipped: list[str] = []
    for k in range(min(n, MAX_REPLACEMENTS)):
        j = (index + k) % n
        try:
            return j, read(j), skipped
        except (ValueError, OSError) as e:
            named = isinstance(e, OSError) and e.filename and e.strerror
            skipped.append(f"{e.filename}: {e.strerror}" if named else " ".join(str(e).split()))
    raise BadDataError(f"{len(skipped)} objects in a row could not be read, the first: {skipped[0]}")


class StoreBatches(torch.utils.data.Dataset):
    """``dataset[keys]`` for a list of ``(index, M, epoch)`` keys: one batch, as a dict of ``views`` uint8
    (B, M, 4, S, S), ``params`` (:func:`volt3d.data.augment.collate`), ``voxels`` uint8 (B, 32, 32, 32),
    ``taxonomy_id``, ``model_id`` and ``skipped`` (lists of B). Use with ``DataLoader(batch_size=None,
    sampler=TrainBatches(...))``. ``view_selection``: "random" (a subset keyed on (seed, epoch, index)) or
    "first" (the evaluation protocol)."""

    def __init__(self, store: RenderStore, preprocess: PreprocessConfig, *, train: bool, view_selection: str,
                 seed: int = 0):
        self.store, self.cfg, self.train = store, preprocess, train
        self.view_selection, self.seed = view_selection, seed

    def __len__(self) -> int:
        return len(self.store)

    def _read(self, j: int, m: int, epoch: int):
        message = self.store.bad(j)
        if message is not None:
            raise ValueError(message)
        n = self.store.n_renders(j)
        if m > n:
            t, model_id = self.store.items[j]
            raise ValueError(f"{t}/{model_id}: {m} views requested, only {n} renderings available")
        g = generator(self.seed, epoch, j, 0)
        ids = torch.arange(m) if self.view_selection == "first" else torch.randperm(n, generator=g)[:m]
        ids = ids.numpy()
        views = self.store.views(j, ids)
        d = augment.draw(self.cfg, self.train, self.store.size, g)
        if d.flip:
            views = views[..., ::-1]
        return views, d, self.store.means(j, ids), self.store.voxels(j)

    def __getitem__(self, keys: list[tuple[int, int, int]]) -> dict:
        n = len(self.store)
        found = [_first_readable(n, i, lambda j, m=m, e=e: self._read(j, m, e)) for i, m, e in keys]
        indices, reads, skipped = zip(*found, strict=True)
        views, draws, means, voxels = zip(*reads, strict=True)
        items = [self.store.items[j] for j in indices]
        return {"views": torch.from_numpy(np.stack(views)),
                "params": augment.collate(self.cfg, list(draws), np.stack(means)),
                "voxels": torch.from_numpy(np.stack(voxels)),
                "taxonomy_id": [t for t, _ in items], "model_id": [m for _, m in items],
                "skipped": ["\n".join(lines) for lines in skipped]}


class KeyedSamples(torch.utils.data.Dataset):
    """Passes ``(index, M, epoch)`` keys (or plain indices) to a ShapeNetR2N2, so that its draws (view
    subsets, augmentations, keyed on (seed, epoch, index)) follow the epoch inside persistent workers too;
    an unreadable sample is replaced (module docstring) and its ``skipped`` names it ("" when none)."""

    def __init__(self, dataset: ShapeNetR2N2):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: int | tuple[int, int, int]) -> dict:
        index, rest = (key[0], key[1:]) if isinstance(key, tuple) else (key, ())
        if rest:
            self.dataset.set_epoch(rest[1])
        _, sample, skipped = _first_readable(len(self.dataset), index,
                                             lambda j: self.dataset[(j, rest[0]) if rest else j])
        sample["skipped"] = "\n".join(skipped)
        return sample


def make_loader(dataset, *, device: torch.device, num_workers: int, sampler=None, batch_sampler=None,
                batch_size: int = 1, indices: Sequence[int] | None = None,
                persistent: bool = True) -> torch.utils.data.DataLoader:
    """A DataLoader over ``dataset``: whole batches from ``sampler`` (a :class:`StoreBatches` dataset), keys
    batched by ``batch_sampler``, or ``indices`` in batches of ``batch_size``. Workers run at a lower
    priority than training (:func:`volt3d.threads.loader_worker_init`) and prefetch 4 batches each."""
    from volt3d.threads import loader_worker_init

    kwargs = dict(num_workers=num_workers, pin_memory=device.type == "cuda",
                  worker_init_fn=loader_worker_init,
                  generator=torch.Generator(),  # keep the loader from drawing on the global RNG
                  persistent_workers=persistent and num_workers > 0)
    if num_workers > 0:
        kwargs["prefetch_factor"] = 4
    if sampler is not None:
        return torch.utils.data.DataLoader(dataset, sampler=sampler, batch_size=None, **kwargs)
    if batch_sampler is not None:
        return torch.utils.data.DataLoader(dataset, batch_sampler=batch_sampler, **kwargs)
    return torch.utils.data.DataLoader(dataset, batch_size=batch_size,
                                       sampler=list(indices) if indices is not None else None, **kwargs)
