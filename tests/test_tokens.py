"""VTT (volt3d.models.tokens): its options, its attention, and where its conv head puts each query cell.
The battery of tests/test_models.py covers it as every other registered model."""

from __future__ import annotations

import pytest
import torch

from volt3d.models import create_model
from volt3d.models.tokens import ConvHead, ViewPool


def _views(B: int, M: int, seed: int = 1, size: int = 128) -> torch.Tensor:
    return torch.randn(B, M, 3, size, size, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("options", [{"mixing": "joint"}, {"upsample": "linear"}, {"tokens": 1},
                                     {"tokens": 2, "mixing": "joint", "upsample": "linear"},
                                     {"mixing": "pooled"}, {"readout": "pooled"},
                                     {"mixing": "pooled", "readout": "pooled"}, {"upsample": "residual"},
                                     {"mixing": "pooled", "readout": "pooled", "upsample": "residual"},
                                     {"backbone": "r2n2", "input_size": 64, "tokens": 2},
                                     {"backbone": "r2n2", "input_size": 64, "tokens": 2, "mixing": "pooled",
                                      "readout": "pooled", "upsample": "residual"}])
def test_every_option_keeps_the_output_and_its_view_order_invariance(options):
    torch.manual_seed(0)
    model = create_model("vtt", "small", **options).eval()
    x = _views(1, 5, size=model.input_size)
    with torch.no_grad():
        out, shuffled = model(x), model(x[:, torch.tensor([2, 4, 0, 1, 3])])
    assert out.shape == (1, 32, 32, 32) and torch.isfinite(out).all()
    assert (out - shuffled).abs().max() < 1e-4, options


def test_attention_scores_per_block_with_rows_that_sum_to_one():
    model = create_model("vtt", "small").eval()
    B, M = 2, 5
    with torch.no_grad():
        logits, attn = model(_views(B, M), return_attention=True)
        torch.testing.assert_close(logits, model(_views(B, M)), atol=1e-5, rtol=1e-5)
    H, T, N = model.cfg.heads, model.cfg.tokens ** 2, model.cfg.num_queries
    assert len(attn["encoder"]) == model.cfg.enc_layers and len(attn["decoder"]) == model.cfg.dec_layers
    for s in attn["encoder"]:  # across the views, averaged over a view's cells
        assert s.shape == (B, H, M, M)
        torch.testing.assert_close(s.sum(-1), torch.ones(B, H, M))
    for s in attn["decoder"]:  # every query over every token of every view
        assert s.shape == (B, H, N, M * T)
        torch.testing.assert_close(s.sum(-1), torch.ones(B, H, N))


def test_conv_head_puts_query_cell_ijk_on_voxel_block_ijk():
    head = ConvHead(d=16, num_queries=64, widths=(8, 8, 4)).eval()
    y = torch.randn(1, 64, 16, generator=torch.Generator().manual_seed(0))
    i, j, k = 1, 3, 2
    moved = y.clone()
    moved[0, (i * 4 + j) * 4 + k] += 5.0
    with torch.no_grad():
        changed = (head(moved) - head(y)).abs()[0] > 1e-6
    block = torch.zeros(32, 32, 32, dtype=torch.bool)
    block[i * 8:(i + 1) * 8, j * 8:(j + 1) * 8, k * 8:(k + 1) * 8] = True
    assert changed.any() and not (changed & ~block).any()  # the same [x, y, z] layout as stitch()


def test_bad_options_are_refused_naming_the_option():
    with pytest.raises(ValueError, match="mixing"):
        create_model("vtt", "small", mixing="sideways")
    with pytest.raises(ValueError, match="upsample"):
        create_model("vtt", "small", upsample="nearest")
    with pytest.raises(ValueError, match="conv_widths"):
        create_model("vtt", "small", conv_widths=(32, 16))
    with pytest.raises(ValueError, match="tokens"):
        create_model("vtt", "small", tokens=0)
    with pytest.raises(ValueError, match="residual_widths"):
        create_model("vtt", "small", upsample="residual", residual_widths=(8, 4))
    with pytest.raises(ValueError, match="64 queries"):
        create_model("vtt", "small", upsample="residual", num_queries=8)
    with pytest.raises(ValueError, match="readout"):
        create_model("vtt", "small", readout="mean")
    with pytest.raises(ValueError, match="backbone_weights"):
        create_model("vtt", "small", backbone="r2n2", backbone_weights="vgg16.pth")
    with pytest.raises(ValueError, match="r2n2_channels"):
        create_model("vtt", "small", backbone="r2n2", r2n2_channels=(8, 16))
    with pytest.raises(ValueError, match="backbone"):
        create_model("vtt", "small", backbone="resnet")


def test_r2n2_backbone_is_attsets_small_encoder_without_its_fc():
    """backbone=r2n2: the same blocks as AttSets-small's encoder (its trained weights would load), a 2×2
    map at 64², one token per cell."""
    vtt = create_model("vtt", "small", backbone="r2n2", input_size=64, tokens=2)
    attsets = create_model("attsets", "small")
    ours = {k: v.shape for k, v in vtt.trunk.state_dict().items()}
    theirs = {k: v.shape for k, v in attsets.encoder.blocks.state_dict().items()}
    assert ours == theirs
    vtt.trunk.load_state_dict(attsets.encoder.blocks.state_dict())
    with torch.no_grad():
        assert vtt.trunk(torch.zeros(3, 3, 64, 64)).shape == (3, 64, 2, 2)
        assert vtt.tokens(_views(2, 3, size=64)).shape == (2, 3, 4, vtt.cfg.d)


def test_view_pool_weighs_each_feature_over_the_views_and_gives_one_view_back():
    torch.manual_seed(0)
    pool = ViewPool(8)
    x = torch.randn(2, 5, 3, 8)
    out = pool(x)
    assert out.shape == (2, 3, 8)
    lo, hi = x.min(1).values, x.max(1).values  # a convex mix of the views, feature by feature
    assert ((out >= lo - 1e-6) & (out <= hi + 1e-6)).all()
    torch.testing.assert_close(pool(x[:, [3, 1, 4, 0, 2]]), out)
    torch.testing.assert_close(pool(x[:, :1]), x[:, 0])
    with torch.no_grad():  # scores that favour the view with the largest feature: pooling moves towards it
        pool.score.weight.copy_(torch.eye(8) * 20)
        pool.score.bias.zero_()
    torch.testing.assert_close(pool(x), hi, atol=0.05, rtol=0)


def test_a_pooled_readout_gives_the_decoder_one_token_per_cell_whatever_the_view_count():
    model = create_model("vtt", "small", mixing="pooled", readout="pooled").eval()
    H, T, N = model.cfg.heads, model.cfg.tokens ** 2, model.cfg.num_queries
    for M in (1, 6):
        with torch.no_grad():
            _, attn = model(_views(1, M), return_attention=True)
        assert attn["encoder"] == []  # no attention across views to analyse
        assert [s.shape for s in attn["decoder"]] == [(1, H, N, T)] * model.cfg.dec_layers


def test_near_evolt_small_in_size():
    vtt, evolt = (sum(p.numel() for p in create_model(n, "small").parameters()) for n in ("vtt", "evolt"))
    assert 0.8 < vtt / evolt < 1.25, (vtt, evolt)


def test_residual_head_starts_at_the_occupancy_prior_and_every_query_reaches_its_block():
    """upsample=residual: 3D-R2N2's decoder on the 4³ grid of queries; at init every logit is near
    logit(prior), and a change to one query moves the voxels of its 8³ block most (the [x, y, z] layout
    of stitch()), its 3³ convolutions reaching a little past it."""
    torch.manual_seed(0)
    model = create_model("vtt", "small", upsample="residual").eval()
    head = model.head
    y = torch.randn(1, 64, model.cfg.d) * 0.1
    with torch.no_grad():
        out = head(y)
        prior = torch.logit(torch.tensor(model.cfg.occupancy_prior))
        assert out.shape == (1, 32, 32, 32) and (out - prior).abs().mean() < 0.5
        i, j, k = 1, 2, 3
        y2 = y.clone()
        y2[0, (i * 4 + j) * 4 + k] += 1.0
        delta = (head(y2) - out).abs()[0]
    block = torch.zeros(32, 32, 32, dtype=torch.bool)
    block[i * 8:(i + 1) * 8, j * 8:(j + 1) * 8, k * 8:(k + 1) * 8] = True
    assert delta[block].mean() > 5 * delta[~block].mean()
