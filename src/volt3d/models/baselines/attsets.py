"""AttSets (Yang et al., IJCV 2020, "Robust Attentional Aggregation of Deep Feature Sets for Multi-view
3D Reconstruction"), its ``Base_r2n2-AttSets`` network, from the paper.

The 3D-R2N2 encoder-decoder with the GRU replaced by an attentional set aggregation: each view's
1024-d feature is scored feature by feature, the scores are normalised by a softmax over the M views,
and the weighted sum is decoded. Permutation invariant; no loop over views.
Shapes: B objects, M views, F features, images (B, M, 3, H, W) -> logits (B, 32, 32, 32).

Our choices where the paper leaves room: the aggregated vector is mapped to the decoder's
4³ x 128 grid by one FC layer + LeakyReLU (the role of the GRU's input layer), and the FASet
two-stage training schedule is a training-loop concern, not part of this module.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
import torch.nn as nn

from volt3d.config import apply_overrides
from volt3d.models.backbones import check_views, init_msra
from volt3d.models.baselines.r2n2 import R2N2Decoder, R2N2Encoder
from volt3d.models.registry import register_model


@dataclass(frozen=True)
class AttSetsConfig:
    """Hyper-parameters of Base_r2n2-AttSets; defaults follow the paper (3D-R2N2's encoder-decoder)."""

    input_size: int = 127  # S: images are S×S
    conv_channels: tuple[int, ...] = (96, 128, 256, 256, 256, 256)  # widths of the 2-D encoder's stages
    fc_features: int = 1024  # length of each view's feature vector, pooled by attention over views
    hidden_channels: int = 128  # channels of the grid the pooled vector is reshaped into
    grid: int = 4  # side of that grid (grid³ cells)
    decoder_channels: tuple[int, int, int, int] = (128, 128, 64, 32)  # widths of the 3-D decoder's stages
    leaky_slope: float = 0.01  # negative slope of the LeakyReLUs


class AttSetsAggregation(nn.Module):
    """The AttSets module, fc form (the paper's attention scores and their use): scores c_m = x_m W + b;
    weights s_m = softmax over the M views, taken feature by feature; output o = Σ_m x_m ⊙ s_m.

    x: (B, M, F) -> (o (B, F), weights (B, M, F)); the weights sum to 1 over M for every feature.
    """

    def __init__(self, *, features: int):
        super().__init__()
        self.score = nn.Linear(features, features)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        weights = self.score(x).float().softmax(dim=1)
        return (x.float() * weights).sum(dim=1).to(x.dtype), weights


class AttSets(nn.Module):
    """Shared R2N2 encoder over B·M views -> AttSets aggregation -> FC to a g³ grid -> R2N2 decoder."""

    def __init__(self, cfg: AttSetsConfig, *, name: str = "attsets"):
        super().__init__()
        self.cfg, self.name, self.input_size = cfg, name, cfg.input_size
        if cfg.grid * 8 != 32:
            raise ValueError(f"{name}: grid must be 4 (4³ upsampled three times to 32³), found {cfg.grid}")
        self.encoder = R2N2Encoder(input_size=cfg.input_size, channels=cfg.conv_channels,
                                   fc_features=cfg.fc_features, slope=cfg.leaky_slope)
        self.aggregate = AttSetsAggregation(features=cfg.fc_features)
        self.to_grid = nn.Sequential(nn.Linear(cfg.fc_features, cfg.hidden_channels * cfg.grid ** 3),
                                     nn.LeakyReLU(cfg.leaky_slope))
        self.decoder = R2N2Decoder(in_channels=cfg.hidden_channels, channels=cfg.decoder_channels,
                                   slope=cfg.leaky_slope)
        init_msra(self, slope=cfg.leaky_slope)  # MSRA init as the original; PyTorch's default vanishes here
        with torch.no_grad():  # the residual stacks grow the variance: start from logits near 0 instead
            self.decoder.classes.weight.mul_(0.1)

    def forward_parts(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        """``logits`` (B, 32, 32, 32) and the aggregation ``weights`` (B, M, F)."""
        b, m = check_views(images, input_size=self.input_size, model=self.name)
        features = self.encoder(images.flatten(0, 1)).unflatten(0, (b, m))
        fused, weights = self.aggregate(features)
        g = self.cfg.grid
        grid = self.to_grid(fused).unflatten(1, (self.cfg.hidden_channels, g, g, g))
        return {"logits": self.decoder(grid).float(), "weights": weights}

    def forward(self, images: torch.Tensor, return_attention: bool = False):
        logits = self.forward_parts(images)["logits"]
        return (logits, {}) if return_attention else logits


def attsets_preset(preset: str) -> AttSetsConfig:
    """``paper``: 3D-R2N2's encoder-decoder at 127²; ``small``: 64² input, narrower layers (2-core CPU)."""
    if preset == "paper":
        return AttSetsConfig()
    if preset == "small":
        return dataclasses.replace(AttSetsConfig(), input_size=64, conv_channels=(8, 16, 32, 64, 64, 64),
                                   fc_features=256, hidden_channels=32, decoder_channels=(32, 16, 8, 4))
    raise ValueError(f"unknown preset {preset!r} for attsets; expected 'paper' or 'small'")


@register_model("attsets", config=attsets_preset, display="AttSets")
def build_attsets(preset: str = "small", **overrides) -> AttSets:
    """Build ``attsets`` with ``preset`` and config overrides (see AttSetsConfig)."""
    return AttSets(apply_overrides(attsets_preset(preset), overrides))
