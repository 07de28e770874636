"""Predictions over a loader: :func:`predict` (occupancy probabilities, batch by batch) and :func:`validate`
(the val IoU of training). The evaluation protocol (:mod:`volt3d.evaluation`) and the trainer
(:mod:`volt3d.engine`) both call them.

Shapes, once: B objects, M views, S side; images (B, M, 3, S, S), probabilities and voxels (B, 32, 32, 32).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence

import torch
import torch.nn as nn
from tqdm.auto import tqdm

from volt3d import metrics
from volt3d.distributed import DistInfo, all_reduce
from volt3d.fast import channels_last_views

Inputs = Callable[[dict], tuple[torch.Tensor, torch.Tensor]]


def image_inputs(info: DistInfo, channels_last: bool) -> Inputs:
    """(images, voxels) on the device, from a batch of ready ``images`` (PNG-decoded samples)."""

    def inputs(batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        images = batch["images"].to(info.device, non_blocking=True)
        if channels_last:
            images = channels_last_views(images)
        return images, batch["voxels"].to(info.device, non_blocking=True).float()

    return inputs


def _report_skipped(batch: dict, on_bad: Callable[[list[str]], None] | None) -> None:
    if on_bad is not None and any(batch.get("skipped", ())):
        on_bad([line for text in batch["skipped"] for line in text.splitlines() if line])


@torch.no_grad()
def predict(model: nn.Module, loader, *, info: DistInfo, bf16: bool = False, channels_last: bool = False,
            inputs: Inputs | None = None, progress: str | None = None,
            on_bad: Callable[[list[str]], None] | None = None,
            ) -> Iterator[tuple[torch.Tensor, torch.Tensor, list[str]]]:
    """Occupancy probabilities of each batch: yields ``(probs (B, 32, 32, 32) float32, voxels, taxonomy ids)``
    on the CPU. The sigmoid lives here, at the edge; models return logits. ``inputs`` maps a batch to
    (images, voxels) on the device (default: its ``images``); ``on_bad`` gets the ``skipped`` messages of
    the batches that replaced unreadable objects."""
    model.eval()
    inputs = inputs or image_inputs(info, channels_last)
    autocast = torch.autocast(info.device.type, dtype=torch.bfloat16, enabled=bf16)
    for batch in tqdm(loader, desc=progress, disable=progress is None or not info.main, leave=False):
        _report_skipped(batch, on_bad)
        images, voxels = inputs(batch)
        with autocast:
            logits = model(images)
        yield torch.sigmoid(logits.float()).cpu(), voxels.cpu(), list(batch["taxonomy_id"])


def validate(model: nn.Module, loader, *, thresholds: Sequence[float], info: DistInfo, bf16: bool = False,
             channels_last: bool = False, inputs: Inputs | None = None,
             on_bad: Callable[[list[str]], None] | None = None) -> dict[str, float]:
    """Sample-weighted mean IoU at each threshold over the (rank-sharded) loader: {"0.3": iou, ...}."""
    sums, n = torch.zeros(len(thresholds), dtype=torch.float64), torch.zeros((), dtype=torch.float64)
    for probs, voxels, _ in predict(model, loader, info=info, bf16=bf16, channels_last=channels_last,
                                    inputs=inputs, on_bad=on_bad):
        sums += torch.from_numpy(metrics.iou_batch(probs, voxels, thresholds).sum(0))
        n += len(probs)
    sums, n = all_reduce(info, sums), all_reduce(info, n)
    return {str(t): float(s / max(float(n), 1.0)) for t, s in zip(thresholds, sums, strict=True)}
