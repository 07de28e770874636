"""The battery every registered model goes through (timm-style): shapes, gradients, dtypes, invariances,
attention, sizes, state dicts and input errors. Small presets, small batches, CPU."""

from __future__ import annotations

import re

import pytest
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file

from volt3d.models import create_model, list_models

MODELS = list_models()
EXPECTED = {"volt", "evolt", "volt_plus", "pix2vox_f", "pix2vox_a", "pix2vox_pp_f", "pix2vox_pp_a", "r2n2",
            "attsets", "vtt"}
# Models whose output must not depend on the order of the views (no positional encoding / set fusion).
PERMUTATION_INVARIANT = {"volt", "evolt", "volt_plus", "attsets", "pix2vox_f", "pix2vox_a", "pix2vox_pp_f",
                         "pix2vox_pp_a", "vtt"}
ORDER_SENSITIVE = {"r2n2"}
WITH_ATTENTION = {"volt", "evolt", "volt_plus"}
# Parameter counts of the paper presets as the papers report them (VolT paper, Table "para"; Pix2Vox-F
# and 3D-R2N2 from their own papers).
PAPER_PARAMS = {"volt": 28.63e6, "evolt": 29.03e6, "volt_plus": 96.76e6, "pix2vox_a": 114.24e6,
                "pix2vox_pp_a": 96.31e6, "pix2vox_f": 7.41e6, "r2n2": 35.97e6}


def build(name: str, seed: int = 0, **overrides) -> torch.nn.Module:
    torch.manual_seed(seed)
    return create_model(name, "small", **overrides)


def views(model: torch.nn.Module, B: int = 2, M: int = 3, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(B, M, 3, model.input_size, model.input_size, generator=g)


def test_registry_holds_every_system():
    assert EXPECTED <= set(MODELS), f"missing from the registry: {sorted(EXPECTED - set(MODELS))}"


@pytest.mark.parametrize("name", MODELS)
def test_output_shape_and_finite_for_any_number_of_views(name):
    model = build(name).eval()
    assert isinstance(model.input_size, int)
    with torch.no_grad():
        for M in (1, 3, 8, 24):
            B = 2 if M == 1 else 1
            out = model(views(model, B=B, M=M))
            assert out.shape == (B, 32, 32, 32), (name, M)
            assert out.dtype == torch.float32 and torch.isfinite(out).all(), (name, M)


@pytest.mark.parametrize("name", MODELS)
def test_backward_reaches_every_trainable_parameter(name):
    model = build(name).train()
    x = views(model, B=2, M=2)
    target = (torch.rand(2, 32, 32, 32, generator=torch.Generator().manual_seed(2)) < 0.1).float()
    F.binary_cross_entropy_with_logits(model(x), target).backward()
    trainable = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    assert trainable
    unreached = [n for n, p in trainable if p.grad is None or not p.grad.abs().sum() > 0]
    assert not unreached, f"{name}: no gradient reaches {unreached[:8]}"
    assert all(torch.isfinite(p.grad).all() for _, p in trainable)


@pytest.mark.parametrize("name", MODELS)
def test_bf16_autocast_forward_follows_fp32(name):
    model = build(name).eval()
    x = views(model, B=1, M=3)
    with torch.no_grad():
        ref = model(x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = model(x)
    assert out.shape == ref.shape and torch.isfinite(out.float()).all()
    err = (out.float() - ref).abs().mean()
    assert err < 0.05 + 0.2 * (ref - ref.mean()).abs().mean(), f"{name}: bf16 mean |Δ| {err:.3g}"


def channels_last_2d(model: torch.nn.Module) -> torch.nn.Module:
    """Channels-last for the 2D layers (``Module.to(memory_format=...)`` refuses 3D convolutions)."""
    for m in model.modules():
        if isinstance(m, torch.nn.Conv2d | torch.nn.BatchNorm2d):
            m.to(memory_format=torch.channels_last)
    return model


@pytest.mark.parametrize("name", MODELS)
def test_channels_last_gives_the_same_output(name):
    model = build(name).eval()
    x = views(model, B=1, M=3)
    # Each view laid out channels-last in memory, as from an (H, W, 3) image stack.
    x_cl = x.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)
    with torch.no_grad():
        ref = model(x)
        torch.testing.assert_close(model(x_cl), ref, atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(channels_last_2d(model)(x_cl), ref, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("name", sorted(PERMUTATION_INVARIANT & set(MODELS)))
def test_permutation_invariance(name):
    model = build(name).eval()
    x = views(model, B=1, M=5)
    perm = torch.tensor([3, 0, 4, 2, 1])
    with torch.no_grad():
        delta = (model(x) - model(x[:, perm])).abs().max().item()
    assert delta < 1e-4, f"{name}: shuffling the views changed the logits by {delta:.3g}"


@pytest.mark.parametrize("name", sorted(ORDER_SENSITIVE & set(MODELS)))
def test_recurrent_fusion_depends_on_view_order(name):
    model = build(name).eval()
    x = views(model, B=1, M=4)
    with torch.no_grad():
        delta = (model(x) - model(x.flip(1))).abs().max().item()
    assert delta > 1e-3, f"{name}: reversing the views changed nothing ({delta:.3g})"


@pytest.mark.parametrize("name", MODELS)
def test_return_attention(name):
    model = build(name).eval()
    B, M = (2, 5) if name in WITH_ATTENTION else (1, 2)
    x = views(model, B=B, M=M)
    with torch.no_grad():
        plain = model(x)
        logits, attn = model(x, return_attention=True)
    torch.testing.assert_close(logits, plain, atol=1e-5, rtol=1e-5)
    assert isinstance(attn, dict)
    if name not in WITH_ATTENTION:
        return
    enc, dec = attn["encoder"], attn["decoder"]
    assert len(enc) == len(model.encoder.blocks) and len(dec) == len(model.decoder.blocks)
    H, N = model.encoder.blocks[0].attn.heads, model.decoder.queries.shape[0]
    for s in enc:
        assert s.shape == (B, H, M, M)
        torch.testing.assert_close(s.sum(-1), torch.ones(B, H, M))
    for s in dec:
        assert s.shape == (B, H, N, M)
        torch.testing.assert_close(s.sum(-1), torch.ones(B, H, N))


@pytest.mark.parametrize("name", sorted(PAPER_PARAMS.keys() & set(MODELS)))
def test_paper_preset_parameter_count(name):
    with torch.device("meta"):
        model = create_model(name, "paper")
    n = sum(p.numel() for p in model.parameters())
    expected = PAPER_PARAMS[name]
    assert abs(n / expected - 1) < 0.03, f"{name}: {n / 1e6:.2f}M parameters, paper {expected / 1e6:.2f}M"
    assert model.input_size == (127 if name in ("r2n2", "attsets") else 224), "the paper's input size"


@pytest.mark.parametrize("name", MODELS)
def test_state_dict_round_trip_through_safetensors(name, tmp_path):
    a, b = build(name, seed=0).eval(), build(name, seed=1).eval()
    x = views(a, B=1, M=2)
    path = tmp_path / "model.safetensors"
    save_file(a.state_dict(), str(path))
    b.load_state_dict(load_file(str(path)))
    with torch.no_grad():
        torch.testing.assert_close(b(x), a(x), atol=0, rtol=0)


@pytest.mark.parametrize("name", MODELS)
def test_clear_errors_for_bad_inputs(name):
    model = build(name).eval()
    S = model.input_size
    # Each bad input, and what the message must name about it (the shape found, or the wrong value).
    bad = {
        "rank 3": (torch.zeros(3, S, S), re.escape(str((3, S, S)))),
        "rank 4": (torch.zeros(2, 3, S, S), re.escape(str((2, 3, S, S)))),
        "channels": (torch.zeros(1, 2, 1, S, S), r"found 1\b"),
        "no views": (torch.zeros(1, 0, 3, S, S), r"M = 0|\(1, 0, 3"),
        "size": (torch.zeros(1, 2, 3, S + 16, S + 16), rf"{S + 16}x{S + 16}|{S + 16}, {S + 16}\)"),
    }
    for what, (x, found) in bad.items():
        with pytest.raises(ValueError, match="expected") as err:
            model(x)
        assert re.search(found, str(err.value)), f"{name} ({what}): message does not name it: {err.value}"


@pytest.mark.parametrize("name", MODELS)
def test_unknown_override_is_refused(name):
    with pytest.raises((KeyError, TypeError, ValueError), match="no_such_key"):
        create_model(name, "small", no_such_key=1)
