"""ImageNet trunks with torchvision's parameter names, and loading their weights from a local file.

The trunks rebuild the module trees of torchvision's ``vgg16``, ``vgg16_bn`` and ``resnet50`` so that
their state-dict keys match the released files (``vgg16-397923af.pth``, ``vgg16_bn-6c64b313.pth``,
``resnet50-*.pth``) one to one, without depending on torchvision:

- :class:`VGG16Trunk` holds ``features`` (an ``nn.Sequential`` with torchvision's indices, so its keys
  are ``features.N.weight``), optionally cut after a named layer (``cut="conv4_1"``) or after the first
  ``num_layers`` modules (torchvision's ``features[:num_layers]``).
- :class:`ResNetTrunk` (ResNet-18 or -50; :class:`ResNet50Trunk`) holds ``conv1``, ``bn1``, ``layer1`` ..
  ``layer4`` (v1.5: stride on the 3x3 convolution), optionally stopping after an earlier layer.
- :class:`SmallCNN` is the cheap stand-in the ``small`` presets use in their place.

:func:`load_pretrained` reads ``.pth`` (always ``torch.load(weights_only=True)``) or ``.safetensors``
and reports missing, unexpected and mis-shaped keys by name. Input: (B, 3, H, W) ImageNet-normalised.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn as nn

VGG16_CFG: tuple[int | str, ...] = (64, 64, "M", 128, 128, "M", 256, 256, 256, "M",
                                    512, 512, 512, "M", 512, 512, 512, "M")
_VGG16_NAMES = ("conv1_1", "conv1_2", "pool1", "conv2_1", "conv2_2", "pool2", "conv3_1", "conv3_2", "conv3_3",
                "pool3", "conv4_1", "conv4_2", "conv4_3", "pool4", "conv5_1", "conv5_2", "conv5_3", "pool5")


class FreezableTrunk(nn.Module):
    """A trunk that can be frozen: no gradients, and BatchNorm statistics fixed (eval mode kept)."""

    frozen: bool = False

    def freeze(self, frozen: bool = True) -> FreezableTrunk:
        self.frozen = frozen
        for p in self.parameters():
            p.requires_grad_(not frozen)
        if frozen:
            super().train(False)
        return self

    def train(self, mode: bool = True) -> FreezableTrunk:
        return super().train(mode and not self.frozen)


def vgg16_num_layers(cut: str, *, batch_norm: bool) -> int:
    """Number of ``features`` modules up to and including layer ``cut`` (and its ReLU for a conv).

    ``cut`` is one of ``conv1_1`` .. ``conv5_3`` or ``pool1`` .. ``pool5``. Example: Pix2Vox's
    ``vgg16_bn.features[:27]`` is ``vgg16_num_layers("conv4_1", batch_norm=True) == 27``.
    """
    if cut not in _VGG16_NAMES:
        raise ValueError(f"unknown VGG16 layer {cut!r}; expected one of {', '.join(_VGG16_NAMES)}")
    per_conv = 3 if batch_norm else 2
    n = 0
    for name in _VGG16_NAMES:
        n += 1 if name.startswith("pool") else per_conv
        if name == cut:
            return n
    raise AssertionError("unreachable")


class VGG16Trunk(FreezableTrunk):
    """torchvision ``vgg16(_bn).features``, optionally cut: (B, 3, H, W) -> (B, C, H/s, W/s).

    Give at most one of ``cut`` (a layer name, see :func:`vgg16_num_layers`) and ``num_layers``
    (keep ``features[:num_layers]``); neither keeps all 31 (44 with BN) modules.
    ``out_channels`` and ``stride`` describe the output.
    """

    def __init__(self, *, batch_norm: bool = False, cut: str | None = None, num_layers: int | None = None,
                 frozen: bool = False):
        super().__init__()
        if cut is not None and num_layers is not None:
            raise ValueError("VGG16Trunk: give cut or num_layers, not both")
        layers: list[nn.Module] = []
        channels, self.out_channels, self.stride = 3, 3, 1
        for v in VGG16_CFG:
            if v == "M":
                layers.append(nn.MaxPool2d(kernel_size=2, stride=2))
                continue
            layers.append(nn.Conv2d(channels, v, kernel_size=3, padding=1))
            if batch_norm:
                layers.append(nn.BatchNorm2d(v))
            layers.append(nn.ReLU(inplace=True))
            channels = v
        if cut is not None:
            num_layers = vgg16_num_layers(cut, batch_norm=batch_norm)
        if num_layers is not None and not 1 <= num_layers <= len(layers):
            raise ValueError(f"VGG16Trunk: num_layers must be in 1..{len(layers)}, found {num_layers}")
        self.features = nn.Sequential(*layers[:num_layers])
        for m in self.features:
            if isinstance(m, nn.Conv2d):
                self.out_channels = m.out_channels
            elif isinstance(m, nn.MaxPool2d):
                self.stride *= 2
        self.batch_norm = batch_norm
        if frozen:
            self.freeze()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x)


class BasicBlock(nn.Module):
    """ResNet-18/34 block (torchvision names: conv1/bn1, conv2/bn2, downsample)."""

    expansion = 1

    def __init__(self, *, in_channels: int, width: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, width, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = None
        if stride != 1 or in_channels != width:
            self.downsample = nn.Sequential(nn.Conv2d(in_channels, width, 1, stride=stride, bias=False),
                                            nn.BatchNorm2d(width))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(y)) + identity)


class Bottleneck(nn.Module):
    """ResNet-50 bottleneck (torchvision v1.5 names: conv1/bn1, conv2/bn2 with the stride, conv3/bn3)."""

    expansion = 4

    def __init__(self, *, in_channels: int, width: int, stride: int = 1):
        super().__init__()
        out = width * self.expansion
        self.conv1 = nn.Conv2d(in_channels, width, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, stride=stride, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = nn.Conv2d(width, out, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = None
        if stride != 1 or in_channels != out:
            self.downsample = nn.Sequential(nn.Conv2d(in_channels, out, 1, stride=stride, bias=False),
                                            nn.BatchNorm2d(out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.relu(self.bn2(self.conv2(y)))
        return self.relu(self.bn3(self.conv3(y)) + identity)


_RESNET_DEPTHS: dict[int, tuple[type[nn.Module], tuple[int, int, int, int]]] = {
    18: (BasicBlock, (2, 2, 2, 2)),
    50: (Bottleneck, (3, 4, 6, 3)),
}


class ResNetTrunk(FreezableTrunk):
    """torchvision ``resnet18``/``resnet50`` without ``avgpool``/``fc``, up to ``layer{last_layer}``.

    (B, 3, H, W) -> (B, C, H/s, W/s) with s = 4·2^(last_layer-1); C = 64·2^(last_layer-1)·expansion
    (expansion 1 for ResNet-18, 4 for ResNet-50).
    """

    def __init__(self, *, depth: int = 50, last_layer: int = 4, frozen: bool = False):
        super().__init__()
        if depth not in _RESNET_DEPTHS:
            raise ValueError(f"ResNetTrunk: depth must be one of {sorted(_RESNET_DEPTHS)}, found {depth}")
        if last_layer not in (1, 2, 3, 4):
            raise ValueError(f"ResNetTrunk: last_layer must be 1..4, found {last_layer}")
        block, counts = _RESNET_DEPTHS[depth]
        self.conv1 = nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        channels = 64
        stages = list(zip(counts, (64, 128, 256, 512), strict=True))[:last_layer]
        for i, (blocks, width) in enumerate(stages):
            stride = 1 if i == 0 else 2
            layer = [block(in_channels=channels, width=width, stride=stride)]
            channels = width * block.expansion
            layer += [block(in_channels=channels, width=width) for _ in range(blocks - 1)]
            self.add_module(f"layer{i + 1}", nn.Sequential(*layer))
        self.depth = depth
        self.last_layer = last_layer
        self.out_channels = channels
        self.stride = 4 * 2 ** (last_layer - 1)
        if frozen:
            self.freeze()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        for i in range(1, self.last_layer + 1):
            x = getattr(self, f"layer{i}")(x)
        return x


class ResNet50Trunk(ResNetTrunk):
    """:class:`ResNetTrunk` with ``depth=50`` (Pix2Vox++/A)."""

    def __init__(self, *, last_layer: int = 4, frozen: bool = False):
        super().__init__(depth=50, last_layer=last_layer, frozen=frozen)


class SmallCNN(FreezableTrunk):
    """A cheap trunk for the CPU presets: conv-BN-ReLU stages, (B, 3, H, W) -> (B, C, H/s, W/s).

    ``channels`` gives each stage's width. Every stage after the first is a 3×3 convolution of
    stride 2. The first (the stem) has stride ``stem``: 2 is a 3×3 convolution like the others; a
    larger value is a patchify stem, a ``stem``×``stem`` convolution of stride ``stem`` (ConvNeXt's
    stem), which never makes a full-resolution feature map. s = stem · 2^(len(channels) − 1).

    Why a patchify stem for the small presets: on CPU the stride-2 stem's 64² × 32 maps made half of
    an EVolT-small training step, nearly all of it memory-bound BatchNorm and ReLU passes
    (``benchmarks/README.md``).
    """

    def __init__(self, *, channels: Sequence[int] = (16, 32, 64, 128), stem: int = 2, frozen: bool = False):
        super().__init__()
        if not channels:
            raise ValueError("SmallCNN: channels must name at least one stage")
        if stem < 2:
            raise ValueError(f"SmallCNN: stem stride must be >= 2, found {stem}")
        layers: list[nn.Module] = []
        c_in = 3
        for i, c in enumerate(channels):
            if i == 0 and stem > 2:
                conv = nn.Conv2d(c_in, c, stem, stride=stem, bias=False)
            else:
                conv = nn.Conv2d(c_in, c, 3, stride=2, padding=1, bias=False)
            layers += [conv, nn.BatchNorm2d(c), nn.ReLU(inplace=True)]
            c_in = c
        self.features = nn.Sequential(*layers)
        self.out_channels = c_in
        self.stride = stem * 2 ** (len(channels) - 1)
        if frozen:
            self.freeze()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x)


@dataclass(frozen=True)
class LoadReport:
    """What :func:`load_pretrained` did: keys loaded, and file keys left unused (listed, not loaded)."""

    loaded: list[str]
    unused: list[str]


def read_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """Tensors of a local ``.pth``/``.pt`` (``torch.load(weights_only=True)``) or ``.safetensors`` file.

    A checkpoint that wraps its weights under ``"state_dict"`` or ``"model"`` is unwrapped.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pretrained weights not found: {path}")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        state = load_file(str(path), device="cpu")
    elif path.suffix in (".pth", ".pt", ".bin"):
        state = torch.load(path, map_location="cpu", weights_only=True)
    else:
        raise ValueError(f"{path}: expected a .pth, .pt or .safetensors file, found suffix {path.suffix!r}")
    for wrapper in ("state_dict", "model"):
        if isinstance(state, Mapping) and isinstance(state.get(wrapper), Mapping):
            state = state[wrapper]
    if not isinstance(state, Mapping):
        raise ValueError(f"{path}: expected a mapping of tensors, found {type(state).__name__}")
    return {k: v for k, v in state.items() if isinstance(v, torch.Tensor)}


def _listing(keys: Sequence[str], limit: int = 12) -> str:
    shown = ", ".join(keys[:limit])
    return shown + (f", ... ({len(keys) - limit} more)" if len(keys) > limit else "")


def load_pretrained(module: nn.Module, path: str | Path, *, strict: bool = True, prefix: str = "",
                    key_map: Mapping[str, str] | Callable[[str], str] | None = None,
                    ignore: Sequence[str] = (), freeze: bool = False) -> LoadReport:
    """Load the weights in ``path`` into ``module`` by torchvision-style key names.

    File keys are mapped as follows: keys not starting with ``prefix`` are unused, the prefix is
    stripped (e.g. ``prefix="features."`` loads a whole ``vgg16`` file into a bare ``Sequential``),
    then ``key_map`` (a dict of renames or a function) is applied. Every module key must be found
    with the same shape (``num_batches_tracked`` may be absent, as in older torchvision files);
    otherwise ``ValueError`` lists the missing and mis-shaped keys. With ``strict``, file keys that
    map to nothing in the module are also an error unless they start with one of ``ignore``
    (e.g. ``("classifier.",)``, or the layers beyond a trunk's cut). ``freeze`` freezes the module.
    """
    state = read_state_dict(path)
    own = module.state_dict()
    mapped: dict[str, torch.Tensor] = {}
    unused: list[str] = []
    for key, tensor in state.items():
        if not key.startswith(prefix):
            unused.append(key)
            continue
        name = key[len(prefix):]
        if key_map is not None:
            name = key_map(name) if callable(key_map) else key_map.get(name, name)
        if name in own:
            mapped[name] = tensor
        else:
            unused.append(key)
    missing = [k for k in own if k not in mapped and not k.endswith("num_batches_tracked")]
    shapes = [f"{k}: module {tuple(own[k].shape)} vs file {tuple(v.shape)}"
              for k, v in mapped.items() if own[k].shape != v.shape]
    unexpected = [k for k in unused if not any(k.startswith(p) for p in ignore)] if strict else []
    if missing or shapes or unexpected:
        lines = [f"cannot load {path} into {type(module).__name__}:"]
        if missing:
            lines.append(f"  missing keys ({len(missing)}): {_listing(missing)}")
        if shapes:
            lines.append(f"  shape mismatches ({len(shapes)}): {_listing(shapes)}")
        if unexpected:
            lines.append(f"  unexpected keys ({len(unexpected)}): {_listing(unexpected)}")
        if missing and unused:
            lines.append(f"  file keys not used ({len(unused)}): {_listing(unused)}; check prefix/key_map")
        raise ValueError("\n".join(lines))
    with torch.no_grad():
        for name, tensor in mapped.items():
            own[name].copy_(tensor.to(own[name].dtype))
    if freeze:
        if isinstance(module, FreezableTrunk):
            module.freeze()
        else:
            module.requires_grad_(False)
    return LoadReport(loaded=sorted(mapped), unused=sorted(unused))


def trunk_ignore(trunk: nn.Module) -> tuple[str, ...]:
    """File-key prefixes a torchvision file holds beyond what ``trunk`` keeps (classifier, cut layers)."""
    if isinstance(trunk, VGG16Trunk):
        total = len(VGG16_CFG) + sum(v != "M" for v in VGG16_CFG) * (2 if trunk.batch_norm else 1)
        return ("classifier.",) + tuple(f"features.{i}." for i in range(len(trunk.features), total))
    if isinstance(trunk, ResNetTrunk):
        return ("fc.",) + tuple(f"layer{i}." for i in range(trunk.last_layer + 1, 5))
    return ()


def load_trunk(trunk: nn.Module, path: str | Path, *, freeze: bool = False) -> LoadReport:
    """Load a whole torchvision ImageNet file into a (possibly cut) trunk; anything else is an error."""
    return load_pretrained(trunk, path, strict=True, ignore=trunk_ignore(trunk), freeze=freeze)


def init_msra(module: nn.Module, *, slope: float = 0.0, linear_std: float | None = None) -> None:
    """He (MSRA) normal initialisation of every conv / linear weight in ``module``, zero biases, BN at (1, 0).

    The baselines' original code initialises this way; PyTorch's default init lets the signal vanish
    through their deep stacks (outputs at init that hardly depend on the input). ``linear_std``, when
    given, draws linear weights from N(0, linear_std²) instead (Pix2Vox's refiner).
    """
    for m in module.modules():
        if isinstance(m, nn.Linear) and linear_std is not None:
            nn.init.normal_(m.weight, std=linear_std)
        elif isinstance(m, nn.ConvTranspose3d):
            # Each output voxel sees in_channels x prod(kernel / stride) inputs.
            taps = (max(1, k // s) for k, s in zip(m.kernel_size, m.stride, strict=True))
            fan = m.in_channels * math.prod(taps)
            nn.init.normal_(m.weight, std=nn.init.calculate_gain("leaky_relu", slope) / math.sqrt(fan))
        elif isinstance(m, nn.Conv2d | nn.Conv3d | nn.Linear):
            nn.init.kaiming_normal_(m.weight, a=slope, nonlinearity="leaky_relu")
        elif isinstance(m, nn.BatchNorm2d | nn.BatchNorm3d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
        else:
            continue
        if getattr(m, "bias", None) is not None and not isinstance(m, nn.BatchNorm2d | nn.BatchNorm3d):
            nn.init.zeros_(m.bias)


def check_views(images: torch.Tensor, *, input_size: int, model: str) -> tuple[int, int]:
    """Validate the model input (B, M, 3, H, W) with H = W = ``input_size``; return (B, M)."""
    if not isinstance(images, torch.Tensor) or images.dim() != 5:
        shape = tuple(images.shape) if isinstance(images, torch.Tensor) else type(images).__name__
        raise ValueError(f"{model}: expected images of shape (B, M, 3, H, W), found {shape}")
    b, m, c, h, w = images.shape
    if c != 3:
        raise ValueError(f"{model}: expected 3 colour channels at dim 2 of (B, M, 3, H, W), found {c} "
                         f"(shape {tuple(images.shape)})")
    if m == 0:
        raise ValueError(f"{model}: expected at least one view (M >= 1), found M = 0")
    if (h, w) != (input_size, input_size):
        raise ValueError(f"{model}: expected {input_size}x{input_size} images (model.input_size), "
                         f"found {h}x{w}")
    if not images.is_floating_point():
        raise ValueError(f"{model}: expected float images normalised with ImageNet mean/std, "
                         f"found {images.dtype}")
    return b, m
