"""Initial view embeddings X_0 (Sec. 3.2): a view-shared CNN maps each image I^m to x^m ∈ R^{1×d}.

Shapes, once: B objects, M views, d width; images (B, M, 3, H, W), ImageNet-normalised.

- :class:`TrunkEmbedding`: a 2D trunk (VGG16 for VolT/EVolT, the small CNN for the ``small``
  presets), its feature map average-pooled to p×p, flattened and projected to d.
- :class:`Pix2VoxEmbedding`: VolT+'s embedding, Pix2Vox-A's 2D-CNN and 3D-DCNN without its last
  layer, the per-view feature volume pooled and projected to d.

Views are folded into the batch (``images.flatten(0, 1)``), so the CNN sees B·M images at once.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from volt3d.models.backbones import (
    FreezableTrunk,
    LoadReport,
    SmallCNN,
    VGG16Trunk,
    load_pretrained,
    load_trunk,
)
from volt3d.models.baselines.pix2vox import Pix2VoxDecoder, Pix2VoxEncoder, pix2vox_preset
from volt3d.models.baselines.pix2vox import build_trunk as pix2vox_trunk


class TrunkEmbedding(nn.Module):
    """x^m = Linear(flatten(AvgPool_p×p(CNN(I^m)))): (B, M, 3, H, W) -> (B, M, d).

    ``pool`` = p: 1 is global average pooling (C inputs to the projection); p > 1 keeps a coarse
    p×p layout of where the object's parts are in the image (C·p² inputs).
    """

    def __init__(self, *, trunk: nn.Module, d: int, pool: int = 1):
        super().__init__()
        self.trunk = trunk
        self.pool = pool
        self.proj = nn.Linear(trunk.out_channels * pool * pool, d)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        B, M = images.shape[:2]
        f = self.trunk(images.flatten(0, 1))  # (B·M, C, h, w)
        f = F.adaptive_avg_pool2d(f, self.pool).flatten(1)
        return self.proj(f).view(B, M, -1)


def build_trunk(name: str, *, small_channels: tuple[int, ...] = (32, 64, 128, 256), small_stem: int = 2,
                weights: str | Path | None = None, freeze: bool = False) -> nn.Module:
    """The 2D trunk by name: ``small_cnn``, ``vgg16`` or ``vgg16_bn`` (all 13 conv layers, up to pool5).

    ``weights`` is a local torchvision state-dict file (``vgg16-397923af.pth``, ``vgg16_bn-6c64b313.pth``
    or a ``.safetensors`` with the same keys) loaded into the VGG trunk; ``freeze`` fixes the trunk.
    """
    if name == "small_cnn":
        if weights is not None:
            raise ValueError("backbone 'small_cnn' has no pretrained weights; backbone_weights must be None")
        trunk: nn.Module = SmallCNN(channels=small_channels, stem=small_stem)
    elif name in ("vgg16", "vgg16_bn"):
        trunk = VGG16Trunk(batch_norm=name == "vgg16_bn")
        if weights is not None:
            load_trunk(trunk, weights)
    else:
        raise ValueError(f"unknown backbone {name!r}; expected 'small_cnn', 'vgg16' or 'vgg16_bn'")
    if freeze:
        trunk.freeze()
    return trunk


class Pix2VoxEmbedding(FreezableTrunk):
    """VolT+'s view embedding (Sec. 4, implementation details): Pix2Vox-A's 2D-CNN and 3D-DCNN without its
    last layer, then x^m = Linear(flatten(AvgPool3d_{p³}(F^m))): (B, M, 3, S, S) -> (B, M, d).

    F^m (B·M, C, 32, 32, 32) is the decoder's last feature volume (C = 8 in Pix2Vox-A); it is averaged to
    p³ cells (p = ``pool``, 8 by default: C·p³ = 4096 inputs to the projection). ``encoder`` and
    ``decoder`` keep Pix2Vox's module names, so a trained ``pix2vox_a`` state dict initialises them
    (:meth:`load_pix2vox`); ``freeze`` then fixes both.
    """

    def __init__(self, *, d: int, preset: str = "paper", input_size: int = 224, pool: int = 8,
                 weights: str | Path | None = None, freeze: bool = False):
        super().__init__()
        p2v = dataclasses.replace(pix2vox_preset("a", preset), input_size=input_size)
        self.encoder = Pix2VoxEncoder(trunk=pix2vox_trunk(p2v), input_size=input_size,
                                      head_channels=p2v.head_channels, head_kernels=p2v.head_kernels,
                                      head_pools=p2v.head_pools, same_padding=p2v.head_same_padding,
                                      activation=p2v.head_activation)
        decoder = Pix2VoxDecoder(in_channels=self.encoder.out_channels, channels=p2v.decoder_channels)
        self.decoder = decoder.layers  # the 3D-DCNN without its last layer (decoder.last is dropped)
        self.pool = pool
        self.proj = nn.Linear(decoder.feature_channels * pool ** 3, d)
        if weights is not None:
            self.load_pix2vox(weights)
        if freeze:
            self.freeze()

    def freeze(self, frozen: bool = True) -> Pix2VoxEmbedding:
        """Fix the Pix2Vox parts (no gradients, BatchNorm in eval); the projection to d stays trainable."""
        for part in (self.encoder, self.decoder):
            part.requires_grad_(not frozen)
        self.frozen = frozen
        self.train(self.training)
        return self

    def train(self, mode: bool = True) -> Pix2VoxEmbedding:
        nn.Module.train(self, mode)
        if self.frozen:
            self.encoder.train(False)
            self.decoder.train(False)
        return self

    def load_pix2vox(self, path: str | Path) -> LoadReport:
        """Load ``encoder.*`` and ``decoder.layers.*`` of a ``pix2vox_a`` state dict (same preset)."""
        holder = nn.Module()
        holder.encoder, holder.decoder = self.encoder, nn.Module()
        holder.decoder.layers = self.decoder
        return load_pretrained(holder, path, strict=True, ignore=("fusion.", "refiner.", "decoder.last."))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        B, M = images.shape[:2]
        f = self.decoder(self.encoder(images.flatten(0, 1)))  # (B·M, C, 32, 32, 32)
        return self.proj(F.adaptive_avg_pool3d(f, self.pool).flatten(1)).view(B, M, -1)
