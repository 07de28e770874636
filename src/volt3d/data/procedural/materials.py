"""Flat per-part materials in the look of the R2N2 renders.

Measured on real renders (``../shared/data/README.md``): mean grey level of object pixels 132
with objects from 81 to 189 (dark and light materials both common), and about a fifth of object
pixels clearly coloured. So a palette is mostly greys of widely varying brightness, sometimes a
flat colour for the main material, and fixed roles (dark rubber or glass, light metal) for the parts
that have them in real models (tyres, screens, handles, poles).
"""

from __future__ import annotations

import colorsys
import dataclasses

import numpy as np

RGB = tuple[float, float, float]


def grey(rng: np.random.Generator, lo: float = 0.15, hi: float = 0.95) -> RGB:
    """A neutral grey with a faint random tint (real greys are rarely exactly neutral)."""
    g = rng.uniform(lo, hi)
    tint = 1.0 + rng.normal(0.0, 0.025, 3)
    return tuple(float(v) for v in np.clip(g * tint, 0.0, 1.0))


def colour(rng: np.random.Generator) -> RGB:
    """A flat colour: any hue, moderate saturation and value (leather, painted metal, plastic)."""
    h = rng.uniform(0.0, 1.0)
    s = rng.uniform(0.15, 0.6)
    v = rng.uniform(0.25, 0.75)
    return tuple(float(c) for c in colorsys.hsv_to_rgb(h, s, v))


def material(rng: np.random.Generator, p_colour: float = 0.2) -> RGB:
    return colour(rng) if rng.random() < p_colour else grey(rng)


@dataclasses.dataclass(frozen=True)
class Palette:
    """The materials of one object: ``main`` and ``second`` for the body (often the same),
    ``accent`` for details, ``dark`` (tyres, screens, glass, drivers) and ``metal`` (poles, handles)."""

    main: RGB
    second: RGB
    accent: RGB
    dark: RGB
    metal: RGB


def palette(rng: np.random.Generator, p_colour: float = 0.2) -> Palette:
    main = material(rng, p_colour)
    second = main if rng.random() < 0.55 else material(rng, p_colour)
    accent = material(rng, 0.3) if rng.random() < 0.5 else second
    dark = grey(rng, 0.05, 0.22)
    metal = grey(rng, 0.45, 0.85)
    return Palette(main, second, accent, dark, metal)


# Materials v2: a surface per part (a kind of texture, two colours, a highlight), drawn per object
# from its own random stream after the shape is built, so that v1 shapes keep their geometry.

PLAIN, WOOD, FABRIC, LEATHER, METAL = 0, 1, 2, 3, 4
KINDS = {"plain": PLAIN, "paint": PLAIN, "wood": WOOD, "fabric": FABRIC, "leather": LEATHER, "metal": METAL}
SURFACE_FLOATS = 13  # colour2 (3), kind, frequency, specular, shininess (4), axis (3), offset (3)


@dataclasses.dataclass(frozen=True)
class Surface:
    """The v2 material of one part, evaluated per pixel by ``render``'s v2 shader.

    ``color`` is the base albedo and ``color2`` the texture's second colour (wood's late rings, a
    weave's shadow); ``freq`` the texture's spatial frequency in cycles per unit of the normalised
    object; ``spec`` and ``shininess`` the Blinn-Phong highlight; ``axis`` the grain direction (the
    part's longest side) and ``offset`` a random phase, so that no two parts share the same pattern.
    """

    kind: int
    color: RGB
    color2: RGB
    freq: float = 0.0
    spec: float = 0.2
    shininess: float = 20.0
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def attributes(self) -> np.ndarray:
        """(SURFACE_FLOATS,) float32: the per-vertex attributes of the v2 shader (after the colour)."""
        return np.array(
            [*self.color2, self.kind, self.freq, self.spec, self.shininess, *self.axis, *self.offset],
            dtype=np.float32,
        )


def _hsv(h: float, s: float, v: float) -> RGB:
    rgb = colorsys.hsv_to_rgb(h % 1.0, float(np.clip(s, 0, 1)), float(np.clip(v, 0, 1)))
    return tuple(float(c) for c in rgb)


def _grey2(rng: np.random.Generator, lo: float, hi: float) -> RGB:
    """A faintly tinted grey whose level is drawn from a Beta(2, 2) over [lo, hi]: mid greys most
    often, very dark and very light ones rarely (the real objects' means sit between 81 and 189)."""
    g = lo + (hi - lo) * rng.beta(2.0, 2.0)
    return tuple(float(v) for v in np.clip(g * (1.0 + rng.normal(0.0, 0.025, 3)), 0.0, 1.0))


def _mid(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(lo + (hi - lo) * rng.beta(2.0, 2.0))


def _scaled(c: RGB, k: float) -> RGB:
    return tuple(float(np.clip(v * k, 0.0, 1.0)) for v in c)


# Weights of the main material's kind per category (ShapeNet's upholstered sofas, wooden tables and
# benches, painted cars); ``GREY_MODEL`` is the chance that a whole object is untextured grey, as
# most ShapeNet models are (5 of the 7 real objects in ../shared/data have no coloured pixel).
BODY = {
    "aeroplane": {"plain": 0.6, "paint": 0.3, "metal": 0.1},
    "bench": {"wood": 0.45, "plain": 0.3, "paint": 0.15, "metal": 0.1},
    "cabinet": {"wood": 0.45, "plain": 0.4, "paint": 0.15},
    "car": {"paint": 0.75, "plain": 0.25},
    "chair": {"plain": 0.3, "wood": 0.25, "fabric": 0.25, "leather": 0.15, "paint": 0.05},
    "display": {"plain": 0.8, "paint": 0.1, "metal": 0.1},
    "lamp": {"plain": 0.4, "metal": 0.3, "paint": 0.2, "fabric": 0.1},
    "speaker": {"plain": 0.5, "wood": 0.3, "paint": 0.2},
    "rifle": {"plain": 0.5, "wood": 0.3, "metal": 0.2},
    "sofa": {"fabric": 0.5, "leather": 0.3, "plain": 0.2},
    "table": {"wood": 0.5, "plain": 0.3, "paint": 0.1, "metal": 0.1},
    "telephone": {"plain": 0.6, "paint": 0.25, "metal": 0.15},
    "watercraft": {"plain": 0.5, "paint": 0.4, "wood": 0.1},
}
GREY_MODEL = 0.55


def surface(rng: np.random.Generator, kind: str, grey_only: bool = False) -> Surface:
    """One material of ``kind`` (a key of ``KINDS``), grey when ``grey_only``.

    Brightness spans dark to light (the real renders' object means run from 81 to 189 of 255);
    colours are moderate, as painted, lacquered and dyed surfaces are.
    """
    offset = tuple(float(v) for v in rng.uniform(-10.0, 10.0, 3))
    if kind == "wood":
        if grey_only:
            base = _grey2(rng, 0.3, 0.75)
        else:
            base = _hsv(rng.uniform(0.04, 0.11), rng.uniform(0.2, 0.5), _mid(rng, 0.3, 0.85))
        contrast = rng.uniform(0.8, 0.9) if grey_only else rng.uniform(0.55, 0.8)
        return Surface(WOOD, base, _scaled(base, contrast), rng.uniform(8.0, 24.0),
                       rng.uniform(0.05, 0.3), rng.uniform(10.0, 40.0), offset=offset)
    if kind == "fabric":
        base = _grey2(rng, 0.2, 0.8) if grey_only or rng.random() < 0.4 else _hsv(
            rng.uniform(0, 1), rng.uniform(0.15, 0.55), _mid(rng, 0.25, 0.8))
        return Surface(FABRIC, base, _scaled(base, rng.uniform(0.6, 0.85)), rng.uniform(60.0, 140.0),
                       rng.uniform(0.0, 0.08), 8.0, offset=offset)
    if kind == "leather":
        if grey_only or rng.random() < 0.4:
            base = _grey2(rng, 0.12, 0.8)
        else:
            hue = rng.uniform(0.02, 0.1) if rng.random() < 0.6 else rng.uniform(0, 1)
            base = _hsv(hue, rng.uniform(0.3, 0.7), _mid(rng, 0.2, 0.75))
        return Surface(LEATHER, base, _scaled(base, 0.75), rng.uniform(25.0, 60.0),
                       rng.uniform(0.25, 0.5), rng.uniform(15.0, 40.0), offset=offset)
    if kind == "metal":
        base = _grey2(rng, 0.35, 0.78)
        return Surface(METAL, base, _scaled(base, 0.85), rng.uniform(20.0, 60.0),
                       rng.uniform(0.4, 0.8), rng.uniform(30.0, 90.0), offset=offset)
    if kind == "paint" and not grey_only:
        base = _hsv(rng.uniform(0, 1), rng.uniform(0.3, 0.75), _mid(rng, 0.25, 0.8))
        return Surface(PLAIN, base, base, 0.0, rng.uniform(0.3, 0.7), rng.uniform(25.0, 80.0), offset=offset)
    base = _grey2(rng, 0.28, 0.72) if grey_only or rng.random() < 0.75 else colour(rng)
    return Surface(PLAIN, base, base, 0.0, rng.uniform(0.05, 0.4), rng.uniform(8.0, 40.0), offset=offset)


def _longest_axis(part) -> tuple[float, float, float]:
    lo, hi = part.bounds()
    axis = np.zeros(3)
    axis[int(np.argmax(hi - lo))] = 1.0
    return tuple(float(v) for v in axis)


def _recoloured(part, color: RGB):
    """The part with another flat colour and the very same geometry (a Hull keeps its facets)."""
    out = dataclasses.replace(part, color=color)
    if "_facets" in part.__dict__:
        out.__dict__["_facets"] = part.__dict__["_facets"]
    return out


def dress(
    parts: list, pal: Palette, category: str, rng: np.random.Generator
) -> tuple[list, list[Surface], float]:
    """Materials v2 for a built object: (parts recoloured, one Surface per part, exposure).

    Parts that share a flat colour in the builder are one material, as they are one material in a
    real model (four legs, a row of cushions). The largest group gets the category's main material;
    the builder's dark parts (tyres, screens, glass) stay dark and glossy, its metal parts metal;
    other groups share the main material or get their own (flat coloured parts, a wooden frame
    under fabric). ``exposure`` scales the light a little per object (studio set-ups vary).
    """
    grey_only = rng.random() < GREY_MODEL
    groups: dict[tuple, list[int]] = {}
    for i, p in enumerate(parts):
        groups.setdefault(tuple(p.color), []).append(i)

    def area(idx):
        return sum(float(np.prod(np.sort(np.ptp(parts[i].bounds(), axis=0))[1:])) for i in idx)

    order = sorted(groups, key=lambda c: -area(groups[c]))
    weights = BODY[category]
    p_kind = np.asarray(list(weights.values())) / sum(weights.values())
    main_kind = list(weights)[int(rng.choice(len(weights), p=p_kind))]
    main = surface(rng, main_kind, grey_only)
    by_colour: dict[tuple, Surface] = {}
    for rank, c in enumerate(order):
        lum = 0.3 * c[0] + 0.59 * c[1] + 0.11 * c[2]
        if rank == 0:
            s = main
        elif c == tuple(pal.metal):
            s = surface(rng, "metal")
        elif lum < 0.25:
            base = grey(rng, 0.05, 0.22)
            s = Surface(PLAIN, base, base, 0.0, rng.uniform(0.2, 0.6), rng.uniform(20.0, 80.0))
        elif rng.random() < 0.35:
            s = main
        else:
            k = int(rng.choice(5, p=[0.35, 0.2, 0.15, 0.15, 0.15]))
            kind = ["plain", "paint", "wood", "metal", main_kind][k]
            s = surface(rng, kind, grey_only)
        by_colour[c] = s
    out_parts, surfaces = [], []
    for p in parts:
        s = by_colour[tuple(p.color)]
        s = dataclasses.replace(s, axis=_longest_axis(p))
        out_parts.append(_recoloured(p, s.color))
        surfaces.append(s)
    return out_parts, surfaces, float(rng.uniform(0.92, 1.16))
