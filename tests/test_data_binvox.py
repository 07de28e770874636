"""binvox reading/writing: the real ShapeNetVox32 files, the x-z-y run order, and broken files."""

from __future__ import annotations

import numpy as np
import pytest

from volt3d.data.binvox import Voxels, binvox_bytes, read_binvox, write_binvox

REAL = ("02828884/sample-bench", "03001627/sample-chair")


def _real(sample_root, key):
    return sample_root / "ShapeNetVox32" / key / "model.binvox"


@pytest.mark.parametrize("key", REAL)
def test_real_file_header_and_byte_round_trip(sample_root, key, tmp_path):
    path = _real(sample_root, key)
    raw = path.read_bytes()
    header = raw[: raw.index(b"data\n")].decode().split("\n")
    vox = read_binvox(path)
    assert vox.occupancy.shape == (32, 32, 32) and vox.occupancy.dtype == bool
    assert vox.dims == (32, 32, 32)
    assert vox.scale == float(header[3].split()[1])
    assert vox.translate == tuple(float(t) for t in header[2].split()[1:])
    assert 0 < vox.occupancy.sum() < 32**3
    assert binvox_bytes(vox.occupancy, vox.scale, vox.translate) == raw
    out = write_binvox(tmp_path / "copy.binvox", vox.occupancy, vox.scale, vox.translate)
    assert read_binvox(out) == vox


def test_real_chair_is_upright(sample_root):
    """After the x-z-y -> x-y-z transpose the chair's longest extent is y (ShapeNet's up axis)."""
    occ = read_binvox(_real(sample_root, REAL[1])).occupancy
    idx = np.argwhere(occ)
    extent = idx.max(axis=0) - idx.min(axis=0)
    assert extent[1] > extent[0] and extent[1] > extent[2], extent


def test_run_order_is_x_z_y(tmp_path):
    occ = np.zeros((32, 32, 32), dtype=bool)
    occ[1, 2, 3] = True
    raw = binvox_bytes(occ)
    runs = np.frombuffer(raw[raw.index(b"data\n") + 5 :], dtype=np.uint8)
    dense = np.repeat(runs[0::2], runs[1::2])
    # binvox: y runs fastest, then z, then x.
    assert np.flatnonzero(dense).tolist() == [1 * 32 * 32 + 3 * 32 + 2]
    path = tmp_path / "one.binvox"
    path.write_bytes(raw)
    assert np.argwhere(read_binvox(path).occupancy).tolist() == [[1, 2, 3]]


def test_random_round_trip_long_runs_and_odd_values(tmp_path):
    rng = np.random.default_rng(0)
    occ = rng.random((32, 32, 32)) < 0.3
    occ[:20] = True  # runs far longer than 255 must be split
    path = write_binvox(tmp_path / "r.binvox", occ, scale=0.7123456789, translate=(-0.1, 0.2, 1 / 3))
    vox = read_binvox(path)
    assert vox == Voxels(occ, 0.7123456789, (-0.1, 0.2, 1 / 3), (32, 32, 32))
    runs = np.frombuffer(path.read_bytes().split(b"data\n", 1)[1], dtype=np.uint8)
    assert runs[1::2].min() >= 1 and runs[1::2].max() == 255
    flat = np.zeros(32**3, dtype=bool)
    flat[510:] = True  # a first run of exactly 2 * 255 in the on-disk x-z-y order
    exact = flat.reshape(32, 32, 32).transpose(0, 2, 1)
    raw = binvox_bytes(exact)
    counts = np.frombuffer(raw.split(b"data\n", 1)[1], dtype=np.uint8)[1::2]
    assert counts.min() >= 1 and counts.astype(int).sum() == 32**3
    box = rng.random((8, 4, 6)) < 0.5
    path = write_binvox(tmp_path / "box.binvox", box)
    assert np.array_equal(read_binvox(path, expect_dims=None).occupancy, box)


def _write(tmp_path, name, data: bytes):
    path = tmp_path / name
    path.write_bytes(data)
    return path


def test_broken_header_errors_name_the_file(tmp_path):
    good = binvox_bytes(np.ones((32, 32, 32), dtype=bool))
    cases = {
        "magic.binvox": (b"#voxels 1\n" + good.split(b"\n", 1)[1], "#binvox"),
        "nodim.binvox": (good.replace(b"dim 32 32 32\n", b""), "missing 'dim'"),
        "nonnum.binvox": (good.replace(b"scale 1", b"scale x"), "non-numeric"),
        "shortdim.binvox": (good.replace(b"dim 32 32 32", b"dim 32 32"), "'dim' needs 3"),
        "nodata.binvox": (good.split(b"data\n")[0], "no 'data' line"),
    }
    for name, (data, problem) in cases.items():
        path = _write(tmp_path, name, data)
        with pytest.raises(ValueError, match="broken binvox header") as err:
            read_binvox(path)
        assert str(path) in str(err.value) and problem in str(err.value), str(err.value)


def test_wrong_dims_and_truncated_data(tmp_path):
    path = _write(tmp_path, "big.binvox", binvox_bytes(np.zeros((64, 64, 64), dtype=bool)))
    with pytest.raises(ValueError, match=r"wrong binvox dims: expected \(32, 32, 32\), found \(64, 64, 64\)"):
        read_binvox(path)
    assert read_binvox(path, expect_dims=None).dims == (64, 64, 64)
    rng = np.random.default_rng(1)
    good = binvox_bytes(rng.random((32, 32, 32)) < 0.5)
    cases = (("cut.binvox", good[:-10], "truncated"), ("odd.binvox", good[:-1], "odd number"))
    for name, data, word in cases:
        path = _write(tmp_path, name, data)
        with pytest.raises(ValueError, match=word) as err:
            read_binvox(path)
        assert str(path) in str(err.value)
    path = _write(tmp_path, "long.binvox", good + bytes([1, 5]))
    with pytest.raises(ValueError, match="over-long"):
        read_binvox(path)
