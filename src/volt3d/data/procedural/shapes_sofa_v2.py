"""Sofa grammar v2, widened toward ShapeNet's variety.

Same frame and units as ``shapes_furniture`` (+Y up from the floor, +X the front, Z the length,
metres). Keeps v1's sofas (the v1 builder, with some probability) and adds sofas with separate seat
and back cushions, throw pillows and six arm styles (track, rolled, flared, scroll, box, an open
wooden frame): modern sofas on legs, sectionals with a chaise, chesterfields (back as high as the
rolled arms), framed sofas, loveseats and daybeds.
"""

from __future__ import annotations

import numpy as np

from . import shapes_furniture as v1
from .materials import Palette, grey
from .primitives import Ellipsoid, Hull, beam, box, cylinder, rot_z
from .shapes_furniture import choose
from .shapes_furniture_v2 import _legs, rounded_box


def _arm(rng, style: str, D, y0, ah, aw, z, s, c, wood):
    """One sofa arm at side s (z its centre) from y0 to height ah, aw wide."""
    if style == "track":
        return [rounded_box((0, (y0 + ah) / 2, z), (D, ah - y0, aw), 0.02, c)]
    if style == "rolled":
        return [
            rounded_box((0, (y0 + ah - aw / 2) / 2, z), (D, ah - aw / 2 - y0, aw), 0.03, c),
            cylinder(
                (-D / 2, ah - aw / 2, z + s * 0.02),
                (D / 2 + 0.02, ah - aw / 2, z + s * 0.02),
                aw / 2 + 0.02,
                c,
                20,
            ),
        ]
    if style == "flared":
        pts = [
            (-D / 2, y0, z - s * aw / 2),
            (D / 2, y0, z - s * aw / 2),
            (-D / 2, ah, z - s * aw / 2),
            (D / 2, ah, z - s * aw / 2),
            (-D / 2, ah, z + s * aw * 0.9),
            (D / 2, ah, z + s * aw * 0.9),
            (-D / 2, y0, z + s * aw * 0.3),
            (D / 2, y0, z + s * aw * 0.3),
        ]
        return [Hull(np.array(pts), c)]
    if style == "scroll":
        return [
            rounded_box((0, (y0 + ah) / 2 - 0.04, z), (D, ah - y0 - 0.08, aw), 0.02, c),
            Ellipsoid(np.array([D / 2 - 0.05, ah - 0.06, z]), (0.12, 0.1, aw / 2 + 0.02), color=c),
        ]
    if style == "wood":
        t = rng.uniform(0.04, 0.06)
        return [
            box((0, ah, z), (D, 0.035, t * 1.6), wood),
            beam((D / 2 - t, y0, z), (D / 2 - t, ah, z), t, color=wood),
            beam((-D / 2 + t, y0, z), (-D / 2 + t, ah, z), t, color=wood),
        ]
    return [box((0, (y0 + ah) / 2, z), (D, ah - y0, aw), c)]


def sofa(rng: np.random.Generator, pal: Palette):
    kind = choose(
        rng,
        {
            "v1": 0.3,
            "modern": 0.25,
            "sectional": 0.15,
            "chesterfield": 0.1,
            "frame": 0.1,
            "loveseat": 0.07,
            "daybed": 0.03,
        },
    )
    if kind == "v1":
        return v1.sofa(rng, pal)
    L = rng.uniform(1.6, 2.4) if kind != "loveseat" else rng.uniform(1.1, 1.5)
    D = rng.uniform(0.8, 1.0)
    c, cush, wood = pal.main, pal.second, (pal.second if rng.random() < 0.5 else grey(rng, 0.2, 0.6))
    arm = {"chesterfield": "rolled", "frame": "wood", "daybed": "none"}.get(
        kind,
        choose(rng, {"track": 0.35, "rolled": 0.2, "flared": 0.15, "scroll": 0.1, "box": 0.1, "none": 0.1}),
    )
    legs_h = rng.uniform(0.06, 0.18) if kind in ("modern", "frame", "daybed") or rng.random() < 0.5 else 0.0
    base_top = rng.uniform(0.26, 0.34) if kind != "frame" else legs_h + 0.08
    aw = {
        "track": rng.uniform(0.1, 0.2),
        "rolled": rng.uniform(0.14, 0.2),
        "flared": rng.uniform(0.12, 0.18),
        "scroll": rng.uniform(0.12, 0.18),
        "box": rng.uniform(0.14, 0.25),
        "wood": 0.07,
        "none": 0.0,
    }[arm]
    ah = rng.uniform(0.55, 0.7)
    bh = ah if kind == "chesterfield" else rng.uniform(0.72, 0.95)
    bt = rng.uniform(0.12, 0.22) if kind != "frame" else 0.06
    inner = L - 2 * aw
    parts = [
        rounded_box(
            (0, (legs_h + base_top) / 2, 0),
            (D, base_top - legs_h, L - 0.01),
            0.02,
            wood if kind == "frame" else c,
        )
    ]
    back_frame = rounded_box(
        (-D / 2 + bt / 2, (legs_h + bh) / 2, 0),
        (bt, bh - legs_h, inner + 0.02),
        0.03,
        wood if kind == "frame" else c,
    )
    parts.append(back_frame)
    n = int(rng.integers(1, 4)) if kind != "loveseat" else int(rng.integers(1, 3))
    ch = rng.uniform(0.1, 0.18)
    cw = inner / n
    back_cushions = kind != "chesterfield" and rng.random() < 0.85
    for k in range(n):
        zc = -inner / 2 + cw * (k + 0.5)
        parts.append(
            rounded_box((bt / 2 + 0.01, base_top + ch / 2, zc), (D - bt - 0.01, ch, cw - 0.012), 0.035, cush)
        )
        if back_cushions:
            bc_h = (bh - base_top - ch) * rng.uniform(0.75, 1.0) + 0.05
            parts.append(
                rounded_box(
                    (-D / 2 + bt + 0.09, base_top + ch + bc_h / 2 - 0.02, zc),
                    (0.18, bc_h, cw - 0.015),
                    0.05,
                    cush,
                    rot_z(rng.uniform(6, 16)),
                )
            )
    if rng.random() < 0.4 and inner > 0.8:
        pc = pal.accent
        for s in (-1, 1):
            parts.append(
                Ellipsoid(
                    np.array([-D / 2 + bt + 0.2, base_top + ch + 0.17, s * (inner / 2 - 0.2)]),
                    (0.07, 0.17, 0.18),
                    rot_z(20),
                    color=pc,
                )
            )
    for s in (-1, 1):
        if arm != "none":
            parts += _arm(
                rng, arm, D, legs_h if arm != "wood" else base_top, ah, aw, s * (L / 2 - aw / 2), s, c, wood
            )
    if kind == "sectional":
        s = rng.choice([-1, 1])
        ext = rng.uniform(0.6, 0.9)
        z = s * (inner / 2 - cw / 2 if n > 1 else inner / 4)
        zw = min(cw, inner / 2) if n > 1 else inner / 2
        parts += [
            rounded_box((D / 2 + ext / 2, (legs_h + base_top) / 2, z), (ext, base_top - legs_h, zw), 0.02, c),
            rounded_box((D / 2 + ext / 2 - 0.02, base_top + ch / 2, z), (ext, ch, zw - 0.012), 0.035, cush),
        ]
    if legs_h > 0 and kind != "frame":
        parts += _legs(rng, D / 2 - 0.06, L / 2 - 0.06, legs_h + 0.005, pal)
    elif kind == "frame":
        parts += _legs(rng, D / 2 - 0.04, L / 2 - 0.04, legs_h + 0.005, pal, "block")
    return parts, f"{kind}/arms-{arm}/{n}-seat"
