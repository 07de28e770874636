"""Real furniture and vehicle meshes for the segmenter: Sweet Home 3D's free model libraries, rendered as
the procedural objects are.

    apt-get download sweethome3d-furniture          # into runs/photos/bg-src
    python experiments/sweethome.py --src runs/photos/bg-src --out runs/sweethome

The package (CC0 and CC-BY 3.0 models of Blend Swap, Kator Legaz, Reallusion and Scopia; licences in its
``copyright`` file) holds ``.sh3f`` catalogues: zip files of OBJ models with materials and textures, and a
``PluginFurnitureCatalog.properties`` naming each model, its rotation and its size. Each model whose name
is an object of the 13 categories (``CATEGORIES``: chairs, sofas, tables, benches, lamps, cabinets,
screens, speakers, phones, cars, boats, aeroplanes) is rotated as the catalogue says (y up), stretched to
its catalogue size, normalised as ShapeNet is (its box centred, its diagonal 1), coloured per vertex by
its materials and textures (trimesh), and rendered by the procedural generator's renderer
(:class:`volt3d.data.procedural.render.Renderer`) twice: from 24 R2N2 cameras into ``data-r2n2/`` and
from 24 photo cameras, framed, into ``data-photo/`` (:mod:`volt3d.data.procedural.photo`), both in the
R2N2 layout with a ``ShapeNet.json`` split (one in ten to val and one in ten to test, by the hash of the
catalogue id). These roots train and validate the segmenter, whose target is the render's alpha. Each
object also gets its 32³ voxels in both roots (``ShapeNetVox32/<tax>/<id>/model.binvox``, by
:func:`volt3d.data.procedural.voxelize.mesh_occupancy`: the surface and the filled interior), so that
its val and test objects, which no model trains on, give reconstructions of real meshes a ground truth
(``experiments/photo_proxy.py``). ``--voxels-only`` writes the voxels of the objects already rendered
and renders nothing. ``manifest.json`` names each model's catalogue, id, name, creator, licence file and
sha256.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import subprocess
import zipfile
from pathlib import Path

import numpy as np
from PIL import Image

PACKAGE = "sweethome3d-furniture"
VIEWS = 24
# (taxonomy id, name pattern, names of the pattern that are something else); the first match wins
CATEGORIES = (
    ("04256520", r"sofa|couch|settee", r""),
    ("02933112", r"cabinet|wardrobe|drawers|dresser|bookcase|shelves|sideboard|cupboard|bedside table"
                 r"|chest of|locker|vanity|filing", r"sink cabinet|mirror|shower"),
    ("03001627", r"chair|stool|armchair", r"wheelchair|high chair|chair lift"),
    ("02828884", r"\bbench\b", r"workbench"),
    ("03636649", r"lamp|lantern|chandelier|\blights?\b|sconce", r"traffic|stoplight|switch|spotlight"),
    ("04379243", r"table|desk", r"table fan|table tennis|tablet|tablecloth|vegetable|turntable"),
    ("03211117", r"\btv\b|television|monitor|computer screen|^screen$", r"remote|stand|cabinet"),
    ("03691459", r"speaker", r""),
    ("04401088", r"phone", r"headphone|microphone|saxophone|xylophone|intercom"),
    ("02958343", r"\bcar\b|sedan|beetle|focus|leon|\bsuv\b|\bvan\b|peugeot|renault|coupe|jeep|pickup",
                 r"cardboard|carpet|caravan|car seat"),
    ("04530566", r"boat|\bship\b|yacht|kayak|canoe", r"shipping"),
    ("02691156", r"plane\b|aircraft|\bjet\b|airliner", r"planter"),
    ("04090263", r"rifle|shotgun", r""),
)


def category(name: str) -> str | None:
    """The taxonomy id of a catalogue name, or None for things that are not objects of the 13."""
    for tax, pattern, other in CATEGORIES:
        if re.search(pattern, name, re.I) and not (other and re.search(other, name, re.I)):
            return tax
    return None


def catalogue(sh3f: Path) -> list[dict]:
    """The entries of a ``.sh3f`` catalogue: id, name, model path in the zip, rotation, size (cm), creator."""
    with zipfile.ZipFile(sh3f) as z:
        text = z.read("PluginFurnitureCatalog.properties").decode("latin-1")
    props: dict[int, dict[str, str]] = {}
    for line in text.splitlines():
        m = re.match(r"^(\w+)#(\d+)=(.*)$", line)
        if m:
            props.setdefault(int(m[2]), {})[m[1]] = m[3].replace("\\:", ":").strip()
    entries = []
    for p in props.values():
        if "model" not in p or p.get("doorOrWindow") == "true":
            continue
        rotation = np.array(p["modelRotation"].split(), float).reshape(3, 3) if "modelRotation" in p else None
        entries.append({"id": p.get("id", p["model"]), "name": p.get("name", ""),
                        "model": p["model"].lstrip("/"), "rotation": rotation,
                        "creator": p.get("creator", ""),
                        "size": [float(p.get(k, 0) or 0) for k in ("width", "height", "depth")]})
    return entries


def _colours(geom) -> np.ndarray:
    """Per-vertex RGB in [0, 1] of a trimesh geometry: its texture sampled at the vertices' UVs, or its
    material's colour, or mid grey when it has neither."""
    n = len(geom.vertices)
    try:
        visual = geom.visual.to_color() if hasattr(geom.visual, "to_color") else geom.visual
        visual.mesh = geom
        if visual.kind is not None:  # None: no UVs and no colours, trimesh would give its default grey
            colours = np.asarray(visual.vertex_colors)
            if colours.shape[0] == n:
                return colours[:, :3].astype(np.float64) / 255.0
    except (TypeError, ValueError, AttributeError, IndexError):
        pass
    main = getattr(getattr(geom.visual, "material", None), "main_color", None)
    rgb = np.asarray(main[:3], np.float64) / 255.0 if main is not None else np.full(3, 0.6)
    return np.broadcast_to(rgb, (n, 3))


def load_mesh(z: zipfile.ZipFile, entry: dict, scratch: Path) -> tuple[np.ndarray, ...]:
    """(vertices, normals, colours, faces) of an entry, flat-shaded, normalised as ShapeNet is."""
    import trimesh

    folder = entry["model"].rsplit("/", 1)[0] + "/"
    for member in z.namelist():
        if member.startswith(folder) and not member.endswith("/"):
            z.extract(member, scratch)
    scene = trimesh.load(scratch / entry["model"], force="scene", process=False)
    verts, cols = [], []
    for geom in scene.dump():
        if not isinstance(geom, trimesh.Trimesh) or not len(geom.faces):
            continue
        colours = _colours(geom)
        verts.append(geom.vertices[geom.faces].reshape(-1, 3))
        cols.append(colours[geom.faces].reshape(-1, 3))
    v, c = np.concatenate(verts), np.concatenate(cols)
    if entry["rotation"] is not None:
        v = v @ entry["rotation"].T
    lo, hi = v.min(0), v.max(0)
    v = v - (lo + hi) / 2
    size = np.array(entry["size"])
    if (size > 0).all():  # stretched to the catalogue's width, height and depth (x, y, z)
        v = v * size / np.maximum(hi - lo, 1e-9)
    v = v / np.linalg.norm(v.max(0) - v.min(0))
    tri = v.reshape(-1, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    normals = np.repeat(n, 3, axis=0)
    return v, normals, c, np.arange(len(v)).reshape(-1, 3)


def split_of(key: str) -> str:
    """val for one id in ten, test for another one in ten, by the id's hash; else train."""
    h = int(hashlib.sha256(key.encode()).hexdigest(), 16) % 10
    return "val" if h == 0 else "test" if h == 1 else "train"


def write_views(root: Path, tax: str, mid: str, images: np.ndarray, rows: np.ndarray) -> None:
    from volt3d.data.procedural.generate import format_metadata

    folder = root / "ShapeNetRendering" / tax / mid / "rendering"
    folder.mkdir(parents=True, exist_ok=True)
    names = [f"{i:02d}.png" for i in range(len(images))]
    for name, image in zip(names, images, strict=True):
        Image.fromarray(image, mode="RGBA").save(folder / name, compress_level=1)
    (folder / "rendering_metadata.txt").write_text(format_metadata(rows))
    (folder / "renderings.txt").write_text("".join(f"{n}\n" for n in names))


def write_voxels(out: Path, tax: str, mid: str, mesh: tuple[np.ndarray, ...]) -> None:
    """The mesh's 32³ voxels into both roots under ``out``, in the R2N2 layout, of the model turned a
    quarter about +Y from Sweet Home's front (+Z) to ShapeNet's and the procedural objects' (+X):
    ``(x, y, z) -> (z, y, -x)``. The renders and their metadata stay in the catalogue's frame; a model,
    which reads the images only, sees the turned object from azimuths 90° off the metadata's, and its
    voxels are in the frame that every R2N2-trained model predicts in. (Kept as rendered, the voxels
    scored evolt-small's reconstructions of the 28 val objects from 5 views at 0.289 IoU; turned, 0.470;
    chairs, whose front is not their back, 0.27 and 0.50: the direction.)"""
    from volt3d.data.binvox import write_binvox
    from volt3d.data.procedural.voxelize import mesh_occupancy

    verts, _, _, faces = mesh
    turned = verts[faces][..., [2, 1, 0]] * np.array([1.0, 1.0, -1.0])
    occupancy, scale, translate = mesh_occupancy(turned)
    for root in ("data-r2n2", "data-photo"):
        write_binvox(out / root / "ShapeNetVox32" / tax / mid / "model.binvox", occupancy,
                     scale=scale, translate=tuple(float(f"{t:.6g}") for t in translate))


def main(argv: list[str] | None = None) -> int:
    from volt3d.data.camera import camera_from_metadata
    from volt3d.data.procedural import photo
    from volt3d.data.procedural.generate import sample_views
    from volt3d.data.procedural.render import Renderer

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--src", type=Path, required=True, help="the folder holding the downloaded .deb")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--voxels-only", action="store_true",
                   help="write the voxels of the objects already rendered under --out; render nothing")
    a = p.parse_args(argv)
    debs = sorted(a.src.glob(f"{PACKAGE}_*.deb"))
    if not debs:
        raise SystemExit(f"{a.src}: no {PACKAGE}_*.deb there (apt-get download {PACKAGE})")
    unpacked = a.out / "unpacked"
    unpacked.mkdir(parents=True, exist_ok=True)
    subprocess.run(["dpkg-deb", "-x", str(debs[-1]), str(unpacked)], check=True)
    renderer, manifest, splits = None if a.voxels_only else Renderer(137), [], {}
    for sh3f in sorted(unpacked.glob("usr/share/sweethome3d/furniture/*.sh3f")):
        with zipfile.ZipFile(sh3f) as z:
            for entry in catalogue(sh3f):
                tax = category(entry["name"])
                if tax is None:
                    continue
                mid = "sh3d-" + re.sub(r"[^a-z0-9]+", "-", entry["id"].lower()).strip("-")
                try:
                    mesh = load_mesh(z, entry, a.out / "scratch")
                except (ValueError, KeyError, IndexError, OSError, TypeError) as e:
                    print(f"{sh3f.name}: {entry['model']}: skipped ({e})", flush=True)
                    continue
                if a.voxels_only:
                    if not (a.out / "data-r2n2" / "ShapeNetRendering" / tax / mid).is_dir():
                        raise SystemExit(f"{a.out}: {entry['name']} ({mid}) was never rendered: run "
                                         "without --voxels-only first")
                    write_voxels(a.out, tax, mid, mesh)
                    print(f"voxels of {tax} {mid}", flush=True)
                    continue
                write_voxels(a.out, tax, mid, mesh)
                rng = np.random.default_rng(int(hashlib.sha256(mid.encode()).hexdigest()[:12], 16))
                rows = sample_views(rng)
                write_views(a.out / "data-r2n2", tax, mid,
                            renderer.render(mesh, [camera_from_metadata(*r) for r in rows]), rows)
                rows = photo.sample_photo_views(rng, VIEWS)
                write_views(a.out / "data-photo", tax, mid,
                            photo.frame_views(renderer.render(mesh, [photo.photo_camera(r) for r in rows])),
                            rows)
                split = split_of(entry["id"])
                splits.setdefault(tax, {"train": [], "val": [], "test": []})[split].append(mid)
                manifest.append({"id": mid, "catalogue": sh3f.name, "catalogue_id": entry["id"],
                                 "name": entry["name"], "creator": entry["creator"], "taxonomy_id": tax,
                                 "split": split, "faces": len(mesh[3]),
                                 "model_sha256": hashlib.sha256(z.read(entry["model"])).hexdigest()})
                print(f"{len(manifest):4d} {tax} {split:5s} {entry['name']}", flush=True)
    if a.voxels_only:
        return 0
    split_json = [{"taxonomy_id": t, "taxonomy_name": t, **s} for t, s in sorted(splits.items())]
    for root in ("data-r2n2", "data-photo"):
        (a.out / root / "ShapeNet.json").write_text(json.dumps(split_json, indent=1) + "\n")
    (a.out / "manifest.json").write_text(json.dumps({"package": debs[-1].name, "objects": manifest},
                                                    indent=1) + "\n")
    print(json.dumps({t: {k: len(v) for k, v in s.items()} for t, s in sorted(splits.items())}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
