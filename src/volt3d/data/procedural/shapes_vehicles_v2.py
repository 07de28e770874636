"""Car and watercraft grammars v2, widened toward ShapeNet's variety.

Same frame as ``shapes_vehicles`` (+Y up, +X the nose or bow, Z the width); each keeps v1's kinds
(the v1 builder, with some probability). Cars: lofted bodies (rounded in plan, a hood and a
deck) with a glass greenhouse framed by pillars, dark wheel arches around the tyres, lights and
mirrors, as sedans, hatchbacks, wagons, coupes, SUVs and vans. Watercraft: motor yachts with decks
and window bands, sloops with a cabin, fin keel and two sails, catamarans, speedboats with an
outboard, fishing boats, warships with turrets and tugs.
"""

from __future__ import annotations

import numpy as np

from . import shapes_vehicles as v1
from .materials import Palette, colour, grey, material
from .primitives import Ellipsoid, Frustum, Hull, beam, box, cylinder
from .shapes_furniture import choose
from .shapes_vehicles import _side_profile


def _loft(stations) -> np.ndarray:
    """Points of a loft through stations (x, y_lo, y_hi, half_width): four corners per station."""
    return np.array([[x, y, s * w] for x, lo, hi, w in stations for y in (lo, hi) for s in (-1, 1)])


def car(rng: np.random.Generator, pal: Palette):
    kind = choose(
        rng,
        {"v1": 0.3, "sedan": 0.18, "hatchback": 0.12, "wagon": 0.07, "coupe": 0.1, "suv": 0.15, "van": 0.08},
    )
    if kind == "v1":
        return v1.car(rng, pal)
    L = rng.uniform(3.9, 5.0) if kind != "van" else rng.uniform(4.6, 5.4)
    W = L * rng.uniform(0.38, 0.43)
    rw = {"suv": 0.37, "van": 0.34, "coupe": 0.32}.get(kind, 0.31) * rng.uniform(0.92, 1.08)
    clear = rw * rng.uniform(0.45, 0.65) * (1.3 if kind == "suv" else 1.0)
    belt = clear + rng.uniform(0.5, 0.65) * (1.15 if kind in ("suv", "van") else 1.0)
    roof = belt + {"coupe": 0.38, "suv": 0.62, "van": 0.85}.get(kind, 0.5) * rng.uniform(0.9, 1.1)
    bodyc = material(rng, 0.55)
    glass = tuple(float(v) for v in np.clip(np.asarray(grey(rng, 0.05, 0.25)) * (0.9, 0.95, 1.1), 0, 1))
    hood = belt - rng.uniform(0.0, 0.12)
    deck = belt - rng.uniform(0.0, 0.08)
    nose_y = hood - rng.uniform(0.12, 0.25)
    w = W / 2
    stations = [
        (-L / 2, clear + 0.08, deck - 0.08, 0.86 * w),
        (-L / 2 + 0.2, clear, deck, 0.96 * w),
        (-L / 4, clear, belt, w),
        (L / 4, clear, belt, w),
        (L / 2 - 0.35, clear, hood, 0.97 * w),
        (L / 2, clear + 0.1, nose_y, 0.84 * w),
    ]
    parts = [Hull(_loft(stations), bodyc)]
    frac = {
        "sedan": (0.28, 0.02, -0.2, -0.32),
        "coupe": (0.22, 0.05, -0.15, -0.33),
        "hatchback": (0.28, 0.05, -0.4, -0.44),
        "wagon": (0.28, 0.05, -0.44, -0.47),
        "suv": (0.3, 0.12, -0.42, -0.46),
        "van": (0.42, 0.34, -0.45, -0.47),
    }[kind]
    x_ws, x_rf, x_rr, x_rw = (f * L for f in frac)
    wb, wt = 0.92 * w, 0.74 * w
    green = np.array(
        [
            [x, y, s * hw]
            for x, y, hw in (
                (x_ws, belt - 0.02, wb),
                (x_rf, roof, wt),
                (x_rr, roof, wt),
                (x_rw, belt - 0.02, wb),
            )
            for s in (-1, 1)
        ]
    )
    parts.append(Hull(green, glass))
    # Car parts are in metres and the normalisation thickens parts under ~0.15 m (MIN_WIDTH of a
    # 5 m diagonal): small parts are made that thick and sunk into the body, so that they stay put.
    skin = np.array(
        [
            [x, y, s * wt * 0.98]
            for x in (x_rf - 0.02, x_rr + 0.02)
            for y in (roof - 0.12, roof + 0.035)
            for s in (-1, 1)
        ]
    )
    parts.append(Hull(skin, bodyc))
    bx = (x_rf + x_rr) / 2
    for s in (-1, 1):
        for (xa, xb), d in (((x_ws, x_rf), 0.16), ((x_rw, x_rr), 0.3), ((bx, bx), 0.16)):
            parts.append(_pillar(xa, xb, belt - 0.02, roof, wb, wt, d, s, bodyc))
    tyre, hub = pal.dark, grey(rng, 0.3, 0.8)
    wf, wr = L / 2 - rng.uniform(0.7, 0.95), -L / 2 + rng.uniform(0.7, 1.0)
    tw = rng.uniform(0.18, 0.26)
    for x in (wf, wr):
        for s in (-1, 1):
            z_out = s * (w + 0.005)
            parts.append(cylinder((x, rw, z_out), (x, rw, z_out - s * tw), rw, tyre, 20))
            parts.append(cylinder((x, rw, z_out + s * 0.015), (x, rw, z_out - s * 0.145), rw * 0.62, hub, 16))
            parts.append(
                cylinder((x, rw, s * (w - 0.004)), (x, rw, s * (w - 0.164)), rw * 1.14, pal.dark, 20)
            )
    lamp_c = grey(rng, 0.75, 0.95)
    tail_c = (0.55, 0.08, 0.06) if rng.random() < 0.7 else pal.dark
    for s in (-1, 1):
        parts.append(box((L / 2 - 0.07, nose_y - 0.08, s * 0.66 * w), (0.16, 0.16, 0.3 * w), lamp_c))
        parts.append(box((-L / 2 + 0.07, deck - 0.16, s * 0.68 * w), (0.16, 0.16, 0.28 * w), tail_c))
    parts.append(box((L / 2 - 0.06, clear + 0.2, 0), (0.16, 0.16, 0.9 * w), pal.dark))
    return parts, kind


def _pillar(xa, xb, y0, y1, hw0, hw1, d, s, color) -> Hull:
    """A window pillar lying on the side of the greenhouse, from (xa, y0) at half-width hw0 up to
    (xb, y1) at hw1, ``d`` long along x."""
    pts = [
        [x + dx, y, s * (hw + dz)]
        for x, y, hw in ((xa, y0, hw0), (xb, y1, hw1))
        for dx in (-d / 2, d / 2)
        for dz in (-0.16, 0.012)
    ]
    return Hull(np.array(pts), color)


def _boat_hull(rng, L, B, Hh, color, stern: float, deadrise: float):
    """A convex hull: a pointed deck outline at sheer height over a narrower, shallower bottom."""
    deck = np.array(
        [
            [L / 2, 0.0],
            [0.25 * L, B / 2 * 0.85],
            [-0.05 * L, B / 2],
            [-0.4 * L, B / 2 * 0.97],
            [-L / 2, stern * B / 2],
        ]
    )
    deck = np.concatenate([deck, deck[1:][::-1] * [1, -1]])
    sheer = Hh * (1.0 + 0.25 * (deck[:, 0] / L + 0.5) ** 2)
    kw = B / 2 * deadrise
    bottom = np.array([[0.3 * L, 0.0], [0.15 * L, kw], [-0.48 * L, kw], [-0.48 * L, -kw], [0.15 * L, -kw]])
    pts = np.concatenate(
        [np.c_[deck[:, 0], sheer, deck[:, 1]], np.c_[bottom[:, 0], np.zeros(5), bottom[:, 1]]]
    )
    return Hull(pts, color)


def _deckhouse(x0, x1, y0, h, half_w, color, rake: float = 0.3):
    """A superstructure block whose front face is raked back by ``rake`` of its height."""
    prof = np.array([[x0, y0], [x1, y0], [x1 - rake * h, y0 + h], [x0, y0 + h]])
    return _side_profile(prof, half_w, 0.92, color)


def watercraft(rng: np.random.Generator, pal: Palette):
    kind = choose(
        rng,
        {
            "v1": 0.3,
            "yacht": 0.17,
            "sloop": 0.15,
            "catamaran": 0.06,
            "speedboat": 0.12,
            "fishing": 0.08,
            "warship": 0.08,
            "tug": 0.04,
        },
    )
    if kind == "v1":
        return v1.watercraft(rng, pal)
    L = 1.0
    B = {
        "warship": rng.uniform(0.1, 0.14),
        "tug": rng.uniform(0.3, 0.38),
        "catamaran": rng.uniform(0.08, 0.11),
    }.get(kind, rng.uniform(0.2, 0.32))
    Hh = {"warship": rng.uniform(0.08, 0.11), "speedboat": rng.uniform(0.07, 0.1)}.get(
        kind, rng.uniform(0.08, 0.13)
    )
    hullc = (
        grey(rng, 0.7, 0.95)
        if rng.random() < 0.5
        else (grey(rng, 0.35, 0.6) if kind == "warship" else pal.main)
    )
    deckc = grey(rng, 0.5, 0.92) if rng.random() < 0.6 else pal.second
    glass = grey(rng, 0.04, 0.2)
    if kind == "catamaran":
        off = rng.uniform(0.14, 0.2)
        parts = []
        for s in (-1, 1):
            parts += [
                h.transform(np.eye(3), (0, 0, s * off)) for h in [_boat_hull(rng, L, B, Hh, hullc, 0.6, 0.3)]
            ]
        parts.append(box((-0.05, Hh + 0.01, 0), (0.6, 0.03, 2 * off), deckc))
        parts.append(_deckhouse(-0.3, 0.05, Hh + 0.02, 0.07, off * 0.7, deckc, 0.5))
        if rng.random() < 0.5:
            parts += _rig(rng, 0.0, Hh + 0.02, pal, deckc)
        return parts, "catamaran"
    parts = [_boat_hull(rng, L, B, Hh, hullc, rng.uniform(0.6, 0.9), 0.15 if kind != "sloop" else 0.08)]
    if kind == "sloop":
        parts.append(_deckhouse(-0.3, 0.05, Hh - 0.01, rng.uniform(0.04, 0.06), B * 0.3, deckc, 0.4))
        parts += [
            box((-0.05, -0.1, 0), (0.16, 0.2, 0.02), hullc),
            Ellipsoid(np.array([-0.06, -0.2, 0]), (0.1, 0.025, 0.03), color=pal.dark),
            box((-0.45, -0.05, 0), (0.06, 0.1, 0.015), hullc),
        ]
        parts += _rig(rng, rng.uniform(0.02, 0.12), Hh, pal, deckc)
        return parts, "sloop"
    if kind == "yacht":
        levels = int(rng.integers(1, 4))
        y, x0, x1 = Hh, rng.uniform(-0.4, -0.3), rng.uniform(0.1, 0.25)
        for k in range(levels):
            h = rng.uniform(0.05, 0.07)
            hw = B / 2 * (0.85 - 0.12 * k)
            parts.append(_deckhouse(x0, x1, y, h, hw, deckc, 0.6))
            parts.append(
                box(
                    ((x0 + x1) / 2 - 0.02, y + h * 0.55, 0),
                    (x1 - x0 - 0.08 - 0.6 * h, h * 0.35, 2 * hw * 0.93 + 0.01),
                    glass,
                )
            )
            y += h
            x0, x1 = x0 + rng.uniform(0.03, 0.1), x1 - rng.uniform(0.08, 0.15)
        if rng.random() < 0.6:
            parts.append(beam(((x0 + x1) / 2, y, 0), ((x0 + x1) / 2 - 0.03, y + 0.08, 0), 0.02, 0.12, deckc))
        return parts, f"yacht/{levels}-deck"
    if kind == "speedboat":
        parts.append(beam((0.08, Hh, -B * 0.35), (0.02, Hh + 0.06, -B * 0.3), 0.015, 0.01, glass))
        parts.append(
            Hull(
                np.array(
                    [[0.1, Hh, s * B * 0.38] for s in (-1, 1)]
                    + [[0.04, Hh + 0.07, s * B * 0.33] for s in (-1, 1)]
                    + [[0.085, Hh, s * B * 0.38] for s in (-1, 1)]
                ),
                glass,
            )
        )
        for x in (-0.05, -0.2):
            parts.append(box((x, Hh + 0.02, 0), (0.08, 0.04, B * 0.6), deckc))
        parts += [
            box((-0.52, Hh + 0.02, 0), (0.06, 0.08, 0.06), pal.dark),
            box((-0.53, Hh - 0.08, 0), (0.03, 0.14, 0.025), pal.dark),
        ]
        return parts, "speedboat"
    if kind == "fishing":
        wx = rng.uniform(-0.05, 0.15)
        parts.append(_deckhouse(wx - 0.15, wx + 0.05, Hh, rng.uniform(0.1, 0.15), B * 0.35, deckc, 0.2))
        parts.append(box((wx - 0.03, Hh + 0.09, 0), (0.15, 0.03, B * 0.71), glass))
        mh = rng.uniform(0.25, 0.4)
        parts.append(cylinder((wx - 0.25, Hh, 0), (wx - 0.25, Hh + mh, 0), 0.008, pal.metal, 8))
        parts.append(cylinder((wx - 0.25, Hh + mh * 0.6, 0), (-0.45, Hh + 0.1, 0), 0.006, pal.metal, 8))
        if rng.random() < 0.6:
            for s in (-1, 1):
                parts.append(
                    cylinder(
                        (wx - 0.25, Hh + mh * 0.8, 0), (wx - 0.25, Hh + 0.1, s * 0.35), 0.006, pal.metal, 6
                    )
                )
        return parts, "fishing"
    if kind == "tug":
        parts.append(_deckhouse(-0.15, 0.15, Hh, 0.1, B * 0.3, deckc, 0.1))
        parts.append(box((0.02, Hh + 0.14, 0), (0.16, 0.07, B * 0.5), deckc))
        parts.append(box((0.02, Hh + 0.16, 0), (0.165, 0.03, B * 0.505), glass))
        parts.append(
            Frustum(
                np.array([-0.2, Hh, 0]), np.array([-0.22, Hh + 0.2, 0]), 0.04, 0.035, pal.accent, None, 16
            )
        )
        parts.append(cylinder((0.45, Hh * 0.6, -0.08), (0.45, Hh * 0.6, 0.08), 0.03, pal.dark, 12))
        return parts, "tug"
    superc = grey(rng, 0.4, 0.7)
    hx = rng.uniform(-0.15, 0.05)
    parts.append(box((hx, Hh + 0.04, 0), (rng.uniform(0.2, 0.35), 0.08, B * 0.7), superc))
    parts.append(box((hx + 0.03, Hh + 0.11, 0), (0.1, 0.07, B * 0.5), superc))
    parts.append(cylinder((hx + 0.03, Hh + 0.17, 0), (hx + 0.02, Hh + 0.32, 0), 0.008, pal.metal, 8))
    parts.append(box((hx + 0.02, Hh + 0.27, 0), (0.01, 0.01, 0.08), pal.metal))
    for x in [0.28, -0.35] if rng.random() < 0.6 else [0.28]:
        s = 1 if x > 0 else -1
        parts += [
            box((x, Hh + 0.02, 0), (0.06, 0.035, 0.05), superc),
            cylinder((x, Hh + 0.025, 0), (x + s * 0.12, Hh + 0.035, 0), 0.006, superc, 8),
        ]
    if rng.random() < 0.6:
        parts.append(
            box((hx - 0.12, Hh + 0.07, 0), (0.06, 0.1, 0.04), colour(rng) if rng.random() < 0.3 else superc)
        )
    return parts, "warship"


def _rig(rng, mast_x: float, dy: float, pal: Palette, deckc):
    """Mast, boom, mainsail and (usually) a jib of a sailing boat, stepped at ``mast_x`` on the deck
    at height ``dy``."""
    mh = rng.uniform(0.7, 1.1)
    mr = 0.008
    sail = grey(rng, 0.8, 0.96) if rng.random() < 0.85 else colour(rng)
    boom_y, boom_l = dy + rng.uniform(0.07, 0.12), rng.uniform(0.3, 0.45)
    st = 0.01
    parts = [
        cylinder((mast_x, dy, 0), (mast_x, dy + mh, 0), mr, pal.metal, 10),
        cylinder((mast_x, boom_y, 0), (mast_x - boom_l, boom_y, 0), mr, pal.metal, 10),
        Hull(
            np.array(
                [[mast_x - mr, boom_y + 0.01, z] for z in (-st, st)]
                + [[mast_x - boom_l, boom_y + 0.01, z] for z in (-st, st)]
                + [[mast_x - mr, dy + mh * 0.95, z] for z in (-st, st)]
            ),
            sail,
        ),
    ]
    if rng.random() < 0.75:
        parts.append(
            Hull(
                np.array(
                    [[mast_x + mr, dy + 0.03, z] for z in (-st, st)]
                    + [[0.45, dy + 0.03, z] for z in (-st, st)]
                    + [[mast_x + mr, dy + mh * 0.8, z] for z in (-st, st)]
                ),
                sail,
            )
        )
    return parts
