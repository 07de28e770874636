"""Bench and table grammars v2, widened toward ShapeNet's variety.

Same frame and units as ``shapes_furniture`` (+Y up from the floor, +X the front, Z the length,
metres). Each builder keeps v1's families (it calls the v1 builder with some probability) and adds
slab benches on loop, hairpin or block legs, trestle, picnic, storage, upholstered and slatted
garden benches with cast sides; pedestal (tulip, column, twin), trestle, X-base, glass-topped,
three-legged, console, coffee and pedestal-desk tables.
"""

from __future__ import annotations

import numpy as np

from . import shapes_furniture as v1
from .materials import Palette, grey
from .primitives import Frustum, Hull, beam, box, cylinder, rot_z, transform_parts
from .shapes_furniture import _four_legs, choose
from .shapes_furniture_v2 import _legs, rounded_box


def bench(rng: np.random.Generator, pal: Palette):
    kind = choose(
        rng,
        {
            "v1": 0.35,
            "slab": 0.15,
            "trestle": 0.13,
            "picnic": 0.08,
            "storage": 0.1,
            "upholstered": 0.09,
            "garden": 0.1,
        },
    )
    if kind == "v1":
        return v1.bench(rng, pal)
    L, D, H = rng.uniform(1.0, 2.0), rng.uniform(0.3, 0.5), rng.uniform(0.4, 0.48)
    T = rng.uniform(0.035, 0.08)
    c, legc = pal.main, pal.second
    parts = []
    if kind == "picnic":
        tH, tD = rng.uniform(0.7, 0.78), rng.uniform(0.6, 0.8)
        off = tD / 2 + rng.uniform(0.2, 0.3)
        parts.append(box((0, tH - 0.02, 0), (tD, 0.04, L), c))
        parts += [box((s * off, H - 0.02, 0), (0.28, 0.04, L), c) for s in (-1, 1)]
        zl = L / 2 - rng.uniform(0.1, 0.25)
        for z in (-zl, zl):
            parts += [
                beam((-tD / 2 + 0.05, tH - 0.04, z), (-off - 0.05, 0, z), 0.05, 0.04, legc),
                beam((tD / 2 - 0.05, tH - 0.04, z), (off + 0.05, 0, z), 0.05, 0.04, legc),
                box((0, H - 0.06, z), (2 * off + 0.3, 0.05, 0.04), legc),
            ]
        return parts, "picnic"
    if kind == "storage":
        parts += [
            box((0, (H - 0.06) / 2, 0), (D, H - 0.06, L), legc),
            rounded_box((0, H - 0.03, 0), (D + 0.01, 0.06, L + 0.01), 0.02, c),
        ]
        if rng.random() < 0.5:
            parts.append(box((-D / 2 + 0.02, H + 0.25, 0), (0.04, 0.5, L), legc))
        return parts, "storage"
    if kind == "upholstered":
        parts.append(rounded_box((0, H - 0.06, 0), (D, 0.12, L), 0.04, c))
        parts += _legs(rng, D / 2 - 0.04, L / 2 - 0.04, H - 0.12, pal)
        if rng.random() < 0.4:
            parts.append(box((0, 0.12, 0), (D * 0.85, 0.025, L - 0.08), legc))
        return parts, "upholstered"
    zl = L / 2 - rng.uniform(0.05, 0.2)
    if kind == "garden":
        n = int(rng.integers(3, 6))
        w = D / n * 0.8
        parts += [
            box((x, H - T / 2, 0), (w, T * 0.7, L), c) for x in np.linspace(-D / 2 + w / 2, D / 2 - w / 2, n)
        ]
        bh = rng.uniform(0.35, 0.5)
        back = [
            box((0, y, 0), (0.03, rng.uniform(0.05, 0.09), L * 0.98), c)
            for y in np.linspace(0.1, bh - 0.05, int(rng.integers(2, 5)))
        ]
        parts += transform_parts(back, rot_z(rng.uniform(8, 18)), (-D / 2, H, 0))
        ah = H + rng.uniform(0.18, 0.25)
        for z in (-zl - 0.05, zl + 0.05) if rng.random() < 0.5 else (-L / 2, L / 2):
            side = np.array(
                [
                    [D / 2, 0],
                    [D / 2 - 0.05, ah],
                    [-D / 2 - 0.1, H + bh],
                    [-D / 2 - 0.05, 0],
                    [D / 2, ah - 0.05],
                ]
            )
            parts.append(
                Hull(
                    np.concatenate([np.c_[side, np.full(5, z - 0.02)], np.c_[side, np.full(5, z + 0.02)]]),
                    legc,
                )
            )
        return parts, "garden"
    parts.append(box((0, H - T / 2, 0), (D, T, L), c))
    if kind == "slab":
        style = choose(rng, {"loop": 0.5, "hairpin": 0.25, "block": 0.25})
        if style == "loop":
            t = rng.uniform(0.025, 0.05)
            for z in (-zl, zl):
                parts += [
                    box((s * (D / 2 - t), (H - T) / 2, z), (t, H - T, t * 1.5), pal.metal) for s in (-1, 1)
                ]
                parts.append(box((0, t / 2, z), (D, t, t * 1.5), pal.metal))
        elif style == "hairpin":
            for z in (-zl, zl):
                for s in (-1, 1):
                    parts.append(
                        cylinder((s * D * 0.35, H - T, z), (s * D * 0.25, 0, z + 0.06), 0.01, pal.metal, 8)
                    )
                    parts.append(
                        cylinder((s * D * 0.35, H - T, z), (s * D * 0.25, 0, z - 0.06), 0.01, pal.metal, 8)
                    )
        else:
            parts += [
                box((0, (H - T) / 2, z), (D * 0.8, H - T, rng.uniform(0.06, 0.2)), legc) for z in (-zl, zl)
            ]
        return parts, f"slab/{style}"
    spread = rng.uniform(0.03, 0.1)
    lt = rng.uniform(0.05, 0.08)
    for z in (-zl, zl):
        parts += [
            beam((D * 0.3, H - T, z), (D * 0.3 + spread, 0, z), lt, lt * 1.5, legc),
            beam((-D * 0.3, H - T, z), (-D * 0.3 - spread, 0, z), lt, lt * 1.5, legc),
            box((0, H - T - 0.03, z), (D * 0.9, 0.06, lt * 1.5), legc),
        ]
    parts.append(box((0, rng.uniform(0.12, 0.25), 0), (0.04, 0.07, 2 * zl), legc))
    return parts, "trestle"


def table(rng: np.random.Generator, pal: Palette):
    kind = choose(
        rng,
        {
            "v1": 0.35,
            "pedestal": 0.12,
            "trestle": 0.1,
            "xbase": 0.07,
            "glass": 0.08,
            "tripod": 0.07,
            "console": 0.07,
            "coffee": 0.09,
            "desk": 0.05,
        },
    )
    if kind == "v1":
        return v1.table(rng, pal)
    H = {"coffee": rng.uniform(0.35, 0.48), "console": rng.uniform(0.75, 0.85)}.get(
        kind, rng.uniform(0.7, 0.78)
    )
    L = {"console": rng.uniform(1.0, 1.6), "tripod": rng.uniform(0.6, 1.0)}.get(kind, rng.uniform(0.9, 1.9))
    Dp = {"console": rng.uniform(0.3, 0.42), "desk": rng.uniform(0.6, 0.8)}.get(kind, rng.uniform(0.6, 1.0))
    T = rng.uniform(0.025, 0.06)
    c, legc = pal.main, pal.second
    round_top = kind in ("pedestal", "tripod") and rng.random() < 0.65
    if round_top:
        r = min(L, 1.3) / 2
        parts = [Frustum(np.array([0, H - T, 0.0]), np.array([0, H, 0.0]), r, r, c, None, 36)]
        Dp = L = 2 * r
    else:
        parts = [rounded_box((0, H - T / 2, 0), (Dp, T, L), min(0.01, T / 3), c)]
    if kind == "pedestal":
        style = (
            choose(rng, {"tulip": 0.4, "column": 0.3, "twin": 0.3})
            if not round_top
            else choose(rng, {"tulip": 0.6, "column": 0.4})
        )
        if style == "twin":
            for z in (-L / 4, L / 4):
                parts += [
                    cylinder((0, 0.03, z), (0, H - T, z), rng.uniform(0.04, 0.07), legc, 16),
                    box((0, 0.025, z), (Dp * 0.7, 0.05, 0.12), legc),
                ]
        else:
            top_r = rng.uniform(0.04, 0.1)
            foot = rng.uniform(0.2, 0.32)
            parts += [
                Frustum(
                    np.array([0, 0.02, 0.0]),
                    np.array([0, H - T, 0.0]),
                    top_r * (2.0 if style == "tulip" else 1.0),
                    top_r,
                    legc,
                    None,
                    24,
                ),
                Frustum(np.zeros(3), np.array([0, 0.05, 0.0]), foot, foot * 0.6, legc, None, 32),
            ]
        return parts, f"pedestal/{style}/{'round' if round_top else 'rect'}"
    if kind == "tripod":
        for k in range(3):
            a = 2 * np.pi * k / 3
            d = np.array([np.cos(a), 0, np.sin(a)])
            parts.append(
                Frustum(0.3 * Dp / 2 * d + (0, H - T, 0), 0.8 * Dp / 2 * d, 0.022, 0.012, legc, None, 10)
            )
        return parts, "tripod"
    lt = rng.uniform(0.035, 0.07)
    x, z = Dp / 2 - lt, L / 2 - lt - rng.uniform(0.02, 0.12)
    if kind == "trestle":
        for zz in (-z, z):
            style = rng.random() < 0.5
            if style:
                parts.append(box((0, (H - T) / 2, zz), (lt * 1.2, H - T, lt * 1.5), legc))
            else:
                parts += [
                    beam((s * Dp * 0.1, H - T, zz), (s * Dp * 0.35, 0.05, zz), lt, lt * 1.5, legc)
                    for s in (-1, 1)
                ]
            parts += [
                box((0, 0.03, zz), (Dp * 0.85, 0.06, lt * 1.6), legc),
                box((0, H - T - 0.03, zz), (Dp * 0.8, 0.05, lt * 1.5), legc),
            ]
        parts.append(box((0, rng.uniform(0.15, 0.35), 0), (lt, 0.07, 2 * z), legc))
        return parts, "trestle"
    if kind == "xbase":
        for zz in (-z, z):
            parts += [
                beam((-x, H - T, zz), (x, 0, zz), lt, lt, legc),
                beam((x, H - T, zz), (-x, 0, zz), lt, lt, legc),
            ]
        parts.append(box((0, (H - T) * 0.5, 0), (lt, lt, 2 * z), legc))
        return parts, "xbase"
    if kind == "glass":
        glass = tuple(float(v) for v in np.clip(np.asarray(grey(rng, 0.25, 0.55)) * (0.9, 1.0, 1.05), 0, 1))
        parts[0] = box((0, H - 0.01, 0), (Dp, 0.02, L), glass)
        t = rng.uniform(0.02, 0.035)
        parts += _four_legs(rng, x, z, H - 0.02, t, pal.metal, 0.0, round_=rng.random() < 0.5)
        parts += [box((0, H - 0.04, s * z), (2 * x, 0.03, t), pal.metal) for s in (-1, 1)]
        parts += [box((s * x, H - 0.04, 0), (t, 0.03, 2 * z), pal.metal) for s in (-1, 1)]
        if rng.random() < 0.4:
            parts.append(box((0, H * 0.3, 0), (2 * x, 0.02, 2 * z), glass))
        return parts, "glass"
    if kind in ("console", "coffee"):
        block = kind == "coffee" and rng.random() < 0.4
        if block:
            parts += [
                box((sx * (x - 0.03), (H - T) / 2, sz * (z - 0.03)), (0.12, H - T, 0.12), legc)
                for sx in (-1, 1)
                for sz in (-1, 1)
            ]
        else:
            parts += _four_legs(rng, x, z, H - T, lt * 0.8, legc, 0.0)
        if rng.random() < 0.7:
            parts.append(box((0, rng.uniform(0.08, 0.25) * H + 0.04, 0), (2 * x + lt, 0.025, 2 * z + lt), c))
        if kind == "coffee" and rng.random() < 0.3:
            parts.append(box((0, H - T - 0.06, 0), (2 * x, 0.1, 2 * z), c))
        return parts, f"{kind}/{'block' if block else 'legs'}"
    pw = rng.uniform(0.35, 0.45)
    sides = [-1, 1] if rng.random() < 0.5 else [int(rng.choice([-1, 1]))]
    for s in sides:
        zc = s * (L / 2 - pw / 2 - 0.01)
        parts.append(box((0, (H - T) / 2, zc), (Dp * 0.92, H - T, pw), legc))
        for k in range(int(rng.integers(2, 5))):
            parts.append(
                box((Dp * 0.46 + 0.01, (H - T) * (0.2 + 0.7 * k / 4), zc), (0.02, 0.02, pw * 0.4), pal.metal)
            )
    if len(sides) == 1:
        zz = -sides[0] * (L / 2 - 0.03)
        parts.append(box((0, (H - T) / 2, zz), (Dp * 0.92, H - T, 0.04), legc))
    parts.append(box((-Dp * 0.4, (H - T) * 0.65, 0), (0.02, (H - T) * 0.55, L - 0.1), legc))
    return parts, f"desk/{len(sides)}-pedestal"
