import math

import pytest
import torch

from volt3d.losses import bce_dice_loss, bce_loss, dice_loss, get_loss


def _pair(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    logits = torch.randn(3, 32, 32, 32, generator=g) * 2
    target = (torch.rand(3, 32, 32, 32, generator=g) < 0.1).float()
    return logits, target


def test_bce_matches_its_definition():
    logits, target = _pair()
    p = torch.sigmoid(logits.double())
    expected = -(target * p.log() + (1 - target) * (1 - p).log()).mean()
    assert bce_loss(logits, target).item() == pytest.approx(expected.item(), rel=1e-5)


def test_bce_is_stable_for_saturated_logits():
    target = torch.tensor([[1.0, 0.0]])
    assert bce_loss(torch.tensor([[200.0, -200.0]]), target).item() == pytest.approx(0.0, abs=1e-12)
    wrong = bce_loss(torch.tensor([[-200.0, 200.0]]), target)
    assert torch.isfinite(wrong) and wrong.item() == pytest.approx(200.0, rel=1e-4)


def test_bce_at_the_prior_is_the_target_entropy():
    target = torch.zeros(2, 100)
    target[:, :5] = 1
    prior = 0.05
    logits = torch.full_like(target, math.log(prior / (1 - prior)))
    entropy = -(prior * math.log(prior) + (1 - prior) * math.log(1 - prior))
    assert bce_loss(logits, target).item() == pytest.approx(entropy, rel=1e-5)


def test_dice_extremes():
    _, target = _pair(1)
    perfect = torch.where(target > 0, 50.0, -50.0)
    assert dice_loss(perfect, target).item() == pytest.approx(0.0, abs=1e-4)
    assert dice_loss(-perfect, target).item() == pytest.approx(1.0, abs=1e-3)
    empty = torch.zeros(2, 8, 8, 8)
    assert dice_loss(torch.full_like(empty, -50.0), empty).item() == pytest.approx(0.0, abs=1e-6)


def test_dice_is_per_object_mean():
    logits, target = _pair(2)
    each = torch.stack([dice_loss(logits[i:i + 1], target[i:i + 1]) for i in range(3)])
    assert dice_loss(logits, target).item() == pytest.approx(each.mean().item(), rel=1e-6)


def test_sum_and_registry():
    logits, target = _pair(3)
    total = bce_dice_loss(logits, target, dice_weight=0.5)
    assert total.item() == pytest.approx((bce_loss(logits, target) + 0.5 * dice_loss(logits, target)).item())
    assert get_loss("bce+dice") is bce_dice_loss
    with pytest.raises(ValueError, match="unknown loss 'focal'"):
        get_loss("focal")


def test_bf16_logits_give_float32_loss_and_gradients():
    logits, target = _pair(4)
    logits = logits.bfloat16().requires_grad_()
    loss = bce_dice_loss(logits, target)
    assert loss.dtype == torch.float32
    loss.backward()
    assert logits.grad is not None and torch.isfinite(logits.grad.float()).all()


def test_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match=r"\(2, 32, 32, 32\) and \(2, 32, 32\)"):
        bce_loss(torch.zeros(2, 32, 32, 32), torch.zeros(2, 32, 32))
