"""Write a procedural ShapeNet in the exact on-disk layout of the ShapeNet-R2N2 release.

Layout under ``out_dir``::

    ShapeNetRendering/<taxonomy_id>/<model_id>/rendering/00.png … 23.png, renderings.txt,
                                                          rendering_metadata.txt
    ShapeNetVox32/<taxonomy_id>/<model_id>/model.binvox
    ShapeNet.json                      (split in the format of the standard one: 70/10/20 per category)

Views as in R2N2: azimuth U[0, 360), elevation U[25, 30), in-plane 0, distance ratio U[0.65, 0.95),
fov 25 (written, as R2N2 writes it; the camera is ``volt3d.data.camera``'s). Numbers are printed as
the real files print them (12 significant digits; ``0`` and ``25`` as integers).

Reproducible: object ``index`` of category ``tax`` draws its shape and its views from
``SeedSequence([seed, int(tax), index])``, and its model id is an md5 of the same triple, so the
same arguments give the same bytes whatever the number of workers or the order of completion.
Resumable: each object is written into a temporary directory and moved into place (rendering
first, voxels last), so an object is complete iff its ``model.binvox`` exists; a rerun skips those
and redoes the rest. One run per ``out_dir`` at a time.

Versions: ``GeneratorConfig(shapes, materials)``, each "v1" or "v2" (the default, ``DEFAULT``), chosen
separately so that an ablation can add the v2 shapes, then the v2 materials. v1/v1 writes exactly the
bytes it always wrote and nothing else (a root without ``generator.json`` is v1's); any other choice
also writes ``generator.json`` at the root (read back to refuse resuming a root with another
generator). Object ids, views and splits do not depend on the version: object ``index`` is the same
draw of views under every version.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import multiprocessing as mp
import os
import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image

from volt3d.data.binvox import write_binvox
from volt3d.data.camera import camera_from_metadata
from volt3d.fileio import atomic_write_json, exclusive

from . import photo
from .claim import SPLIT_FILE, claim_root
from .render import render_shape
from .shapes import FAMILIES, VERSIONS, build_shape, resolve_category
from .voxelize import voxelize

VIEWS = 24
TMP_DIR = ".procedural-tmp"
SPLIT = (0.7, 0.1, 0.2)
GENERATOR_FILE = "generator.json"
CAMERAS = ("r2n2", "photo")


@dataclasses.dataclass(frozen=True)
class GeneratorConfig:
    """Which grammars draw the shapes and which materials dress them: "v1" or "v2" each
    (docs/generator.md). v2/v2 is the default: its models score higher on real ShapeNet renders
    (docs/sim-to-real.md). v1/v1 is the generator of the 37,154-object large set."""

    shapes: str = "v2"
    materials: str = "v2"
    cameras: str = "r2n2"  # or "photo": the cameras and the photo split of :mod:`.photo`

    def __post_init__(self):
        for what in ("shapes", "materials"):
            if getattr(self, what) not in VERSIONS:
                raise ValueError(f"generator {what} must be one of {VERSIONS}, found {getattr(self, what)!r}")
        if self.cameras not in CAMERAS:
            raise ValueError(f"generator cameras must be one of {CAMERAS}, found {self.cameras!r}")

    @property
    def is_v1(self) -> bool:
        return self.shapes == "v1" and self.materials == "v1" and self.cameras == "r2n2"

    def record(self) -> dict:
        """What ``generator.json`` records (``cameras`` only where it is not R2N2's: the bytes of the
        roots written before photo cameras existed stay the same)."""
        meta = dataclasses.asdict(self)
        if self.cameras == "r2n2":
            del meta["cameras"]
        return meta


DEFAULT = GeneratorConfig()
V1 = GeneratorConfig("v1", "v1")


def read_generator(root: str | os.PathLike) -> GeneratorConfig | None:
    """The generator of the objects under ``root``: its ``generator.json``, else v1 if it holds
    objects (v1 writes no such file), else None (an empty root)."""
    root = Path(root)
    path = root / GENERATOR_FILE
    if path.is_file():
        meta = json.loads(path.read_text())
        return GeneratorConfig(meta["shapes"], meta["materials"], meta.get("cameras", "r2n2"))
    if next((root / "ShapeNetVox32").glob("*/*/model.binvox"), None) is not None:
        return V1
    return None


def _claim(root: Path, config: GeneratorConfig, split: list[dict], overwrite: bool = False) -> None:
    """Refuse a root of another generator or split unless ``overwrite`` (:mod:`.claim`); record ours."""
    found = read_generator(root)
    if found is not None and found != config and not overwrite:
        how = "" if (root / GENERATOR_FILE).is_file() else f" (it has no {GENERATOR_FILE}: taken for v1's)"
        raise ValueError(
            f"{root} holds objects of generator shapes={found.shapes} materials={found.materials} "
            f"cameras={found.cameras}{how}, asked for shapes={config.shapes} materials={config.materials} "
            f"cameras={config.cameras}: write to another root, or replace it: --overwrite (overwrite=True)"
        )
    meta = None if config.is_v1 else {"generator": "volt3d.data.procedural", **config.record()}
    claim_root(root, split, same_generator=found in (None, config), overwrite=overwrite,
               record=(GENERATOR_FILE, meta))


def object_seeds(seed: int, taxonomy_id: str, index: int) -> tuple[np.random.Generator, np.random.Generator]:
    """(shape rng, view rng) of one object: independent streams of SeedSequence([seed, tax, index])."""
    shape_ss, view_ss = np.random.SeedSequence([seed, int(taxonomy_id), index]).spawn(2)
    return np.random.default_rng(shape_ss), np.random.default_rng(view_ss)


def material_seed(seed: int, taxonomy_id: str, index: int) -> np.random.Generator:
    """The materials-v2 stream of one object: a third child of the same SeedSequence, independent
    of the shape and view streams (``object_seeds`` are its first two children)."""
    return np.random.default_rng(np.random.SeedSequence([seed, int(taxonomy_id), index]).spawn(3)[2])


def model_id(seed: int, taxonomy_id: str, index: int) -> str:
    """A 32-hex-digit id like ShapeNet's, fixed by (seed, category, index)."""
    return hashlib.md5(f"volt3d-procedural/{seed}/{taxonomy_id}/{index}".encode()).hexdigest()


def sample_views(rng: np.random.Generator, views: int = VIEWS) -> np.ndarray:
    """(views, 5) metadata rows: azimuth, elevation, in-plane rotation, distance ratio, fov (degrees)."""
    az = rng.uniform(0.0, 360.0, views)
    el = rng.uniform(25.0, 30.0, views)
    dr = rng.uniform(0.65, 0.95, views)
    return np.stack([az, el, np.zeros(views), dr, np.full(views, 25.0)], axis=1)


def format_metadata(rows: np.ndarray) -> str:
    """``rendering_metadata.txt`` text, formatted as the real files (Python 2 ``str`` of floats)."""
    return "".join(f"{az:.12g} {el:.12g} {int(ip)} {dr:.12g} {int(fov)}\n" for az, el, ip, dr, fov in rows)


def _six_digits(v: float) -> float:
    return float(f"{v:.6g}")


def write_object(
    renderer, out_dir: Path, taxonomy_id: str, index: int, seed: int, config: GeneratorConfig | None = None,
    photos: bool = True,
) -> str:
    """Generate, render, voxelise and atomically write one object; returns its model id. ``photos``: with
    photo cameras, also write its views as photos in clutter (:mod:`.photo`; the generator does so for
    val and test objects only: training reads the framed renders)."""
    config = config or DEFAULT
    mid = model_id(seed, taxonomy_id, index)
    render_dst = out_dir / "ShapeNetRendering" / taxonomy_id / mid
    vox_dst = out_dir / "ShapeNetVox32" / taxonomy_id / mid
    if (vox_dst / "model.binvox").is_file() and (render_dst / "rendering" / "renderings.txt").is_file():
        return mid
    shape_rng, view_rng = object_seeds(seed, taxonomy_id, index)
    if config.materials == "v1":
        shape = build_shape(taxonomy_id, shape_rng, config.shapes)
    else:
        shape = build_shape(taxonomy_id, shape_rng, config.shapes, config.materials,
                            material_seed(seed, taxonomy_id, index))
    if config.cameras == "photo":
        rows = photo.sample_photo_views(view_rng, VIEWS)
        images = photo.frame_views(render_shape(renderer, shape, [photo.photo_camera(r) for r in rows]))
    else:
        rows = sample_views(view_rng)
        images = render_shape(renderer, shape, [camera_from_metadata(*row) for row in rows])
    occupancy, scale, translate = voxelize(shape)

    tmp_render = out_dir / TMP_DIR / f"{taxonomy_id}-{mid}.render"
    tmp_vox = out_dir / TMP_DIR / f"{taxonomy_id}-{mid}.vox"
    for tmp in (tmp_render, tmp_vox):
        if tmp.exists():
            shutil.rmtree(tmp)
    rendering = tmp_render / "rendering"
    rendering.mkdir(parents=True)
    names = [f"{v:02d}.png" for v in range(len(rows))]
    for name, image in zip(names, images, strict=True):
        Image.fromarray(image, mode="RGBA").save(rendering / name, format="PNG", compress_level=1)
    (rendering / "renderings.txt").write_text("".join(f"{n}\n" for n in names))
    (rendering / "rendering_metadata.txt").write_text(format_metadata(rows))
    if config.cameras == "photo" and photos:
        scene_rng = np.random.default_rng(np.random.SeedSequence([seed, int(taxonomy_id), index]).spawn(4)[3])
        others = photo.distractor_views(renderer, scene_rng, config.shapes, config.materials)
        photo.write_photos(tmp_render / "photos", images, others, scene_rng)
    tmp_vox.mkdir()
    write_binvox(
        tmp_vox / "model.binvox",
        occupancy,
        scale=_six_digits(scale),
        translate=tuple(_six_digits(t) for t in translate),
    )

    for src, dst in ((tmp_render, render_dst), (tmp_vox, vox_dst)):
        if dst.exists():
            shutil.rmtree(dst)
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.replace(src, dst)
    return mid


def split_ids(ids: Sequence[str], seed: int, taxonomy_id: str) -> dict[str, list[str]]:
    """Deterministic 70/10/20 train/val/test split of one category's ids (each non-empty from 3 ids)."""
    n = len(ids)
    perm = np.random.default_rng([seed, int(taxonomy_id), 7]).permutation(n)
    n_train, n_val, _ = split_counts(n)
    shuffled = [ids[i] for i in perm]
    return {
        "train": sorted(shuffled[:n_train]),
        "val": sorted(shuffled[n_train : n_train + n_val]),
        "test": sorted(shuffled[n_train + n_val :]),
    }


def split_counts(n: int) -> tuple[int, int, int]:
    """(train, val, test) sizes that :func:`split_ids` gives a category of ``n`` objects."""
    n_test = max(round(SPLIT[2] * n), 1 if n >= 2 else 0)
    n_val = max(round(SPLIT[1] * n), 1 if n >= 3 else 0)
    return n - n_test - n_val, n_val, n_test


def per_category_for_train(n_train: int) -> int:
    """The fewest objects per category whose 70/10/20 split holds at least ``n_train`` training objects
    (2,857 for 2,000: the R2N2 proportions, ShapeNet.json being 70/10/20 per category as well)."""
    if int(n_train) < 1:
        raise ValueError(f"train objects per category must be >= 1, found {n_train}")
    n = max(1, int(n_train / SPLIT[0]) - 2)
    while split_counts(n)[0] < n_train:
        n += 1
    return n


def split_indices(per_category: int, seed: int, taxonomy_id: str, split: str) -> list[int]:
    """Object indices of one category's ``split`` in a set of ``per_category`` objects (ascending)."""
    ids = [model_id(seed, taxonomy_id, i) for i in range(per_category)]
    chosen = set(split_ids(ids, seed, taxonomy_id)[split])
    return [i for i, m in enumerate(ids) if m in chosen]


def first_indices(per_category: int, seed: int, counts: dict[str, int],
                  categories: Sequence[str] | None = None) -> dict[str, list[int]]:
    """``{taxonomy_id: indices}``: per category, the first ``counts[split]`` objects of each split (by sorted
    id, which is an md5 hash: a fixed random subset) of the set of ``per_category`` objects and ``seed``.
    With :func:`generate_objects` (``per_category=`` the same), some objects of a large set under their own
    split and ids, e.g. a smaller training set with the large set's val and test objects."""
    return {t: sorted(i for split, k in counts.items()
                      for i in sorted(split_indices(per_category, seed, t, split),
                                      key=lambda i, t=t: model_id(seed, t, i))[:k])
            for t in (categories or FAMILIES)}


def generate_objects(
    out_dir: str | os.PathLike,
    indices: dict[str, Sequence[int]],
    seed: int,
    config: GeneratorConfig | None = None,
    *,
    per_category: int | None = None,
    workers: int = 1,
    progress: bool = False,
    overwrite: bool = False,
) -> Path:
    """Write the objects ``indices[taxonomy_id]`` (as :func:`generate_dataset` would write them: the same
    bytes) and a ``ShapeNet.json`` listing them; returns ``out_dir``. For some objects of a large set, e.g.
    its test split, without generating the set. ``per_category``: the size of that set, so that each
    object is listed under its own split in it (the split :func:`generate_dataset` would write); without
    it, all are listed under ``test``. Resumable and refusing like :func:`generate_dataset`."""
    config = config or DEFAULT
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    split = []
    for t, idx in indices.items():
        own = {int(i): model_id(seed, t, int(i)) for i in idx}
        entry = {"taxonomy_id": t, "taxonomy_name": FAMILIES[t][0], "train": [], "val": [],
                 "test": sorted(own.values())}
        if per_category is not None:
            for part in ("train", "val", "test"):
                entry[part] = sorted(own[i] for i in split_indices(per_category, seed, t, part) if i in own)
        split.append(entry)
    _claim(out, config, split, overwrite)
    train = {t: set(split_indices(per_category, seed, t, "train") if per_category else ()) for t in indices}
    todo = [(str(out), t, int(i), seed, config, int(i) not in train[t])
            for t, idx in indices.items() for i in idx]
    _write_all(out, todo, workers=workers, progress=progress)
    atomic_write_json(out / SPLIT_FILE, split)
    return out


_WORKER_RENDERER = None


def _worker_init() -> None:
    global _WORKER_RENDERER
    from .render import Renderer

    _WORKER_RENDERER = Renderer()


Task = tuple[str, str, int, int, GeneratorConfig, bool]  # root, category, index, seed, config, photos


def _worker_task(task: Task) -> tuple[str, int, str]:
    out_dir, tax, index, *rest = task
    return tax, index, write_object(_WORKER_RENDERER, Path(out_dir), tax, index, *rest)


def _write_all(out: Path, todo: list[Task], *, workers: int,
               progress: bool, total: int | None = None) -> dict[tuple[str, int], str]:
    """Write the objects ``todo`` (:data:`Task` each) in ``workers`` processes, each with its own GL
    context; returns their model ids by (category, index)."""
    from tqdm import tqdm

    from .render import Renderer

    if int(workers) < 1:
        raise ValueError(f"workers must be >= 1, found {workers}")
    with exclusive(out, "procedural objects"):
        shutil.rmtree(out / TMP_DIR, ignore_errors=True)
        total = len(todo) if total is None else total
        bar = tqdm(total=total, initial=total - len(todo), unit="obj", desc="procedural ShapeNet",
                   disable=not progress)
        mids = {}
        try:
            if workers == 1 or len(todo) <= 1:
                renderer = Renderer() if todo else None
                try:
                    for out_s, t, i, *rest in todo:
                        mids[(t, i)] = write_object(renderer, Path(out_s), t, i, *rest)
                        bar.update(1)
                finally:
                    if renderer is not None:
                        renderer.release()
            else:
                Renderer().release()  # fail here, with a clear error, rather than in every worker
                with mp.get_context("spawn").Pool(min(workers, len(todo)), initializer=_worker_init) as pool:
                    for t, i, mid in pool.imap_unordered(_worker_task, todo, chunksize=1):
                        mids[(t, i)] = mid
                        bar.update(1)
        finally:
            bar.close()
        shutil.rmtree(out / TMP_DIR, ignore_errors=True)
    return mids


def generate_dataset(
    out_dir: str | os.PathLike,
    per_category: int,
    seed: int,
    workers: int = 1,
    categories: Sequence[str] | None = None,
    progress: bool = True,
    config: GeneratorConfig | None = None,
    overwrite: bool = False,
) -> Path:
    """Generate ``per_category`` objects of each category (all 13 by default; ids or names) under
    ``out_dir`` with ``workers`` processes (each with its own GL context); returns ``out_dir``.

    Objects already complete in ``out_dir`` (from an interrupted run with the same arguments) are
    skipped. ``config`` picks the generator (default :data:`DEFAULT`, v2/v2; ``V1`` writes the bytes
    of the large set); a root holding another generator's objects or another split is refused unless
    ``overwrite``, which deletes what the new dataset does not hold (:mod:`.claim`). Raises
    ``volt3d.data.procedural.render.RenderBackendError`` where no OpenGL backend is available,
    ValueError for bad arguments.
    """
    if int(per_category) < 1:
        raise ValueError(f"per_category must be >= 1, found {per_category}")
    if int(workers) < 1:
        raise ValueError(f"workers must be >= 1, found {workers}")
    taxa = [resolve_category(c) for c in (categories or list(FAMILIES))]
    taxa = [t for t in FAMILIES if t in set(taxa)]
    config = config or DEFAULT
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ids = {t: [model_id(seed, t, i) for i in range(per_category)] for t in taxa}
    split = [{"taxonomy_id": t, "taxonomy_name": FAMILIES[t][0], **split_ids(ids[t], seed, t)} for t in taxa]
    _claim(out, config, split, overwrite)
    train = {t: set(split_ids(ids[t], seed, t)["train"]) for t in taxa}
    todo = [
        (str(out), t, i, seed, config, ids[t][i] not in train[t])
        for t in taxa
        for i in range(per_category)
        if not (out / "ShapeNetVox32" / t / ids[t][i] / "model.binvox").is_file()
    ]
    _write_all(out, todo, workers=workers, progress=progress, total=len(taxa) * per_category)
    atomic_write_json(out / SPLIT_FILE, split)
    return out
