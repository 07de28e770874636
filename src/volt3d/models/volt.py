"""VolT, EVolT and VolT+ (Sec. 3): view embeddings -> 2D-view encoder -> 3D-volume decoder -> stitched logits.

Shapes, once: B objects, M views, N volume queries, d width, H heads, L blocks.

    images (B, M, 3, S, S) -> X_0 (B, M, d) -> X_L (B, M, d) -> Y_L (B, N, d) -> logits (B, 32, 32, 32)

- VolT: VGG16 view embeddings, plain multi-head view attention.
- EVolT: VolT with MH-DEAtt/DiView in every encoder block (the only difference, in both presets).
- VolT+: VolT with Pix2Vox-A's 2D-CNN + 3D-DCNN (without its last layer) as the view embedding.

:class:`VoltConfig` holds the paper's values as defaults; :func:`paper` and :func:`small` are the two
presets; the registered builders apply overrides (unknown keys are refused) and call :func:`build_volt`.
See ``docs/models.md`` for how the paper preset reproduces the paper's parameter counts.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
import torch.nn as nn

from volt3d.config import apply_overrides
from volt3d.models.backbones import check_views
from volt3d.models.registry import register_model
from volt3d.models.view_embedding import Pix2VoxEmbedding, TrunkEmbedding, build_trunk
from volt3d.models.view_encoder import ViewEncoder
from volt3d.models.volume_decoder import VolumeDecoder, VolumeHead


@dataclass(frozen=True)
class VoltConfig:
    """VolT-family configuration; defaults are the paper preset of VolT (28.63M parameters in the paper)."""

    input_size: int = 224  # S: images are S×S
    backbone: str = "vgg16"  # small_cnn | vgg16 | vgg16_bn | pix2vox_a (VolT+)
    backbone_weights: str | None = None  # local torchvision state-dict file for the VGG trunk
    freeze_backbone: bool = False  # keep the trunk's weights fixed (no gradient), e.g. pretrained VGG
    small_channels: tuple[int, ...] = (32, 64, 128, 256)  # widths of the small CNN's stages
    small_stem: int = 2  # stride of the small CNN's first stage (> 2: a patchify stem)
    pix2vox_preset: str = "paper"  # size of VolT+'s Pix2Vox-A 2D-CNN + 3D-DCNN: paper | small
    embed_pool: int = 1  # p: trunk features average-pooled to p×p before the projection to d
    volume_pool: int = 8  # VolT+: Pix2Vox feature volume average-pooled to p³ before the projection
    d: int = 256  # model width: view embeddings x^m, volume queries and every block's output
    heads: int = 8  # H, d_k = d / H
    d_ff: int = 2048  # hidden width of each block's feed-forward network
    enc_layers: int = 6  # L of the 2D-view encoder
    dec_layers: int = 4  # L of the 3D-volume decoder
    num_queries: int = 64  # N = g³ sub-volumes of (32/g)³ voxels
    dropout: float = 0.1  # dropout in attention and feed-forward sublayers (0 in the small preset)
    diview: bool = False  # MH-DEAtt with DiView (EVolT) instead of plain view attention (VolT)
    occupancy_prior: float = 0.05  # initial sigmoid of every logit (head bias)
    norm_first: bool = False  # pre-norm blocks: a departure from Eqs. 2-5 / 10-15, off in both presets
    head_hidden: int = 0  # > 0: an MLP head with this hidden width instead of the paper's linear head
    query_pos: bool = True  # E^pos added to the volume queries (the paper's Y_0); False: the queries alone


def paper(**fields) -> VoltConfig:
    """The paper's VolT: 224² input, VGG16 trunk, d = 256, H = 8, d_ff = 2048, L = 6 / 4, N = 64 of 8³."""
    return VoltConfig(**fields)


def small(**fields) -> VoltConfig:
    """A VolT that trains on a 2-core CPU: 128² input, small CNN with a patchify stem (4×4, stride 4, 64
    channels, then 128 and 256 at stride 2: an 8² map), d = 128, L = 4 / 2, N = 64 of 8³.

    The stem replaced four 3×3 stride-2 stages (32, 64, 128, 256; ``small_stem=2,
    small_channels=(32, 64, 128, 256)`` restores them) whose full-resolution maps made half of a
    training step: 1.5× the training throughput at the same accuracy per step (24-view test IoU 0.422
    against 0.424, mean of two seeds after the same 1,558 demo steps; ``docs/models.md``)."""
    base = dict(input_size=128, backbone="small_cnn", small_channels=(64, 128, 256), small_stem=4,
                pix2vox_preset="small", embed_pool=2, d=128,
                heads=4, d_ff=512, enc_layers=4, dec_layers=2, num_queries=64, dropout=0.0)
    return VoltConfig(**{**base, **fields})


PRESETS = {"paper": paper, "small": small}


class VolT(nn.Module):
    """The 3D Volume Transformer: ``model(images)`` -> logits (B, 32, 32, 32) indexed [x, y, z].

    With ``return_attention=True`` also the view-attention and view-volume-attention scores (rows sum
    to 1): ``{"encoder": [(B, H, M, M)] * enc_layers, "decoder": [(B, H, N, M)] * dec_layers}``.
    """

    def __init__(self, *, embedding: nn.Module, encoder: ViewEncoder, decoder: VolumeDecoder,
                 head: VolumeHead, input_size: int, name: str = "volt"):
        super().__init__()
        self.embedding, self.encoder, self.decoder, self.head = embedding, encoder, decoder, head
        self.input_size = input_size
        self.name = name

    def forward(self, images: torch.Tensor, return_attention: bool = False):
        check_views(images, input_size=self.input_size, model=self.name)
        x0 = self.embedding(images)
        x, enc_scores = self.encoder(x0, need_weights=return_attention)
        y, dec_scores = self.decoder(x, need_weights=return_attention)
        logits = self.head(y)
        if return_attention:
            return logits, {"encoder": enc_scores, "decoder": dec_scores}
        return logits


def build_volt(cfg: VoltConfig, *, name: str = "volt") -> VolT:
    """Build a VolT-family model from its config (the only code that reads a VoltConfig)."""
    if cfg.backbone == "pix2vox_a":
        embedding: nn.Module = Pix2VoxEmbedding(d=cfg.d, preset=cfg.pix2vox_preset, input_size=cfg.input_size,
                                                pool=cfg.volume_pool, weights=cfg.backbone_weights,
                                                freeze=cfg.freeze_backbone)
    else:
        trunk = build_trunk(cfg.backbone, small_channels=cfg.small_channels, small_stem=cfg.small_stem,
                            weights=cfg.backbone_weights, freeze=cfg.freeze_backbone)
        embedding = TrunkEmbedding(trunk=trunk, d=cfg.d, pool=cfg.embed_pool)
    return VolT(
        embedding=embedding,
        encoder=ViewEncoder(d=cfg.d, heads=cfg.heads, d_ff=cfg.d_ff, layers=cfg.enc_layers,
                            dropout=cfg.dropout, diview=cfg.diview, norm_first=cfg.norm_first),
        decoder=VolumeDecoder(d=cfg.d, heads=cfg.heads, d_ff=cfg.d_ff, layers=cfg.dec_layers,
                              num_queries=cfg.num_queries, dropout=cfg.dropout, norm_first=cfg.norm_first,
                              query_pos=cfg.query_pos),
        head=VolumeHead(d=cfg.d, num_queries=cfg.num_queries, occupancy_prior=cfg.occupancy_prior,
                        hidden=cfg.head_hidden),
        input_size=cfg.input_size, name=name)


def volt_config(preset: str, overrides: dict, *, diview: bool, plus: bool) -> VoltConfig:
    """The config of one registered variant: preset, the variant's fixed fields, then the overrides."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    fixed = {"diview": diview}
    for key in fixed:
        if key in overrides:
            raise KeyError(f"override {key!r} is fixed by the model name "
                           "(volt, volt_plus: plain view attention; evolt: DiView)")
    cfg = PRESETS[preset](**fixed)
    if plus:
        cfg = dataclasses.replace(cfg, backbone="pix2vox_a")
    cfg = apply_overrides(cfg, overrides)
    if plus and cfg.backbone != "pix2vox_a":
        raise ValueError(f"volt_plus needs backbone='pix2vox_a', found {cfg.backbone!r}; use volt for VGG16")
    return cfg


@register_model("volt", display="VolT",
                config=lambda preset: volt_config(preset, {}, diview=False, plus=False))
def volt(preset: str = "small", **overrides) -> VolT:
    """VolT: VGG16 (paper) or small-CNN view embeddings, plain view attention."""
    return build_volt(volt_config(preset, overrides, diview=False, plus=False), name="volt")


@register_model("evolt", display="EVolT",
                config=lambda preset: volt_config(preset, {}, diview=True, plus=False))
def evolt(preset: str = "small", **overrides) -> VolT:
    """EVolT: VolT with MH-DEAtt/DiView in every view-encoder block."""
    return build_volt(volt_config(preset, overrides, diview=True, plus=False), name="evolt")


@register_model("volt_plus", display="VolT+",
                config=lambda preset: volt_config(preset, {}, diview=False, plus=True))
def volt_plus(preset: str = "small", **overrides) -> VolT:
    """VolT+: VolT on Pix2Vox-A's 2D-CNN + 3D-DCNN view embeddings."""
    return build_volt(volt_config(preset, overrides, diview=False, plus=True), name="volt_plus")
