"""The fast inference path: weights kept in bf16, channels-last memory, optionally one compiled graph.

Why not autocast at inference: autocast converts every weight to bf16 on every call. Keeping the
weights in bf16 converts them once; with channels-last input the VGG16/Pix2Vox convolutions run
oneDNN's bf16 (AMX) kernels with no layout copies. Measured on the 2-core development machine
(``benchmarks/README.md``, inference table): EVolT's paper preset at 24 views takes a fraction of
the fp32 time, and the 3D baselines get the same treatment so that comparisons stay fair.

    fast = FastInference(model)            # eval mode, bf16 weights, channels-last; a new module
    logits = fast(images)                  # images float32 (B, M, 3, S, S) -> float32 logits

Numerics: bf16 has an 8-bit mantissa. At 24 views the paper presets' probabilities moved by at most
0.011 against fp32 and at most 0.1 % of voxels changed side of the threshold, except Pix2Vox++/A
(0.24 and 0.33 %; ``benchmarks/README.md``, inference table; ``tests/test_fast.py`` checks every
model). Folding BatchNorm into the kernels also rounds differently, so where agreement with fp32
evaluation matters use the plain model (``volt3d reconstruct --no-fast``).
"""

from __future__ import annotations

import contextlib
import copy

import torch
import torch.nn as nn


def bf16_supported(device: torch.device | str = "cpu") -> bool:
    """Whether ``device`` runs bf16 matmuls and convolutions natively: a CPU with AVX512-BF16 or AMX
    (oneDNN's own check also accepts plain AVX-512, where bf16 is emulated), or a CUDA device with bf16
    support. Elsewhere bf16 is emulated and no faster than fp32."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        names = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
        checks = [getattr(torch.cpu, n, None) for n in names]
        return torch.backends.mkldnn.is_available() and any(f is not None and f() for f in checks)
    return False


def to_channels_last(model: nn.Module, *, three_d: bool = True) -> nn.Module:
    """``model`` (in place) with every 4-D parameter and buffer (2-D conv kernels) channels-last and,
    with ``three_d``, every 5-D one (Conv3d kernels of Pix2Vox, 3D-R2N2, AttSets) channels-last-3d: the
    layouts oneDNN's convolutions read without a reorder."""
    for t in [*model.parameters(), *model.buffers()]:
        if t.dim() == 4:
            t.data = t.data.contiguous(memory_format=torch.channels_last)
        elif t.dim() == 5 and three_d:
            t.data = t.data.contiguous(memory_format=torch.channels_last_3d)
    return model


def channels_last_views(images: torch.Tensor) -> torch.Tensor:
    """Images (B, M, 3, S, S) with strides such that ``images.flatten(0, 1)``, what the view CNN sees,
    is a channels-last (B·M, 3, S, S); a no-op when they already are."""
    if images.dim() != 5 or images.permute(0, 1, 3, 4, 2).is_contiguous():
        return images
    return images.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)


class ConvReLU(nn.Module):
    """A Conv2d, its BatchNorm (eval statistics, folded into the kernel and bias) and its ReLU as one
    oneDNN convolution with a ReLU post-op: the activation is written once instead of being read and
    written again by a separate ReLU. In the paper presets the separate ReLUs over VGG16's 224² maps
    took 22 % of EVolT's inference (``benchmarks/README.md``, profile). Inference only, CPU only.
    """

    def __init__(self, conv: nn.Conv2d, bn: nn.BatchNorm2d | None = None):
        super().__init__()
        w = conv.weight.detach().float()
        b = conv.bias.detach().float() if conv.bias is not None else torch.zeros(w.shape[0])
        if bn is not None:
            gamma = bn.weight.detach().float() if bn.weight is not None else torch.ones(w.shape[0])
            beta = bn.bias.detach().float() if bn.bias is not None else torch.zeros(w.shape[0])
            scale = gamma / torch.sqrt(bn.running_var.float() + bn.eps)
            w = w * scale[:, None, None, None]
            b = (b - bn.running_mean.float()) * scale + beta
        dtype = conv.weight.dtype
        self.weight = nn.Parameter(w.to(dtype).contiguous(memory_format=torch.channels_last),
                                   requires_grad=False)
        self.bias = nn.Parameter(b.to(dtype), requires_grad=False)
        self.stride, self.padding = list(conv.stride), list(conv.padding)
        self.dilation, self.groups = list(conv.dilation), conv.groups

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.contiguous(memory_format=torch.channels_last)
        return torch.ops.mkldnn._convolution_pointwise(x, self.weight, self.bias, self.padding, self.stride,
                                                       self.dilation, self.groups, "relu", [], "")


def fuse_conv_relu(model: nn.Module) -> int:
    """Replace, in place, every Conv2d → (BatchNorm2d →) ReLU run inside an ``nn.Sequential`` by a
    :class:`ConvReLU` (the BatchNorm and ReLU become ``nn.Identity``, so module indices and state-dict
    keys of the rest stay put); returns how many. Only where oneDNN's fused op exists and the
    convolution pads with zeros by a fixed amount."""
    if not (torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_convolution_pointwise")):
        return 0
    n = 0
    for seq in [m for m in model.modules() if isinstance(m, nn.Sequential)]:
        layers = list(seq)
        for i, conv in enumerate(layers):
            if not isinstance(conv, nn.Conv2d) or conv.padding_mode != "zeros" \
                    or isinstance(conv.padding, str):
                continue
            bn = layers[i + 1] if i + 1 < len(layers) and isinstance(layers[i + 1], nn.BatchNorm2d) else None
            if bn is not None and bn.running_var is None:  # batch statistics at inference: nothing to fold
                continue
            j = i + 1 + (bn is not None)
            if j < len(layers) and isinstance(layers[j], nn.ReLU):
                seq[i] = ConvReLU(conv, bn)
                if bn is not None:
                    seq[i + 1] = nn.Identity()
                seq[j] = nn.Identity()
                n += 1
    return n


class FastInference(nn.Module):
    """A copy of ``model`` for inference only: eval mode, weights in ``dtype``, channels-last.

    On CPU every Conv2d → (BatchNorm2d →) ReLU becomes one fused oneDNN convolution
    (:func:`fuse_conv_relu`). ``forward(images, **kwargs)`` casts the images to ``dtype`` in
    channels-last layout, runs the
    copy under ``torch.inference_mode`` and returns float32 logits (and whatever else the model
    returns, e.g. attention scores, as it returns them). ``compile=True`` wraps the copy in
    ``torch.compile`` (inductor, weights frozen as constants): the first call per view count pays the
    compilation (tens of seconds on 2 cores), later calls run the compiled graph; it pays for a
    long-running process such as ``volt3d app``, not for one reconstruction.
    """

    def __init__(self, model: nn.Module, *, dtype: torch.dtype = torch.bfloat16, channels_last: bool = True,
                 compile: bool = False):
        super().__init__()
        self.device = next(model.parameters(), torch.empty(0)).device
        if dtype == torch.bfloat16 and not bf16_supported(self.device):
            dtype = torch.float32  # emulated bf16 would be slower than fp32
        self.dtype, self.channels_last, self.compiled = dtype, channels_last, compile
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        # Folded in fp32, then cast; compile fuses on its own.
        self.fused = fuse_conv_relu(self.model) if self.device.type == "cpu" and not compile else 0
        self.model.to(dtype)
        if channels_last:
            to_channels_last(self.model)
        for name in ("input_size", "name"):
            if hasattr(model, name):
                setattr(self, name, getattr(model, name))
        # Not a submodule: the state dict holds the weights once, under model.*
        self.__dict__["_run"] = torch.compile(self.model) if compile else self.model
        super().train(False)

    def train(self, mode: bool = True) -> FastInference:
        if mode:
            raise RuntimeError("FastInference is for inference only; train the original model")
        return super().train(False)

    def forward(self, images: torch.Tensor, **kwargs):
        images = images.to(self.device, self.dtype)
        if self.channels_last:
            images = channels_last_views(images)
        with torch.inference_mode(), self._compile_settings():
            out = self._run(images, **kwargs)
        if isinstance(out, tuple):
            return (out[0].float(), *out[1:])
        return out.float()

    def _compile_settings(self):
        """Inductor settings for this model's graphs only (compilation happens at the first call of each
        view count; after the second, M is compiled as a dynamic size): weights frozen as constants,
        so that oneDNN prepacks them once."""
        if not self.compiled:
            return contextlib.nullcontext()
        import torch._inductor.config as inductor_config

        return inductor_config.patch(freezing=True)
