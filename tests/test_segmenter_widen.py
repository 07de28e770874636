"""A segmenter widened without changing what it computes (segment_train.widen), training from one, and
experiments/backgrounds.py's reader of Qt resource bundles (GCompris's photographs and cut-outs)."""

from __future__ import annotations

import io
import struct
import zlib

import numpy as np
import pytest
import torch
from PIL import Image
from scripts import experiment

from volt3d import segment
from volt3d.data.procedural import generate as gen
from volt3d.segment_train import train, widen

WIDE = (24, 48, 72, 96, 144)


def _net(seed: int = 0) -> segment.SegNet:
    """A small net with non-trivial batch-norm statistics, in eval mode."""
    torch.manual_seed(seed)
    net = segment.SegNet((8, 12, 16, 20, 24))
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
    return net.eval()


def test_widen_computes_what_the_narrow_net_did_across_the_skip_connections():
    net, x = _net(), torch.randn(2, 3, 64, 96)
    wide = widen(net, (16, 20, 24, 40, 48), noise=0.0).eval()
    assert wide.widths == (16, 20, 24, 40, 48)
    assert sum(p.numel() for p in wide.parameters()) > 2 * sum(p.numel() for p in net.parameters())
    with torch.no_grad():
        assert torch.allclose(wide(x), net(x), atol=1e-4)
        moved = (widen(net, (16, 20, 24, 40, 48), noise=0.01).eval()(x) - net(x)).abs().max()
    assert 0 < moved < 0.1 * net(x).abs().max()  # the noise breaks the copies' symmetry, a little


def test_widen_refuses_fewer_channels_or_another_depth():
    with pytest.raises(ValueError, match="cannot widen 12 channels to 10"):
        widen(_net(), (8, 10, 16, 20, 24))
    with pytest.raises(ValueError, match="need 5 stages"):
        widen(_net(), (8, 12, 16, 20))


def test_training_from_a_narrow_segmenter_with_wider_widths_starts_from_it_widened(tmp_path):
    root = gen.generate_dataset(tmp_path / "d", per_category=5, seed=2, categories=["chair"], progress=False)
    narrow = tmp_path / "narrow.safetensors"
    segment.save(_net(), narrow, {"format": "volt3d-segmenter"})
    card = train([root], tmp_path / "wide.safetensors", steps=2, batch=2, workers=0, val_every=2,
                 val_samples=4, init=narrow, widths=(16, 20, 24, 40, 48))
    assert card["widths"] == [16, 20, 24, 40, 48] and card["widened_from"] == [8, 12, 16, 20, 24]
    assert segment.load(tmp_path / "wide.safetensors").net.widths == (16, 20, 24, 40, 48)


def _rcc(files: dict[str, tuple[bytes, bool]]) -> bytes:
    """A version-3 Qt resource bundle of one directory ``pics`` holding ``files`` (name: (bytes, zlib))."""
    names, payload, offsets = b"", b"", {}
    for n in ["pics", *files]:
        offsets[n] = len(names)
        names += struct.pack(">HI", len(n), 0) + n.encode("utf-16-be")
    entries = [struct.pack(">IHII", 0, 2, 1, 1) + bytes(8),  # the root: one child, entry 1
               struct.pack(">IHII", offsets["pics"], 2, len(files), 2) + bytes(8)]
    for n, (data, packed) in files.items():
        blob = struct.pack(">I", len(data)) + zlib.compress(data) if packed else data
        entries.append(struct.pack(">IHHHI", offsets[n], 1 if packed else 0, 0, 0, len(payload)) + bytes(8))
        payload += struct.pack(">I", len(blob)) + blob
    tree = b"".join(entries)
    head = 20
    return (b"qres" + struct.pack(">4I", 3, head, head + len(tree), head + len(tree) + len(payload))
            + tree + payload + names)


def _png(img: Image.Image) -> bytes:
    buf = io.BytesIO()
    img.save(buf, "PNG")
    return buf.getvalue()


def test_rcc_files_reads_plain_and_compressed_resources_with_their_paths():
    bg = experiment("backgrounds")
    out = dict(bg.rcc_files(_rcc({"a.txt": (b"plain bytes", False), "b.txt": (b"packed " * 40, True)})))
    assert out == {"pics/a.txt": b"plain bytes", "pics/b.txt": b"packed " * 40}
    with pytest.raises(ValueError, match="not a Qt resource file"):
        bg.rcc_files(b"RIFF0000WEBP")


def test_gcompris_sorts_photographs_from_cut_outs_and_leaves_out_the_categories(tmp_path):
    bg = experiment("backgrounds")
    photo = Image.fromarray(np.random.default_rng(0).integers(0, 255, (240, 320, 3), np.uint8))
    cut = np.zeros((300, 300, 4), np.uint8)
    cut[50:250, 50:250] = (200, 40, 40, 255)
    cutout = Image.fromarray(cut)
    bundle = _rcc({"horse.png": (_png(photo), False), "chair.png": (_png(photo), False),
                   "apple.png": (_png(cutout), True), "tiny.png": (_png(photo.resize((90, 60))), False)})
    folder = tmp_path / bg.GCOMPRIS
    folder.mkdir(parents=True)
    (folder / "things.rcc").write_bytes(bundle)
    photos, props = bg.gcompris(tmp_path)
    assert [n.rsplit("/", 1)[-1] for n, _ in photos] == ["horse.png"]
    assert [n.rsplit("/", 1)[-1] for n, _ in props] == ["apple.png"]
    assert Image.open(io.BytesIO(props[0][1])).mode == "RGBA"
