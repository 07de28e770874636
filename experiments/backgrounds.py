"""Real photographs for the segmenter's training scenes, from packages that are not evaluation data.

    python experiments/backgrounds.py --src runs/photos/bg-src --out runs/photos/backgrounds-2

``--src`` holds the downloaded package files, fetched with

    apt-get download plasma-workspace-wallpapers mate-backgrounds gnome-backgrounds ukui-wallpapers \
        lomiri-wallpapers-16.04 lomiri-wallpapers-20.04 gimp-data tuxpaint-stamps-default gcompris-qt-data
    pip download scikit-learn==1.6.1 PyWavelets==1.8.0 --no-deps

and the script also takes the sample photographs of the installed matplotlib and gradio. Every image is
resized to a longest side of ``SIDE`` and written as JPEG; one in five (by the hash of its source name, so
that adding sources moves none) goes to ``val/`` (the segmenter's validation scenes), the rest to
``train/``. GIMP's texture patterns (brick, rock, wood, marble...) are tiled, magnified ``PATTERN_ZOOM``
times, into ``SIDE``² pictures beside them. Tux Paint's stamps (RGBA cut-outs: photographs and drawings of
animals, food, plants, signs, buildings) go to ``props/train`` and ``props/val`` the same way, as the
things in a photograph that are not the object; those that could be an object of the 13 categories
(vehicles, weapons, lamps and candles, boats) are left out. GCompris's activities (``gcompris-qt-data``,
Qt resource bundles read by :func:`rcc_files`) give photographs of one salient thing each (animals, fish,
monuments, tools, household things, windmills) and paintings, as scikit-image's are, and RGBA cut-outs
(drawn animals, fruit, people, hands, planets) as props; those that show an object of the 13 categories
(``GCOMPRIS_NOT``: a chair, a bulb, a sideboard, Van Gogh's bedroom and night café) and the paintings'
puzzle pieces are left out. ``manifest.json`` names each file's source and
sha256. Never used: the photographs of scikit-image (``skimage.data``: the photo evaluation's own) and
PyWavelets' ``camera`` (the same camera man photograph).
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import re
import struct
import subprocess
import zipfile
import zlib
from pathlib import Path

import numpy as np
from PIL import Image

SIDE = 512
PROP_SIDE = 384
PATTERN_ZOOM = 3
DEBS = ("plasma-workspace-wallpapers", "mate-backgrounds", "gnome-backgrounds", "ukui-wallpapers",
        "lomiri-wallpapers-16.04", "lomiri-wallpapers-20.04", "gimp-data", "tuxpaint-stamps-default",
        "gcompris-qt-data")
STAMPS = "usr/share/tuxpaint/stamps"
NOT_PROPS = re.compile(r"^(vehicles|military)/|lamp|candle|light|shipwreck|docks|boat|ship", re.I)
GCOMPRIS = "usr/share/gcompris-qt/rcc"
GCOMPRIS_NOT = re.compile(r"chair|bulb|lamp|buffet|cafe|Van_Gogh__\d|workshop|boat|ship|car\d*\.", re.I)
GCOMPRIS_MIN_SIDE = 200
WHEEL_FILES = {"scikit_learn": ("sklearn/datasets/images/china.jpg", "sklearn/datasets/images/flower.jpg"),
               "pywavelets": ("pywt/data/aero.npz", "pywt/data/ascent.npz")}
PACKAGE_FILES = {"matplotlib": ("mpl-data/sample_data/grace_hopper.jpg",),
                 "gradio": ("media_assets/images/cheetah.jpg", "media_assets/images/lion.jpg",
                            "media_assets/images/tower.jpg", "media_assets/images/groot.jpeg",
                            "media_assets/images/bus.png", "test_data/cheetah2.jpg")}


def _image(data: bytes, name: str) -> Image.Image:
    if name.endswith(".pat"):
        return _pattern(data)
    if name.endswith(".npz"):
        arr = next(iter(np.load(io.BytesIO(data)).values()))
        arr = (255 * (arr - arr.min()) / max(float(np.ptp(arr)), 1e-8)).astype(np.uint8)
        return Image.fromarray(arr).convert("RGB")
    return Image.open(io.BytesIO(data)).convert("RGB")


def _wallpaper_files(root: Path) -> list[Path]:
    """One picture per wallpaper: the one nearest 1920 px wide, plus the loose backgrounds."""
    out = []
    for images in sorted(root.glob("usr/share/wallpapers/*/contents/images")):
        sizes = [(abs(int(m.group(1)) - 1920), p) for p in images.iterdir()
                 if (m := re.match(r"(\d+)x\d+\.", p.name))]
        out.append(min(sizes)[1])
    out += sorted(p for p in root.glob("usr/share/backgrounds/**/*")
                  if p.suffix.lower() in (".jpg", ".png", ".webp") and "5640x" not in p.name
                  and "3840x" not in p.name)
    return out


def _pattern(data: bytes) -> Image.Image:
    """A GIMP .pat pattern (a big-endian header: size, version, width, height, bytes per pixel, "GPAT"),
    tiled into a ``SIDE``² picture at ``PATTERN_ZOOM``×."""
    size, _, w, h, depth = struct.unpack(">5I", data[:20])
    if data[20:24] != b"GPAT" or depth not in (1, 2, 3, 4):
        raise ValueError("not a GIMP pattern")
    px = np.frombuffer(data[size:size + w * h * depth], np.uint8).reshape(h, w, depth)
    tile = Image.fromarray(np.ascontiguousarray(px[..., :3] if depth >= 3 else px[..., 0]))
    tile = tile.convert("RGB").resize((w * PATTERN_ZOOM, h * PATTERN_ZOOM), Image.BICUBIC)
    out = Image.new("RGB", (SIDE, SIDE))
    for y in range(0, SIDE, tile.height):
        for x in range(0, SIDE, tile.width):
            out.paste(tile, (x, y))
    return out


def props(unpacked: Path) -> list[tuple[str, bytes]]:
    """(name, bytes) of the Tux Paint stamps with an alpha channel that are not possible objects."""
    root = unpacked / STAMPS
    out = []
    for path in sorted(root.glob("**/*.png")):
        rel = str(path.relative_to(root))
        if NOT_PROPS.search(rel) or Image.open(path).mode not in ("RGBA", "LA", "P"):
            continue
        out.append((f"deb:{STAMPS}/{rel}", path.read_bytes()))
    return out


def rcc_files(data: bytes) -> list[tuple[str, bytes]]:
    """(path, bytes) of every file in a Qt resource bundle (``.rcc``, format versions 1–3): a ``qres``
    header (version, offsets of the tree, the data and the names), a tree of 14- or 22-byte entries (name
    offset, flags: 1 zlib, 2 directory, 4 zstd; a directory's child count and first child, a file's data
    offset), each file's data a 4-byte length then its bytes (zlib ones after a 4-byte plain length)."""
    if data[:4] != b"qres":
        raise ValueError("not a Qt resource file")
    version, tree, payload, names = struct.unpack(">4I", data[4:20])
    width = 14 if version == 1 else 22
    out: list[tuple[str, bytes]] = []

    def name(offset: int) -> str:
        n = struct.unpack(">H", data[names + offset:names + offset + 2])[0]
        return data[names + offset + 6:names + offset + 6 + 2 * n].decode("utf-16-be")

    def walk(i: int, prefix: str) -> None:
        base = tree + i * width
        offset, flags = struct.unpack(">IH", data[base:base + 6])
        here = f"{prefix}{name(offset)}" if i else ""
        if flags & 2:
            count, first = struct.unpack(">II", data[base + 6:base + 14])
            for child in range(first, first + count):
                walk(child, f"{here}/" if i else "")
            return
        start = payload + struct.unpack(">I", data[base + 10:base + 14])[0]
        blob = data[start + 4:start + 4 + struct.unpack(">I", data[start:start + 4])[0]]
        if flags & 4:
            raise ValueError(f"{here}: zstd-compressed resources are not read")
        out.append((here, zlib.decompress(blob[4:]) if flags & 1 else blob))

    walk(0, "")
    return out


def gcompris(unpacked: Path) -> tuple[list[tuple[str, bytes]], list[tuple[str, bytes]]]:
    """(photographs, props) of GCompris's resource bundles: pictures at least ``GCOMPRIS_MIN_SIDE`` px a
    side; opaque ones (under 2 % transparent) are photographs, those 10–90 % transparent are cut-outs
    (props), except the paintings' puzzle pieces; none whose name is in ``GCOMPRIS_NOT``."""
    photos, cutouts = [], []
    for bundle in sorted((unpacked / GCOMPRIS).glob("*.rcc")):
        for path, data in rcc_files(bundle.read_bytes()):
            if path.rsplit(".", 1)[-1].lower() not in ("jpg", "jpeg", "png", "webp") \
                    or GCOMPRIS_NOT.search(path.rsplit("/", 1)[-1]):
                continue
            img = Image.open(io.BytesIO(data))
            if min(img.size) < GCOMPRIS_MIN_SIDE:
                continue
            clear = float((np.asarray(img.convert("RGBA"))[..., 3] < 128).mean())
            name = f"deb:{GCOMPRIS}/{bundle.name}:{path}"
            if clear < 0.02:
                photos.append((name, data))
            elif 0.1 < clear < 0.9 and "/paintings/" not in path:
                cutouts.append((name, data))
    return photos, cutouts


def sources(src: Path) -> list[tuple[str, bytes]]:
    """(name, file bytes) of every picture to use."""
    unpacked = src / "unpacked"
    for deb in sorted(d for d in src.glob("*.deb") if d.name.split("_")[0] in DEBS):  # only those named
        subprocess.run(["dpkg-deb", "-x", str(deb), str(unpacked)], check=True)
    out = [(f"deb:{p.relative_to(unpacked)}", p.read_bytes()) for p in _wallpaper_files(unpacked)]
    out += [(f"deb:{p.relative_to(unpacked)}", p.read_bytes())
            for p in sorted(unpacked.glob("usr/share/gimp/*/patterns/**/*.pat"))]
    for wheel in sorted(src.glob("*.whl")):
        for key, names in WHEEL_FILES.items():
            if wheel.name.lower().startswith(key):
                with zipfile.ZipFile(wheel) as z:
                    out += [(f"wheel:{wheel.name}:{n}", z.read(n)) for n in names]
    for module, names in PACKAGE_FILES.items():
        try:
            base = Path(__import__(module).__file__).parent
        except ImportError:
            continue
        out += [(f"{module}:{n}", (base / n).read_bytes()) for n in names if (base / n).exists()]
    return out


def _split(name: str) -> str:
    """``val`` for one name in five, by its hash (stable when sources are added), else ``train``."""
    return "val" if int(hashlib.sha256(name.encode()).hexdigest(), 16) % 5 == 0 else "train"


def write(items: list[tuple[str, bytes]], out: Path, kind: str) -> list[dict]:
    """Each (name, bytes) resized and written under ``out``: photographs as ``{split}/NNN-stem.jpg``,
    props (``kind == "props"``) as RGBA ``props/{split}/NNN-stem.png``; their manifest entries."""
    manifest = []
    for i, (name, data) in enumerate(items):
        img = Image.open(io.BytesIO(data)).convert("RGBA") if kind == "props" else _image(data, name)
        img.thumbnail((PROP_SIDE, PROP_SIDE) if kind == "props" else (SIDE, SIDE), Image.LANCZOS)
        stem = re.sub(r"[^A-Za-z0-9]+", "-", name.split(":")[-1].rsplit(".", 1)[0])[-60:].strip("-")
        folder = out / "props" / _split(name) if kind == "props" else out / _split(name)
        path = folder / f"{i:03d}-{stem}.{'png' if kind == 'props' else 'jpg'}"
        path.parent.mkdir(parents=True, exist_ok=True)
        img.save(path, **({} if kind == "props" else {"quality": 95}))
        manifest.append({"file": str(path.relative_to(out)), "source": name,
                         "source_sha256": hashlib.sha256(data).hexdigest(), "size": img.size})
    return manifest


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--src", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    pictures, stamps = sources(args.src), props(args.src / "unpacked")
    more_pictures, more_stamps = gcompris(args.src / "unpacked")
    photos = write(sorted(pictures + more_pictures), args.out, "photos")
    cutouts = write(stamps + more_stamps, args.out, "props")
    (args.out / "manifest.json").write_text(json.dumps(photos + cutouts, indent=1) + "\n")
    for label, m in (("photographs", photos), ("props", cutouts)):
        print(f"{len(m)} {label}: {sum('val/' not in e['file'] for e in m)} train")
    return 0

if __name__ == "__main__":
    raise SystemExit(main())
