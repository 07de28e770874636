"""What is particular to VolT / EVolT / VolT+ (Sec. 3 of the paper): DiView, stitching, VGG16 weights."""

from __future__ import annotations

import math

import pytest
import torch
from safetensors.torch import save_file

from volt3d.models import create_model
from volt3d.models.backbones import VGG16_CFG
from volt3d.models.view_encoder import DiViewAttention, MultiHeadAttention
from volt3d.models.volt import VoltConfig, paper, small
from volt3d.models.volume_decoder import VolumeHead, grid_side, stitch


def n_params(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


@pytest.mark.parametrize("preset", ["small", "paper"])
def test_diview_widens_the_output_projection(preset):
    with torch.device("meta"):
        volt, evolt = create_model("volt", preset), create_model("evolt", preset)
    d = volt.encoder.blocks[0].attn.q_proj.in_features
    H = volt.encoder.blocks[0].attn.heads
    d_k = d // H
    for a, b in zip(volt.encoder.blocks, evolt.encoder.blocks, strict=True):
        assert type(a.attn) is MultiHeadAttention and type(b.attn) is DiViewAttention
        # nn.Linear stores W^T: W_view ∈ R^{(H·d_k + d) × d} is a weight of shape (d, H·d_k + d).
        assert a.attn.out_proj.weight.shape == (d, H * d_k)
        assert b.attn.out_proj.weight.shape == (d, H * d_k + d)
    L = len(volt.encoder.blocks)
    assert n_params(evolt) - n_params(volt) == L * d * d
    if preset == "paper":
        # The paper: 29.03M - 28.63M = 0.40M ≈ 6 · 256².
        assert (L, d) == (6, 256) and abs(L * d * d / 1e6 - 0.40) < 0.01


def test_small_volt_and_evolt_differ_only_in_diview():
    a, b = small(diview=False), small(diview=True)
    diff = {f for f in VoltConfig.__dataclass_fields__ if getattr(a, f) != getattr(b, f)}
    assert diff == {"diview"}
    assert create_model("volt", "small").input_size == create_model("evolt", "small").input_size


def test_diview_attention_is_the_papers_equation():
    torch.manual_seed(0)
    B, M, d, H = 2, 5, 16, 4
    attn = DiViewAttention(d=d, heads=H).eval()
    x, x0 = torch.randn(B, M, d), torch.randn(B, M, d)
    out, scores = attn(x, x0, need_weights=True)
    q, kv = attn.q_proj(x), attn.kv_proj(x)
    k, v = kv[..., :d], kv[..., d:]
    heads = []
    for h in range(H):
        sl = slice(h * d // H, (h + 1) * d // H)
        s = torch.softmax(q[..., sl] @ k[..., sl].transpose(1, 2) / math.sqrt(d // H), dim=-1)
        torch.testing.assert_close(scores[:, h], s)
        heads.append(s @ v[..., sl])
    expected = torch.cat(heads + [x0], dim=-1) @ attn.out_proj.weight.T + attn.out_proj.bias
    torch.testing.assert_close(out, expected, atol=1e-5, rtol=1e-5)
    fast, none = attn(x, x0)
    assert none is None
    torch.testing.assert_close(fast, out, atol=1e-5, rtol=1e-5)


def test_evolt_output_depends_on_x0_through_diview():
    torch.manual_seed(0)
    attn = DiViewAttention(d=8, heads=2).eval()
    x = torch.randn(1, 3, 8)
    a, _ = attn(x, torch.zeros(1, 3, 8))
    b, _ = attn(x, torch.ones(1, 3, 8))
    assert (a - b).abs().max() > 1e-3


@pytest.mark.parametrize("num_queries", [8, 64, 512])
def test_stitching_puts_query_n_on_its_block(num_queries):
    g = grid_side(num_queries)
    s = 32 // g
    blocks = torch.arange(num_queries, dtype=torch.float32).view(1, num_queries, 1).expand(2, -1, s ** 3)
    grid = stitch(blocks)
    assert grid.shape == (2, 32, 32, 32)
    for n in (0, 1, g, g * g, num_queries - 1, num_queries // 2 + 1):
        i, j, k = n // (g * g), (n // g) % g, n % g
        assert (grid[:, i * s:(i + 1) * s, j * s:(j + 1) * s, k * s:(k + 1) * s] == n).all()
    # Within a sub-volume the s³ outputs are ordered [x, y, z] as well.
    one = torch.zeros(1, num_queries, s ** 3)
    n, (a, b, c) = num_queries - 2, (s - 1, 0, s // 2)
    one[0, n, (a * s + b) * s + c] = 1.0
    i, j, k = n // (g * g), (n // g) % g, n % g
    assert stitch(one)[0].nonzero().tolist() == [[i * s + a, j * s + b, k * s + c]]


def test_bad_query_counts_are_refused():
    with pytest.raises(ValueError, match="found 100"):
        grid_side(100)
    with pytest.raises(ValueError, match="found 27"):
        grid_side(27)  # 3 does not divide 32
    with pytest.raises(ValueError, match="need 512 voxels each, found 64"):
        stitch(torch.zeros(1, 64, 64))


def test_head_bias_starts_at_the_occupancy_prior():
    head = VolumeHead(d=8, num_queries=64, occupancy_prior=0.05)
    p = torch.sigmoid(head(torch.zeros(1, 64, 8)))
    torch.testing.assert_close(p, torch.full_like(p, 0.05))
    model = create_model("evolt", "small").eval()
    with torch.no_grad():
        p = torch.sigmoid(model(torch.randn(2, 3, 3, model.input_size, model.input_size))).mean()
    assert 0.02 < p < 0.12


def test_paper_preset_is_the_papers_configuration():
    cfg = paper()
    assert (cfg.input_size, cfg.backbone, cfg.d, cfg.heads, cfg.enc_layers) == (224, "vgg16", 256, 8, 6)
    assert create_model("volt", "paper").input_size == 224


def test_overrides_are_checked():
    with pytest.raises(KeyError, match="enc_layer"):
        create_model("volt", "small", enc_layer=2)
    with pytest.raises(KeyError, match="diview"):
        create_model("volt", "small", diview=True)
    with pytest.raises(ValueError, match="preset 'large'"):
        create_model("evolt", "large")
    model = create_model("evolt", "small", enc_layers=2)
    _, attn = model(torch.randn(1, 4, 3, 128, 128), return_attention=True)
    assert len(attn["encoder"]) == 2


def fake_vgg16_file(path, *, batch_norm: bool = False) -> dict[str, torch.Tensor]:
    """A state dict with torchvision's vgg16(_bn) key names and shapes (random values)."""
    g = torch.Generator().manual_seed(3)
    state, i, c_in = {}, 0, 3
    for v in VGG16_CFG:
        if v == "M":
            i += 1
            continue
        state[f"features.{i}.weight"] = torch.randn(v, c_in, 3, 3, generator=g)
        state[f"features.{i}.bias"] = torch.randn(v, generator=g)
        if batch_norm:
            for name in ("weight", "bias", "running_mean"):
                state[f"features.{i + 1}.{name}"] = torch.randn(v, generator=g)
            state[f"features.{i + 1}.running_var"] = torch.rand(v, generator=g) + 0.5
            state[f"features.{i + 1}.num_batches_tracked"] = torch.tensor(7)
        i, c_in = i + (4 if batch_norm else 3) - 1, v
    # The classifier is ignored by the trunk; tiny stand-ins keep the file small.
    state["classifier.0.weight"], state["classifier.6.bias"] = torch.zeros(2, 2), torch.zeros(2)
    if str(path).endswith(".safetensors"):
        save_file(state, str(path))
    else:
        torch.save(state, path)
    return state


@pytest.mark.parametrize("backbone,filename", [("vgg16", "vgg16-397923af.pth"),
                                               ("vgg16_bn", "vgg16_bn.safetensors")])
def test_vgg16_weights_load_from_a_local_torchvision_file(tmp_path, backbone, filename):
    path = tmp_path / filename
    state = fake_vgg16_file(path, batch_norm=backbone == "vgg16_bn")
    model = create_model("evolt", "small", backbone=backbone, backbone_weights=str(path),
                         freeze_backbone=True)
    trunk = model.embedding.trunk
    own = trunk.state_dict()
    for key, value in state.items():
        if key.startswith("features."):
            assert torch.equal(own[key], value), key
    assert not any(p.requires_grad for p in trunk.parameters())
    model.train()
    assert not trunk.training and model.encoder.training
    assert all(p.requires_grad for p in model.encoder.parameters())


def test_vgg16_file_with_a_wrong_shape_names_the_key(tmp_path):
    path = tmp_path / "vgg16.pth"
    state = fake_vgg16_file(path)
    state["features.0.weight"] = torch.zeros(64, 1, 3, 3)
    torch.save(state, path)
    with pytest.raises(ValueError, match=r"features\.0\.weight"):
        create_model("volt", "small", backbone="vgg16", backbone_weights=str(path))
    with pytest.raises(FileNotFoundError, match="missing.pth"):
        create_model("volt", "small", backbone="vgg16", backbone_weights=str(tmp_path / "missing.pth"))


def test_volt_plus_loads_a_pix2vox_a_state_dict(tmp_path):
    torch.manual_seed(0)
    p2v = create_model("pix2vox_a", "small")
    path = tmp_path / "model.safetensors"
    save_file(p2v.state_dict(), str(path))
    model = create_model("volt_plus", "small", backbone_weights=str(path), freeze_backbone=True)
    emb = model.embedding
    torch.testing.assert_close(emb.encoder.state_dict(), p2v.encoder.state_dict())
    torch.testing.assert_close(emb.decoder.state_dict(), p2v.decoder.layers.state_dict())
    assert not any(p.requires_grad for p in emb.encoder.parameters())
    assert all(p.requires_grad for p in emb.proj.parameters())
    model.train()
    assert not emb.encoder.training and not emb.decoder.training


@pytest.mark.parametrize("model", ["volt", "evolt"])
def test_pre_norm_is_an_option_with_its_own_name(model):
    """norm_first is off in both presets (the paper's post-norm); on, every block normalises its input,
    one final LayerNorm per stack is all it adds, and the output still ignores the view order."""
    assert not small().norm_first and not paper().norm_first
    kw = dict(input_size=32, small_channels=(8, 16), small_stem=2, d=32, heads=2, d_ff=64, enc_layers=2,
              dec_layers=1, num_queries=8)
    torch.manual_seed(0)
    post, pre = create_model(model, "small", **kw), create_model(model, "small", norm_first=True, **kw)
    extra = set(pre.state_dict()) - set(post.state_dict())
    assert extra == {f"{s}.final_norm.{p}" for s in ("encoder", "decoder") for p in ("weight", "bias")}
    assert not set(post.state_dict()) - set(pre.state_dict())
    x = torch.randn(2, 3, 3, 32, 32)
    pre.eval()
    out = pre(x)
    torch.testing.assert_close(out, pre(x[:, [2, 0, 1]]), atol=1e-4, rtol=1e-4)
    pre.load_state_dict({**pre.state_dict(), **post.state_dict()})
    post.eval()
    assert not torch.allclose(out, post(x), atol=1e-3)  # a different function of the same weights


def test_head_and_query_ablations_are_options_with_their_own_names():
    """head_hidden and query_pos default to the paper (a linear head, E^pos added to the queries); the
    MLP head adds exactly one hidden layer, and query_pos=False removes E^pos from Y_0 and nothing else;
    both also arrive as text, the way a command line or a run's config.yaml gives them."""
    assert small().head_hidden == 0 and paper().query_pos is True
    kw = dict(input_size=32, small_channels=(8, 16), small_stem=2, d=32, heads=2, d_ff=64, enc_layers=2,
              dec_layers=1, num_queries=8)
    torch.manual_seed(0)
    base = create_model("volt", "small", **kw)
    mlp = create_model("volt", "small", head_hidden=48, **kw)
    assert set(mlp.state_dict()) - set(base.state_dict()) == {"head.hidden.0.weight", "head.hidden.0.bias"}
    assert mlp.head.proj.in_features == 48 and base.head.proj.in_features == 32
    x = torch.randn(2, 3, 3, 32, 32)
    mlp.eval()
    assert mlp(x).shape == (2, 32, 32, 32)
    nopos = create_model("volt", "small", query_pos="false", **kw)
    assert set(nopos.state_dict()) == set(base.state_dict())
    assert torch.count_nonzero(nopos.decoder.pos) == 0 and torch.count_nonzero(base.decoder.pos) > 0
    nopos.load_state_dict(base.state_dict())
    base.eval(), nopos.eval()
    assert not torch.allclose(base(x), nopos(x), atol=1e-4)
    assert create_model("volt", "small", head_hidden="48", **kw).head.proj.in_features == 48
    with pytest.raises(ValueError, match="query_pos"):
        create_model("volt", "small", query_pos="learned", **kw)
