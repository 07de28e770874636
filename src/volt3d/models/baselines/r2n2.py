"""3D-R2N2 (Choy et al., ECCV 2016), its deep residual variant "Res3D-GRU-3", from the paper.

A shared residual 2D encoder maps each view to a 1024-d vector T(x_t); a 3D convolutional GRU on a
4³ grid of 128-channel hidden states reads the views one after the other; a residual 3D decoder
upsamples the last hidden state to 32³. The recurrence over views is the model itself: the output
depends on the order of the views (the property the paper under study argues against).
Shapes: B objects, M views, images (B, M, 3, H, W) -> logits (B, 32, 32, 32).

Deviation: the original ends with a two-class softmax per voxel; we return the logit difference
l_occupied - l_empty, whose sigmoid is that softmax's occupied probability.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
import torch.nn as nn

from volt3d.config import apply_overrides
from volt3d.models.backbones import check_views, init_msra
from volt3d.models.registry import register_model

# Shortcut of each encoder block in Res3D-GRU-3: none, 1x1 projection, or identity.
ENCODER_SHORTCUTS = ("none", "proj", "proj", "none", "proj", "identity")


@dataclass(frozen=True)
class R2N2Config:
    """Hyper-parameters of 3D-R2N2 (Res3D-GRU-3); defaults are the paper's."""

    input_size: int = 127  # S: images are S×S
    conv_channels: tuple[int, ...] = (96, 128, 256, 256, 256, 256)  # widths of the 2-D encoder's stages
    fc_features: int = 1024  # length of each view's feature vector
    hidden_channels: int = 128  # channels of the 3-D convolutional GRU's hidden grid
    grid: int = 4  # side of that hidden grid (grid³ cells)
    gru_kernel: int = 3  # kernel size of the 3-D GRU's convolutions
    decoder_channels: tuple[int, int, int, int] = (128, 128, 64, 32)  # widths of the 3-D decoder's stages
    leaky_slope: float = 0.01  # negative slope of the LeakyReLUs


class EncoderBlock(nn.Module):
    """conv-LeakyReLU-conv-LeakyReLU, plus a shortcut, then 2x2 max-pool with padding 1 (s -> s//2 + 1)."""

    def __init__(self, *, c_in: int, c_out: int, first_kernel: int, shortcut: str, slope: float):
        super().__init__()
        self.conv_a = nn.Conv2d(c_in, c_out, first_kernel, padding=first_kernel // 2)
        self.conv_b = nn.Conv2d(c_out, c_out, 3, padding=1)
        self.act = nn.LeakyReLU(slope)
        if shortcut == "identity" and c_in != c_out:
            raise ValueError(f"EncoderBlock: identity shortcut needs c_in == c_out, found {c_in} -> {c_out}")
        self.shortcut = nn.Conv2d(c_in, c_out, 1) if shortcut == "proj" else None
        self.identity = shortcut == "identity"
        self.pool = nn.MaxPool2d(2, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.act(self.conv_b(self.act(self.conv_a(x))))
        if self.shortcut is not None:
            y = y + self.shortcut(x)
        elif self.identity:
            y = y + x
        return self.pool(y)


def encoder_blocks(channels: tuple[int, ...], *, slope: float,
                   shortcuts: tuple[str, ...] = ENCODER_SHORTCUTS) -> nn.Sequential:
    """The residual 2D encoder's six blocks, (N, 3, S, S) -> (N, channels[-1], s, s) with s = S halved
    (plus one) six times: 64 -> 2, 127 -> 3. Also the trunk of ``vtt``'s ``backbone="r2n2"``."""
    if len(channels) != len(shortcuts):
        raise ValueError(f"R2N2 encoder: expected {len(shortcuts)} conv_channels, found {len(channels)}")
    return nn.Sequential(*(EncoderBlock(c_in=c_in, c_out=c, first_kernel=7 if i == 0 else 3, shortcut=sc,
                                        slope=slope)
                           for i, (c_in, c, sc) in enumerate(zip((3, *channels[:-1]), channels, shortcuts,
                                                                  strict=True))))


def encoder_side(input_size: int, blocks: int = len(ENCODER_SHORTCUTS)) -> int:
    """Side of the encoder's last map: each block's pooling (padding 1) maps s to s // 2 + 1."""
    for _ in range(blocks):
        input_size = input_size // 2 + 1
    return input_size


class R2N2Encoder(nn.Module):
    """Residual 2D encoder: six blocks, then FC + LeakyReLU. (N, 3, S, S) -> (N, fc_features).

    Shared by AttSets (its ``Base_r2n2`` network). ``out_features`` is fc_features.
    """

    def __init__(self, *, input_size: int, channels: tuple[int, ...], fc_features: int, slope: float,
                 shortcuts: tuple[str, ...] = ENCODER_SHORTCUTS):
        super().__init__()
        self.blocks = encoder_blocks(channels, slope=slope, shortcuts=shortcuts)
        side = encoder_side(input_size, len(shortcuts))
        self.fc = nn.Linear(channels[-1] * side * side, fc_features)
        self.act = nn.LeakyReLU(slope)
        self.out_features = fc_features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.fc(self.blocks(x).flatten(1)))


class ConvGRU3d(nn.Module):
    """3D convolutional GRU of 3D-R2N2 (its "Recurrence" section), over a grid g³ of C-channel states:

        u_t = σ(W_u T(x_t) + U_u * h_{t-1} + b_u),    r_t = σ(W_r T(x_t) + U_r * h_{t-1} + b_r),
        h_t = u_t ⊙ h_{t-1} + (1 - u_t) ⊙ tanh(W_h T(x_t) + U_h * (r_t ⊙ h_{t-1}) + b_h),

    with W· fully connected (F -> C·g³), U· 3D convolutions, h_0 = 0. The input terms of all views
    are computed in one batched product; only the recurrence itself loops over the M views.
    (B, M, F) -> (B, C, g, g, g).
    """

    def __init__(self, *, in_features: int, channels: int, grid: int, kernel: int):
        super().__init__()
        self.channels, self.grid = channels, grid
        self.input = nn.Linear(in_features, 3 * channels * grid ** 3, bias=False)
        self.gates = nn.Conv3d(channels, 2 * channels, kernel, padding=kernel // 2)
        self.candidate = nn.Conv3d(channels, channels, kernel, padding=kernel // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c, g = self.channels, self.grid
        wx = self.input(x).unflatten(-1, (3, c, g, g, g))
        h = wx.new_zeros(x.shape[0], c, g, g, g)
        for t in range(x.shape[1]):  # the recurrence over views: 3D-R2N2 is order-sensitive by design
            wu, wr, wh = wx[:, t].unbind(1)
            uu, ur = self.gates(h).chunk(2, dim=1)
            u, r = torch.sigmoid(wu + uu), torch.sigmoid(wr + ur)
            h = u * h + (1 - u) * torch.tanh(wh + self.candidate(r * h))
        return h


def unpool3d(x: torch.Tensor) -> torch.Tensor:
    """3D unpooling of 3D-R2N2: each voxel goes to the first corner of a 2³ block, zeros elsewhere.

    (N, C, D, H, W) -> (N, C, 2D, 2H, 2W), channels_last_3d. Written by hand: PyTorch has no index-free
    unpooling.
    """
    n, c, d, h, w = x.shape
    out = torch.empty((n, c, 2 * d, 2 * h, 2 * w), dtype=x.dtype, device=x.device,
                      memory_format=torch.channels_last_3d).zero_()
    out[:, :, ::2, ::2, ::2] = x
    return out


class DecoderBlock(nn.Module):
    """[unpool] -> conv 3³ -> LeakyReLU -> conv 3³ -> LeakyReLU, plus a shortcut.

    Shortcut: identity (equal widths) or a 1³ projection of the block input; ``side_conv`` instead adds
    a 3³ convolution of the first activation (the last block of Res3D-GRU-3).
    """

    def __init__(self, *, c_in: int, c_out: int, unpool: bool, side_conv: bool, slope: float):
        super().__init__()
        self.unpool = unpool
        self.conv_a = nn.Conv3d(c_in, c_out, 3, padding=1)
        self.conv_b = nn.Conv3d(c_out, c_out, 3, padding=1)
        self.act = nn.LeakyReLU(slope)
        self.side = nn.Conv3d(c_out, c_out, 3, padding=1) if side_conv else None
        self.proj = nn.Conv3d(c_in, c_out, 1) if not side_conv and c_in != c_out else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.unpool:
            x = unpool3d(x)
        a = self.act(self.conv_a(x))
        y = self.act(self.conv_b(a))
        if self.side is not None:
            return y + self.side(a)
        return y + (x if self.proj is None else self.proj(x))


class R2N2Decoder(nn.Module):
    """Residual 3D decoder: three unpooling blocks (g³ -> 8g³), one block at full size, conv 3³ to two
    classes. (B, C, g, g, g) -> logits (B, 8g, 8g, 8g) = l_occupied - l_empty.
    """

    def __init__(self, *, in_channels: int, channels: tuple[int, int, int, int], slope: float):
        super().__init__()
        blocks, c_in = [], in_channels
        for i, c in enumerate(channels):
            blocks.append(DecoderBlock(c_in=c_in, c_out=c, unpool=i < 3, side_conv=i == 3, slope=slope))
            c_in = c
        self.blocks = nn.Sequential(*blocks)
        self.classes = nn.Conv3d(c_in, 2, 3, padding=1)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        # channels_last_3d: oneDNN's fast layout for 3D convolutions (measured 2-15x on CPU at these widths).
        logits = self.classes(self.blocks(h.contiguous(memory_format=torch.channels_last_3d)))
        return logits[:, 1] - logits[:, 0]


class R2N2(nn.Module):
    """3D-R2N2: shared encoder over B·M views, 3D conv GRU over the M views in order, decoder."""

    def __init__(self, cfg: R2N2Config, *, name: str = "r2n2"):
        super().__init__()
        self.cfg, self.name, self.input_size = cfg, name, cfg.input_size
        if cfg.grid * 8 != 32:
            raise ValueError(f"{name}: grid must be 4 (4³ upsampled three times to 32³), found {cfg.grid}")
        self.encoder = R2N2Encoder(input_size=cfg.input_size, channels=cfg.conv_channels,
                                   fc_features=cfg.fc_features, slope=cfg.leaky_slope)
        self.gru = ConvGRU3d(in_features=cfg.fc_features, channels=cfg.hidden_channels, grid=cfg.grid,
                             kernel=cfg.gru_kernel)
        self.decoder = R2N2Decoder(in_channels=cfg.hidden_channels, channels=cfg.decoder_channels,
                                   slope=cfg.leaky_slope)
        init_msra(self, slope=cfg.leaky_slope)  # MSRA init as the original; PyTorch's default vanishes here
        with torch.no_grad():  # the residual stacks grow the variance: start from logits near 0 instead
            self.decoder.classes.weight.mul_(0.1)

    def forward(self, images: torch.Tensor, return_attention: bool = False):
        b, m = check_views(images, input_size=self.input_size, model=self.name)
        features = self.encoder(images.flatten(0, 1)).unflatten(0, (b, m))
        logits = self.decoder(self.gru(features)).float()
        return (logits, {}) if return_attention else logits


def r2n2_preset(preset: str) -> R2N2Config:
    """``paper``: Res3D-GRU-3 at 127² input; ``small``: 64² input, narrower layers, for a 2-core CPU."""
    if preset == "paper":
        return R2N2Config()
    if preset == "small":
        return dataclasses.replace(R2N2Config(), input_size=64, conv_channels=(8, 16, 32, 64, 64, 64),
                                   fc_features=256, hidden_channels=32, decoder_channels=(32, 16, 8, 4))
    raise ValueError(f"unknown preset {preset!r} for r2n2; expected 'paper' or 'small'")


@register_model("r2n2", config=r2n2_preset, display="3D-R2N2")
def build_r2n2(preset: str = "small", **overrides) -> R2N2:
    """Build ``r2n2`` with ``preset`` and config overrides (see R2N2Config)."""
    return R2N2(apply_overrides(r2n2_preset(preset), overrides))
