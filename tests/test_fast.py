"""The fast paths: FastInference (bf16 weights, channels-last) against fp32, channels-last views, the
patchify stem of the small CNN, bf16 + channels-last training against fp32, and ``volt3d.load(fast=...)``."""

from __future__ import annotations

import contextlib
import copy
import json
import shutil

import numpy as np
import pytest
import torch
from test_engine import TINY, toy_root

import volt3d
from volt3d import engine, step
from volt3d.checkpoint import save_checkpoint
from volt3d.fast import FastInference, bf16_supported, channels_last_views
from volt3d.models import create_model, list_models
from volt3d.models.backbones import SmallCNN
from volt3d.recipe import TrainConfig, load_train_config

pytestmark = pytest.mark.usefixtures("one_thread")

BF16 = bf16_supported("cpu")
# Registered models shrunk further than their small preset where the config allows it.
SHRUNK = {"evolt": TINY, "pix2vox_a": {"input_size": 64}}


def views(input_size: int, B: int = 2, M: int = 3, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(B, M, 3, input_size, input_size, generator=g)


@pytest.mark.parametrize("name", list_models())
def test_fast_inference_follows_fp32_and_leaves_the_model_alone(name):
    torch.manual_seed(0)
    model = create_model(name, "small", **SHRUNK.get(name, {}))  # in train mode: the copy must switch
    before = {k: v.clone() for k, v in model.state_dict().items()}
    x = views(model.input_size)
    fast = FastInference(model)
    out = fast(x)
    assert model.training and all(p.requires_grad for p in model.parameters())
    state = model.state_dict()
    for k, v in before.items():
        assert state[k].dtype == v.dtype and state[k].is_contiguous() and torch.equal(state[k], v), k
    with torch.no_grad():
        ref = model.eval()(x)
    assert out.dtype == torch.float32 and out.shape == ref.shape
    if not BF16:  # FastInference falls back to fp32 weights
        torch.testing.assert_close(out, ref, atol=1e-4, rtol=1e-4)
        pytest.skip("no native bf16 on this CPU: FastInference runs fp32")
    assert next(fast.model.parameters()).dtype == torch.bfloat16
    delta = (torch.sigmoid(out) - torch.sigmoid(ref)).abs().max().item()
    assert delta < 0.05, f"{name}: bf16 probabilities differ from fp32 by up to {delta:.3g}"


def test_fast_inference_is_permutation_invariant():
    """EVolT has no positional encoding over views, in bf16 too (up to bf16 rounding)."""
    torch.manual_seed(0)
    fast = FastInference(create_model("evolt", "small", **TINY))
    x = views(32, B=2, M=3)
    delta = (fast(x) - fast(x.flip(1))).abs().max().item()
    assert delta < 0.05, f"reversing the views changed the logits by {delta:.3g}"


def test_fast_inference_refuses_training():
    fast = FastInference(create_model("evolt", "small", **TINY))
    with pytest.raises(RuntimeError, match="inference only"):
        fast.train()
    assert fast.eval() is fast and not fast.training


def test_channels_last_views():
    x = views(8, B=2, M=3)
    out = channels_last_views(x)
    assert out.shape == x.shape and torch.equal(out, x)
    assert out.flatten(0, 1).is_contiguous(memory_format=torch.channels_last)
    assert channels_last_views(out) is out  # already laid out: no second copy


def test_small_cnn_patchify_stem():
    x = torch.randn(2, 3, 64, 64)
    patchify = SmallCNN(channels=(8, 16, 32), stem=4)
    assert patchify.stride == 16 and patchify(x).shape == (2, 32, 4, 4)
    plain = SmallCNN(channels=(8, 16, 32), stem=2)
    assert plain.stride == 8 and plain(x).shape == (2, 32, 8, 8)
    with pytest.raises(ValueError, match="stem stride must be >= 2, found 1"):
        SmallCNN(channels=(8, 16, 32), stem=1)
    model = create_model("evolt", "small", small_stem=4, small_channels=(64, 128, 256)).eval()
    with torch.no_grad():
        out = model(views(128, B=1, M=2))
    assert out.shape == (1, 32, 32, 32) and torch.isfinite(out).all()


@pytest.mark.filterwarnings("ignore:no val objects:RuntimeWarning")
def test_fast_training_follows_the_plain_path(tmp_path):
    """bf16 autocast + channels-last give the fp32 loss curve: measured mean |Δ| 0.06% of the mean loss
    (30 steps); 1% still fails a path that learns at half speed, let alone one that does not learn."""
    root = toy_root(tmp_path / "toy", {"train": 4}, views=4)
    plain = {"train_background": None, "brightness": 0, "contrast": 0, "saturation": 0, "lighting_std": 0,
             "horizontal_flip": False, "channel_permutation": False}
    curves = []
    for fast in (True, False):
        cfg = load_train_config(TrainConfig(), overrides=dict(
            model="evolt", preset="small", model_overrides=TINY, data_root=str(root),
            out_dir=str(tmp_path / ("fast" if fast else "plain")), batch_size=4, n_views=2, lr=3e-3,
            warmup_steps=5, max_steps=30, epochs=1000, num_workers=0, progress=False, tensorboard=False,
            log_every=1, bf16=fast, channels_last=fast, preprocess=plain, loss="bce", n_views_range=None))
        fallback = fast and not BF16
        with pytest.warns(RuntimeWarning, match="bf16 is emulated") if fallback else contextlib.nullcontext():
            run = engine.train(cfg)
        records = map(json.loads, (run / "metrics.jsonl").read_text().splitlines())
        curves.append(np.array([r["loss"] for r in records if "loss" in r]))
    fast_loss, plain_loss = curves
    assert len(fast_loss) == len(plain_loss) == 30
    for loss in curves:
        assert loss[-5:].mean() < 0.9 * loss[:5].mean(), loss
    diff = np.abs(fast_loss - plain_loss).mean()
    assert diff < 0.01 * plain_loss.mean(), f"mean |Δ loss| {diff:.3g}, mean loss {plain_loss.mean():.3g}"


def test_reconstructor_fast_and_plain_agree(sample_root, tmp_path):
    torch.manual_seed(0)
    model = create_model("evolt", "small", input_size=64)
    ckpt = save_checkpoint(tmp_path / "best", model, {"threshold": 0.3})
    folder = next((sample_root / "ShapeNetRendering").glob("*/*/rendering"))
    images = [folder / f"{i:02d}.png" for i in range(3)]
    fast, plain = volt3d.load(ckpt, fast=True), volt3d.load(ckpt, fast=False)
    assert isinstance(fast.runner, FastInference) and plain.runner is plain.model
    a, b = fast.reconstruct(images), plain.reconstruct(images)
    assert a.shape == b.shape == (32, 32, 32) and a.dtype == b.dtype == np.float32
    assert np.abs(a - b).max() < 0.05


def test_compile_only_where_it_pays():
    cpu = torch.device("cpu")
    assert step.should_compile(None, 10, cpu) is False  # a short run: the compilation would not pay
    assert step.should_compile(True, 10, cpu) is True and step.should_compile(False, 10**6, cpu) is False
    long_run = step.should_compile(None, step.COMPILE_MIN_STEPS, cpu)
    assert long_run == any(shutil.which(c) for c in ("g++", "clang++", "c++"))


def test_conv_bn_relu_fusion_keeps_the_function():
    """Conv → BN → ReLU and Conv → ReLU become one fused op each; in fp32 the output is unchanged."""
    from volt3d.fast import fuse_conv_relu

    torch.manual_seed(0)
    bn = torch.nn.BatchNorm2d(8)
    bn.running_mean.uniform_(-1, 1), bn.running_var.uniform_(0.5, 2), bn.weight.data.uniform_(0.5, 2)
    net = torch.nn.Sequential(torch.nn.Conv2d(3, 8, 3, padding=1, bias=False), bn, torch.nn.ReLU(),
                              torch.nn.Conv2d(8, 4, 3, stride=2, padding=1), torch.nn.ReLU(),
                              torch.nn.Conv2d(4, 4, 1)).eval()  # the last conv has no ReLU: left alone
    x = torch.randn(2, 3, 16, 16).contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        ref = net(x)
        fused = copy.deepcopy(net)
        if not torch.backends.mkldnn.is_available():
            pytest.skip("no oneDNN in this torch build: nothing is fused")
        assert fuse_conv_relu(fused) == 2
        assert isinstance(fused[1], torch.nn.Identity) and isinstance(fused[5], torch.nn.Conv2d)
        torch.testing.assert_close(fused(x), ref, atol=1e-4, rtol=1e-4)
