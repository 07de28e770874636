"""Baseline-specific behaviour (the generic battery over every model is in test_models.py): Pix2Vox's
fusion and refiner, 3D-R2N2's order sensitivity, AttSets' weights, and the torchvision-compatible
trunks with their weight loading."""

from __future__ import annotations

import pickle

import pytest
import torch
from safetensors.torch import save_file

from volt3d.models import create_model
from volt3d.models.backbones import ResNet50Trunk, VGG16Trunk, load_pretrained, load_trunk, vgg16_num_layers
from volt3d.models.baselines.pix2vox import Pix2VoxDecoder, fuse_logits


def views(model: torch.nn.Module, B: int = 2, M: int = 3, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(B, M, 3, model.input_size, model.input_size, generator=g)


@pytest.fixture(scope="module")
def pix2vox_a():
    torch.manual_seed(0)
    return create_model("pix2vox_a", "small").eval()


# --- Pix2Vox -------------------------------------------------------------------------------------------


def test_fusion_weights_sum_to_one_over_views_and_fuse_the_coarse_volumes(pix2vox_a):
    with torch.no_grad():
        parts = pix2vox_a.forward_parts(views(pix2vox_a, M=4))
    w, v = parts["fusion_weights"], parts["view_logits"]
    assert w.shape == v.shape == (2, 4, 32, 32, 32)
    torch.testing.assert_close(w.sum(1), torch.ones(2, 32, 32, 32))
    assert (w.amax(1) - w.amin(1)).max() > 1e-3, "the scores do not depend on the view"
    fused = (w * torch.sigmoid(v)).sum(1)  # the paper's v = Σ_m s_m ⊙ v_m, computed directly
    torch.testing.assert_close(torch.sigmoid(parts["coarse_logits"]), fused, atol=1e-5, rtol=1e-4)


def test_fuse_logits_is_exact_and_finite_where_sigmoids_saturate():
    x = torch.tensor([[[-200.0, 3.0, 200.0]], [[-150.0, -2.0, 150.0]]]).transpose(0, 1)  # (B=1, M=2, 3)
    scores = torch.tensor([[[0.0, 1.0, -1.0]], [[0.0, -1.0, 1.0]]]).transpose(0, 1)
    out = fuse_logits(x, scores)
    assert torch.isfinite(out).all() and out[0, 0] < -100 and out[0, 2] > 100
    w = scores.softmax(1)
    torch.testing.assert_close(torch.sigmoid(out[0, 1]), (w * torch.sigmoid(x)).sum(1)[0, 1])


def test_refiner_is_a_residual_on_the_fused_volume(pix2vox_a):
    x = views(pix2vox_a)
    with torch.no_grad():
        parts = pix2vox_a.forward_parts(x)
        r = pix2vox_a.refiner.residual(parts["coarse_logits"])
        expected = (torch.sigmoid(parts["coarse_logits"]) + torch.sigmoid(r)) / 2
        torch.testing.assert_close(torch.sigmoid(parts["logits"]), expected, atol=1e-5, rtol=1e-4)
        pix2vox_a.refiner.last.weight.zero_()  # r = 0: the refiner passes (p + 1/2) / 2 through
        parts = pix2vox_a.forward_parts(x)
    passed = (torch.sigmoid(parts["coarse_logits"]) + 0.5) / 2
    torch.testing.assert_close(torch.sigmoid(parts["logits"]), passed)


def test_f_variants_have_no_refiner_and_return_the_fused_volume():
    model = create_model("pix2vox_f", "small").eval()
    assert model.refiner is None
    with torch.no_grad():
        parts = model.forward_parts(views(model))
    torch.testing.assert_close(parts["logits"], parts["coarse_logits"], atol=0, rtol=0)


def test_decoder_features_are_the_input_of_its_last_layer(pix2vox_a):
    z = torch.randn(6, pix2vox_a.encoder.out_channels, 2, 2, 2)
    dec: Pix2VoxDecoder = pix2vox_a.decoder
    with torch.no_grad():
        feats = dec.forward_features(z)
        logits, feats2 = dec(z)
    assert feats.shape == (6, dec.feature_channels, 32, 32, 32) and logits.shape == (6, 32, 32, 32)
    torch.testing.assert_close(dec.last(feats).squeeze(1), logits)
    torch.testing.assert_close(feats2, feats)


def test_encoder_refuses_a_head_that_cannot_fill_the_2x2x2_grid():
    with pytest.raises(ValueError, match="2x2x2"):
        create_model("pix2vox_f", "small", input_size=8)


# --- 3D-R2N2 and AttSets ------------------------------------------------------------------------------


def test_r2n2_reads_the_views_in_order():
    torch.manual_seed(0)
    model = create_model("r2n2", "small").eval()
    x = views(model, M=4)
    with torch.no_grad():
        base, reversed_, first_only = model(x), model(x.flip(1)), model(x[:, :1])
        swap_first_two = model(x[:, [1, 0, 2, 3]])
    assert (base - reversed_).abs().max() > 1e-3
    assert (base - swap_first_two).abs().max() > 1e-4  # even early views leave their mark on h_M
    assert (base - first_only).abs().max() > 1e-3


def test_attsets_weights_are_a_featurewise_softmax_over_views():
    torch.manual_seed(0)
    model = create_model("attsets", "small").eval()
    x = views(model, M=5)
    with torch.no_grad():
        w = model.forward_parts(x)["weights"]
        w_perm = model.forward_parts(x[:, [4, 2, 0, 1, 3]])["weights"]
    assert w.shape == (2, 5, model.cfg.fc_features)
    torch.testing.assert_close(w.sum(1), torch.ones(2, model.cfg.fc_features))
    torch.testing.assert_close(w_perm, w[:, [4, 2, 0, 1, 3]])  # the weights follow their views


# --- Trunks: torchvision names and loading ------------------------------------------------------------

# torchvision's vgg16 "D" configuration, written out independently of volt3d.models.backbones.
_VGG_D = [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M"]


def torchvision_vgg16_bn_state_dict(seed: int = 0) -> dict[str, torch.Tensor]:
    """What ``torchvision.models.vgg16_bn().state_dict()`` holds in ``features`` (as in the 2017 file:
    no ``num_batches_tracked``), plus a stand-in classifier."""
    g, sd, i, c_in = torch.Generator().manual_seed(seed), {}, 0, 3
    for v in _VGG_D:
        if v == "M":
            i += 1
            continue
        sd[f"features.{i}.weight"] = torch.randn(v, c_in, 3, 3, generator=g)
        sd[f"features.{i}.bias"] = torch.randn(v, generator=g)
        for k in ("weight", "bias", "running_mean"):
            sd[f"features.{i + 1}.{k}"] = torch.randn(v, generator=g)
        sd[f"features.{i + 1}.running_var"] = torch.rand(v, generator=g) + 0.5
        i, c_in = i + 3, v
    sd["classifier.0.weight"] = torch.randn(8, 8, generator=g)
    sd["classifier.0.bias"] = torch.randn(8, generator=g)
    return sd


def torchvision_resnet50_keys() -> set[str]:
    """Parameter and buffer names of torchvision's resnet50, written out from its definition."""
    bn = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")
    keys = {"conv1.weight", "fc.weight", "fc.bias"} | {f"bn1.{k}" for k in bn}
    for layer, blocks in enumerate((3, 4, 6, 3), start=1):
        for b in range(blocks):
            p = f"layer{layer}.{b}."
            keys |= {p + f"conv{j}.weight" for j in (1, 2, 3)}
            keys |= {p + f"bn{j}.{k}" for j in (1, 2, 3) for k in bn}
        keys |= {f"layer{layer}.0.downsample.0.weight"} | {f"layer{layer}.0.downsample.1.{k}" for k in bn}
    return keys


def test_vgg16_trunks_use_torchvision_indices():
    with_bn = {k for k in VGG16Trunk(batch_norm=True).state_dict() if not k.endswith("num_batches_tracked")}
    assert with_bn == {k for k in torchvision_vgg16_bn_state_dict() if k.startswith("features.")}
    convs = (0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28)  # vgg16.features indices of the convolutions
    assert set(VGG16Trunk(batch_norm=False).state_dict()) == {f"features.{i}.{k}" for i in convs
                                                              for k in ("weight", "bias")}
    assert vgg16_num_layers("conv4_1", batch_norm=True) == 27  # Pix2Vox's vgg16_bn.features[:27]
    assert vgg16_num_layers("conv5_3", batch_norm=False) == 30


def test_resnet50_trunk_uses_torchvision_names():
    assert set(ResNet50Trunk().state_dict()) == torchvision_resnet50_keys() - {"fc.weight", "fc.bias"}


def test_cut_vgg16_bn_trunk_loads_a_torchvision_file_and_freezes(tmp_path):
    sd = torchvision_vgg16_bn_state_dict()
    path = tmp_path / "vgg16_bn-6c64b313.pth"
    torch.save(sd, path)
    trunk = VGG16Trunk(batch_norm=True, cut="conv4_1")
    report = load_trunk(trunk, path, freeze=True)
    assert len(report.loaded) == len([k for k in trunk.state_dict() if not k.endswith("num_batches_tracked")])
    assert "classifier.0.weight" in report.unused and "features.27.weight" in report.unused
    torch.testing.assert_close(trunk.features[24].weight, sd["features.24.weight"])
    torch.testing.assert_close(trunk.features[25].running_var, sd["features.25.running_var"])
    assert not any(p.requires_grad for p in trunk.parameters())
    trunk.train()
    assert not trunk.training, "a frozen trunk keeps its BatchNorm statistics (eval mode)"


def test_load_reports_missing_and_unexpected_keys_by_name(tmp_path):
    sd = torchvision_vgg16_bn_state_dict()
    del sd["features.3.weight"]
    path = tmp_path / "broken.safetensors"
    save_file(sd, str(path))
    with pytest.raises(ValueError, match=r"missing keys \(1\): features\.3\.weight"):
        load_trunk(VGG16Trunk(batch_norm=True, cut="conv4_1"), path)
    sd = torchvision_vgg16_bn_state_dict()
    torch.save(sd, tmp_path / "full.pth")
    with pytest.raises(ValueError, match=r"unexpected keys .*classifier\.0\.weight"):
        load_pretrained(VGG16Trunk(batch_norm=True), tmp_path / "full.pth", strict=True)
    sd["features.0.weight"] = torch.zeros(64, 3, 5, 5)
    torch.save(sd, tmp_path / "shape.pth")
    with pytest.raises(ValueError, match=r"features\.0\.weight: module \(64, 3, 3, 3\) vs file \(64, 3, 5"):
        load_trunk(VGG16Trunk(batch_norm=True), tmp_path / "shape.pth")


def test_prefix_and_key_map_place_weights_from_another_layout(tmp_path):
    tv = torchvision_vgg16_bn_state_dict()
    sd = {"backbone." + k.replace("features.", "body."): v for k, v in tv.items() if k[0] == "f"}
    torch.save({"state_dict": sd}, tmp_path / "wrapped.pth")  # a training checkpoint wrapping its weights
    trunk = VGG16Trunk(batch_norm=True)
    report = load_pretrained(trunk, tmp_path / "wrapped.pth", prefix="backbone.",
                             key_map=lambda k: k.replace("body.", "features.", 1))
    assert not report.unused
    torch.testing.assert_close(trunk.features[0].weight, tv["features.0.weight"])


class NotATensor:
    """A pickled object that ``torch.load(weights_only=True)`` must refuse to rebuild."""


def test_pth_files_are_read_with_weights_only(tmp_path):
    path = tmp_path / "pickled.pth"
    torch.save({"features.0.weight": torch.zeros(64, 3, 3, 3), "payload": NotATensor()}, path)
    with pytest.raises(pickle.UnpicklingError, match="[Ww]eights only"):
        load_trunk(VGG16Trunk(batch_norm=True), path)


def test_pix2vox_loads_and_freezes_its_trunk_from_the_config(tmp_path):
    sd = torchvision_vgg16_bn_state_dict()
    torch.save(sd, tmp_path / "vgg16_bn.pth")
    model = create_model("pix2vox_f", "small", backbone="vgg16_bn",
                         backbone_weights=str(tmp_path / "vgg16_bn.pth"))
    torch.testing.assert_close(model.encoder.trunk.features[0].weight, sd["features.0.weight"])
    assert not any(p.requires_grad for p in model.encoder.trunk.parameters())
    assert all(p.requires_grad for p in model.decoder.parameters())
    model.train()
    assert not model.encoder.trunk.training and model.decoder.training
