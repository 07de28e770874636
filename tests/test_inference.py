"""volt3d.load / Reconstructor.reconstruct / to_mesh / save, and ``volt3d reconstruct``."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

import volt3d
from volt3d.checkpoint import save_checkpoint
from volt3d.cli import main
from volt3d.data.binvox import read_binvox
from volt3d.data.r2n2 import ShapeNetR2N2
from volt3d.inference import FORMATS, to_mesh
from volt3d.models import create_model


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    model = create_model("volt", "small", input_size=64)
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "best", model, {"threshold": 0.3})


@pytest.fixture(scope="module")
def reconstructor(checkpoint):
    return volt3d.load(checkpoint)


@pytest.fixture(scope="module")
def generated_root(tmp_path_factory) -> Path:
    from volt3d.data.procedural.generate import generate_dataset

    return generate_dataset(tmp_path_factory.mktemp("procedural"), per_category=1, seed=3,
                            categories=["chair"], progress=False)


def renders(root: Path, n: int) -> list[Path]:
    folder = next((root / "ShapeNetRendering").glob("*/*/rendering"))
    return [folder / f"{i:02d}.png" for i in range(n)]


def some_threshold(grid: np.ndarray) -> float:
    """An untrained model's probabilities sit near its prior: mesh its top 20% of voxels."""
    return float(np.quantile(grid, 0.8))


def test_reconstruct_real_sample_as_the_dataset_does(reconstructor, sample_root):
    """Paths of real R2N2 renders go through the same preprocessing as the test split."""
    data = ShapeNetR2N2(sample_root, sample_root / "ShapeNet.json", split="test", n_views=3,
                        preprocess=reconstructor.preprocess)
    for i in range(len(data)):
        item = data[i]
        folder = sample_root / "ShapeNetRendering" / item["taxonomy_id"] / item["model_id"] / "rendering"
        grid = reconstructor.reconstruct([folder / f"{v:02d}.png" for v in range(3)])
        assert grid.shape == (32, 32, 32) and grid.dtype == np.float32
        assert 0.0 <= grid.min() and grid.max() <= 1.0
        with torch.no_grad():  # the reconstructor's own runner (the fast path): the same input, same result
            expected = torch.sigmoid(reconstructor.runner(item["images"][None]))[0].numpy()
        np.testing.assert_allclose(grid, expected, atol=1e-5)


def test_reconstruct_generated_object_and_export(reconstructor, generated_root, tmp_path):
    paths = renders(generated_root, 4)
    grid = reconstructor.reconstruct(paths)
    assert grid.shape == (32, 32, 32) and 0.0 <= grid.min() and grid.max() <= 1.0
    # PIL images and arrays give the same answer as the files they came from.
    same = reconstructor.reconstruct([Image.open(paths[0]), np.asarray(Image.open(paths[1])), *paths[2:]])
    np.testing.assert_allclose(same, grid, atol=1e-6)
    t = some_threshold(grid)
    mesh = volt3d.to_mesh(grid, t)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert mesh.bounds.min() >= 0.0 and mesh.bounds.max() <= 1.0
    for ext in FORMATS:
        out = volt3d.save(grid, tmp_path / f"object{ext}", threshold=t)
        assert out.is_file() and out.stat().st_size > 0
        if ext == ".npy":
            np.testing.assert_array_equal(np.load(out), grid)
        elif ext == ".binvox":
            voxels = read_binvox(out)
            np.testing.assert_array_equal(voxels.occupancy, grid > t)
            assert voxels.translate == (0.0, 0.0, 0.0) and voxels.scale == 1.0
        else:
            back = trimesh.load(out, force="mesh")
            assert len(back.faces) == len(mesh.faces), ext
            assert back.is_watertight, ext
            assert back.volume == pytest.approx(mesh.volume, rel=1e-4), ext
            np.testing.assert_allclose(back.bounds, mesh.bounds, atol=1e-5)


@pytest.mark.parametrize("method", ["marching_cubes", "cubes"])
def test_mesh_lies_on_the_voxel_grid(method):
    """A block of voxels [4:14, 20:30, 2:12] (x, y, z) becomes a surface whose faces lie on the
    voxel boundaries i/32 in the unit cube, axes in [x, y, z] order, +Y up."""
    grid = np.zeros((32, 32, 32), np.float32)
    grid[4:14, 20:30, 2:12] = 1.0
    grid[25, 5, 25] = 1.0  # a lone voxel, a second closed component
    mesh = to_mesh(grid, 0.5, method=method)
    assert mesh.is_watertight and mesh.volume > 0
    block = max(mesh.split(only_watertight=True), key=lambda m: m.volume)
    np.testing.assert_allclose(block.bounds, np.array([[4, 20, 2], [14, 30, 12]]) / 32, atol=1e-6)
    exact = 1000 / 32**3
    assert exact * 0.9 < block.volume <= exact * (1 + 1e-6)
    smooth = to_mesh(grid, 0.5, method=method, smooth=True)
    assert smooth.is_watertight and 0.75 * mesh.volume < smooth.volume < mesh.volume
    assert np.abs(smooth.bounds - mesh.bounds).max() < 0.5 / 32  # rounds edges, does not shrink much


def test_full_and_empty_grids():
    assert to_mesh(np.ones((32, 32, 32)), 0.5, method="cubes").is_watertight
    with pytest.raises(ValueError, match=r"no voxel is above threshold 0.5 \(highest probability 0.400\)"):
        to_mesh(np.full((32, 32, 32), 0.4), 0.5)
    with pytest.raises(ValueError, match="unknown meshing method 'voxels'"):
        to_mesh(np.ones((32, 32, 32)), 0.5, method="voxels")


def test_bad_requests(reconstructor, sample_root, tmp_path):
    with pytest.raises(ValueError, match="no images given"):
        reconstructor.reconstruct([])
    one = renders(sample_root, 1)[0]
    with pytest.raises(ValueError, match="65 images given, the limit is 64"):
        reconstructor.reconstruct([one] * 65)
    with pytest.raises(ValueError, match="2 masks for 1 images"):
        reconstructor.reconstruct([one], masks=[one, one])
    with pytest.raises(ValueError, match=r"object.stl: unknown extension '.stl'"):
        volt3d.save(np.ones((32, 32, 32)), tmp_path / "object.stl")
    with pytest.raises(ValueError, match="stores a voxel grid"):
        volt3d.save(to_mesh(np.ones((32, 32, 32)), 0.5), tmp_path / "object.npy")
    assert list(tmp_path.iterdir()) == []


def test_checkpoint_of_unknown_model(checkpoint, tmp_path):
    ckpt = Path(shutil.copytree(checkpoint, tmp_path / "ckpt"))
    meta = json.loads((ckpt / "meta.json").read_text())
    meta["model"]["name"] = "volt9000"
    (ckpt / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="'volt9000', which this volt3d does not register"):
        volt3d.load(ckpt)


class _RunsCode:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.makedirs, (str(self.marker),)  # unpickling would create this directory


def test_crafted_pickle_is_refused(checkpoint, tmp_path):
    marker = tmp_path / "pwned"
    torch.save({"state_dict": {"w": torch.zeros(1)}, "payload": _RunsCode(marker)}, tmp_path / "evil.pth")
    with pytest.raises(ValueError, match=r"refused to load .*evil.pth"):
        volt3d.load(tmp_path / "evil.pth")
    disguised = Path(shutil.copytree(checkpoint, tmp_path / "disguised"))
    shutil.copy(tmp_path / "evil.pth", disguised / "model.safetensors")
    with pytest.raises(ValueError, match="model.safetensors is corrupt: its sha256"):
        volt3d.load(disguised)
    (disguised / "checksums.sha256").unlink()  # without the checksum, the safetensors parser refuses it
    with pytest.raises(ValueError, match="is not a readable safetensors file"):
        volt3d.load(disguised)
    assert not marker.exists()


def test_cli_reconstruct(checkpoint, generated_root, tmp_path, capsys):
    views = renders(generated_root, 2)
    rgba = np.asarray(Image.open(views[0])).astype(np.float32)
    a = rgba[..., 3:] / 255.0
    photo = tmp_path / "photo.jpg"  # the object on a plain white backdrop, as a JPEG
    Image.fromarray((rgba[..., :3] * a + 245 * (1 - a)).astype(np.uint8)).resize((300, 300)).save(photo)
    out = tmp_path / "object.glb"
    argv = ["reconstruct", "--checkpoint", str(checkpoint), str(views[1]), str(photo), "--out", str(out),
            "--threshold", "0.05", "--save-views", str(tmp_path / "views")]
    assert main(argv) == 0
    err = capsys.readouterr()
    assert "photo.jpg: no alpha channel; mask estimated" in err.err and f"wrote {out}" in err.out
    assert trimesh.load(out, force="mesh").is_watertight
    framed = sorted((tmp_path / "views").glob("*.png"))
    assert len(framed) == 2 and Image.open(framed[1]).size == (137, 137)
    # The extension is checked before the checkpoint or the images are read.
    typo = tmp_path / "o.stl"
    assert main(["reconstruct", "--checkpoint", "nowhere", "missing.png", "--out", str(typo)]) == 1
    assert "unknown extension '.stl'" in capsys.readouterr().err
    assert main(["reconstruct", "--checkpoint", str(checkpoint), str(tmp_path), "--out", str(out)]) == 1
    assert "is a directory" in capsys.readouterr().err


def test_import_is_light():
    import subprocess
    import sys

    code = "import sys, volt3d; assert 'torch' not in sys.modules; assert callable(volt3d.load); print('ok')"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.strip() == "ok"
