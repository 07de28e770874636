"""binvox files as ShapeNetVox32 stores them (https://www.patrickmin.com/binvox/binvox.html).

A file is an ASCII header (``#binvox 1``, ``dim D D D``, ``translate tx ty tz``, ``scale s``,
``data``) followed by (value, count) byte pairs, count 1..255, whose runs fill the grid in x-z-y
order (y fastest). volt3d's arrays are indexed [x, y, z] (ShapeNet's model axes, +Y up), so the
decoded runs are reshaped to (x, z, y) and transposed, as the field's readers do.

Run-length coding uses trimesh's ``voxel.runlength``; the header is parsed and written by hand
because trimesh's writer adds a comment line that the field's ``binvox_rw.py`` reads as ``dim``
and its reader accepts truncated or mis-sized data without saying which file is broken.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
from trimesh.voxel.runlength import dense_to_rle, rle_to_dense

from volt3d.fileio import atomic_write_bytes


@dataclasses.dataclass(frozen=True, eq=False)
class Voxels:
    """A decoded binvox grid.

    occupancy: bool (D, D, D) indexed [x, y, z]. ``scale`` is the side of the cube the grid spans
    and ``translate`` the header's translation (kept for round-trips; in the R2N2 convention the
    grid is centred on the origin, see ``volt3d.data.camera``). ``dims`` is the header's ``dim``.
    """

    occupancy: np.ndarray
    scale: float
    translate: tuple[float, float, float]
    dims: tuple[int, int, int]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Voxels):
            return NotImplemented
        return (
            self.dims == other.dims
            and self.scale == other.scale
            and self.translate == other.translate
            and np.array_equal(self.occupancy, other.occupancy)
        )

    __hash__ = None


def _header_error(path: Path, problem: str) -> ValueError:
    return ValueError(f"{path}: broken binvox header: {problem}")


def _parse_header(path: Path, raw: bytes, expect_dims: tuple[int, int, int] | None):
    """Return (dims, translate, scale, data_offset) from the bytes of a whole file."""
    if not raw.startswith(b"#binvox"):
        raise _header_error(path, f"expected first line '#binvox 1', found {raw[:16]!r}")
    fields: dict[str, list[str]] = {}
    pos = raw.index(b"\n") + 1 if b"\n" in raw else len(raw)
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise _header_error(path, "no 'data' line ends the header")
        try:
            line = raw[pos:end].decode("ascii").strip()
        except UnicodeDecodeError:
            raise _header_error(path, f"non-ASCII header line {raw[pos:end][:32]!r}") from None
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        if key == "data":
            break
        fields[key] = values
    for key, n in (("dim", 3), ("translate", 3), ("scale", 1)):
        if key not in fields:
            raise _header_error(path, f"missing '{key}' line (found {sorted(fields)})")
        if len(fields[key]) != n:
            raise _header_error(path, f"'{key}' needs {n} numbers, found {' '.join(fields[key])!r}")
    try:
        dims = tuple(int(v) for v in fields["dim"])
        translate = tuple(float(v) for v in fields["translate"])
        scale = float(fields["scale"][0])
    except ValueError as e:
        raise _header_error(path, f"non-numeric value ({e})") from None
    if min(dims) <= 0:
        raise _header_error(path, f"dims must be positive, found {dims}")
    if expect_dims is not None and dims != tuple(expect_dims):
        raise ValueError(f"{path}: wrong binvox dims: expected {tuple(expect_dims)}, found {dims}")
    return dims, translate, scale, pos


def read_binvox(path: str | os.PathLike, expect_dims: tuple[int, int, int] | None = (32, 32, 32)) -> Voxels:
    """Read a binvox file into [x, y, z] occupancy.

    ``expect_dims`` (default 32³, ShapeNetVox32) is checked against the header; pass None to accept
    any size. Raises ValueError naming the file for a broken header, wrong dims, a truncated or
    over-long run-length stream, or zero-length runs.
    """
    path = Path(path)
    raw = path.read_bytes()
    dims, translate, scale, offset = _parse_header(path, raw, expect_dims)
    data = np.frombuffer(raw, dtype=np.uint8, offset=offset)
    expected = int(np.prod(dims))
    if data.size % 2:
        raise ValueError(f"{path}: truncated binvox data: odd number of run bytes ({data.size})")
    counts = data[1::2].astype(np.int64)
    total = int(counts.sum())
    if total != expected:
        kind = "truncated" if total < expected else "over-long"
        raise ValueError(
            f"{path}: {kind} binvox data: runs cover {total} voxels, dims {dims} need {expected}"
        )
    dense = rle_to_dense(data, dtype=np.uint8) != 0
    occupancy = dense.reshape(dims[0], dims[2], dims[1]).transpose(0, 2, 1)
    return Voxels(np.ascontiguousarray(occupancy), scale, translate, dims)


def _fmt(v: float) -> str:
    # binvox itself prints 6 significant digits; fall back to the shortest exact repr when that
    # would lose precision, so that read(write(v)) == v and the real files round-trip byte for byte.
    s = f"{v:.6g}"
    return s if float(s) == v else repr(float(v))


def binvox_bytes(
    occupancy: np.ndarray, scale: float = 1.0, translate: tuple[float, float, float] = (-0.5, -0.5, -0.5)
) -> bytes:
    """The bytes of a binvox file for ``occupancy`` (bool (D, D, D) [x, y, z], any cubic or box D)."""
    occupancy = np.asarray(occupancy)
    if occupancy.ndim != 3:
        raise ValueError(f"occupancy must be (X, Y, Z), found shape {occupancy.shape}")
    if len(translate) != 3:
        raise ValueError(f"translate must have 3 values, found {translate!r}")
    dx, dy, dz = occupancy.shape
    header = (
        f"#binvox 1\ndim {dx} {dy} {dz}\ntranslate {' '.join(_fmt(t) for t in translate)}\n"
        f"scale {_fmt(scale)}\ndata\n"
    )
    runs = dense_to_rle(occupancy.astype(bool).transpose(0, 2, 1).ravel().astype(np.uint8), dtype=np.uint8)
    runs = runs.reshape(-1, 2)
    # trimesh emits a zero-length run after a run of exactly k * 255; binvox counts are 1..255.
    runs = runs[runs[:, 1] > 0]
    return header.encode("ascii") + runs.astype(np.uint8).tobytes()


def write_binvox(
    path: str | os.PathLike,
    occupancy: np.ndarray,
    scale: float = 1.0,
    translate: tuple[float, float, float] = (-0.5, -0.5, -0.5),
) -> Path:
    """Write ``occupancy`` (bool [x, y, z]) as binvox in the on-disk x-z-y run order.

    Written atomically (:func:`volt3d.fileio.atomic_write_bytes`), so a reader never sees half a file.
    """
    return atomic_write_bytes(path, binvox_bytes(occupancy, scale=scale, translate=translate))
