"""Losses on occupancy logits: voxel-wise binary cross-entropy (the field's loss), Dice, and their sum.

All take ``logits`` and ``target`` of the same shape (B, 32, 32, 32) (any shape with a leading batch
dimension works), ``target`` in {0, 1} (soft targets in [0, 1] are accepted), and return a scalar
averaged over the batch. They compute in float32 whatever the autocast dtype of the logits.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F


def _check(logits: torch.Tensor, target: torch.Tensor) -> None:
    if logits.shape != target.shape:
        raise ValueError(f"loss: logits and target must have the same shape, found {tuple(logits.shape)} "
                         f"and {tuple(target.shape)}")
    if logits.dim() < 2:
        raise ValueError(f"loss: expected (B, ...) with a batch dimension, found shape {tuple(logits.shape)}")


def bce_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean over voxels and objects of -[t log σ(z) + (1 - t) log(1 - σ(z))], computed stably from z."""
    _check(logits, target)
    return F.binary_cross_entropy_with_logits(logits.float(), target.float())


def dice_loss(logits: torch.Tensor, target: torch.Tensor, *, smooth: float = 1.0) -> torch.Tensor:
    """Soft Dice, 1 - (2 Σ p t + ε) / (Σ p + Σ t + ε) per object with p = σ(z), averaged over objects.

    ``smooth`` = ε keeps an empty target with an empty prediction at loss 0 instead of 0/0.
    """
    _check(logits, target)
    p = torch.sigmoid(logits.float()).flatten(1)
    t = target.float().flatten(1)
    dice = (2.0 * (p * t).sum(1) + smooth) / (p.sum(1) + t.sum(1) + smooth)
    return (1.0 - dice).mean()


def bce_dice_loss(logits: torch.Tensor, target: torch.Tensor, *, dice_weight: float = 1.0) -> torch.Tensor:
    """BCE + ``dice_weight`` · Dice: BCE gives every voxel a gradient, Dice weighs the rare occupied ones."""
    return bce_loss(logits, target) + dice_weight * dice_loss(logits, target)


LOSSES: dict[str, Callable[[torch.Tensor, torch.Tensor], torch.Tensor]] = {
    "bce": bce_loss,
    "dice": dice_loss,
    "bce+dice": bce_dice_loss,
}


def get_loss(name: str) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """The loss function called ``name``: ``bce``, ``dice`` or ``bce+dice``."""
    if name not in LOSSES:
        raise ValueError(f"unknown loss {name!r}; expected one of {', '.join(LOSSES)}")
    return LOSSES[name]
