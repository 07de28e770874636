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
