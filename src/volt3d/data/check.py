"""``volt3d data check``: every problem of a ShapeNet-R2N2 root, listed at once.

Checked for each object of the split file: the rendering directory, ``renderings.txt``, every PNG
(present, decodable, not truncated, RGBA, 137x137), ``rendering_metadata.txt`` (one line of five
numbers per rendering, each in range), and ``model.binvox`` (header, 32³ dims, complete data).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path

from volt3d.data.binvox import read_binvox
from volt3d.data.r2n2 import SPLITS, load_split, read_png_rgba, rendering_dir, voxel_path
from volt3d.fileio import check_path

# Valid ranges of the metadata fields (degrees; distance in units of the R2N2 base distance).
METADATA_RANGES = {
    "azimuth": (-360.0, 360.0),
    "elevation": (-90.0, 90.0),
    "in_plane_rotation": (-360.0, 360.0),
    "distance_ratio": (1e-6, 10.0),
    "fov": (1e-6, 180.0),
}


def default_split_file(root: str | os.PathLike) -> Path | None:
    """``root/ShapeNet.json`` if present (as ``volt3d data generate`` writes it), else None (packaged)."""
    path = Path(root) / "ShapeNet.json"
    return path if path.is_file() else None


def _check_metadata(path: Path, n_renderings: int) -> list[str]:
    if not path.is_file():
        return [f"{path}: missing metadata file"]
    problems = []
    lines = [(i, line) for i, line in enumerate(path.read_text().splitlines(), start=1) if line.strip()]
    if len(lines) != n_renderings:
        problems.append(f"{path}: {len(lines)} metadata lines for {n_renderings} renderings")
    for lineno, line in lines:
        parts = line.split()
        if len(parts) != len(METADATA_RANGES):
            problems.append(f"{path}:{lineno}: expected 5 numbers, found {len(parts)}: {line!r}")
            continue
        try:
            values = [float(p) for p in parts]
        except ValueError:
            problems.append(f"{path}:{lineno}: non-numeric value in {line!r}")
            continue
        for (name, (lo, hi)), v in zip(METADATA_RANGES.items(), values, strict=True):
            if not (math.isfinite(v) and lo <= v <= hi):
                problems.append(f"{path}:{lineno}: {name} {v} outside [{lo:g}, {hi:g}]")
    return problems


def check_object(root: str | os.PathLike, taxonomy_id: str, model_id: str) -> list[str]:
    """Problems of one object (empty when it is well formed)."""
    problems = []
    directory = rendering_dir(root, taxonomy_id, model_id)
    if not directory.is_dir():
        in_split = f"{taxonomy_id}/{model_id} is in the split"
        problems.append(f"{directory}: missing rendering directory ({in_split})")
    else:
        listing = directory / "renderings.txt"
        if listing.is_file():
            names = [line.strip() for line in listing.read_text().splitlines() if line.strip()]
        else:
            problems.append(f"{listing}: missing")
            names = sorted(p.name for p in directory.glob("*.png"))
        if not names:
            problems.append(f"{directory}: no renderings")
        for name in names:
            path = directory / name
            if not path.is_file():
                problems.append(f"{path}: missing PNG (listed in renderings.txt)")
                continue
            try:
                read_png_rgba(path)
            except ValueError as e:
                problems.append(str(e))
        problems += _check_metadata(directory / "rendering_metadata.txt", len(names))
    vox = voxel_path(root, taxonomy_id, model_id)
    if not vox.is_file():
        problems.append(f"{vox}: missing binvox ({taxonomy_id}/{model_id} is in the split)")
    else:
        try:
            read_binvox(vox)
        except ValueError as e:
            problems.append(str(e))
    return problems


def check_dataset(
    root: str | os.PathLike, split_file: str | os.PathLike | None = None, progress: bool = False
) -> list[str]:
    """Every problem of ``root`` against ``split_file``, one message per problem, each naming the file.

    ``split_file`` None uses ``root/ShapeNet.json`` if present, else the packaged standard split.
    An empty list means the root is well formed.
    """
    root = Path(root)
    try:
        check_path(root, "directory", "dataset root")
    except OSError as e:
        return [str(e)]
    problems = [
        f"{root / sub}: missing (a ShapeNet-R2N2 root holds ShapeNetRendering/ and ShapeNetVox32/)"
        for sub in ("ShapeNetRendering", "ShapeNetVox32")
        if not (root / sub).is_dir()
    ]
    split_file = split_file if split_file is not None else default_split_file(root)
    where = str(split_file) if split_file is not None else "packaged ShapeNet.json"
    try:
        entries = load_split(split_file)
    except (OSError, ValueError) as e:
        return problems + [f"{where}: cannot read split file ({e})"]
    items = sorted({(e["taxonomy_id"], m) for e in entries for s in SPLITS for m in e[s]})
    if not items:
        return problems + [f"{where}: the split lists no objects"]
    iterable: Iterable = items
    if progress:
        from tqdm import tqdm

        iterable = tqdm(items, desc="check", unit="obj")
    for taxonomy_id, model_id in iterable:
        problems += check_object(root, taxonomy_id, model_id)
    return problems
