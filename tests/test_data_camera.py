"""The R2N2 camera convention, proved on the real renders: projected voxels match the PNG alpha."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from volt3d.data.binvox import read_binvox
from volt3d.data.camera import (
    camera_from_metadata,
    read_metadata,
    silhouette_iou,
    voxel_centers,
    voxel_silhouette,
)

REAL = ("02828884/sample-bench", "03001627/sample-chair")


def _load(sample_root, key):
    vox = read_binvox(sample_root / "ShapeNetVox32" / key / "model.binvox")
    render = sample_root / "ShapeNetRendering" / key / "rendering"
    meta = read_metadata(render / "rendering_metadata.txt")
    alphas = np.stack([np.asarray(Image.open(render / f"{i:02d}.png"))[..., 3] > 0 for i in range(len(meta))])
    return vox, meta, alphas


def _mean_iou(vox, meta, alphas, shrink=0.3, edit=lambda m: m):
    ious = []
    for m, alpha in zip(meta, alphas, strict=True):
        mask = voxel_silhouette(vox.occupancy, vox.scale, camera_from_metadata(*edit(m)), shrink=shrink)
        ious.append(silhouette_iou(mask, alpha))
    return float(np.mean(ious)), float(np.min(ious))


@pytest.mark.parametrize("key", REAL)
def test_silhouettes_match_real_alpha(sample_root, key):
    vox, meta, alphas = _load(sample_root, key)
    assert meta.shape == (24, 5)
    mean, worst = _mean_iou(vox, meta, alphas)
    whole, _ = _mean_iou(vox, meta, alphas, shrink=1.0)
    mirrored, _ = _mean_iou(vox, meta, alphas, edit=lambda m: (-m[0], *m[1:]))
    print(f"{key}: mean IoU {mean:.3f} (worst {worst:.3f}); whole cubes {whole:.3f}; mirrored {mirrored:.3f}")
    assert mean >= 0.85
    assert whole < mean
    assert mirrored < 0.7


def test_camera_geometry():
    cam = camera_from_metadata(30.0, 25.0, 0.0, 0.8, 25.0)
    assert np.allclose(cam.R @ cam.R.T, np.eye(3)) and np.isclose(np.linalg.det(cam.R), 1.0)
    a, e = np.deg2rad(30.0), np.deg2rad(25.0)
    expected = 1.75 * 0.8 * np.array([np.cos(e) * np.cos(a), np.sin(e), np.cos(e) * np.sin(a)])
    assert np.allclose(cam.center, expected)
    assert np.allclose(cam.R @ cam.center + cam.t, 0.0)
    assert np.isclose(cam.K[0, 0], 137 * 35 / 32) and np.allclose(cam.K[:2, 2], 68.5)
    uv, depth = cam.project(np.array([[0.0, 0.0, 0.0], [0.0, 0.2, 0.0]]))
    assert np.allclose(uv[0], 68.5) and np.isclose(depth[0], np.linalg.norm(expected))
    assert uv[1, 1] < uv[0, 1], "+Y (up) must project higher in the image (y down)"
    with pytest.raises(ValueError, match="in-plane"):
        camera_from_metadata(30.0, 25.0, 10.0, 0.8, 25.0)


def test_voxel_centers_are_centred_on_origin():
    c = voxel_centers(0.9)
    assert c.shape == (32, 32, 32, 3)
    assert np.allclose(c[0, 0, 0], 0.9 * (0.5 / 32 - 0.5)) and np.allclose(c.mean(axis=(0, 1, 2)), 0.0)
    assert np.allclose(c[3, 5, 7], 0.9 * ((np.array([3, 5, 7]) + 0.5) / 32 - 0.5))


def test_iou():
    a = np.zeros((4, 4), bool)
    b = a.copy()
    a[:2] = True
    b[1:3] = True
    assert silhouette_iou(a, b) == pytest.approx(1 / 3)
    assert silhouette_iou(np.zeros((2, 2)), np.zeros((2, 2))) == 1.0


def test_metadata_errors_name_file_and_line(tmp_path):
    path = tmp_path / "rendering_metadata.txt"
    path.write_text("10 25 0 0.8 25\n20 26 0 0.7\n")
    with pytest.raises(ValueError, match=r"rendering_metadata.txt:2: expected 5 numbers"):
        read_metadata(path)
    path.write_text("10 25 0 0.8 25\n20 26 zero 0.7 25\n")
    with pytest.raises(ValueError, match=r":2: non-numeric"):
        read_metadata(path)
    path.write_text("\n")
    with pytest.raises(ValueError, match="no view lines"):
        read_metadata(path)
