"""The data of a training run, from its config: the splits checked on disk, the order of the batches, the
pre-decoded store (built or brought up to date first) and the loaders.

``store`` (TrainConfig): ``auto`` keeps the store in ``.volt3d-store`` beside the run directory (shared by
the runs there, and by every dataset: a store's folder name hashes its root and objects); a path puts it
there; ``off`` decodes
PNGs per sample instead (:class:`volt3d.data.batching.KeyedSamples`), as the evaluation protocol does.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import torch

from volt3d.data.batching import EvalBatches, KeyedSamples, StoreBatches, TrainBatches, make_loader
from volt3d.data.r2n2 import (
    ShapeNetR2N2,
    load_split,
    rendering_dir,
    rendering_names,
    resolve_split_file,
    split_items,
)
from volt3d.data.store import open_store
from volt3d.data.transforms import Preprocess, PreprocessConfig
from volt3d.distributed import DistInfo
from volt3d.domains import ConfigError
from volt3d.recipe import TrainConfig


@dataclasses.dataclass
class TrainingData:
    """The loaders of a run: ``loader`` yields training batches in ``sampler``'s order; ``val_loader`` is
    None without val objects."""

    sampler: TrainBatches
    loader: torch.utils.data.DataLoader
    val_loader: torch.utils.data.DataLoader | None


def split_data(cfg: TrainConfig, info: DistInfo, pre: PreprocessConfig
               ) -> tuple[ShapeNetR2N2, ShapeNetR2N2 | None, TrainBatches]:
    """The train and val splits of ``cfg`` (their objects checked on disk: :class:`ShapeNetR2N2` names what
    is missing; their renderings against the views ``cfg`` asks, :func:`check_views`) and the order of the
    training batches; before anything is written."""
    split_file = resolve_split_file(cfg.data_root, cfg.split_file)
    common = dict(root=cfg.data_root, split_file=split_file, categories=cfg.categories, seed=cfg.seed,
                  cache_dir=cfg.cache_dir)
    train_views = cfg.n_views_range[1] if cfg.n_views_range else cfg.n_views
    train_set = ShapeNetR2N2(split="train", n_views=train_views, view_selection="random",
                             preprocess=Preprocess(pre, train=True), **common)
    check_views(train_set, "n_views_range" if cfg.n_views_range else "n_views", train_views,
                list(cfg.n_views_range) if cfg.n_views_range else cfg.n_views)
    val_set = None
    if split_items(load_split(split_file), "val", cfg.categories):
        val_set = ShapeNetR2N2(split="val", n_views=cfg.val_views, view_selection="first",
                               preprocess=Preprocess(pre, train=False), **common)
        check_views(val_set, "val_views", cfg.val_views, cfg.val_views)
    elif info.main:
        warnings.warn(f"no val objects in {split_file or 'the packaged split'}: no validation, no best "
                      "checkpoint", RuntimeWarning, stacklevel=3)
    sampler = TrainBatches(len(train_set), cfg.batch_size, n_views=cfg.n_views,
                           n_views_range=cfg.n_views_range,
                           accum=cfg.grad_accum, rank=info.rank, world=info.world, seed=cfg.seed)
    return train_set, val_set, sampler


def check_views(dataset: ShapeNetR2N2, key: str, views: int, found) -> None:
    """Refuse the config key ``key`` (value ``found``) asking ``views`` views per object where the first
    object of a category of ``dataset`` has fewer renderings: ConfigError naming the key, the count and the
    folder, before training rather than at its first step or validation. One object per category: an
    object with fewer renderings than the rest of its category is skipped as unreadable, naming it."""
    firsts = dict(reversed(dataset.items))  # taxonomy id -> its first model id
    folders = [rendering_dir(dataset.root, t, m) for t, m in firsts.items()]
    counts = [(len(rendering_names(d)), d) for d in folders]
    have, where = min(counts, key=lambda c: c[0])
    if views > have:
        raise ConfigError(key, f"at most {have} views: the {dataset.split} objects have {have} renderings "
                               f"(e.g. {where})", found)


def training_data(cfg: TrainConfig, info: DistInfo, pre: PreprocessConfig, splits, run: Path) -> TrainingData:
    """The loaders of the ``splits`` (:func:`split_data`): from the store (built or brought up to date
    first) or, with ``store=off``, decoded per sample."""
    train_set, val_set, sampler = splits
    loader = dict(device=info.device, num_workers=cfg.num_workers)
    val_idx = list(range(len(val_set)))[: cfg.val_max_objects][info.rank :: info.world] if val_set else []
    if cfg.store == "off":
        return TrainingData(sampler, make_loader(KeyedSamples(train_set), batch_sampler=sampler, **loader),
                            make_loader(KeyedSamples(val_set), indices=val_idx, batch_size=cfg.batch_size,
                                        **loader) if val_set else None)
    parent = Path(cfg.store) if cfg.store != "auto" else store_parent(run)
    build = dict(crop=pre.crop_size, workers=max(1, cfg.num_workers))
    train_data = StoreBatches(open_store(parent, cfg.data_root, train_set.items, **build), pre, train=True,
                              view_selection="random", seed=cfg.seed)
    val_loader = None
    if val_set is not None:
        val_data = StoreBatches(open_store(parent, cfg.data_root, val_set.items, **build), pre, train=False,
                                view_selection="first", seed=cfg.seed)
        batches = EvalBatches(val_idx, cfg.batch_size, cfg.val_views)
        val_loader = make_loader(val_data, sampler=batches, **loader)
    return TrainingData(sampler, make_loader(train_data, sampler=sampler, **loader), val_loader)


def store_parent(run: Path) -> Path:
    """``store=auto``: ``.volt3d-store`` beside the run directory (``runs/.volt3d-store`` for ``runs/NAME``),
    shared by the runs there; the data root is left untouched (its files and checksums stay the user's)."""
    return Path(run).absolute().parent / ".volt3d-store"
