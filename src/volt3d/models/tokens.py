"""VTT, a view-token transformer: many tokens per view, attention across views, volume queries.

Shapes, once: B objects, M views, T = t² tokens per view, N volume queries (g³), d width, H heads.

    images (B, M, 3, S, S) -> CNN maps (B·M, C, h, w) -> tokens (B, M, T, d) -> L encoder blocks
    -> (B, M·T, d) -> volume decoder (N queries) -> (B, N, d) -> head -> logits (B, 32, 32, 32)

Where it departs from EVolT (:mod:`volt3d.models.volt`), each a named option of :class:`TokenConfig`:

- ``tokens``: each view keeps a t×t grid of tokens (its CNN map average-pooled to t×t, each cell
  projected to d, plus a learned code of the cell's place in the image) instead of one embedding
  x^m (Eq. 1); ``tokens=1`` is one token per view.
- ``mixing``: how the encoder mixes tokens. ``factorised``: each block attends within a view over
  its T cells, then across the M views at each cell (divided space/view attention), cost
  O(M·T² + M²·T); ``joint``: one attention over all M·T tokens, O((M·T)²); ``pooled``: attention
  within a view, then AttSets' feature-wise attention pooling over the M views at each cell
  (:class:`ViewPool`; Yang et al., IJCV 2020), its result added back to every view's token (a DeepSets
  layer), cost O(M·T²): linear in M, and no query across views.
- ``readout``: what the volume decoder cross-attends to. ``all``: the M·T encoder tokens; ``pooled``:
  T tokens, each cell pooled over the views by :class:`ViewPool`, so that the decoder's cost does not
  grow with M.
- ``upsample``: ``conv`` decodes the g³ query grid by transposed 3-D convolutions (stride 2, widths
  ``conv_widths``) to 32³; ``linear`` is the paper's linear head and stitching (Sec. 3.3); ``residual``
  is the residual 3-D decoder of 3D-R2N2 and AttSets (:class:`~volt3d.models.baselines.r2n2.R2N2Decoder`:
  three unpooling blocks of two 3³ convolutions with a shortcut, one more at 32³, widths
  ``residual_widths``), on the g³ grid of decoded queries (g = 4).
- ``backbone``: the view-shared CNN. ``small_cnn`` (evolt-small's) or VGG16 as EVolT's; ``r2n2`` is the
  residual 2-D encoder of 3D-R2N2 and AttSets without its FC (:func:`~volt3d.models.baselines.r2n2.
  encoder_blocks`, widths ``r2n2_channels``, MSRA-initialised as there): AttSets-small's encoder, whose
  2×2 map at 64² input gives ``tokens=2`` cells per view.
- pre-norm blocks (the ``norm_first`` departure of the VolT family, :class:`EncoderBlock`).

No code depends on the view order: the place code is per cell, shared by all views, and there is no
view code, so the logits are invariant to a permutation of the views, as the paper's models are. The
loss is the training recipe's (BCE + Dice in ``configs``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from volt3d.config import apply_overrides
from volt3d.models.backbones import check_views, init_msra
from volt3d.models.baselines.r2n2 import R2N2Decoder, encoder_blocks
from volt3d.models.registry import register_model
from volt3d.models.view_embedding import build_trunk
from volt3d.models.view_encoder import FeedForward, MultiHeadAttention
from volt3d.models.volume_decoder import VolumeDecoder, VolumeHead, grid_side

MIXING = ("factorised", "joint", "pooled")
UPSAMPLE = ("conv", "linear", "residual")
READOUT = ("all", "pooled")


@dataclass(frozen=True)
class TokenConfig:
    """VTT configuration; defaults are the small preset (the trunk of evolt-small, 16 tokens per view)."""

    input_size: int = 128  # S: images are S×S
    backbone: str = "small_cnn"  # the view-shared CNN: small_cnn | vgg16 | vgg16_bn | r2n2
    backbone_weights: str | None = None  # local torchvision state-dict file for the VGG trunk
    small_channels: tuple[int, ...] = (64, 128, 256)  # widths of the small CNN's stages
    small_stem: int = 4  # stride of the small CNN's first stage (> 2: a patchify stem)
    r2n2_channels: tuple[int, ...] = (8, 16, 32, 64, 64, 64)  # backbone=r2n2: AttSets-small's six widths
    tokens: int = 4  # t: each view's CNN map average-pooled to t×t cells, T = t² tokens per view
    mixing: str = "factorised"  # encoder attention: factorised (within a view, then across) | joint | pooled
    readout: str = "all"  # the decoder's memory: all (M·T tokens) | pooled (T, each cell pooled over views)
    upsample: str = "conv"  # query grid to 32³: conv (transposed 3-D convolutions) | linear (paper's head)
    conv_widths: tuple[int, ...] = (64, 32, 8)  # channels of the transposed convolutions, one per ×2 stage
    residual_widths: tuple[int, int, int, int] = (32, 16, 8, 4)  # upsample=residual: AttSets-small's
    d: int = 128  # model width: tokens, volume queries and every block's output
    heads: int = 4  # H, d_k = d / H
    d_ff: int = 512  # hidden width of each block's feed-forward network
    enc_layers: int = 4  # L of the token encoder
    dec_layers: int = 2  # L of the volume decoder
    num_queries: int = 64  # N = g³ volume queries on a coarse grid
    dropout: float = 0.0  # dropout in attention and feed-forward sublayers
    occupancy_prior: float = 0.05  # initial sigmoid of every logit (head bias)


def small(**fields) -> TokenConfig:
    """The CPU preset: evolt-small's trunk (128², 8² map) and widths, 4×4 tokens per view."""
    return TokenConfig(**fields)


def paper(**fields) -> TokenConfig:
    """The paper-sized preset: 224², VGG16 (a 7² map, all of it as tokens), d = 256, H = 8, L = 6 / 4."""
    base = dict(input_size=224, backbone="vgg16", tokens=7, d=256, heads=8, d_ff=2048, enc_layers=6,
                dec_layers=4, conv_widths=(128, 64, 16), dropout=0.1)
    return TokenConfig(**{**base, **fields})


PRESETS = {"small": small, "paper": paper}


class ViewPool(nn.Module):
    """AttSets' aggregation at each cell: scores c_{m,t} = W x_{m,t} + b, weights s = softmax over the M
    views, feature by feature, output o_t = Σ_m s_{m,t} ⊙ x_{m,t}. x (B, M, T, d) -> (B, T, d); the same
    for any order of the views, and for M = 1 the view itself."""

    def __init__(self, d: int):
        super().__init__()
        self.score = nn.Linear(d, d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        weights = self.score(x).float().softmax(dim=1)
        return (x.float() * weights).sum(dim=1).to(x.dtype)


class TokenBlock(nn.Module):
    """One pre-norm encoder block over x (B, M, T, d): attention (``mixing``), then an FFN.

    factorised: X += SpaceAttn(Norm(X)) within each view, X += ViewAttn(Norm(X)) across views at each
    cell; joint: X += Attn(Norm(X)) over all M·T tokens; pooled: X += SpaceAttn(Norm(X)) within each
    view, then X_m += W_o ViewPool(Norm(X)) for every view m. Returns x and, if asked, the view-attention
    scores averaged over cells (B, H, M, M) (factorised only; rows sum to 1).
    """

    def __init__(self, *, d: int, heads: int, d_ff: int, mixing: str, dropout: float = 0.0):
        super().__init__()
        self.mixing = mixing
        self.attn = MultiHeadAttention(d=d, heads=heads, dropout=dropout)
        self.norm1 = nn.LayerNorm(d)
        if mixing == "factorised":
            self.view_attn = MultiHeadAttention(d=d, heads=heads, dropout=dropout)
        elif mixing == "pooled":
            self.pool, self.pool_out = ViewPool(d), nn.Linear(d, d)
        if mixing != "joint":
            self.norm_view = nn.LayerNorm(d)
        self.ffn = FeedForward(d=d, d_ff=d_ff, dropout=dropout)
        self.norm2 = nn.LayerNorm(d)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, need_weights: bool = False
                ) -> tuple[torch.Tensor, torch.Tensor | None]:
        B, M, T, d = x.shape
        scores = None
        if self.mixing == "joint":
            h = self.norm1(x.reshape(B, M * T, d))
            x = x + self.drop(self.attn(h, h)[0]).view(B, M, T, d)
        elif self.mixing == "pooled":
            h = self.norm1(x.reshape(B * M, T, d))
            x = x + self.drop(self.attn(h, h)[0]).view(B, M, T, d)
            x = x + self.drop(self.pool_out(self.pool(self.norm_view(x))))[:, None]
        else:
            h = self.norm1(x.reshape(B * M, T, d))
            x = x + self.drop(self.attn(h, h)[0]).view(B, M, T, d)
            h = self.norm_view(x.transpose(1, 2).reshape(B * T, M, d))
            a, s = self.view_attn(h, h, need_weights)
            x = x + self.drop(a).view(B, T, M, d).transpose(1, 2)
            if need_weights:
                scores = s.view(B, T, *s.shape[1:]).mean(1)
        return x + self.drop(self.ffn(self.norm2(x))), scores


def as_grid(y: torch.Tensor, g: int) -> torch.Tensor:
    """Decoded queries (B, g³, d) as a (B, d, g, g, g) volume, [x, y, z] as in :func:`stitch`."""
    return y.transpose(1, 2).reshape(y.shape[0], y.shape[2], g, g, g)


class ConvHead(nn.Module):
    """The g³ decoded queries (B, g³, d) as a (B, d, g, g, g) volume, [x, y, z] as in :func:`stitch`,
    upsampled ×2 per stage by ConvTranspose3d(k=2, s=2)-BN-ReLU to 32³, then a 1×1×1 convolution to
    one logit per voxel (its bias at logit(occupancy_prior), as :class:`VolumeHead`'s)."""

    def __init__(self, *, d: int, num_queries: int, widths: tuple[int, ...], occupancy_prior: float = 0.05,
                 grid: int = 32):
        super().__init__()
        self.g = grid_side(num_queries, grid)
        stages = round(math.log2(grid // self.g))
        if 2 ** stages * self.g != grid or len(widths) != stages:
            raise ValueError(f"upsample=conv: {num_queries} queries (g = {self.g}) need {stages} stage "
                             f"widths to reach {grid}³ (g·2^stages = {grid}), "
                             f"found conv_widths={tuple(widths)}")
        layers: list[nn.Module] = []
        c_in = d
        for c in widths:
            layers += [nn.ConvTranspose3d(c_in, c, 2, stride=2, bias=False), nn.BatchNorm3d(c), nn.ReLU(True)]
            c_in = c
        self.up = nn.Sequential(*layers)
        self.out = nn.Conv3d(c_in, 1, 1)
        nn.init.constant_(self.out.bias, math.log(occupancy_prior / (1.0 - occupancy_prior)))

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        return self.out(self.up(as_grid(y, self.g)))[:, 0]


class ResidualHead(nn.Module):
    """The g³ decoded queries (B, g³, d) as a (B, d, g, g, g) volume, [x, y, z] as in :func:`stitch`,
    decoded by 3D-R2N2's residual decoder (g³ -> 8g³: g must be 4 for 32³), MSRA-initialised as the
    baselines are, the class convolution scaled down and its bias set so that every logit starts at
    logit(occupancy_prior)."""

    def __init__(self, *, d: int, num_queries: int, widths: tuple[int, int, int, int],
                 occupancy_prior: float = 0.05, grid: int = 32, slope: float = 0.01):
        super().__init__()
        self.g = grid_side(num_queries, grid)
        if self.g * 8 != grid or len(widths) != 4:
            raise ValueError(f"upsample=residual: needs 4³ = 64 queries (8 × 4 = {grid}) and four "
                             f"residual_widths, found {num_queries} queries (g = {self.g}) and "
                             f"residual_widths={tuple(widths)}")
        self.decoder = R2N2Decoder(in_channels=d, channels=tuple(widths), slope=slope)
        init_msra(self.decoder, slope=slope)
        with torch.no_grad():
            self.decoder.classes.weight.mul_(0.1)
            prior = math.log(occupancy_prior / (1.0 - occupancy_prior))
            self.decoder.classes.bias.copy_(torch.tensor([0.0, prior]))  # logit = l_occupied - l_empty

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        return self.decoder(as_grid(y, self.g)).float()


class ViewTokenTransformer(nn.Module):
    """``model(images)`` -> logits (B, 32, 32, 32) indexed [x, y, z]; with ``return_attention=True``
    also ``{"encoder": [(B, H, M, M)] per block (factorised mixing), "decoder": [(B, H, N, M·T)]}``
    (``readout=pooled``: (B, H, N, T))."""

    def __init__(self, cfg: TokenConfig, name: str = "vtt"):
        super().__init__()
        self.cfg, self.name, self.input_size = cfg, name, cfg.input_size
        if cfg.backbone == "r2n2":
            self.trunk = encoder_blocks(cfg.r2n2_channels, slope=0.01)
            init_msra(self.trunk, slope=0.01)
            trunk_channels = cfg.r2n2_channels[-1]
        else:
            self.trunk = build_trunk(cfg.backbone, small_channels=cfg.small_channels,
                                     small_stem=cfg.small_stem, weights=cfg.backbone_weights)
            trunk_channels = self.trunk.out_channels
        T = cfg.tokens ** 2
        self.proj = nn.Linear(trunk_channels, cfg.d)
        self.place = nn.Parameter(torch.randn(T, cfg.d) * 0.02)
        self.blocks = nn.ModuleList(TokenBlock(d=cfg.d, heads=cfg.heads, d_ff=cfg.d_ff, mixing=cfg.mixing,
                                               dropout=cfg.dropout) for _ in range(cfg.enc_layers))
        self.norm = nn.LayerNorm(cfg.d)
        self.readout = ViewPool(cfg.d) if cfg.readout == "pooled" else None
        self.decoder = VolumeDecoder(d=cfg.d, heads=cfg.heads, d_ff=cfg.d_ff, layers=cfg.dec_layers,
                                     num_queries=cfg.num_queries, dropout=cfg.dropout, norm_first=True)
        if cfg.upsample == "conv":
            self.head: nn.Module = ConvHead(d=cfg.d, num_queries=cfg.num_queries, widths=cfg.conv_widths,
                                            occupancy_prior=cfg.occupancy_prior)
        elif cfg.upsample == "residual":
            self.head = ResidualHead(d=cfg.d, num_queries=cfg.num_queries, widths=cfg.residual_widths,
                                     occupancy_prior=cfg.occupancy_prior)
        else:
            self.head = VolumeHead(d=cfg.d, num_queries=cfg.num_queries, occupancy_prior=cfg.occupancy_prior)

    def tokens(self, images: torch.Tensor) -> torch.Tensor:
        """(B, M, 3, S, S) -> (B, M, T, d): the view's pooled CNN cells, projected, plus their place code."""
        B, M = images.shape[:2]
        f = F.adaptive_avg_pool2d(self.trunk(images.flatten(0, 1)), self.cfg.tokens)  # (B·M, C, t, t)
        return (self.proj(f.flatten(2).transpose(1, 2)) + self.place).view(B, M, -1, self.cfg.d)

    def forward(self, images: torch.Tensor, return_attention: bool = False):
        B, M = check_views(images, input_size=self.input_size, model=self.name)
        x, enc_scores = self.tokens(images), []
        for block in self.blocks:
            x, scores = block(x, need_weights=return_attention)
            if scores is not None:
                enc_scores.append(scores)
        x = self.norm(x)
        memory = x if self.readout is None else self.readout(x)  # (B, M, T, d), pooled (B, T, d)
        y, dec_scores = self.decoder(memory.reshape(B, -1, self.cfg.d), need_weights=return_attention)
        logits = self.head(y)
        return (logits, {"encoder": enc_scores, "decoder": dec_scores}) if return_attention else logits


def vtt_config(preset: str, overrides: dict) -> TokenConfig:
    """The preset's config with ``overrides`` applied; ValueError for an unknown preset or option value."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    cfg = apply_overrides(PRESETS[preset](), overrides)
    if cfg.mixing not in MIXING:
        raise ValueError(f"vtt: mixing must be one of {', '.join(MIXING)}, found {cfg.mixing!r}")
    if cfg.readout not in READOUT:
        raise ValueError(f"vtt: readout must be one of {', '.join(READOUT)}, found {cfg.readout!r}")
    if cfg.upsample not in UPSAMPLE:
        raise ValueError(f"vtt: upsample must be one of {', '.join(UPSAMPLE)}, found {cfg.upsample!r}")
    if cfg.backbone == "r2n2" and cfg.backbone_weights is not None:
        raise ValueError("vtt: backbone 'r2n2' has no pretrained weights; backbone_weights must be None")
    if cfg.backbone == "r2n2" and len(cfg.r2n2_channels) != 6:
        raise ValueError(f"vtt: r2n2_channels needs six widths (one per block of the R2N2 encoder), "
                         f"found {tuple(cfg.r2n2_channels)}")
    if cfg.tokens < 1:
        raise ValueError(f"vtt: tokens (cells per side of a view) must be >= 1, found {cfg.tokens}")
    return cfg


@register_model("vtt", display="VTT", config=lambda preset: vtt_config(preset, {}))
def vtt(preset: str = "small", **overrides) -> ViewTokenTransformer:
    """VTT: t×t tokens per view, factorised space/view attention, volume queries, 3-D conv upsampling."""
    return ViewTokenTransformer(vtt_config(preset, overrides), name="vtt")
