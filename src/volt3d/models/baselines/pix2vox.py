"""Pix2Vox-F/A (Xie et al., ICCV 2019) and Pix2Vox++/F/A (Xie et al., IJCV 2020), from their papers.

Each view goes through the same 2D encoder and 3D decoder to a coarse volume; a context-aware fusion
scores every voxel of every view's coarse volume and fuses them with a softmax over the M views
(permutation invariant); a refiner (A variants) corrects the fused volume. Views are folded into the
batch: no loop over views. Shapes: B objects, M views, images (B, M, 3, H, W) -> logits (B, 32, 32, 32).

================  ======================  ==============================  ============  =======  ========
variant           2D trunk (ImageNet)     encoder head (channels, k², /p)  fusion        refiner  params
================  ======================  ==============================  ============  =======  ========
``pix2vox_f``     VGG16-BN to conv4_1     512 1², 256 3² /4, 128 3²        single-scale  no       7.44M
``pix2vox_a``     VGG16-BN to conv4_1     512 3², 512 3² /3, 256 1²        single-scale  yes      114.24M
``pix2vox_pp_f``  ResNet-18 to layer2     128, 64 /2, 64 /2 (3², same)     multi-scale   no       4.84M
``pix2vox_pp_a``  ResNet-50 to layer2     512, 256 /2, 256 /2 (3², same)   multi-scale   yes      96.33M
================  ======================  ==============================  ============  =======  ========

Parameter counts (``paper`` presets) include the ImageNet trunk (frozen in the originals: 2.92M for
VGG16-BN to conv4_1). Pix2Vox++/F's trunk is ResNet-18 and both F variants omit the refiner, as we read
the papers (the counts then match: Pix2Vox-F 7.41M, Pix2Vox-A 114.24M, Pix2Vox++/A 96.31M published).

Logits, not probabilities: the originals end the decoder and the refiner with a sigmoid; here the decoder
returns the pre-sigmoid values, the fusion is done in log space, and the refiner's output
``(fused + sigmoid(r)) / 2`` is returned as its exact logit (see :class:`Refiner`).

Reuse (VolT+): ``Pix2VoxEncoder`` maps (B·M, 3, H, W) -> (B·M, D, 2, 2, 2), ``D = encoder.out_channels``;
``Pix2VoxDecoder.forward_features`` maps that to the features before the decoder's last layer,
(B·M, decoder.feature_channels, 32, 32, 32); ``Pix2VoxDecoder.forward`` also returns the coarse logits.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from volt3d.config import apply_overrides
from volt3d.models.backbones import ResNetTrunk, SmallCNN, VGG16Trunk, check_views, init_msra, load_trunk
from volt3d.models.registry import register_model


@dataclass(frozen=True)
class Pix2VoxConfig:
    """Hyper-parameters of Pix2Vox(-F/-A/++/F/++/A); defaults are Pix2Vox-A as in the paper."""

    input_size: int = 224  # S: images are S×S
    backbone: str = "vgg16_bn"  # vgg16_bn | resnet18 | resnet50 | small
    backbone_cut: str = "conv4_1"  # VGG layer name, or layer1..layer4 for ResNets
    small_channels: tuple[int, ...] = (16, 32, 64)  # SmallCNN stage widths (backbone="small")
    backbone_weights: str | None = None  # local torchvision .pth/.safetensors file
    freeze_backbone: bool | None = None  # None: frozen iff weights are given (as in the original)
    head_channels: tuple[int, ...] = (512, 512, 256)  # widths of the encoder's convs after the trunk
    head_kernels: tuple[int, ...] = (3, 3, 1)  # kernel size of each of those convs
    head_pools: tuple[int, ...] = (1, 3, 1)  # max-pool size after each head conv, 1 = none
    head_same_padding: bool = False  # Pix2Vox: valid convolutions; Pix2Vox++: same padding
    head_activation: str = "elu"  # elu (Pix2Vox) | relu (Pix2Vox++)
    decoder_channels: tuple[int, ...] = (512, 128, 32, 8)  # widths of the 3-D decoder's transposed convs
    fusion_channels: tuple[int, ...] = (16, 8, 4, 2)  # widths of the context-aware fusion's score convs
    fusion_multiscale: bool = False  # Pix2Vox++: score from the concatenation of all fusion layers
    use_refiner: bool = True  # the 3-D U-Net refiner after the fusion (the -A variants have it)
    refiner_channels: tuple[int, int, int] = (32, 64, 128)  # widths of the refiner's three levels
    refiner_hidden: int = 2048  # width of the refiner's bottleneck fully connected layers
    leaky_slope: float = 0.2  # negative slope of the LeakyReLUs


def _output_shape(net: nn.Module, input_size: int) -> torch.Size | None:
    """(C, h, w) that ``net`` gives for one input_size² image (a dry run, also on the meta device)."""
    device = next(net.parameters()).device
    was_training = net.training
    net.eval()
    try:
        with torch.no_grad():
            return net(torch.zeros(1, 3, input_size, input_size, device=device)).shape[1:]
    except RuntimeError:
        return None
    finally:
        net.train(was_training)


def _conv3d_block(c_in: int, c_out: int, slope: float) -> nn.Sequential:
    return nn.Sequential(nn.Conv3d(c_in, c_out, 3, padding=1), nn.BatchNorm3d(c_out), nn.LeakyReLU(slope))


class Pix2VoxEncoder(nn.Module):
    """2D encoder of both papers: ImageNet trunk, then three conv-BN-activation layers.

    (B·M, 3, H, W) -> (B·M, D, 2, 2, 2): the head's output map (C, h, w) is reshaped to D = C·h·w / 8
    channels on a 2³ grid, as the decoder expects. ``out_channels`` is D.
    """

    def __init__(self, *, trunk: nn.Module, input_size: int, head_channels: tuple[int, ...],
                 head_kernels: tuple[int, ...], head_pools: tuple[int, ...], same_padding: bool,
                 activation: str):
        super().__init__()
        if not len(head_channels) == len(head_kernels) == len(head_pools):
            raise ValueError("Pix2VoxEncoder: head_channels, head_kernels and head_pools must have one entry "
                             f"per layer, found {len(head_channels)}, {len(head_kernels)}, {len(head_pools)}")
        act = {"elu": nn.ELU, "relu": nn.ReLU}.get(activation)
        if act is None:
            raise ValueError(f"Pix2VoxEncoder: activation must be 'elu' or 'relu', found {activation!r}")
        self.trunk = trunk
        layers, c_in = [], trunk.out_channels
        for c, k, p in zip(head_channels, head_kernels, head_pools, strict=True):
            block = [nn.Conv2d(c_in, c, k, padding=k // 2 if same_padding else 0), nn.BatchNorm2d(c), act()]
            layers.append(nn.Sequential(*block, *([nn.MaxPool2d(p)] if p > 1 else [])))
            c_in = c
        self.head = nn.Sequential(*layers)
        shape = _output_shape(nn.Sequential(self.trunk, self.head), input_size)
        if shape is None or shape.numel() % 8:
            found = "an empty map" if shape is None else "a " + "x".join(map(str, shape)) + " map"
            raise ValueError(f"Pix2VoxEncoder: a {input_size}² input gives {found}, which cannot be "
                             "reshaped onto a 2x2x2 grid; change input_size or the head")
        self.out_channels = shape.numel() // 8
        init_msra(self.head)  # the trunk keeps its own (possibly pretrained) weights

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(x)).reshape(x.shape[0], self.out_channels, 2, 2, 2)


class Pix2VoxDecoder(nn.Module):
    """3D decoder: transposed convolutions 4³/stride 2 (BN, ReLU) from 2³ to 32³, then a 1³ layer.

    ``forward_features``: (B·M, D, 2, 2, 2) -> (B·M, C, 32, 32, 32), C = ``feature_channels`` (all layers
    but the last). ``forward``: -> (coarse logits (B·M, 32, 32, 32), those features). The original applies
    a sigmoid after the last layer; we return its input.
    """

    def __init__(self, *, in_channels: int, channels: tuple[int, ...]):
        super().__init__()
        layers, c_in = [], in_channels
        for c in channels:
            layers.append(nn.Sequential(nn.ConvTranspose3d(c_in, c, 4, stride=2, padding=1, bias=False),
                                        nn.BatchNorm3d(c), nn.ReLU()))
            c_in = c
        self.layers = nn.Sequential(*layers)
        self.last = nn.ConvTranspose3d(c_in, 1, 1, bias=False)
        self.feature_channels = c_in
        init_msra(self)

    def forward_features(self, z: torch.Tensor) -> torch.Tensor:
        # channels_last_3d: oneDNN's fast layout for 3D convolutions (measured 2-15x on CPU at these widths).
        return self.layers(z.contiguous(memory_format=torch.channels_last_3d))

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        features = self.forward_features(z)
        return self.last(features).squeeze(1), features


class ContextAwareFusion(nn.Module):
    """Context-aware fusion of Pix2Vox (multi-scale context-aware fusion in Pix2Vox++).

    A 3D CNN scores every voxel of view m from its context c_m = [decoder features, coarse volume];
    the weights are s_m = softmax over the M views of the scores, and the fused volume is
    v = Σ_m s_m ⊙ v_m. Multi-scale: the score is computed from the concatenation of all layers' outputs.

    (B, M, C+1, 32, 32, 32) -> scores (B, M, 32, 32, 32); weights are ``scores.softmax(dim=1)``.
    """

    def __init__(self, *, in_channels: int, channels: tuple[int, ...], multiscale: bool, slope: float):
        super().__init__()
        layers, c_in = [], in_channels
        for c in channels:
            layers.append(_conv3d_block(c_in, c, slope))
            c_in = c
        self.layers = nn.ModuleList(layers)
        self.multiscale = multiscale
        if multiscale:
            self.mix = _conv3d_block(sum(channels), channels[-1], slope)
        self.score = _conv3d_block(channels[-1], 1, slope)

    def forward(self, context: torch.Tensor) -> torch.Tensor:
        x, outs = context.flatten(0, 1).contiguous(memory_format=torch.channels_last_3d), []
        for layer in self.layers:
            x = layer(x)
            outs.append(x)
        if self.multiscale:
            x = self.mix(torch.cat(outs, dim=1))
        return self.score(x).reshape(context.shape[:2] + context.shape[3:])


def fuse_logits(view_logits: torch.Tensor, scores: torch.Tensor) -> torch.Tensor:
    """Logit of Σ_m softmax_m(scores) ⊙ sigmoid(view_logits), computed in log space.

    With w = softmax(scores): log p = logsumexp(log w + log σ(x)) and
    log(1 - p) = logsumexp(log w + log σ(-x)), since Σ w = 1. (B, M, ...) -> (B, ...).
    Stable where the sigmoids saturate; the original computes p directly and clamps it to [0, 1].
    """
    log_w = scores.float().log_softmax(dim=1)
    x = view_logits.float()
    return (log_w + F.logsigmoid(x)).logsumexp(1) - (log_w + F.logsigmoid(-x)).logsumexp(1)


class Refiner(nn.Module):
    """Refiner of Pix2Vox (and Pix2Vox++): a 3D U-Net-like encoder-decoder that corrects the fused volume.

    Three conv 4³ (BN, LeakyReLU, max-pool) layers 32³ -> 4³, two FC layers, three transposed convs back
    to 32³ with additive skips. It is a residual on the coarse volume: p = (p_coarse + σ(r)) / 2, and
    ``forward`` returns logit(p) computed in log space. (B, 32, 32, 32) logits -> (B, 32, 32, 32) logits.
    """

    def __init__(self, *, channels: tuple[int, int, int], hidden: int, slope: float):
        super().__init__()
        c1, c2, c3 = channels
        self.down = nn.ModuleList(
            nn.Sequential(nn.Conv3d(a, b, 4, padding=2), nn.BatchNorm3d(b), nn.LeakyReLU(slope),
                          nn.MaxPool3d(2))
            for a, b in ((1, c1), (c1, c2), (c2, c3)))
        self.fc = nn.Sequential(nn.Linear(c3 * 64, hidden), nn.ReLU(), nn.Linear(hidden, c3 * 64), nn.ReLU())
        self.up = nn.ModuleList(
            nn.Sequential(nn.ConvTranspose3d(a, b, 4, stride=2, padding=1, bias=False), nn.BatchNorm3d(b),
                          nn.ReLU())
            for a, b in ((c3, c2), (c2, c1)))
        self.last = nn.ConvTranspose3d(c1, 1, 4, stride=2, padding=1, bias=False)

    def residual(self, coarse_logits: torch.Tensor) -> torch.Tensor:
        """The refiner's own (pre-sigmoid) output r: (B, 32, 32, 32) -> (B, 32, 32, 32)."""
        # The fused logits are float32 (fuse_logits); the convolutions read their weights' dtype (bf16 on
        # the fast inference path, where weights are cast once instead of autocast on every call).
        x32 = torch.sigmoid(coarse_logits).unsqueeze(1).to(self.down[0][0].weight.dtype)
        x16 = self.down[0](x32).contiguous(memory_format=torch.channels_last_3d)
        x8 = self.down[1](x16)
        x4 = self.down[2](x8)
        x4 = x4 + self.fc(x4.flatten(1)).reshape(x4.shape)
        x8 = x8 + self.up[0](x4)
        x16 = x16 + self.up[1](x8)
        return self.last(x16).squeeze(1)

    def forward(self, coarse_logits: torch.Tensor) -> torch.Tensor:
        r, c = self.residual(coarse_logits).float(), coarse_logits.float()
        log_p = torch.logaddexp(F.logsigmoid(c), F.logsigmoid(r))
        log_q = torch.logaddexp(F.logsigmoid(-c), F.logsigmoid(-r))
        return log_p - log_q


def build_trunk(cfg: Pix2VoxConfig) -> nn.Module:
    """The 2D trunk named by ``cfg.backbone`` (randomly initialised; weights are loaded by Pix2Vox)."""
    if cfg.backbone == "vgg16_bn":
        trunk = VGG16Trunk(batch_norm=True, cut=cfg.backbone_cut)
    elif cfg.backbone in ("resnet18", "resnet50"):
        if not (cfg.backbone_cut.startswith("layer") and cfg.backbone_cut[5:] in ("1", "2", "3", "4")):
            raise ValueError(f"backbone_cut for a ResNet must be layer1..layer4, found {cfg.backbone_cut!r}")
        trunk = ResNetTrunk(depth=int(cfg.backbone[6:]), last_layer=int(cfg.backbone_cut[5:]))
    elif cfg.backbone == "small":
        trunk = SmallCNN(channels=cfg.small_channels)
    else:
        raise ValueError(f"unknown backbone {cfg.backbone!r}; expected vgg16_bn, resnet18, resnet50 or small")
    return trunk


class Pix2Vox(nn.Module):
    """Encoder -> decoder per view -> context-aware fusion -> refiner. (B, M, 3, H, W) -> (B, 32, 32, 32).

    ``forward_parts`` also returns the per-view coarse logits, the fusion weights and the fused coarse
    logits (the original trains on BCE of both the fused and the refined volume).
    """

    def __init__(self, cfg: Pix2VoxConfig, *, name: str = "pix2vox"):
        super().__init__()
        self.cfg, self.name, self.input_size = cfg, name, cfg.input_size
        self.encoder = Pix2VoxEncoder(trunk=build_trunk(cfg), input_size=cfg.input_size,
                                      head_channels=cfg.head_channels, head_kernels=cfg.head_kernels,
                                      head_pools=cfg.head_pools, same_padding=cfg.head_same_padding,
                                      activation=cfg.head_activation)
        self.decoder = Pix2VoxDecoder(in_channels=self.encoder.out_channels, channels=cfg.decoder_channels)
        self.fusion = ContextAwareFusion(in_channels=self.decoder.feature_channels + 1,
                                         channels=cfg.fusion_channels, multiscale=cfg.fusion_multiscale,
                                         slope=cfg.leaky_slope)
        self.refiner = None
        if cfg.use_refiner:
            self.refiner = Refiner(channels=cfg.refiner_channels, hidden=cfg.refiner_hidden,
                                   slope=cfg.leaky_slope)
        # As the original: He-normal convolutions, N(0, 0.01²) FC layers (encoder head, decoder: their own).
        for part in (self.encoder.trunk, self.fusion, self.refiner):
            if part is not None:
                init_msra(part, linear_std=0.01)
        if cfg.backbone_weights is not None:
            load_trunk(self.encoder.trunk, cfg.backbone_weights)
        freeze = cfg.backbone_weights is not None if cfg.freeze_backbone is None else cfg.freeze_backbone
        if freeze:
            self.encoder.trunk.freeze()

    def forward_parts(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        """``view_logits``, ``fusion_weights`` (B, M, 32³); ``coarse_logits`` (fused), ``logits`` (B, 32³)."""
        b, m = check_views(images, input_size=self.input_size, model=self.name)
        view_logits, features = self.decoder(self.encoder(images.flatten(0, 1)))
        context = torch.cat([features, torch.sigmoid(view_logits).unsqueeze(1)], dim=1)
        view_logits = view_logits.unflatten(0, (b, m))
        scores = self.fusion(context.unflatten(0, (b, m)))
        coarse = fuse_logits(view_logits, scores)
        logits = coarse if self.refiner is None else self.refiner(coarse)
        return {"logits": logits, "coarse_logits": coarse, "view_logits": view_logits,
                "fusion_weights": scores.float().softmax(dim=1)}

    def forward(self, images: torch.Tensor, return_attention: bool = False):
        logits = self.forward_parts(images)["logits"]
        return (logits, {}) if return_attention else logits


def pix2vox_preset(variant: str, preset: str) -> Pix2VoxConfig:
    """Config of ``variant`` (f, a, pp_f, pp_a) for ``preset`` (paper: as published; small: 2-core CPU)."""
    if variant not in ("f", "a", "pp_f", "pp_a"):
        raise ValueError(f"unknown Pix2Vox variant {variant!r}; expected f, a, pp_f or pp_a")
    if preset not in ("paper", "small"):
        raise ValueError(f"unknown preset {preset!r} for pix2vox_{variant}; expected 'paper' or 'small'")
    plus, full = variant.startswith("pp"), variant.endswith("a")
    cfg = Pix2VoxConfig(use_refiner=full)
    if plus:
        cfg = dataclasses.replace(
            cfg, backbone="resnet50" if full else "resnet18", backbone_cut="layer2",
            head_channels=(512, 256, 256) if full else (128, 64, 64), head_kernels=(3, 3, 3),
            head_pools=(1, 2, 2), head_same_padding=True, head_activation="relu",
            fusion_channels=(9, 9, 9, 9), fusion_multiscale=True)
    elif not full:
        cfg = dataclasses.replace(cfg, head_channels=(512, 256, 128), head_kernels=(1, 3, 3),
                                  head_pools=(1, 4, 1))
    if not full:
        cfg = dataclasses.replace(cfg, decoder_channels=(128, 64, 32, 8))
    if preset == "small":
        # 128² input, a 3-stage CNN (stride 8) instead of the ImageNet trunk, narrower 3D layers:
        # 16x16 map -> head (same padding, two 2x pools) -> 32x4x4 -> 64 channels on the 2³ grid.
        # Cost is dominated by the per-view 32³ tensors (last decoder layer, fusion), hence 4 channels there.
        cfg = dataclasses.replace(
            cfg, input_size=128, backbone="small", head_channels=(32, 32, 32), head_kernels=(3, 3, 1),
            head_pools=(2, 2, 1), head_same_padding=True, decoder_channels=(32, 16, 8, 4),
            fusion_channels=(4, 2) if plus else (4,), refiner_channels=(8, 16, 32), refiner_hidden=256)
    return cfg


def _register(variant: str, display: str):
    def build(preset: str = "small", **overrides) -> Pix2Vox:
        return Pix2Vox(apply_overrides(pix2vox_preset(variant, preset), overrides), name=f"pix2vox_{variant}")

    build.__doc__ = f"Build ``pix2vox_{variant}`` with ``preset`` and config overrides (see Pix2VoxConfig)."
    return register_model(f"pix2vox_{variant}", display=display,
                          config=lambda preset: pix2vox_preset(variant, preset))(build)


build_pix2vox_f = _register("f", "Pix2Vox-F")
build_pix2vox_a = _register("a", "Pix2Vox-A")
build_pix2vox_pp_f = _register("pp_f", "Pix2Vox++/F")
build_pix2vox_pp_a = _register("pp_a", "Pix2Vox++/A")
