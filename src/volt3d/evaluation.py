"""The evaluation protocol (``volt3d evaluate``): the field's, as Pix2Vox and its successors report it.

The threshold is chosen on val and applied to test; IoU (sample-weighted and class mean), the max over
thresholds (labelled, for published numbers only) and F-Score@1 % per number of views and per category.
The loop itself is :func:`volt3d.prediction.predict`.

Under ``torchrun`` each process scores its own block of the objects (``distributed.shard``) and the
per-object scores are gathered, so every rank holds the results of all; rank 0 writes them.

Shapes, once: B objects, M views; probabilities and voxels (B, 32, 32, 32).
"""

from __future__ import annotations

import logging
import multiprocessing
import tempfile
import warnings
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from volt3d import metrics
from volt3d.checkpoint import META, WEIGHTS, load_model, pretrained_name, update_meta
from volt3d.config import apply_overrides
from volt3d.data.batching import make_loader
from volt3d.data.r2n2 import (
    ShapeNetR2N2,
    load_split,
    rendering_dir,
    rendering_names,
    resolve_split_file,
    split_items,
)
from volt3d.data.transforms import Preprocess, PreprocessConfig
from volt3d.distributed import DistInfo, gather, setup_distributed, shard
from volt3d.fileio import atomic_write_json, check_output_dir
from volt3d.prediction import predict

logger = logging.getLogger(__name__)

EVAL_VIEWS = (1, 2, 3, 4, 5, 8, 12, 16, 20, 24)


def _fscores(pool: ProcessPoolExecutor | None, probs: np.ndarray, voxels: np.ndarray, threshold: float):
    pred, gt = probs >= threshold, voxels > 0.5
    if pool is None:
        return metrics.fscore_batch(pred, gt)
    return pool.submit(metrics.fscore_batch, pred, gt)


def _check_views(root: str | Path, item: tuple[str, str], views: Sequence[int],
                 flag: str = "--views") -> None:
    """ValueError naming ``flag`` (``--views``, ``--val-views``) when the objects, judged by ``item``, have
    fewer renderings than ``max(views)``."""
    directory = rendering_dir(root, *item)
    available = len(rendering_names(directory))
    if max(views) > available:
        raise ValueError(f"{flag} {max(views)} requested, but objects have {available} renderings "
                         f"(e.g. {directory}); choose {flag} up to {available}")


def _check_val_views(val_views) -> None:
    if val_views is not None and (isinstance(val_views, bool) or not isinstance(val_views, int)
                                  or val_views < 1):
        raise ValueError(f"val_views (--val-views) must be an integer >= 1, found {val_views!r}")


def evaluate(checkpoint: str | Path, data_root: str | Path, split_file: str | Path | None = None,
             views: Sequence[int] = EVAL_VIEWS, out: str | Path | None = None, *,
             val_views: int | None = None, thresholds: Sequence[float] = metrics.THRESHOLDS,
             categories: Sequence[str] | None = None,
             batch_size: int = 8, num_workers: int = 2, device: str = "auto", bf16: bool = False,
             fscore_max_objects: int | None = None, fscore_workers: int = 2, progress: bool = True,
             store_threshold: bool = False) -> dict:
    """The field's protocol on the test split of ``data_root``; writes ``results.json`` and ``results.md``
    to ``out`` (default: ``RUN/eval`` for a checkpoint inside ``RUN/checkpoints``), checked writable before
    anything is evaluated, and returns the results.

    1. Threshold on val: the sample-weighted mean val IoU at each of ``thresholds`` with ``val_views``
       views (default max(views)); the argmax is the threshold. Without val objects: the one threshold
       of ``thresholds`` where one is given (e.g. one chosen on another set's val), else the checkpoint's
       (a RuntimeWarning). The checkpoint is left as it is unless
       ``store_threshold`` (``--store-threshold``), which writes it into the checkpoint's ``meta.json``
       (what ``volt3d reconstruct`` and the app apply) and logs the change.
    2. Test, for each M in ``views``, the first M renderings of each object: IoU at the val threshold
       (sample-weighted mean, the Pix2Vox-family number, and class mean), the max over thresholds of the
       sample-weighted test IoU (labelled: it peeks at test, for comparison with published numbers only),
       F-Score@1 % at the val threshold (``metrics.fscore``; in ``fscore_workers`` processes, on the first
       ``fscore_max_objects`` test objects if given), all per category too.

    Under ``torchrun``, each process evaluates its block of the objects; every process returns the
    whole results, rank 0 alone writes them. ``progress``: progress bars (rank 0).
    """
    info = setup_distributed(device)
    if info.main:
        _check_out(Path(out) if out is not None else eval_dir(checkpoint))
    _check_val_views(val_views)
    model, meta = load_model(checkpoint, map_location=info.device)
    views = sorted({int(v) for v in views})
    if not views or views[0] < 1:
        raise ValueError(f"views must be positive view counts, found {views}")
    pre = apply_overrides(PreprocessConfig(input_size=model.input_size), dict(meta.get("preprocess") or {}))
    split_file = resolve_split_file(data_root, split_file)
    entries = load_split(split_file)
    names = {e["taxonomy_id"]: e["taxonomy_name"] for e in entries}
    common = dict(root=data_root, split_file=split_file, categories=categories,
                  preprocess=Preprocess(pre, train=False), view_selection="first")
    loader_kw = dict(batch_size=batch_size, num_workers=num_workers, device=info.device, persistent=False)
    run_kw = dict(info=info, bf16=bf16)

    val_views = views[-1] if val_views is None else val_views
    test_items = split_items(entries, "test", categories)
    if test_items:  # every view count is checked before the val pass, not after it
        _check_views(data_root, test_items[0], views)
    threshold, source, val_iou = float(meta.get("threshold", 0.3)), "checkpoint", {}
    if split_items(entries, "val", categories):
        threshold, val_iou = _val_threshold(model, ShapeNetR2N2(split="val", n_views=val_views, **common),
                                            val_views, thresholds, loader_kw, run_kw, progress)
        source = "val"
    elif len(thresholds) == 1:  # one threshold given and no val to choose with: that one
        threshold, source = float(thresholds[0]), "given"
    else:
        warnings.warn(f"no val objects in {split_file or 'the packaged split'}; using the checkpoint's "
                      f"threshold {threshold}", RuntimeWarning, stacklevel=2)
    eval_t = list(thresholds) + ([threshold] if threshold not in thresholds else [])

    ctx = multiprocessing.get_context("fork") if "fork" in multiprocessing.get_all_start_methods() else None
    pool = ProcessPoolExecutor(fscore_workers, mp_context=ctx) if fscore_workers > 1 and ctx else None
    per_view = {}
    try:
        for m in views:
            per_view[str(m)] = _test_at(model, ShapeNetR2N2(split="test", n_views=m, **common), m, eval_t,
                                        thresholds, threshold, names, pool, fscore_max_objects, loader_kw,
                                        run_kw, progress)
    finally:
        if pool is not None:
            pool.shutdown()

    results = {"model": meta["model"], "checkpoint": str(checkpoint), "threshold": threshold,
               "threshold_source": source, "thresholds": list(thresholds), "val_views": val_views,
               "val_iou": val_iou, "data_root": str(data_root), "per_view": per_view}
    if info.main:
        _write(results, checkpoint, meta, out, store_threshold)
    return results


def _val_threshold(model, val_set: ShapeNetR2N2, val_views: int, thresholds: Sequence[float], loader_kw: dict,
                   run_kw: dict, progress: bool) -> tuple[float, dict[str, float]]:
    """The threshold of the best sample-weighted mean val IoU at ``val_views`` views, and the mean val IoU
    at each of ``thresholds``."""
    info = run_kw["info"]
    _check_views(val_set.root, val_set.items[0], [val_views], "--val-views")
    mine = shard(len(val_set), info.rank, info.world)
    ious = [metrics.iou_batch(p, v, thresholds) for p, v, _ in
            predict(model, make_loader(val_set, indices=mine, **loader_kw), **run_kw,
                    progress=f"val @{val_views} views" if progress else None)]
    ious = _gathered(info, ious, (0, len(thresholds)))
    val_iou = {str(t): float(x) for t, x in zip(thresholds, ious.mean(0), strict=True)}
    return metrics.choose_threshold(ious, thresholds), val_iou


def _test_at(model, test_set: ShapeNetR2N2, m: int, eval_t: list[float], thresholds: Sequence[float],
             threshold: float, names: dict[str, str], pool: ProcessPoolExecutor | None,
             fscore_max_objects: int | None, loader_kw: dict, run_kw: dict, progress: bool) -> dict:
    """The test results from the first ``m`` renderings of each object: IoU at ``threshold`` (sample-weighted
    and class mean) and at each of ``thresholds``, F-Score@1 % at ``threshold``, per category too."""
    info = run_kw["info"]
    ti, nt = eval_t.index(threshold), len(thresholds)
    _check_views(test_set.root, test_set.items[0], [m])
    mine = shard(len(test_set), info.rank, info.world)
    ious, fs, tax = [], [], []
    for p, v, t in predict(model, make_loader(test_set, indices=mine, **loader_kw), **run_kw,
                           progress=f"test @{m} views" if progress else None):
        ious.append(metrics.iou_batch(p, v, eval_t))
        first = mine.start + len(tax)  # index of p[0] among all test objects
        keep = len(p) if fscore_max_objects is None else max(0, fscore_max_objects - first)
        if keep:
            fs.append(_fscores(pool, p[:keep].numpy(), v[:keep].numpy(), threshold))
        tax += t
    ious = _gathered(info, ious, (0, len(eval_t)))
    fs = _gathered(info, [f.result() if hasattr(f, "result") else f for f in fs], (0,))
    tax = [t for part in gather(info, tax) for t in part]
    s_iou = metrics.summarize(ious[:, ti], tax)
    s_f = metrics.summarize(fs, tax[: len(fs)]) if len(fs) else {"overall": None, "class_mean": None,
                                                                 "per_category": {}}
    mean_t = ious[:, :nt].mean(0)
    r = {
        "n": len(tax), "iou": s_iou["overall"], "iou_class_mean": s_iou["class_mean"],
        "iou_max_over_thresholds": float(mean_t.max()),
        "iou_per_threshold": {str(t): float(x) for t, x in zip(thresholds, mean_t, strict=True)},
        "fscore": s_f["overall"], "fscore_class_mean": s_f["class_mean"], "fscore_n": len(fs),
        "per_category": {c: {"name": names.get(c, c), "n": d["n"], "iou": d["mean"],
                             "fscore": s_f["per_category"].get(c, {}).get("mean")}
                         for c, d in s_iou["per_category"].items()}}
    if info.main:
        fscore = "none" if r["fscore"] is None else f"{r['fscore']:.4f}"
        logger.info(f"views {m:>2}: IoU {r['iou']:.4f} (class mean {r['iou_class_mean']:.4f}, "
                    f"max over thresholds {r['iou_max_over_thresholds']:.4f}), F-Score@1% {fscore}")
    return r


def _check_out(out: Path) -> None:
    """Refuse an ``out`` that cannot take results.json before the evaluation rather than after it: a file on
    the way to it, or a directory where this process cannot create a file (read-only, no permission).
    Leaves nothing behind."""
    check_output_dir(out, "--out")
    existing = next(p for p in (out, *out.parents) if p.exists())
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as e:
        raise PermissionError(f"--out {out}: cannot write the results there ({existing}: "
                              f"{e.strerror or e}); choose another --out") from None


def _write(results: dict, checkpoint: str | Path, meta: dict, out: str | Path | None,
           store_threshold: bool) -> None:
    """Write ``results.json`` and ``results.md`` to ``out`` (default :func:`eval_dir`); then, with
    ``store_threshold``, the val threshold into the checkpoint (a shipped model is never rewritten)."""
    out = Path(out) if out is not None else eval_dir(checkpoint)
    atomic_write_json(out / "results.json", results)
    from volt3d.report import results_tables

    (out / "results.md").write_text(results_tables(results) + "\n")
    chosen, kept = results["threshold"], meta.get("threshold")
    shipped = pretrained_name(checkpoint) is not None
    if results["threshold_source"] != "val":
        return
    if not store_threshold or shipped:
        if chosen != kept:
            logger.info(f"{checkpoint}: its meta.json keeps threshold {kept}; val chose {chosen} at "
                        f"{results['val_views']} views" + (" (a shipped model is never rewritten)" if shipped
                                                           else " (--store-threshold writes it there)"))
        return
    try:
        update_meta(checkpoint, threshold=chosen, threshold_source="val",
                    metrics={**meta.get("metrics", {}), "val_iou": results["val_iou"],
                             "val_views": results["val_views"]})
    except FileNotFoundError as e:  # a legacy .pth with its meta inside: nothing to update
        warnings.warn(f"threshold not stored: {e}", RuntimeWarning, stacklevel=3)
        return
    logger.info(f"{checkpoint}: stored threshold {chosen} (chosen on val at {results['val_views']} views; "
                f"was {kept}) in its meta.json (--store-threshold)")


def _gathered(info: DistInfo, parts: list[np.ndarray], empty: tuple[int, ...]) -> np.ndarray:
    """This rank's per-object arrays, concatenated, then gathered from every rank in rank order."""
    mine = np.concatenate(parts) if parts else np.zeros(empty)
    return np.concatenate(gather(info, mine))


def eval_dir(checkpoint: str | Path) -> Path:
    """Where :func:`evaluate` writes by default: ``RUN/eval`` for a checkpoint of run directory RUN."""
    name = pretrained_name(checkpoint)
    if name is not None:
        return Path("runs") / "pretrained" / name / "eval"
    p = Path(checkpoint).resolve()
    if p.is_file() and p.name in (WEIGHTS, META):  # a file of a checkpoint directory: the directory
        p = p.parent
    if (p / "checkpoints").is_dir():
        return p / "eval"
    if p.parent.name == "checkpoints":
        return p.parent.parent / "eval"
    return (p if p.is_dir() else p.parent) / "eval"
