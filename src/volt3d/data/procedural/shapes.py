"""The 13 parametric part-based families of the procedural ShapeNet, and their normalisation.

Each family is a builder ``(rng, palette) -> (parts, variant)`` in a right-handed frame with +Y up
and a consistent front per category (+X: the side a sitter faces, a vehicle's nose, a screen's face,
a rifle's muzzle). ``build_shape`` then normalises the union of parts as ShapeNet does: the centre
of the triangle mesh's bounding box at the origin and its diagonal of length 1.

Ids and names are those of the standard split ``volt3d/data/splits/ShapeNet.json``.

Two versions of the grammars: ``shapes="v1"`` (``FAMILIES``, the builders that made the 37,154-object
set of docs/pretrained.md, kept byte for byte) and ``shapes="v2"`` (``FAMILIES_V2``: v1's families
plus office, club, wingback, cantilever and rocking chairs, stools, sectional and chesterfield sofas,
more lamps, aeroplanes, cars, boats, rifles, benches and tables; see docs/generator.md).
``materials="v2"`` dresses either version's parts with ``materials.dress`` (textured surfaces).
"""

from __future__ import annotations

import dataclasses
from functools import cached_property

import numpy as np

from . import shapes_aeroplane as aeroplane
from . import shapes_aeroplane_v2 as aeroplane_v2
from . import shapes_furniture as furniture
from . import shapes_furniture_v2 as furniture_v2
from . import shapes_misc as misc
from . import shapes_misc_v2 as misc_v2
from . import shapes_rifle
from . import shapes_sofa_v2 as sofa_v2
from . import shapes_tables_v2 as tables_v2
from . import shapes_vehicles as vehicles
from . import shapes_vehicles_v2 as vehicles_v2
from .materials import Surface, dress, palette
from .primitives import Part

# taxonomy id -> (taxonomy name, builder); order of ShapeNet.json.
FAMILIES = {
    "02691156": ("aeroplane", aeroplane.aeroplane),
    "02828884": ("bench", furniture.bench),
    "02933112": ("cabinet", furniture.cabinet),
    "02958343": ("car", vehicles.car),
    "03001627": ("chair", furniture.chair),
    "03211117": ("display", misc.display),
    "03636649": ("lamp", misc.lamp),
    "03691459": ("speaker", misc.speaker),
    "04090263": ("rifle", shapes_rifle.rifle),
    "04256520": ("sofa", furniture.sofa),
    "04379243": ("table", furniture.table),
    "04401088": ("telephone", misc.telephone),
    "04530566": ("watercraft", vehicles.watercraft),
}
NAME_TO_ID = {name: tax for tax, (name, _) in FAMILIES.items()}
# shapes="v2": wider grammars where v2 has them, v1's builder elsewhere (cabinet, display, speaker,
# telephone). Each v2 builder keeps v1's families among its choices.
FAMILIES_V2 = {
    tax: (name, {
        "aeroplane": aeroplane_v2.aeroplane,
        "bench": tables_v2.bench,
        "car": vehicles_v2.car,
        "chair": furniture_v2.chair,
        "lamp": misc_v2.lamp,
        "rifle": misc_v2.rifle,
        "sofa": sofa_v2.sofa,
        "table": tables_v2.table,
        "watercraft": vehicles_v2.watercraft,
    }.get(name, builder))
    for tax, (name, builder) in FAMILIES.items()
}
VERSIONS = ("v1", "v2")
# Thinnest part after normalisation: about 0.7 voxel of a unit-diagonal object's 32³ grid.
MIN_WIDTH = 0.03


@dataclasses.dataclass(frozen=True, eq=False)
class Shape:
    """A normalised object: its parts (centred, bounding-box diagonal 1) and what was drawn.

    ``surfaces`` (materials v2 only): one ``Surface`` per part, for ``render``'s textured shader;
    ``exposure`` scales that shader's light. With materials v1 they are None and 1.
    """

    taxonomy_id: str
    taxonomy_name: str
    variant: str
    parts: tuple[Part, ...]
    surfaces: tuple[Surface, ...] | None = None
    exposure: float = 1.0

    def mesh(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """vertices (V, 3), normals (V, 3), colours (V, 3) and faces (F, 3) of all parts together."""
        return self._mesh

    @cached_property
    def _mesh(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        verts, norms, cols, faces, n = [], [], [], [], 0
        for p in self.parts:
            v, nm, f = p.mesh()
            verts.append(v)
            norms.append(nm)
            cols.append(np.broadcast_to(np.asarray(p.color, dtype=np.float64), v.shape))
            faces.append(f + n)
            n += v.shape[0]
        return np.concatenate(verts), np.concatenate(norms), np.concatenate(cols), np.concatenate(faces)

    def surface_attributes(self) -> np.ndarray | None:
        """(V, SURFACE_FLOATS) float32 per-vertex surface attributes aligned with ``mesh()``'s vertices,
        or None with materials v1."""
        if self.surfaces is None:
            return None
        return np.concatenate([
            np.broadcast_to(s.attributes(), (p.mesh()[0].shape[0], s.attributes().size))
            for p, s in zip(self.parts, self.surfaces, strict=True)
        ])

    def bounds(self) -> np.ndarray:
        """(2, 3) min and max corner of the triangle mesh."""
        v = self.mesh()[0]
        return np.stack([v.min(axis=0), v.max(axis=0)])


def resolve_category(category: str) -> str:
    """A taxonomy id from an id or a name ('03001627' or 'chair'); ValueError listing both otherwise."""
    if category in FAMILIES:
        return category
    if category in NAME_TO_ID:
        return NAME_TO_ID[category]
    raise ValueError(f"unknown category {category!r}: expected one of {sorted(NAME_TO_ID)} or their ids")


def normalise(parts: list[Part], min_width: float = MIN_WIDTH) -> list[Part]:
    """Translate and scale parts so that their mesh's bounding box is centred with diagonal 1, with
    every part at least ``min_width`` across (thinner parts are thickened, then all rescaled).

    Thickening keeps thin parts about a voxel thick, as they are in ShapeNetVox32: thinner, a part
    could fall between the voxeliser's sub-samples, and its voxels would overshoot its silhouette.
    """
    for _ in range(8):
        v = np.concatenate([p.mesh()[0] for p in parts])
        lo, hi = v.min(axis=0), v.max(axis=0)
        s = 1.0 / float(np.linalg.norm(hi - lo))
        parts = [p.transform(np.eye(3), -s * (lo + hi) / 2, s) for p in parts]
        if min(p.min_width() for p in parts) >= min_width * (1 - 1e-9):
            return parts
        # A small margin, so that the rescaling after thickening rarely takes a part below min_width.
        parts = [p.thickened(1.03 * min_width) for p in parts]
    raise RuntimeError(f"could not thicken parts to {min_width} within a unit diagonal")


def build_shape(
    taxonomy_id: str,
    rng: np.random.Generator,
    shapes: str = "v1",
    materials: str = "v1",
    material_rng: np.random.Generator | None = None,
) -> Shape:
    """One random object of a category, normalised as ShapeNet is.

    ``rng`` draws the shape (and, with materials v1, its flat colours); with ``materials="v2"``,
    ``material_rng`` draws the surfaces, so v1 shapes keep their exact geometry under v2 materials.
    """
    for what, version in (("shapes", shapes), ("materials", materials)):
        if version not in VERSIONS:
            raise ValueError(f"{what} must be one of {VERSIONS}, found {version!r}")
    tax = resolve_category(taxonomy_id)
    name, builder = (FAMILIES if shapes == "v1" else FAMILIES_V2)[tax]
    pal = palette(rng)
    parts, variant = builder(rng, pal)
    if materials == "v1":
        return Shape(tax, name, variant, tuple(normalise(parts)))
    if material_rng is None:
        raise ValueError("materials='v2' needs material_rng (generate.object_seeds gives it)")
    parts, surfaces, exposure = dress(parts, pal, name, material_rng)
    return Shape(tax, name, variant, tuple(normalise(parts)), tuple(surfaces), exposure)
