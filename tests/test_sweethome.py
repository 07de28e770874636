"""experiments/sweethome.py: Sweet Home 3D catalogues read, named into the 13 categories, and rendered as the
procedural objects are (a catalogue made here: a zip with a properties file and a coloured OBJ box)."""

from __future__ import annotations

import json
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

from volt3d.data.binvox import read_binvox

OBJ = """mtllib box.mtl
v 0 0 0
v 2 0 0
v 2 1 0
v 0 1 0
v 0 0 4
v 2 0 4
v 2 1 4
v 0 1 4
usemtl red
f 1 3 2
f 1 4 3
f 5 6 7
f 5 7 8
f 1 2 6
f 1 6 5
f 4 8 7
f 4 7 3
f 1 5 8
f 1 8 4
f 2 3 7
f 2 7 6
"""
MTL = "newmtl red\nKd 0.8 0.1 0.1\n"
PROPERTIES = """id#1=Test#redBox
name#1=Oak chair
category#1=Living room
model#1=/test/box/box.obj
modelRotation#1=1 0 0 0 0 1 0 -1 0
width#1=20
height#1=40
depth#1=10
creator#1=Someone
id#2=Test#plant
name#2=Ficus
model#2=/test/box/box.obj
id#3=Test#door
name#3=Garage door
model#3=/test/box/box.obj
doorOrWindow#3=true
"""


def _module():
    from scripts import experiment

    return experiment("sweethome")


def _catalogue(tmp_path: Path) -> Path:
    path = tmp_path / "Test.sh3f"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("PluginFurnitureCatalog.properties", PROPERTIES)
        z.writestr("test/box/box.obj", OBJ)
        z.writestr("test/box/box.mtl", MTL)
    return path


@pytest.mark.parametrize(("name", "tax"), [
    ("Oak chair", "03001627"), ("Bar stool", "03001627"), ("Corner sofa", "04256520"),
    ("Desk lamp", "03636649"), ("Coffee table", "04379243"), ("Bedside table", "02933112"),
    ("Wall flat TV", "03211117"), ("Mobile phone", "04401088"), ("Rowboat", "04530566"),
    ("Ford Focus", "02958343"), ("Piano bench", "02828884"), ("Biplane", "02691156"),
    ("Wheelchair", None), ("Headphones", None), ("Table fan", None), ("Workbench", None), ("Carpet", None),
    ("Ficus", None), ("TV remote control", None), ("Shipping container", None),
])
def test_catalogue_names_map_to_the_13_categories_or_to_none(name, tax):
    assert _module().category(name) == tax


def test_a_catalogue_is_read_and_its_model_normalised_as_shapenet_is(tmp_path):
    mod = _module()
    sh3f = _catalogue(tmp_path)
    entries = mod.catalogue(sh3f)
    assert [e["id"] for e in entries] == ["Test#redBox", "Test#plant"]  # the door is left out
    box = entries[0]
    assert box["model"] == "test/box/box.obj" and box["size"] == [20.0, 40.0, 10.0]
    with zipfile.ZipFile(sh3f) as z:
        verts, normals, colours, faces = mod.load_mesh(z, box, tmp_path / "scratch")
    assert verts.shape == normals.shape == colours.shape == (36, 3) and faces.shape == (12, 3)
    extent = verts.max(0) - verts.min(0)
    np.testing.assert_allclose(np.linalg.norm(extent), 1.0, atol=1e-9)  # diagonal 1
    np.testing.assert_allclose(verts.max(0) + verts.min(0), 0.0, atol=1e-9)  # centred
    np.testing.assert_allclose(extent / extent[0], [1.0, 2.0, 0.5], atol=1e-9)  # the catalogue's size
    np.testing.assert_allclose(colours, np.broadcast_to([0.8, 0.1, 0.1], (36, 3)), atol=0.01)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)


@pytest.mark.skipif(shutil.which("dpkg-deb") is None, reason="needs dpkg-deb to build and unpack a .deb")
def test_the_import_writes_r2n2_roots_of_the_category_objects_only(tmp_path):
    from PIL import Image

    mod = _module()
    src = tmp_path / "src"
    pkg = src / "pkg"
    folder = pkg / "usr" / "share" / "sweethome3d" / "furniture"
    folder.mkdir(parents=True)
    _catalogue(folder)
    (pkg / "DEBIAN").mkdir()
    control = ("Package: sweethome3d-furniture\nVersion: 1.0\nArchitecture: all\n"
               "Maintainer: t <t@t>\nDescription: t\n")
    (pkg / "DEBIAN" / "control").write_text(control)
    subprocess.run(["dpkg-deb", "--build", str(pkg), str(src / "sweethome3d-furniture_1.0_all.deb")],
                   check=True, capture_output=True)
    assert mod.main(["--src", str(src), "--out", str(tmp_path / "out")]) == 0
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert [o["name"] for o in manifest["objects"]] == ["Oak chair"]
    obj = manifest["objects"][0]
    for root in ("data-r2n2", "data-photo"):
        split = json.loads((tmp_path / "out" / root / "ShapeNet.json").read_text())
        assert split[0]["taxonomy_id"] == "03001627" and split[0][obj["split"]] == [obj["id"]]
        rendering = tmp_path / "out" / root / "ShapeNetRendering" / "03001627" / obj["id"] / "rendering"
        views = sorted(rendering.glob("*.png"))
        assert len(views) == mod.VIEWS
        rgba = np.asarray(Image.open(views[0]))
        assert rgba.shape == (137, 137, 4) and 0 < (rgba[..., 3] > 127).mean() < 0.9
        red = rgba[rgba[..., 3] > 250][:, :3].astype(int)
        assert (red[:, 0] > red[:, 1] + 40).mean() > 0.9  # drawn in its material's colour
        assert len((rendering / "rendering_metadata.txt").read_text().splitlines()) == mod.VIEWS
        # voxels of the filled box, turned from Sweet Home's front (+Z) to ShapeNet's (+X): the
        # catalogue's width 20 / height 40 / depth 10 lie along z / y / x
        vox = read_binvox(tmp_path / "out" / root / "ShapeNetVox32" / "03001627" / obj["id"] / "model.binvox")
        occupied = np.argwhere(vox.occupancy)
        assert tuple(np.ptp(occupied, axis=0) + 1) == (8, 32, 16) and len(occupied) == 8 * 32 * 16
    binvox = tmp_path / "out" / "data-r2n2" / "ShapeNetVox32" / "03001627" / obj["id"] / "model.binvox"
    before = binvox.read_bytes()
    binvox.unlink()
    assert mod.main(["--src", str(src), "--out", str(tmp_path / "out"), "--voxels-only"]) == 0
    assert binvox.read_bytes() == before
