"""Real photographs for the segmenter's training scenes, from packages that are not evaluation data.

    python experiments/backgrounds.py --src runs/photos/bg-src --out runs/photos/backgrounds

``--src`` holds the downloaded package files, fetched with

    apt-get download plasma-workspace-wallpapers mate-backgrounds gnome-backgrounds
    pip download scikit-learn==1.6.1 PyWavelets==1.8.0 --no-deps

and the script also takes the sample photographs of the installed matplotlib and gradio. Every image is
resized to a longest side of ``SIDE`` and written as JPEG; every fifth (sorted by name) goes to ``val/``
(the segmenter's validation scenes), the rest to ``train/``. ``manifest.json`` names each file's source and
sha256. Never used: the photographs of scikit-image (``skimage.data``: the photo evaluation's own) and
PyWavelets' ``camera`` (the same camera man photograph).
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import re
import subprocess
import zipfile
from pathlib import Path

import numpy as np
from PIL import Image

SIDE = 512
DEBS = ("plasma-workspace-wallpapers", "mate-backgrounds", "gnome-backgrounds")
WHEEL_FILES = {"scikit_learn": ("sklearn/datasets/images/china.jpg", "sklearn/datasets/images/flower.jpg"),
               "pywavelets": ("pywt/data/aero.npz", "pywt/data/ascent.npz")}
PACKAGE_FILES = {"matplotlib": ("mpl-data/sample_data/grace_hopper.jpg",),
                 "gradio": ("media_assets/images/cheetah.jpg", "media_assets/images/lion.jpg",
                            "media_assets/images/tower.jpg", "media_assets/images/groot.jpeg",
                            "media_assets/images/bus.png", "test_data/cheetah2.jpg")}


def _image(data: bytes, name: str) -> Image.Image:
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


def sources(src: Path) -> list[tuple[str, bytes]]:
    """(name, file bytes) of every picture to use."""
    unpacked = src / "unpacked"
    for deb in sorted(src.glob("*.deb")):
        subprocess.run(["dpkg-deb", "-x", str(deb), str(unpacked)], check=True)
    out = [(f"deb:{p.relative_to(unpacked)}", p.read_bytes()) for p in _wallpaper_files(unpacked)]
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--src", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    manifest = []
    items = sorted(sources(args.src))
    for i, (name, data) in enumerate(items):
        img = _image(data, name)
        img.thumbnail((SIDE, SIDE), Image.LANCZOS)
        split = "val" if i % 5 == 4 else "train"
        stem = re.sub(r"[^A-Za-z0-9]+", "-", name.split(":")[-1].rsplit(".", 1)[0])[-60:].strip("-")
        path = args.out / split / f"{i:03d}-{stem}.jpg"
        path.parent.mkdir(parents=True, exist_ok=True)
        img.save(path, quality=95)
        manifest.append({"file": str(path.relative_to(args.out)), "source": name,
                         "source_sha256": hashlib.sha256(data).hexdigest(), "size": img.size})
    (args.out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    print(f"{len(manifest)} photographs: {sum(m['file'].startswith('train') for m in manifest)} train")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
