"""The procedural ShapeNet: shapes, voxels, renders and the written dataset, against the real format."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy import ndimage

from volt3d.data.binvox import read_binvox
from volt3d.data.camera import camera_from_metadata, read_metadata, silhouette_iou, voxel_silhouette
from volt3d.data.check import check_dataset
from volt3d.data.procedural import generate as gen
from volt3d.data.procedural.materials import SURFACE_FLOATS, WOOD, Surface
from volt3d.data.procedural.primitives import Frustum, box, cylinder, rot_x, rot_y, rot_z
from volt3d.data.procedural.render import RenderBackendError, Renderer
from volt3d.data.procedural.shapes import (
    FAMILIES,
    FAMILIES_V2,
    MIN_WIDTH,
    Shape,
    build_shape,
    resolve_category,
)
from volt3d.data.procedural.voxelize import (
    mesh_occupancy,
    part_occupancy,
    part_occupancy_bruteforce,
    voxelize,
)

SUBSET = ["chair", "lamp", "car"]
# Objects thinner than ~2 voxels across most of their silhouette (poles, barrels, glider wings, canoes):
# at 32³ their voxel silhouettes are off by a pixel along every long edge (see the fine-grid test).
THIN = {"lamp", "rifle", "aeroplane", "watercraft"}


def _files(root: Path, skip=("ShapeNet.json",)) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name not in skip
    }


def _objects(root: Path):
    for tax_dir in sorted((root / "ShapeNetVox32").iterdir()):
        for obj in sorted(tax_dir.iterdir()):
            yield tax_dir.name, obj.name


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """Two objects of every category, seed 0, one process, generator v1 (whose bytes are recorded)."""
    return gen.generate_dataset(
        tmp_path_factory.mktemp("proc") / "all", per_category=2, seed=0, progress=False, config=gen.V1
    )


def _views(root: Path, tax: str, mid: str):
    directory = root / "ShapeNetRendering" / tax / mid / "rendering"
    meta = read_metadata(directory / "rendering_metadata.txt")
    images = np.stack([np.asarray(Image.open(directory / f"{i:02d}.png")) for i in range(len(meta))])
    return meta, images


def test_families_match_the_standard_split():
    split = json.loads(resources.files("volt3d.data.splits").joinpath("ShapeNet.json").read_text())
    assert [(e["taxonomy_id"], e["taxonomy_name"]) for e in split] == [
        (t, n) for t, (n, _) in FAMILIES.items()
    ]
    assert resolve_category("table") == "04379243" and resolve_category("02691156") == "02691156"
    with pytest.raises(ValueError, match="chair"):
        resolve_category("armchair")


@pytest.mark.parametrize("shapes", ["v1", "v2"])
@pytest.mark.parametrize("tax", list(FAMILIES))
def test_every_category_is_normalised_varied_and_thick_enough(tax, shapes):
    variants = set()
    for i in range(12):
        shape = build_shape(tax, np.random.default_rng([i, int(tax)]), shapes)
        lo, hi = shape.bounds()
        assert np.allclose((lo + hi) / 2, 0.0, atol=1e-9), "bounding box centred on the origin"
        assert np.isclose(np.linalg.norm(hi - lo), 1.0, atol=1e-9), "bounding-box diagonal 1"
        assert min(p.min_width() for p in shape.parts) >= MIN_WIDTH - 1e-9
        assert len(shape.parts) >= 2
        variants.add(shape.variant)
    assert len(variants) >= 3, f"{FAMILIES[tax][0]}: only {variants}"


def test_voxel_union_is_exact_where_parts_overlap():
    parts = (
        box((0.0, 0.0, 0.0), (0.6, 0.2, 0.2), rot=rot_y(30.0)),
        box((0.1, 0.05, 0.0), (0.2, 0.5, 0.3), rot=rot_x(20.0)),
        box((-0.2, -0.1, 0.0), (0.3, 0.3, 0.3)),  # axis-aligned: the separable path
        cylinder((-0.3, -0.3, -0.2), (0.3, 0.3, 0.2), 0.05),
    )
    shape = Shape("03001627", "chair", "test", parts)
    occ, scale, _ = voxelize(shape)
    reference = np.zeros_like(occ)
    for p in parts:
        reference |= part_occupancy_bruteforce(p, scale)
    assert np.array_equal(occ, reference)
    # Where two parts overlap, ray parity on their concatenated mesh sees two crossings (outside);
    # the union must keep those voxels.
    overlap = part_occupancy(parts[0], scale) & part_occupancy(parts[1], scale)
    assert overlap.sum() > 10 and occ[overlap].all()


@pytest.mark.parametrize("tax", list(FAMILIES))
def test_fast_voxeliser_equals_the_definition(tax):
    shape = build_shape(tax, np.random.default_rng([99, int(tax)]))
    coarse, scale, _ = voxelize(shape, dims=16)  # the definition costs k³ tests per voxel: keep it small
    reference = np.zeros_like(coarse)
    for p in shape.parts:
        reference |= part_occupancy_bruteforce(p, scale, dims=16)
    assert np.array_equal(coarse, reference)
    occ, scale, translate = voxelize(shape)
    lo, hi = shape.bounds()
    assert np.isclose(scale, (hi - lo).max(), rtol=1e-5) and np.allclose(translate, lo)
    assert (
        occ.any(axis=(1, 2))[[0, -1]].all()
        or occ.any(axis=(0, 2))[[0, -1]].all()
        or occ.any(axis=(0, 1))[[0, -1]].all()
    ), "the longest side spans the grid, as binvox does"


def test_a_box_mesh_voxelises_to_the_box_and_its_interior_is_filled():
    lo, hi = np.array([-0.5, -0.25, -0.125]), np.array([0.5, 0.25, 0.125])
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6),
             (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    occ, scale, translate = mesh_occupancy(corners[np.array(faces)])
    assert scale == 1.0 and np.allclose(translate, lo)
    expected = np.zeros_like(occ)
    expected[:, 8:24, 12:20] = True  # faces on voxel boundaries fall to the inner voxel
    assert np.array_equal(occ, expected)
    with pytest.raises(ValueError, match="no triangles"):
        mesh_occupancy(np.zeros((0, 3, 3)))


@pytest.mark.parametrize("tax", ["03001627", "02958343", "03636649", "04379243"])
def test_mesh_voxels_hold_the_solid_voxels_and_little_else(tax):
    """The surface marks every voxel it passes, so the mesh grid holds the definition's and at most a
    layer more (the definition asks for a sub-sample inside; a surface cannot tell which side is)."""
    shape = build_shape(tax, np.random.default_rng([1, int(tax)]), "v2")
    solid, scale, translate = voxelize(shape)
    verts, _, _, faces = shape.mesh()
    occ, mscale, mtranslate = mesh_occupancy(verts[faces])
    assert mscale == scale and np.allclose(mtranslate, translate)
    assert occ[solid].all()
    assert (solid & occ).sum() / (solid | occ).sum() > 0.8
    assert np.array_equal(occ & ~solid, occ & ~solid & ndimage.binary_dilation(solid, np.ones((3, 3, 3))))


def test_thin_parts_survive_voxelisation():
    rng = np.random.default_rng(0)
    for _ in range(20):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        rod = Frustum(-0.4 * d, 0.4 * d, MIN_WIDTH / 2, MIN_WIDTH / 2)
        occ = part_occupancy(rod, scale=1.0)
        _, n = ndimage.label(occ, structure=np.ones((3, 3, 3)))
        assert n == 1, "a rod one voxel thin stays one connected piece"
        assert np.ptp(np.argwhere(occ), axis=0).max() >= int(0.8 * np.abs(d).max() * 32) - 1
    for tax in FAMILIES:
        for shapes in ("v1", "v2"):
            shape = build_shape(tax, np.random.default_rng([1, int(tax)]), shapes)
            occ, scale, _ = voxelize(shape)
            for part in shape.parts:
                assert part_occupancy(part, scale).any(), f"{shape.variant}: a part left no voxel"


def test_dataset_layout_and_check(dataset, sample_root):
    assert check_dataset(dataset) == []
    real = next((sample_root / "ShapeNetRendering").glob("*/*/rendering"))
    line = re.compile(r"^\d+(\.\d+)? \d+(\.\d+)? 0 0\.\d+ 25$")
    split = json.loads((dataset / "ShapeNet.json").read_text())
    assert [e["taxonomy_id"] for e in split] == list(FAMILIES)
    for tax, mid in _objects(dataset):
        directory = dataset / "ShapeNetRendering" / tax / mid / "rendering"
        assert re.fullmatch(r"[0-9a-f]{32}", mid)
        assert (directory / "renderings.txt").read_text() == (real / "renderings.txt").read_text()
        text = (directory / "rendering_metadata.txt").read_text()
        assert text.endswith("\n") and all(line.match(x) for x in text.splitlines())
        meta = read_metadata(directory / "rendering_metadata.txt")
        assert ((meta[:, 0] >= 0) & (meta[:, 0] < 360)).all() and (
            (meta[:, 1] >= 25) & (meta[:, 1] < 30)
        ).all()
        assert ((meta[:, 3] >= 0.65) & (meta[:, 3] < 0.95)).all() and (meta[:, 4] == 25).all()
        with Image.open(directory / "00.png") as im:
            assert im.mode == "RGBA" and im.size == (137, 137)
        vox = read_binvox(dataset / "ShapeNetVox32" / tax / mid / "model.binvox")
        assert vox.dims == (32, 32, 32) and 0.5 < vox.scale < 1.0
        assert np.isclose(
            vox.translate[1],
            -0.5 * (np.ptp(np.argwhere(vox.occupancy)[:, 1]) + 1) * vox.scale / 32,
            atol=vox.scale / 32,
        )


def test_split_is_70_10_20_and_deterministic():
    ids = [f"{i:02d}" for i in range(10)]
    s = gen.split_ids(ids, seed=3, taxonomy_id="03001627")
    assert [len(s[k]) for k in ("train", "val", "test")] == [7, 1, 2]
    assert sorted(s["train"] + s["val"] + s["test"]) == ids
    assert s == gen.split_ids(ids, seed=3, taxonomy_id="03001627") != gen.split_ids(ids, 4, "03001627")
    assert [len(v) for v in gen.split_ids(ids[:3], 0, "03001627").values()] == [1, 1, 1]


def test_sizing_by_the_training_split():
    for n_train in (1, 2, 28, 100, 2000):
        n = gen.per_category_for_train(n_train)
        assert gen.split_counts(n)[0] >= n_train > gen.split_counts(n - 1)[0]
        assert [len(v) for v in gen.split_ids([f"{i}" for i in range(n)], 0, "03001627").values()] \
            == list(gen.split_counts(n))
    assert gen.split_counts(2858) == (2000, 286, 572)  # the large set of docs/pretrained.md
    with pytest.raises(ValueError, match="train objects per category"):
        gen.per_category_for_train(0)


def _object_ious(root: Path, tax: str, mid: str, views: int = 12) -> float:
    meta, images = _views(root, tax, mid)
    vox = read_binvox(root / "ShapeNetVox32" / tax / mid / "model.binvox")
    surface = vox.occupancy & ~ndimage.binary_erosion(
        vox.occupancy
    )  # the interior adds nothing to a silhouette
    return float(
        np.mean(
            [
                silhouette_iou(voxel_silhouette(surface, vox.scale, camera_from_metadata(*m)), im[..., 3] > 0)
                for m, im in zip(meta[:views], images[:views], strict=True)
            ]
        )
    )


def test_silhouettes_match_voxels_as_in_the_real_data(dataset):
    """The silhouette test of the real sample (test_data_camera) on the written files."""
    ious = {}
    for tax, mid in _objects(dataset):
        ious[(FAMILIES[tax][0], mid)] = _object_ious(dataset, tax, mid)
    print({k[0]: round(v, 3) for k, v in ious.items()})
    for (name, mid), iou in ious.items():
        assert iou >= (0.75 if name in THIN else 0.85), f"{name} {mid}: mean IoU {iou:.3f}"
    assert np.mean(list(ious.values())) >= 0.86
    tax, mid = next(_objects(dataset))
    meta, images = _views(dataset, tax, mid)
    vox = read_binvox(dataset / "ShapeNetVox32" / tax / mid / "model.binvox")
    mirrored = np.mean(
        [
            silhouette_iou(
                voxel_silhouette(vox.occupancy, vox.scale, camera_from_metadata(-m[0], *m[1:])),
                im[..., 3] > 0,
            )
            for m, im in zip(meta, images, strict=True)
        ]
    )
    assert mirrored < 0.7


def test_registration_is_exact_on_a_fine_grid():
    """At 128³ the thin categories pass the 0.85 bar too: what the 32³ test loses on them is
    quantisation of the grid, not a misregistered camera or voxel convention."""
    renderer = Renderer()
    try:
        for tax in map(resolve_category, sorted(THIN)):
            shape_rng, view_rng = gen.object_seeds(0, tax, 0)
            shape = build_shape(tax, shape_rng)
            cams = [camera_from_metadata(*m) for m in gen.sample_views(view_rng)[:2]]
            images = renderer.render(shape.mesh(), cams)
            occ, scale, _ = voxelize(shape, dims=128)
            occ &= ~ndimage.binary_erosion(occ)  # the interior adds nothing to a silhouette
            iou = np.mean(
                [
                    silhouette_iou(voxel_silhouette(occ, scale, c, shrink=0.3 / 4), im[..., 3] > 0)
                    for c, im in zip(cams, images, strict=True)
                ]
            )
            assert iou >= 0.85, f"{FAMILIES[tax][0]}: {iou:.3f}"
    finally:
        renderer.release()


def test_render_statistics_in_the_real_range(dataset):
    """Figures of ../shared/data/README.md (13 real objects): bbox side 93 px (73-110), coverage
    0.16 (0.05-0.24), partial-alpha fraction 0.21 (0.10-0.38), mean grey 132 (81-189)."""
    per_object = []
    for tax, mid in _objects(dataset):
        _, images = _views(dataset, tax, mid)
        alpha = images[..., 3].astype(int)
        obj = alpha > 0
        assert (images[~obj][:, :3] == 0).all(), "fully transparent pixels are black"
        partial = obj & (alpha < 255)
        assert len(np.unique(alpha[partial])) >= 12, (
            "antialiased edges (2 x 2 supersamples, 2 px box: 15 levels)"
        )
        rgb = images[..., :3].astype(float).mean(-1)
        assert rgb[partial].mean() > 0.6 * rgb[alpha == 255].mean(), "edge colours are not premultiplied"
        sides = [max(np.ptp(np.nonzero(m)[0]), np.ptp(np.nonzero(m)[1])) + 1 for m in obj]
        per_object.append([np.mean(sides), obj.mean(), partial.sum() / obj.sum(), rgb[alpha == 255].mean()])
    per_object = np.array(per_object)
    side, cover, edge, grey = per_object.mean(axis=0)
    assert 80 <= side <= 105 and 0.1 <= cover <= 0.22 and 0.12 <= edge <= 0.32 and 90 <= grey <= 170
    assert per_object[:, 0].min() >= 55 and per_object[:, 0].max() <= 125
    assert per_object[:, 1].min() >= 0.02 and per_object[:, 1].max() <= 0.4
    assert per_object[:, 2].min() >= 0.05 and per_object[:, 2].max() <= 0.6


def test_same_arguments_same_bytes_with_any_worker_count(dataset, tmp_path):
    one = gen.generate_dataset(tmp_path / "one", per_category=2, seed=0, categories=SUBSET, progress=False,
                               config=gen.V1)
    two = gen.generate_dataset(
        tmp_path / "two", per_category=2, seed=0, workers=2, categories=SUBSET, progress=False, config=gen.V1
    )
    assert _files(one, skip=()) == _files(two, skip=())
    full = _files(dataset)
    assert all(full[k] == v for k, v in _files(one).items()), "an object does not depend on the others"


def test_a_few_objects_of_a_large_set_without_the_set(dataset, tmp_path):
    """generate_objects writes the very bytes generate_dataset writes for those indices; split_indices
    names the objects of a split without generating anything."""
    chair = "03001627"
    pair = gen.split_indices(2, 0, chair, "test") + gen.split_indices(2, 0, chair, "train")
    assert pair in ([0, 1], [1, 0])
    test_idx = gen.split_indices(2858, 0, chair, "test")
    assert len(test_idx) == 572 and len(gen.split_indices(2858, 0, chair, "val")) == 286
    out = gen.generate_objects(tmp_path / "few", {chair: [1], "04379243": [0]}, seed=0, config=gen.V1)
    split = json.loads((out / "ShapeNet.json").read_text())
    assert [(e["taxonomy_id"], e["test"], e["train"], e["val"]) for e in split] == [
        (chair, [gen.model_id(0, chair, 1)], [], []), ("04379243", [gen.model_id(0, "04379243", 0)], [], [])]
    full = _files(dataset)
    few = _files(out)
    assert len(few) == 2 * 27 and all(full[k] == v for k, v in few.items())
    # per_category: each object is listed under its split in a set of that size (the set's own split
    # file), here in two processes; the bytes are the same.
    both = gen.generate_objects(tmp_path / "split", {chair: [0, 1]}, seed=0, config=gen.V1, per_category=2,
                                workers=2)
    ours = json.loads((both / "ShapeNet.json").read_text())
    theirs = [e for e in json.loads((dataset / "ShapeNet.json").read_text()) if e["taxonomy_id"] == chair]
    assert ours == theirs and sorted(ours[0]["train"] + ours[0]["test"]) == sorted(gen.model_id(0, chair, i)
                                                                                   for i in (0, 1))
    assert all(full[k] == v for k, v in _files(both).items())


def test_a_second_writer_of_one_root_is_refused_and_the_first_keeps_its_objects(tmp_path):
    """While one process writes objects into a root (its lock held), another generate_objects there is
    refused at once with an error naming the root, and removes nothing; the lock adds no file to the root
    (its checksum is unchanged), and once released the root can be written again."""
    from volt3d.fileio import exclusive

    chair = "03001627"
    out = gen.generate_objects(tmp_path / "root", {chair: [0]}, seed=0, config=gen.V1)
    before = _files(out, skip=())
    with exclusive(out, "procedural objects"):
        with pytest.raises(RuntimeError, match=r"root: another process is writing procedural objects"):
            gen.generate_objects(out, {chair: [0]}, seed=0, config=gen.V1)
        with pytest.raises(RuntimeError, match="wait for it to finish"):
            with exclusive(out, "x"):
                pass
    assert _files(out, skip=()) == before
    shutil.rmtree(out / "ShapeNetVox32")  # an interrupted run: the released root is written again
    assert _files(gen.generate_objects(out, {chair: [0]}, seed=0, config=gen.V1), skip=()) == before


def test_interrupted_run_resumes(tmp_path, monkeypatch):
    reference = _files(
        gen.generate_dataset(tmp_path / "ref", 2, seed=5, categories=SUBSET, progress=False), ()
    )
    out = tmp_path / "run"
    real_write, calls = gen.write_object, []

    def dying_write(*args, **kwargs):
        if len(calls) == 3:
            raise KeyboardInterrupt
        calls.append(args[3])
        return real_write(*args, **kwargs)

    monkeypatch.setattr(gen, "write_object", dying_write)
    with pytest.raises(KeyboardInterrupt):
        gen.generate_dataset(out, 2, seed=5, categories=SUBSET, progress=False)
    monkeypatch.setattr(gen, "write_object", real_write)
    assert len(list((out / "ShapeNetVox32").glob("*/*/model.binvox"))) == 3
    assert not (out / "ShapeNet.json").exists()
    done = {p: p.stat().st_mtime_ns for p in (out / "ShapeNetRendering").rglob("*.png")}
    # A crash between the two renames leaves renders without voxels, and a half-written temp dir.
    tax, mid = gen.resolve_category(SUBSET[1]), gen.model_id(5, gen.resolve_category(SUBSET[1]), 0)
    half = out / "ShapeNetRendering" / tax / mid / "rendering"
    half.mkdir(parents=True)
    (half / "00.png").write_bytes(b"junk")
    (out / gen.TMP_DIR / "stale").mkdir(parents=True)

    gen.generate_dataset(out, 2, seed=5, categories=SUBSET, progress=False)
    assert _files(out, skip=()) == reference
    assert all(p.stat().st_mtime_ns == t for p, t in done.items()), "finished objects are not rewritten"


def test_no_rendering_backend_is_a_clear_error(tmp_path, monkeypatch):
    import moderngl

    def no_gl(*args, **kwargs):
        raise Exception("libEGL not found")

    monkeypatch.setattr(moderngl, "create_standalone_context", no_gl)
    with pytest.raises(RenderBackendError, match="EGL"):
        Renderer()
    with pytest.raises(RenderBackendError):
        gen.generate_dataset(tmp_path / "x", 1, seed=0, categories=["chair"], progress=False)
    assert not list((tmp_path / "x").rglob("*.png"))


def test_bad_arguments():
    with pytest.raises(ValueError, match="per_category"):
        gen.generate_dataset("unused", 0, seed=0)
    with pytest.raises(ValueError, match="unknown category"):
        gen.generate_dataset("unused", 1, seed=0, categories=["spaceship"])
    assert rot_z(90.0) @ np.array([1.0, 0.0, 0.0]) == pytest.approx([0.0, 1.0, 0.0])


# Generator v1 is frozen: a 37,154-object set made with it has a recorded sha256 and the shipped
# model was trained on it. These digests are a regression fixture, recorded from the `dataset`
# fixture's objects (2 per category, seed 0) with the generator as it was *before* the v2 grammars
# and materials were added, so they prove that v1 still writes the very same bytes.
V1_OBJECTS = {  # sha256 (first 16 hex digits) of each object's relative paths and file bytes
    "02691156/0": "42c2b052497a4753", "02691156/1": "6af4a61838a4d1b0",
    "02828884/0": "86df4dcbe452df56", "02828884/1": "39263face0b7fa1d",
    "02933112/0": "d3fcb6439e677d01", "02933112/1": "dd2a62e0c14dd6f5",
    "02958343/0": "fcd499bae4a03b7d", "02958343/1": "e8e0fee96676efb6",
    "03001627/0": "dae37c02b1d438ff", "03001627/1": "f06670d110b7cc32",
    "03211117/0": "3c54b1a2fd7c4199", "03211117/1": "6afb8138cf1951fe",
    "03636649/0": "bc5cc6ff8dee0b00", "03636649/1": "90e4424d307e18dd",
    "03691459/0": "d2f3a23f2e485c95", "03691459/1": "ae9afe9c348e1403",
    "04090263/0": "6bd95402479775ad", "04090263/1": "1b24dc7a3eb404e8",
    "04256520/0": "4215a75a9cfbe622", "04256520/1": "76e979aaf69da3f1",
    "04379243/0": "063b8a3a6a300bd6", "04379243/1": "0c98fdb47d6cdf63",
    "04401088/0": "a1f49ad3aebe975e", "04401088/1": "9b936004394ae979",
    "04530566/0": "a0edf74f3ea8449f", "04530566/1": "c0fd81df2e40084a",
}
# Over the same objects in that order: the files other than the PNGs (binvox, metadata, listings),
# the meshes handed to the renderer, the split file, and volt3d.paper.runner.dataset_checksum.
V1_NO_PNG = "a422a3d71d31896e590c51ee9ef581f67c2f03474d7f6e2d35ba86fb4fc54be5"
# The meshes' float bytes depend on the SIMD paths numpy takes: one digest per AVX-512 CPU they were seen on
# (the first where the bytes were recorded; an AMD EPYC of family 26, Zen 5, which rounds otherwise).
V1_MESHES = {"9d0885e6d0fee1e32e984d2060dc77be0bcc5378c90d108c1e00aec8ef3a748d": "recorded first",
             "300f3750025f9fed713210a1ebbf1ff26a80e3acf42dc8e82dc725803bddda2e": "AMD EPYC family 26"}
V1_SPLIT = "e39b7fa0389baa032c68b47fff5dd4a7989021c057c69110b1ec527af24f563c"
V1_DATASET = "f9134922571067dfdf2d612209b99771418b1f1f0205f0402427108361b4a30e"
# The digests above were recorded on a CPU with AVX-512. With AVX2 only (seen on an AMD EPYC, 2026-12-18)
# numpy dispatches other SIMD kernels and the mesh floats move in their last bits; voxels and metadata stay
# byte-identical and 25 of the 26 objects keep every PNG byte. So the exact mesh and PNG bytes are checked
# where they were recorded; everywhere, the meshes against these sizes and sums (per array: shape, sum and
# sum of squares of a float array, sum of an integer one), within 1e-9.
V1_MESH_STATS = {
    '02691156/0': [
        ([660, 3], 7.763943768491684, 46.03900807415661),
        ([660, 3], 13.796004453271014, 660.0),
        ([660, 3], 886.1421072661101, 574.4621348538292),
        ([672, 3], 524304),
    ],
    '02691156/1': [
        ([746, 3], -38.755986935114876, 38.069559888049994),
        ([746, 3], -8.803753352080392, 746.0),
        ([746, 3], 1030.5797480438357, 608.1269162659927),
        ([732, 3], 650150),
    ],
    '02828884/0': [
        ([432, 3], 16.84839215059894, 87.58340280265317),
        ([432, 3], -8.881784197001252e-16, 432.0),
        ([432, 3], 1041.8579681754566, 841.5439204690406),
        ([144, 3], 93096),
    ],
    '02828884/1': [
        ([612, 3], -24.07897666591615, 109.72385673429082),
        ([612, 3], -1.3322676295501878e-14, 612.0),
        ([612, 3], 528.4888591872013, 168.98909518848473),
        ([204, 3], 186966),
    ],
    '02933112/0': [
        ([252, 3], 49.87566163342479, 41.48334307355627),
        ([252, 3], 0.0, 252.0),
        ([252, 3], 228.09464881908127, 91.5979481864205),
        ([84, 3], 31626),
    ],
    '02933112/1': [
        ([396, 3], 86.81355362476364, 60.24113077854629),
        ([396, 3], 0.0, 396.0),
        ([396, 3], 521.5845857296283, 258.79853730007534),
        ([132, 3], 78210),
    ],
    '02958343/0': [
        ([748, 3], -68.85549370933634, 90.55952768240542),
        ([748, 3], 16.469426811799647, 748.0),
        ([748, 3], 633.1755748937098, 252.44603320638473),
        ([628, 3], 788890),
    ],
    '02958343/1': [
        ([856, 3], -73.23452594584835, 111.00215837596859),
        ([856, 3], 9.322873239068663, 856.0),
        ([856, 3], 783.9356749607871, 316.6190225219766),
        ([664, 3], 998140),
    ],
    '03001627/0': [
        ([516, 3], -15.890694573824653, 69.92131423730069),
        ([516, 3], 29.19375591679692, 516.0),
        ([516, 3], 568.1932232412547, 229.02619531756096),
        ([172, 3], 132870),
    ],
    '03001627/1': [
        ([616, 3], -71.81572279972376, 84.89135199734544),
        ([616, 3], -5.773159728050814e-14, 616.0),
        ([616, 3], 1042.9373812236631, 708.2603092719786),
        ([416, 3], 313584),
    ],
    '03211117/0': [
        ([432, 3], -83.40541173642902, 45.77331357601566),
        ([432, 3], 9.769962616701378e-15, 432.0),
        ([432, 3], 258.4933487164043, 51.85185054694143),
        ([144, 3], 93096),
    ],
    '03211117/1': [
        ([216, 3], -32.720271803299326, 35.007000132449235),
        ([216, 3], -7.993605777301127e-15, 216.0),
        ([216, 3], 179.6320074388758, 51.549254266512975),
        ([72, 3], 23220),
    ],
    '03636649/0': [
        ([388, 3], 42.74870618493146, 77.38022087464128),
        ([388, 3], 18.27068476242125, 388.0),
        ([388, 3], 553.6515255331257, 278.34788309271437),
        ([384, 3], 222976),
    ],
    '03636649/1': [
        ([388, 3], 37.61294394477204, 75.37801303851913),
        ([388, 3], 16.882146735618193, 388.0),
        ([388, 3], 674.6333148817607, 396.4536092059128),
        ([384, 3], 222976),
    ],
    '03691459/0': [
        ([824, 3], 182.8021142883033, 61.859442074874416),
        ([824, 3], -80.91732671597859, 824.0),
        ([824, 3], 743.0760712064141, 252.02459136276744),
        ([1116, 3], 1518078),
    ],
    '03691459/1': [
        ([1662, 3], 283.14238435831965, 156.7427926812816),
        ([1662, 3], -159.00904039460033, 1662.0),
        ([1662, 3], 887.4517514680297, 180.47919765002533),
        ([2268, 3], 5880846),
    ],
    '04090263/0': [
        ([294, 3], 4.110447308894855, 35.6569716926889),
        ([294, 3], -2.6645352591003757e-15, 294.0),
        ([294, 3], 333.3461166328684, 132.03773347828582),
        ([192, 3], 73656),
    ],
    '04090263/1': [
        ([194, 3], -0.7306791833541588, 16.748631552015365),
        ([194, 3], 0.4414762976536437, 194.0),
        ([194, 3], 117.4711942057771, 25.54610671548944),
        ([96, 3], 24216),
    ],
    '04256520/0': [
        ([580, 3], -58.29980426526784, 103.65041075377843),
        ([580, 3], -7.993605777301127e-15, 580.0),
        ([580, 3], 404.33709392423634, 122.03522027812045),
        ([404, 3], 428586),
    ],
    '04256520/1': [
        ([544, 3], -53.807655034808285, 100.56280668270199),
        ([544, 3], -1.0658141036401503e-14, 544.0),
        ([544, 3], 441.8295748435347, 132.19318449861956),
        ([392, 3], 385620),
    ],
    '04379243/0': [
        ([180, 3], 5.991325373723647, 29.164261361862287),
        ([180, 3], 0.0, 180.0),
        ([180, 3], 287.78169269518776, 161.92439015052292),
        ([60, 3], 16110),
    ],
    '04379243/1': [
        ([680, 3], 15.603305550542716, 66.71898878100114),
        ([680, 3], 57.64433720797233, 680.0),
        ([680, 3], 359.5110716928849, 75.92496856145968),
        ([364, 3], 465654),
    ],
    '04401088/0': [
        ([924, 3], -64.9733935920672, 96.88202919881203),
        ([924, 3], 2.4868995751603507e-14, 924.0),
        ([924, 3], 1410.6417691006936, 982.1590705745989),
        ([308, 3], 426426),
    ],
    '04401088/1': [
        ([900, 3], -11.011476064220572, 57.879122392819085),
        ([900, 3], 1.366234316610826, 900.0),
        ([900, 3], 1068.0328070571547, 428.6085142081976),
        ([888, 3], 1641996),
    ],
    '04530566/0': [
        ([276, 3], -34.837728916560806, 19.045049732504914),
        ([276, 3], -21.035800540877062, 276.0),
        ([276, 3], 484.20623488756553, 333.8862652919231),
        ([144, 3], 55376),
    ],
    '04530566/1': [
        ([418, 3], 14.981308268899681, 19.65811084627172),
        ([418, 3], -5.970035833432341, 418.0),
        ([418, 3], 787.4749202768278, 510.794763642807),
        ([244, 3], 168650),
    ],
}


def _object_digest(root: Path, tax: str, mid: str, png: bool = True) -> str:
    h = hashlib.sha256()
    for top in ("ShapeNetRendering", "ShapeNetVox32"):
        for f in sorted(q for q in (root / top / tax / mid).rglob("*") if q.is_file()):
            if png or f.suffix != ".png":
                h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def _mesh_digest(shape: Shape) -> str:
    h = hashlib.sha256()
    for a in shape.mesh():
        h.update(np.ascontiguousarray(a, dtype=np.float64 if a.dtype.kind == "f" else np.int64).tobytes())
    return h.hexdigest()


def test_generator_v1_writes_the_recorded_bytes(dataset):
    from volt3d.paper.runner import dataset_checksum

    keys = [(tax, i) for tax in FAMILIES for i in range(2)]
    no_png = "".join(_object_digest(dataset, t, gen.model_id(0, t, i), png=False) for t, i in keys)
    meshes = "".join(_mesh_digest(build_shape(t, gen.object_seeds(0, t, i)[0])) for t, i in keys)
    assert hashlib.sha256(no_png.encode()).hexdigest() == V1_NO_PNG, "v1 voxels or metadata changed"
    for t, i in keys:
        assert _mesh_stats(build_shape(t, gen.object_seeds(0, t, i)[0])) == V1_MESH_STATS[f"{t}/{i}"], (t, i)
    avx512 = _avx512()
    if avx512:
        assert hashlib.sha256(meshes.encode()).hexdigest() in V1_MESHES, "v1 shapes or colours changed"
    # the PNG bytes are exact on the CPU they were recorded on (known by its mesh bytes); elsewhere
    # rounding moves an edge
    exact = V1_MESHES.get(hashlib.sha256(meshes.encode()).hexdigest()) == "recorded first"
    assert hashlib.sha256((dataset / "ShapeNet.json").read_bytes()).hexdigest() == V1_SPLIT
    assert not (dataset / gen.GENERATOR_FILE).exists(), "v1 writes no generator.json"
    renderer = Renderer()
    with renderer.ctx:  # info is read from the current context
        gl = renderer.ctx.info["GL_RENDERER"]
    renderer.release()
    if not gl.startswith("llvmpipe"):
        pytest.skip(f"PNG bytes were recorded with Mesa llvmpipe (as CI renders), not {gl!r}")
    found = {f"{t}/{i}": _object_digest(dataset, t, gen.model_id(0, t, i))[:16] for t, i in keys}
    if exact:
        assert found == V1_OBJECTS
        assert dataset_checksum(dataset) == V1_DATASET
    else:  # a change to v1 moves every object; the last-bit rounding of another CPU, one or two edges
        same = [k for k in found if found[k] == V1_OBJECTS[k]]
        assert len(same) >= 24, f"only {len(same)} of 26 v1 objects keep their PNG bytes"


def _avx512() -> bool:
    """Whether numpy dispatches to AVX-512 here (the CPU the v1 bytes were recorded on had it)."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__
    except ImportError:  # numpy 1.x
        from numpy.core._multiarray_umath import __cpu_features__
    return bool(__cpu_features__.get("AVX512F"))


def _mesh_stats(shape: Shape) -> list:
    out = []
    for a in map(np.asarray, shape.mesh()):
        if a.dtype.kind == "f":
            x = a.astype(np.float64)
            out.append(([*a.shape], pytest.approx(float(x.sum()), rel=1e-9, abs=1e-9),
                        pytest.approx(float((x * x).sum()), rel=1e-9, abs=1e-9)))
        else:
            out.append(([*a.shape], int(a.astype(np.int64).sum())))
    return out


def test_v1_shapes_keep_their_geometry_under_v2_materials():
    """The ablation adds materials without moving a vertex: same mesh, same voxels, new surfaces."""
    for tax in FAMILIES:
        plain = build_shape(tax, gen.object_seeds(0, tax, 4)[0])
        dressed = build_shape(tax, gen.object_seeds(0, tax, 4)[0], "v1", "v2", gen.material_seed(0, tax, 4))
        for k in (0, 1, 3):  # vertices, normals, faces; the colours (2) are the new materials'
            assert np.array_equal(plain.mesh()[k], dressed.mesh()[k])
        assert np.array_equal(voxelize(plain)[0], voxelize(dressed)[0])
        assert plain.surfaces is None and len(dressed.surfaces) == len(dressed.parts)
        attrs = dressed.surface_attributes()
        assert attrs.shape == (dressed.mesh()[0].shape[0], SURFACE_FLOATS)
        per_part = [np.full(p.mesh()[0].shape[0], s.color[0]) for p, s in zip(dressed.parts, dressed.surfaces,
                                                                                strict=True)]
        assert np.array_equal(dressed.mesh()[2][:, 0], np.concatenate(per_part))


def test_v2_draws_are_pure_and_wider():
    """Same (seed, category, index), same object; v2 makes kinds of object that v1 never makes."""
    for tax in FAMILIES:
        a, b = (build_shape(tax, gen.object_seeds(3, tax, 1)[0], "v2", "v2", gen.material_seed(3, tax, 1))
                for _ in range(2))
        assert _mesh_digest(a) == _mesh_digest(b) and a.surfaces == b.surfaces and a.exposure == b.exposure
    widened = [t for t in FAMILIES if FAMILIES_V2[t][1] is not FAMILIES[t][1]]
    assert {FAMILIES[t][0] for t in widened} == {
        "aeroplane", "bench", "car", "chair", "lamp", "rifle", "sofa", "table", "watercraft"}
    for tax in widened:
        kinds = {v: {build_shape(tax, np.random.default_rng([i, 5]), v).variant.split("/")[0]
                     for i in range(25)} for v in ("v1", "v2")}
        new = kinds["v2"] - kinds["v1"]
        assert len(new) >= 3, f"{FAMILIES[tax][0]}: v2 adds only {new}"
    with pytest.raises(ValueError, match="shapes must be one of"):
        build_shape("chair", np.random.default_rng(0), "v3")
    with pytest.raises(ValueError, match="material_rng"):
        build_shape("chair", np.random.default_rng(0), "v1", "v2")


def test_materials_v2_change_shading_not_silhouettes():
    """The textured program draws the same coverage as v1's, and a texture adds variation."""
    sofa = "04256520"
    shape = build_shape(sofa, gen.object_seeds(0, sofa, 0)[0], "v1", "v2", gen.material_seed(0, sofa, 0))
    cams = [camera_from_metadata(*m) for m in gen.sample_views(np.random.default_rng(0))[:3]]
    block = box((0.0, 0.0, 0.0), (0.5, 0.4, 0.6), color=(0.5, 0.5, 0.5))
    mesh = Shape("04256520", "sofa", "box", (block,)).mesh()
    n = mesh[0].shape[0]
    plain = Surface(0, (0.5, 0.5, 0.5), (0.5, 0.5, 0.5), spec=0.0)
    wood = Surface(WOOD, (0.5, 0.35, 0.2), (0.3, 0.2, 0.1), freq=20.0, spec=0.0, axis=(0.0, 0.0, 1.0))
    renderer = Renderer()
    try:
        v1_images = renderer.render(shape.mesh(), cams)
        v2_images = renderer.render(shape.mesh(), cams, shape.surface_attributes(), shape.exposure)
        flat = renderer.render(mesh, cams, np.tile(plain.attributes(), (n, 1)))
        grain = renderer.render(mesh, cams, np.tile(wood.attributes(), (n, 1)))
        with pytest.raises(ValueError, match="surface attributes"):
            renderer.render(mesh, cams, np.zeros((n, 3), np.float32))
    finally:
        renderer.release()
    assert np.array_equal(v1_images[..., 3], v2_images[..., 3])
    assert not np.array_equal(v1_images[..., :3], v2_images[..., :3])
    opaque = flat[..., 3] == 255
    assert np.array_equal(opaque, grain[..., 3] == 255)

    def local_std(images):  # grey variation between neighbouring pixels inside the faces
        g = images[..., :3].astype(float).mean(-1)
        inner = opaque[:, 1:-1, 1:-1] & opaque[:, 2:, 1:-1] & opaque[:, 1:-1, 2:]
        return np.abs(np.diff(g, axis=1)[:, 1:, 1:-1] + np.diff(g, axis=2)[:, 1:-1, 1:])[inner].mean()

    assert local_std(grain) > 3 * local_std(flat)


def test_v2_dataset_is_r2n2_and_records_its_generator(tmp_path):
    config = gen.GeneratorConfig("v2", "v2")
    root = gen.generate_dataset(
        tmp_path / "v2", per_category=2, seed=0, categories=SUBSET, progress=False, config=config
    )
    assert check_dataset(root) == []
    meta = json.loads((root / gen.GENERATOR_FILE).read_text())
    assert meta == {"generator": "volt3d.data.procedural", "shapes": "v2", "materials": "v2"}
    assert gen.read_generator(root) == config
    v1_ids = {gen.model_id(0, resolve_category(c), i) for c in SUBSET for i in range(2)}
    assert {m for _, m in _objects(root)} == v1_ids, "ids and splits do not depend on the version"
    for tax, mid in _objects(root):
        assert _object_ious(root, tax, mid) >= (0.75 if FAMILIES[tax][0] in THIN else 0.85), (tax, mid)
    with pytest.raises(ValueError, match="asked for shapes=v1 materials=v1"):
        gen.generate_dataset(root, per_category=2, seed=0, categories=SUBSET, progress=False, config=gen.V1)
    v1_root = gen.generate_objects(tmp_path / "v1", {"03001627": [0]}, seed=0, config=gen.V1)
    assert gen.read_generator(v1_root) == gen.V1
    assert not (v1_root / gen.GENERATOR_FILE).exists()
    with pytest.raises(ValueError, match="no generator.json: taken for v1.s., asked for shapes=v1"):
        gen.generate_objects(v1_root, {"03001627": [1]}, seed=0, config=gen.GeneratorConfig("v1", "v2"))
    with pytest.raises(ValueError, match="generator materials must be one of"):
        gen.GeneratorConfig("v2", "v3")


def test_cli_generator_flags(tmp_path):
    from volt3d.cli import main

    out = tmp_path / "cli"
    assert main(["data", "generate", "--out", str(out), "--per-category", "1", "--categories", "lamp",
                 "--generator", "v2", "--shapes", "v1", "--workers", "1"]) == 0
    assert gen.read_generator(out) == gen.GeneratorConfig("v1", "v2")
    # v2 is the default, in the library and on the command line.
    assert gen.GeneratorConfig() == gen.DEFAULT == gen.GeneratorConfig("v2", "v2")
    assert main(["data", "generate", "--out", str(tmp_path / "plain"), "--per-category", "1", "--categories",
                 "lamp", "--workers", "1"]) == 0
    assert gen.read_generator(tmp_path / "plain") == gen.DEFAULT



def test_first_indices_take_the_first_ids_of_each_split():
    """first_indices: per category the first k objects of each split by sorted id, nothing else; with
    generate_objects they are the objects of a smaller set under the large set's own split."""
    chair = "03001627"
    got = gen.first_indices(2858, 0, {"train": 3, "val": 1, "test": 2}, [chair])
    assert list(got) == [chair] and len(got[chair]) == 6 and got[chair] == sorted(got[chair])
    for split, k in (("train", 3), ("val", 1), ("test", 2)):
        idx = gen.split_indices(2858, 0, chair, split)
        ids = sorted(gen.model_id(0, chair, i) for i in idx)
        chosen = sorted(gen.model_id(0, chair, i) for i in got[chair] if i in idx)
        assert chosen == ids[:k], split
    every = gen.first_indices(10, 0, {"train": 100})  # more than there are: the whole split
    assert len(every) == 13 and all(v == gen.split_indices(10, 0, t, "train") for t, v in every.items())
