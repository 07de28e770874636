"""Chair grammar v2 (and the helpers the other furniture grammars v2 share).

Same frame and units as ``shapes_furniture`` (+Y up from the floor, +X the front, Z the width,
metres). Each builder keeps v1's families (it calls the v1 builder with some probability) and adds
the forms where a model trained on v1 fails on real objects: office chairs with a padded seat and
back on a star base, club and wingback armchairs, ladder, spindle, splat and cross backs on dining
chairs, cantilever and rocking chairs, stools and moulded shell chairs.
"""

from __future__ import annotations

import numpy as np

from . import shapes_furniture as v1
from .materials import Palette
from .primitives import Ellipsoid, Frustum, Hull, beam, box, cylinder, rot_z, transform_parts
from .shapes_furniture import _four_legs, _stretchers, _swivel_base, choose

_OCTANT = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0.577, 0.577, 0.577]])


def rounded_box(center, size, radius: float, color, rot: np.ndarray | None = None) -> Hull:
    """A box with rounded (chamfered twice) edges: a cushion, a padded seat, an upholstered arm."""
    half = np.asarray(size, dtype=np.float64) / 2
    r = min(radius, 0.45 * float(half.min()) * 2)
    pts = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            for sz in (-1, 1):
                s = np.array([sx, sy, sz], dtype=np.float64)
                pts.append(s * (half - r) + r * _OCTANT * s)
    pts = np.concatenate(pts)
    if rot is not None:
        pts = pts @ np.asarray(rot).T
    return Hull(pts + np.asarray(center, dtype=np.float64), color)


def _legs(rng, x, z, y_top, pal, style=None):
    """Four legs of a sofa, bench or armchair: tapered, block, bun feet, metal hairpin or sled."""
    style = style or choose(rng, {"tapered": 0.35, "block": 0.25, "bun": 0.15, "metal": 0.25})
    c = pal.metal if style == "metal" else (pal.dark if rng.random() < 0.4 else pal.second)
    if style == "bun":
        r = max(y_top / 2, 0.02)
        return [
            Ellipsoid(np.array([sx * x, r, sz * z]), (r * 1.2, r, r * 1.2), color=c)
            for sx in (-1, 1)
            for sz in (-1, 1)
        ]
    if style == "block":
        t = rng.uniform(0.04, 0.08)
        return [box((sx * x, y_top / 2, sz * z), (t, y_top, t), c) for sx in (-1, 1) for sz in (-1, 1)]
    splay = rng.uniform(0.0, 0.04) if style == "tapered" else 0.0
    return _four_legs(rng, x, z, y_top, rng.uniform(0.025, 0.045), c, splay, round_=style == "tapered")


def _dining_back(rng, W, H, pal, legc, lt):
    """Back of a dining chair: the rear legs rise into posts, joined by rails, spindles or a splat."""
    top = H + rng.uniform(0.35, 0.55)
    style = choose(rng, {"ladder": 0.3, "spindle": 0.3, "splat": 0.2, "cross": 0.1, "panel": 0.1})
    x, z = 0.0, W / 2 - lt / 2
    parts = [beam((x, H - 0.02, s * z), (x, top, s * z), lt, color=legc) for s in (-1, 1)]
    rail = rng.uniform(0.05, 0.1)
    parts.append(box((x, top - rail / 2, 0), (lt * 0.8, rail, 2 * z), legc))
    lo = H + rng.uniform(0.04, 0.12)
    if style == "ladder":
        for y in np.linspace(lo, top - rail, int(rng.integers(2, 5)) + 1)[:-1]:
            parts.append(box((x, y, 0), (lt * 0.7, rng.uniform(0.03, 0.06), 2 * z), legc))
    elif style == "spindle":
        parts.append(box((x, lo, 0), (lt * 0.8, 0.03, 2 * z), legc))
        for zz in np.linspace(-z, z, int(rng.integers(3, 8)) + 2)[1:-1]:
            parts.append(cylinder((x, lo, zz), (x, top - rail / 2, zz), 0.008, legc, 8))
    elif style == "splat":
        parts.append(
            box(
                (x, (lo + top - rail) / 2, 0),
                (lt * 0.6, top - rail - lo, W * rng.uniform(0.2, 0.4)),
                pal.main,
            )
        )
    elif style == "cross":
        parts.append(beam((x, lo, -z), (x, top - rail, z), 0.025, color=legc))
        parts.append(beam((x, lo, z), (x, top - rail, -z), 0.025, color=legc))
    else:
        parts.append(box((x, (lo + top) / 2, 0), (lt * 0.7, top - lo - rail, 2 * z), pal.main))
    return parts, style


def chair(rng: np.random.Generator, pal: Palette):
    kind = choose(
        rng,
        {
            "v1": 0.28,
            "office": 0.15,
            "club": 0.08,
            "wingback": 0.04,
            "dining": 0.22,
            "cantilever": 0.06,
            "stool": 0.08,
            "shell": 0.05,
            "rocking": 0.04,
        },
    )
    if kind == "v1":
        return v1.chair(rng, pal)
    W, D, H = rng.uniform(0.44, 0.6), rng.uniform(0.42, 0.56), rng.uniform(0.4, 0.5)
    c, legc = pal.main, (pal.metal if rng.random() < 0.4 else pal.second)
    parts = []
    if kind == "office":
        T = rng.uniform(0.06, 0.1)
        parts.append(rounded_box((0, H - T / 2, 0), (D, T, W), 0.025, c))
        parts += _swivel_base(
            rng, H - T, rng.uniform(0.26, 0.34), pal.dark if rng.random() < 0.6 else pal.metal, pal.dark
        )
        bh, bt = rng.uniform(0.4, 0.75), rng.uniform(0.04, 0.09)
        gap = rng.uniform(0.03, 0.1)
        back = [rounded_box((0, gap + bh / 2, 0), (bt, bh, W * rng.uniform(0.8, 1.0)), 0.02, c)]
        if rng.random() < 0.35:
            back.append(rounded_box((0, gap + bh + 0.1, 0), (bt, 0.12, W * 0.5), 0.02, c))
        back.append(beam((0, -0.02, 0), (0, gap + 0.05, 0), 0.05, 0.04, pal.dark))
        parts += transform_parts(back, rot_z(rng.uniform(5, 20)), (-D / 2 + bt / 2, H - 0.02, 0.0))
        parts.append(beam((-D / 2 + 0.02, H - T - 0.02, 0), (0.05, H - T - 0.02, 0), 0.05, 0.03, pal.dark))
        arms = rng.random() < 0.75
        if arms:
            ah = H + rng.uniform(0.18, 0.25)
            for s in (-1, 1):
                z = s * (W / 2 + 0.03)
                parts += [
                    beam((-0.05, H - T, z), (-0.05, ah, z), 0.035, 0.025, pal.dark),
                    rounded_box((-0.02, ah, z), (D * 0.55, 0.035, 0.07), 0.012, pal.dark),
                ]
        return parts, f"office/{'arms' if arms else 'no-arms'}"
    if kind in ("club", "wingback"):
        W, D = rng.uniform(0.7, 0.95), rng.uniform(0.7, 0.9)
        legs_h = rng.uniform(0.04, 0.14) if rng.random() < 0.7 else 0.0
        base_top = rng.uniform(0.28, 0.36)
        aw = rng.uniform(0.1, 0.2)
        ah = rng.uniform(0.55, 0.68)
        bh = rng.uniform(0.75, 0.9) if kind == "club" else rng.uniform(1.0, 1.2)
        bt = rng.uniform(0.14, 0.22)
        parts += [
            rounded_box((0, (legs_h + base_top) / 2, 0), (D, base_top - legs_h, W), 0.03, c),
            rounded_box(
                (-D / 2 + bt / 2, (legs_h + bh) / 2, 0), (bt, bh - legs_h, W - 2 * aw + 0.02), 0.04, c
            ),
            rounded_box((bt / 2, base_top + 0.06, 0), (D - bt, 0.12, W - 2 * aw), 0.04, pal.second),
        ]
        if rng.random() < 0.6:
            parts.append(
                rounded_box(
                    (-D / 2 + bt + 0.06, base_top + 0.3, 0),
                    (0.12, 0.36, W - 2 * aw - 0.04),
                    0.05,
                    pal.second,
                    rot_z(10),
                )
            )
        for s in (-1, 1):
            z = s * (W / 2 - aw / 2)
            parts.append(rounded_box((0, (legs_h + ah) / 2, z), (D, ah - legs_h, aw), 0.04, c))
            if rng.random() < 0.4:
                parts.append(cylinder((-D / 2, ah, z), (D / 2, ah, z), aw / 2 + 0.01, c, 16))
            if kind == "wingback":
                wing = np.array(
                    [
                        [-D / 2, ah, z - s * aw / 2],
                        [-D / 2 + bt, bh, z - s * aw / 2],
                        [-D / 2, bh, z - s * aw / 2],
                        [0.1, ah + 0.25, z - s * aw / 2],
                    ]
                )
                parts.append(Hull(np.concatenate([wing, wing + (0, 0, s * 0.05)]), c))
        if legs_h > 0:
            parts += _legs(rng, D / 2 - 0.05, W / 2 - 0.05, legs_h + 0.005, pal)
        return parts, f"{kind}/{'legs' if legs_h else 'plinth'}"
    if kind in ("dining", "rocking"):
        T = rng.uniform(0.025, 0.05)
        lt = rng.uniform(0.025, 0.045)
        round_seat = rng.random() < 0.15
        if round_seat:
            parts.append(Frustum(np.array([0, H - T, 0.0]), np.array([0, H, 0.0]), W / 2, W / 2, c, None, 28))
        else:
            parts.append(box((0.02, H - T / 2, 0), (D, T, W), c))
        x, z = D / 2 - lt / 2, W / 2 - lt / 2 - 0.01
        legs = _four_legs(rng, x, z, H - T, lt, legc, rng.uniform(0.0, 0.04) if rng.random() < 0.4 else 0.0)
        parts += legs
        if rng.random() < 0.5:
            parts += _stretchers(
                x, z, rng.uniform(0.08, 0.2), lt * 0.7, legc, choose(rng, {"box": 0.5, "h": 0.5})
            )
        back, style = _dining_back(rng, W, H, pal, legc, lt)
        parts += transform_parts(back, rot_z(rng.uniform(0, 12)), (-x, 0.0, 0.0))
        if kind == "rocking":
            r = rng.uniform(1.0, 1.6)
            for s in (-1, 1):
                pts = [
                    (xx, r - np.sqrt(r * r - xx * xx) - 0.01, s * z)
                    for xx in np.linspace(-x - 0.2, x + 0.15, 7)
                ]
                parts += [beam(p0, p1, 0.03, 0.04, legc) for p0, p1 in zip(pts[:-1], pts[1:], strict=True)]
        if rng.random() < (0.6 if kind == "rocking" else 0.25):
            ah = H + rng.uniform(0.18, 0.25)
            for s in (-1, 1):
                parts += [
                    box((0.0, ah, s * z), (D * 0.9, 0.03, 0.05), legc),
                    beam((D * 0.35, H - T, s * z), (D * 0.35, ah, s * z), 0.03, color=legc),
                ]
        return parts, f"{kind}/{style}"
    if kind == "cantilever":
        r = rng.uniform(0.011, 0.016)
        fx = D / 2 + rng.uniform(0.0, 0.06)
        bh = rng.uniform(0.35, 0.5)
        for s in (-1, 1):
            z = s * (W / 2 - r)
            pts = [
                (-D / 2 + 0.02, r, z),
                (fx, r, z),
                (fx, H - 0.05, z),
                (D / 2 - 0.05, H - 0.02, z),
                (-D / 2, H - 0.02, z),
                (-D / 2 - 0.06, H + bh, z),
            ]
            parts += [cylinder(p0, p1, r, pal.metal, 10) for p0, p1 in zip(pts[:-1], pts[1:], strict=True)]
        parts.append(rounded_box((0.0, H, 0), (D, 0.04, W - 0.02), 0.012, c))
        parts += transform_parts(
            [rounded_box((0, bh * 0.55, 0), (0.035, bh * 0.6, W - 0.02), 0.012, c)],
            rot_z(np.degrees(np.arctan2(0.06, bh))),
            (-D / 2 - 0.02, H, 0),
        )
        return parts, "cantilever"
    if kind == "stool":
        H = rng.uniform(0.45, 0.8)
        r = rng.uniform(0.15, 0.21)
        parts.append(Frustum(np.array([0, H - 0.05, 0.0]), np.array([0, H, 0.0]), r * 0.95, r, c, None, 28))
        if rng.random() < 0.4:
            parts += [
                cylinder((0, 0.1, 0), (0, H - 0.05, 0), 0.03, pal.metal, 12),
                Frustum(np.zeros(3), np.array([0, 0.04, 0.0]), r * 1.2, r * 0.9, pal.metal, None, 28),
            ]
            base = "column"
        else:
            n = int(rng.choice([3, 4, 4]))
            foot, head = r * rng.uniform(1.0, 1.4), r * 0.7
            feet = []
            for k in range(n):
                a = 2 * np.pi * k / n + np.pi / 4
                d = np.array([np.cos(a), 0, np.sin(a)])
                feet.append(foot * d)
                parts.append(beam(head * d + (0, H - 0.05, 0), foot * d, 0.03, color=legc))
            y = rng.uniform(0.25, 0.4) * H
            ring = [f * (1 - (y / H) * (1 - head / foot)) + (0, y, 0) for f in feet]
            parts += [beam(ring[k], ring[(k + 1) % n], 0.02, color=legc) for k in range(n)]
            base = f"{n}-legs"
        if rng.random() < 0.25:
            parts.append(box((-r * 0.8, H + 0.15, 0), (0.03, 0.12, r * 1.4), c))
            parts.append(beam((-r * 0.75, H, 0), (-r * 0.8, H + 0.1, 0), 0.025, color=legc))
        return parts, f"stool/{base}"
    # shell: one moulded seat and back on thin legs or a rod base
    seat = rounded_box((0.02, H, 0), (D, 0.04, W), 0.015, c)
    back = transform_parts(
        [rounded_box((0, 0.2, 0), (0.035, 0.4, W * 0.9), 0.015, c)],
        rot_z(rng.uniform(10, 20)),
        (-D / 2 + 0.02, H, 0),
    )
    side = [
        Hull(
            np.array(
                [
                    [-D / 2, H, s * W / 2],
                    [D / 2, H + 0.04, s * W / 2],
                    [-D / 2 - 0.05, H + 0.25, s * W / 2],
                    [-D / 2, H, s * W / 2 * 0.92],
                    [D / 2, H + 0.04, s * W / 2 * 0.92],
                    [-D / 2 - 0.05, H + 0.25, s * W / 2 * 0.92],
                ]
            ),
            c,
        )
        for s in (-1, 1)
    ]
    parts += [seat] + back + side
    parts += _four_legs(
        rng,
        D / 2 - 0.05,
        W / 2 - 0.06,
        H - 0.02,
        0.018,
        pal.metal if rng.random() < 0.6 else legc,
        rng.uniform(0.02, 0.06),
        round_=True,
    )
    if rng.random() < 0.5:
        parts += [
            beam(
                (sx * (D / 2 - 0.03), 0.15, -W / 2 + 0.08),
                (sx * (D / 2 - 0.03), 0.15, W / 2 - 0.08),
                0.015,
                color=pal.metal,
            )
            for sx in (-1, 1)
        ]
    return parts, "shell"
