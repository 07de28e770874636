"""Furniture families: chair, table, bench, sofa, cabinet.

Frame of every builder: +Y up (floor at y = 0), +X is the front (where a sitter's knees point, where
cabinet doors open), Z is the width. Sizes are in metres before normalisation, which also raises any
part thinner than ``shapes.MIN_WIDTH`` (about a voxel) to that width.
"""

from __future__ import annotations

import numpy as np

from .materials import Palette
from .primitives import Frustum, Hull, beam, box, cylinder, rot_z, transform_parts


def choose(rng: np.random.Generator, options: dict[str, float]) -> str:
    names = list(options)
    p = np.asarray(list(options.values()), dtype=np.float64)
    return names[int(rng.choice(len(names), p=p / p.sum()))]


def _leg(rng, top, bottom, t: float, round_: bool, color, taper: float = 1.0):
    if round_:
        return Frustum(
            np.asarray(top, float), np.asarray(bottom, float), t / 2, max(t * taper / 2, 0.006), color
        )
    return beam(top, bottom, t, color=color)


def _four_legs(rng, x: float, z: float, y_top: float, t: float, color, splay: float = 0.0, round_=None):
    """Legs under the corners (±x, ±z) from y_top to the floor; ``splay`` pushes the feet outwards."""
    round_ = rng.random() < 0.45 if round_ is None else round_
    taper = rng.uniform(0.55, 1.0) if rng.random() < 0.4 else 1.0
    parts = []
    for sx in (-1, 1):
        for sz in (-1, 1):
            top = (sx * x, y_top, sz * z)
            foot = (sx * (x + splay), 0.0, sz * (z + splay))
            parts.append(_leg(rng, top, foot, t, round_, color, taper))
    return parts


def _stretchers(x: float, z: float, y: float, t: float, color, style: str):
    """Bars between the legs at height y: a rectangle, an H (side bars + middle bar) or side bars only."""
    parts = []
    if style in ("box", "side", "h"):
        parts += [beam((-x, y, s * z), (x, y, s * z), t, color=color) for s in (-1, 1)]
    if style == "box":
        parts += [beam((s * x, y, -z), (s * x, y, z), t, color=color) for s in (-1, 1)]
    if style == "h":
        parts.append(beam((0.0, y, -z), (0.0, y, z), t, color=color))
    return parts


def _swivel_base(rng, y_top: float, reach: float, color, dark):
    """Office-chair base: gas column and a five-spoke star on casters."""
    r = rng.uniform(0.02, 0.035)
    parts = [cylinder((0, 0.07, 0), (0, y_top, 0), r, color)]
    spokes = int(rng.choice([4, 5, 5, 5]))
    for k in range(spokes):
        a = 2 * np.pi * k / spokes + np.pi / spokes
        end = np.array([reach * np.cos(a), 0.055, reach * np.sin(a)])
        parts.append(beam((0, 0.09, 0), end, 0.035, 0.03, color))
        parts.append(cylinder(end + (0, -0.02, 0), end + (0, -0.055, 0), 0.025, dark, 10))
    return parts


def _back_outline(width: float, height: float, top: str, n: int = 9) -> np.ndarray:
    """Outline (K, 2) of a back panel in (z, y): a rectangle or a rectangle with an arched top."""
    if top == "flat":
        return np.array([[-width / 2, 0], [width / 2, 0], [width / 2, height], [-width / 2, height]])
    rise = min(0.25 * height, 0.35 * width)
    ang = np.linspace(0, np.pi, n)
    arc = np.c_[(width / 2) * np.cos(ang), height - rise + rise * np.sin(ang)]
    return np.concatenate([[[width / 2, 0]], arc, [[-width / 2, 0]]])


def _panel(outline_zy: np.ndarray, thickness: float, color) -> Hull:
    """A convex outline in the z-y plane given a thickness along x (centred on x = 0)."""
    k = outline_zy.shape[0]
    pts = [np.c_[np.full(k, sx * thickness / 2), outline_zy[:, 1], outline_zy[:, 0]] for sx in (-1, 1)]
    return Hull(np.concatenate(pts), color)


def _back(rng, style: str, width: float, height: float, t: float, pal: Palette):
    """A chair/bench back in a local frame: bottom edge on y = 0, thickness along x, width along z."""
    c, frame = pal.main, pal.second
    post = max(t, 0.03)
    if style == "solid":
        return [_panel(_back_outline(width, height, choose(rng, {"flat": 0.6, "arch": 0.4})), t, c)]
    parts = [
        beam((0, 0, s * (width - post) / 2), (0, height, s * (width - post) / 2), post, color=frame)
        for s in (-1, 1)
    ]
    rail_h = rng.uniform(0.05, 0.12) * (height / 0.4)
    parts.append(box((0, height - rail_h / 2, 0), (t, rail_h, width), c))
    inner = width - 2 * post
    if style == "slats_v":
        n = int(rng.integers(2, 6))
        sw = max(min(inner / (2 * n), rng.uniform(0.02, 0.06)), 0.02)
        for z in np.linspace(-inner / 2 + sw, inner / 2 - sw, n):
            parts.append(box((0, (height - rail_h) / 2 + 0.02, z), (t * 0.7, height - rail_h, sw), c))
    elif style == "slats_h":
        n = int(rng.integers(1, 4))
        for y in np.linspace(0.2, 0.75, n) * height:
            parts.append(box((0, y, 0), (t * 0.7, rng.uniform(0.03, 0.08), width), c))
    return parts


def chair(rng: np.random.Generator, pal: Palette):
    W, D, H = rng.uniform(0.42, 0.62), rng.uniform(0.4, 0.56), rng.uniform(0.38, 0.5)
    T = rng.uniform(0.025, 0.08)
    base = choose(rng, {"legs": 0.6, "swivel": 0.18, "sled": 0.12, "pedestal": 0.1})
    back = choose(rng, {"solid": 0.5, "slats_v": 0.2, "slats_h": 0.15, "frame": 0.1, "none": 0.05})
    arms = rng.random() < (0.6 if base == "swivel" else 0.3)
    parts = [box((0, H - T / 2, 0), (D, T, W), pal.main)]
    legc = pal.metal if base in ("swivel", "sled") or rng.random() < 0.3 else pal.second
    if base == "legs":
        lt = rng.uniform(0.025, 0.05)
        inset = rng.uniform(0.0, 0.04)
        splay = rng.uniform(0.0, 0.04) if rng.random() < 0.35 else 0.0
        x, z = D / 2 - lt / 2 - inset, W / 2 - lt / 2 - inset
        parts += _four_legs(rng, x, z, H - T, lt, legc, splay)
        if rng.random() < 0.4:
            style = choose(rng, {"box": 0.4, "side": 0.3, "h": 0.3})
            parts += _stretchers(x, z, rng.uniform(0.08, 0.2), lt * 0.7, legc, style)
    elif base == "swivel":
        parts += _swivel_base(rng, H - T, rng.uniform(0.26, 0.34), legc, pal.dark)
    elif base == "sled":
        r = rng.uniform(0.011, 0.018)
        for s in (-1, 1):
            z = s * (W / 2 - r)
            fx, bx = D / 2 - 0.03, -D / 2 + rng.uniform(0.0, 0.05)
            parts += [
                cylinder((bx - 0.04, r, z), (fx + 0.04, r, z), r, legc, 10),
                cylinder((fx, r, z), (fx - 0.03, H - T, z), r, legc, 10),
                cylinder((bx, r, z), (bx + 0.02, H - T, z), r, legc, 10),
            ]
    else:
        foot = rng.uniform(0.2, 0.28)
        parts += [
            Frustum(np.array([0, 0, 0.0]), np.array([0, 0.025, 0.0]), foot, foot * 0.9, legc, None, 28),
            Frustum(np.array([0, 0.02, 0.0]), np.array([0, H - T, 0.0]), rng.uniform(0.03, 0.09), 0.03, legc),
        ]
    if back != "none":
        bh, bt = rng.uniform(0.3, 0.58), rng.uniform(0.025, 0.06)
        tilt = rng.uniform(0.0, 18.0)
        local = _back(rng, back, W * rng.uniform(0.85, 1.0), bh, bt, pal)
        parts += transform_parts(local, rot_z(tilt), (-D / 2 + bt / 2, H - 0.01, 0.0))
    if arms:
        ah, at = H + rng.uniform(0.17, 0.26), rng.uniform(0.04, 0.08)
        panel = rng.random() < 0.3
        for s in (-1, 1):
            z = s * (W / 2 + at / 2 - 0.01)
            parts.append(box((-0.02, ah, z), (D * 0.85, 0.03, at), pal.second))
            if panel:
                parts.append(box((-0.02, (ah + H - T) / 2, z), (D * 0.8, ah - H + T, at * 0.6), pal.main))
            else:
                parts.append(beam((D * 0.3, H - T, z), (D * 0.3, ah, z), 0.03, color=legc))
    return parts, f"{base}/{back}/{'arms' if arms else 'no-arms'}"


def table(rng: np.random.Generator, pal: Palette):
    kind = choose(rng, {"dining": 0.5, "coffee": 0.25, "desk": 0.15, "bar": 0.1})
    H = {"dining": (0.68, 0.78), "coffee": (0.32, 0.48), "desk": (0.7, 0.78), "bar": (0.95, 1.1)}[kind]
    H = rng.uniform(*H)
    top = choose(rng, {"rect": 0.6, "round": 0.3, "oval": 0.1}) if kind != "desk" else "rect"
    L = rng.uniform(0.8, 2.0) if kind != "bar" else rng.uniform(0.6, 1.0)
    Dp = rng.uniform(0.5, 1.0) * (0.6 if kind == "desk" else 1.0) + (0.1 if kind == "desk" else 0)
    T = rng.uniform(0.025, 0.07)
    c, legc = pal.main, pal.second
    parts = []
    if top == "rect":
        parts.append(box((0, H - T / 2, 0), (Dp, T, L), c))
    else:
        r = min(L, 1.4) / 2
        rx = r if top == "round" else r * rng.uniform(0.55, 0.8)
        ang = np.linspace(0, 2 * np.pi, 40, endpoint=False)
        ring = np.c_[rx * np.cos(ang), r * np.sin(ang)]
        pts = np.concatenate([np.c_[ring[:, 0], np.full(40, y), ring[:, 1]] for y in (H - T, H)])
        parts.append(Hull(pts, c))
        Dp, L = 2 * rx, 2 * r
    base = choose(rng, {"legs": 0.55, "pedestal": 0.2, "trestle": 0.1, "panel": 0.15})
    if kind == "desk":
        base = choose(rng, {"legs": 0.4, "panel": 0.6})
    if top != "rect" and base in ("trestle", "panel"):
        base = "pedestal"
    lt = rng.uniform(0.03, 0.07)
    if top == "rect":
        inset = rng.uniform(0.02, 0.12)
        x, z = Dp / 2 - lt / 2 - inset, L / 2 - lt / 2 - inset
    else:
        x, z = 0.6 * Dp / 2, 0.6 * L / 2
    if base == "legs":
        parts += _four_legs(rng, x, z, H - T, lt, legc, rng.uniform(0, 0.05) if rng.random() < 0.2 else 0.0)
        if top == "rect" and rng.random() < 0.5:
            ah = rng.uniform(0.05, 0.12)
            parts += [box((0, H - T - ah / 2, s * z), (2 * x, ah, 0.02), legc) for s in (-1, 1)]
            parts += [box((s * x, H - T - ah / 2, 0), (0.02, ah, 2 * z), legc) for s in (-1, 1)]
        if rng.random() < 0.2:
            parts.append(box((0, rng.uniform(0.1, 0.25) * H, 0), (2 * x, 0.025, 2 * z), c))
    elif base == "pedestal":
        cr = rng.uniform(0.04, 0.1)
        parts.append(cylinder((0, 0, 0), (0, H - T, 0), cr, legc, 20))
        if rng.random() < 0.5:
            fr = rng.uniform(0.22, 0.4) * min(Dp, L) / 0.8
            parts.append(Frustum(np.zeros(3), np.array([0, 0.04, 0.0]), fr, fr * 0.7, legc, None, 32))
        else:
            reach = rng.uniform(0.25, 0.4) * min(Dp, L) / 0.8 + 0.1
            n = int(rng.choice([3, 4, 4]))
            for k in range(n):
                a = 2 * np.pi * k / n + np.pi / 4
                parts.append(
                    beam((0, 0.025, 0), (reach * np.cos(a), 0.025, reach * np.sin(a)), 0.05, color=legc)
                )
    elif base == "trestle":
        for s in (-1, 1):
            zz = s * z
            parts += [
                box((0, (H - T) / 2, zz), (lt, H - T, lt * 1.2), legc),
                box((0, 0.03, zz), (Dp * 0.8, 0.06, lt * 1.4), legc),
                box((0, H - T - 0.03, zz), (Dp * 0.8, 0.05, lt * 1.2), legc),
            ]
        parts.append(box((0, rng.uniform(0.15, 0.35), 0), (lt * 0.8, 0.06, 2 * z), legc))
    else:
        pt = rng.uniform(0.02, 0.05)
        for s in (-1, 1):
            parts.append(box((0, (H - T) / 2, s * (L / 2 - pt / 2 - 0.01)), (Dp * 0.95, H - T, pt), legc))
        if rng.random() < 0.6:
            parts.append(box((-Dp * 0.35, (H - T) * 0.6, 0), (0.02, (H - T) * 0.6, L - 0.04), legc))
        if kind == "desk" and rng.random() < 0.6:
            dw = rng.uniform(0.3, 0.45)
            zc = rng.choice([-1, 1]) * (L / 2 - dw / 2 - pt)
            parts.append(box((0, (H - T) / 2, zc), (Dp * 0.9, H - T, dw), c))
            for k in range(int(rng.integers(2, 5))):
                yy = (H - T) * (0.2 + 0.75 * k / 4)
                parts.append(box((Dp * 0.45 + 0.01, yy, zc), (0.02, 0.02, dw * 0.4), pal.metal))
    return parts, f"{kind}/{top}/{base}"


def bench(rng: np.random.Generator, pal: Palette):
    L, D, H = rng.uniform(1.0, 2.0), rng.uniform(0.3, 0.55), rng.uniform(0.38, 0.48)
    T = rng.uniform(0.03, 0.07)
    support = choose(rng, {"legs": 0.35, "aframe": 0.25, "panels": 0.2, "park": 0.2})
    c, legc = pal.main, pal.second
    parts = []
    if rng.random() < 0.35:
        n = int(rng.integers(3, 6))
        w = D / n * 0.8
        parts += [box((x, H - T / 2, 0), (w, T, L), c) for x in np.linspace(-D / 2 + w / 2, D / 2 - w / 2, n)]
    else:
        parts.append(box((0, H - T / 2, 0), (D, T, L), c))
    zl = L / 2 - rng.uniform(0.05, 0.25)
    lt = rng.uniform(0.035, 0.07)
    if support == "legs":
        parts += _four_legs(rng, D / 2 - lt, zl, H - T, lt, legc)
        if rng.random() < 0.6:
            parts += _stretchers(D / 2 - lt, zl, rng.uniform(0.08, 0.2), lt * 0.7, legc, "h")
    elif support in ("aframe", "park"):
        spread = rng.uniform(0.0, 0.12)
        for s in (-1, 1):
            z = s * zl
            parts += [
                beam((D / 2 - lt, H - T, z), (D / 2 - lt + spread, 0, z), lt, color=legc),
                beam((-D / 2 + lt, H - T, z), (-D / 2 + lt - spread, 0, z), lt, color=legc),
                beam((-D / 2, H * 0.35, z), (D / 2, H * 0.35, z), lt * 0.7, color=legc),
            ]
        parts.append(beam((0, H * 0.35, -zl), (0, H * 0.35, zl), lt * 0.8, color=legc))
    else:
        pt = rng.uniform(0.03, 0.08)
        parts += [box((0, (H - T) / 2, s * zl), (D * 0.9, H - T, pt), legc) for s in (-1, 1)]
    has_back = support == "park" or rng.random() < 0.3
    if has_back:
        bh, bt = rng.uniform(0.3, 0.5), rng.uniform(0.03, 0.05)
        style = choose(rng, {"solid": 0.3, "slats_h": 0.7})
        local = _back(rng, style, L * 0.98, bh, bt, pal)
        parts += transform_parts(local, rot_z(rng.uniform(5, 20)), (-D / 2 + bt / 2, H - 0.01, 0.0))
        if rng.random() < 0.6:
            ah = H + rng.uniform(0.18, 0.25)
            for s in (-1, 1):
                parts += [
                    box((0, ah, s * zl), (D * 0.9, 0.035, 0.05), legc),
                    beam((D * 0.35, H - T, s * zl), (D * 0.35, ah, s * zl), 0.04, color=legc),
                ]
    return parts, f"{support}/{'back' if has_back else 'backless'}"


def sofa(rng: np.random.Generator, pal: Palette):
    L, D = rng.uniform(1.3, 2.4), rng.uniform(0.75, 1.0)
    legs_h = rng.uniform(0.04, 0.15) if rng.random() < 0.6 else 0.0
    seat_h = rng.uniform(0.38, 0.46)
    arm = choose(rng, {"box": 0.5, "rolled": 0.25, "thin": 0.15, "none": 0.1})
    aw = {"box": rng.uniform(0.12, 0.25), "rolled": rng.uniform(0.14, 0.22), "thin": 0.05, "none": 0.0}[arm]
    ah = rng.uniform(0.55, 0.72)
    bt, bh = rng.uniform(0.15, 0.28), rng.uniform(0.7, 0.95)
    c, cush = pal.main, pal.second
    base_top = seat_h - rng.uniform(0.08, 0.16)
    parts = [
        box((0, (legs_h + base_top) / 2, 0), (D, base_top - legs_h, L), c),
        box((-D / 2 + bt / 2, (legs_h + bh) / 2, 0), (bt, bh - legs_h, L - 2 * aw + 0.02), c),
    ]
    n = int(rng.integers(1, 4))
    inner = L - 2 * aw
    cw = inner / n
    for k in range(n):
        zc = -inner / 2 + cw * (k + 0.5)
        parts.append(
            box(
                (bt / 2 + 0.01, (base_top + seat_h) / 2, zc),
                (D - bt - 0.02, seat_h - base_top, cw - 0.015),
                cush,
            )
        )
        if rng.random() < 0.7:
            parts.append(
                box(
                    (-D / 2 + bt + 0.06, seat_h + (bh - seat_h) * 0.45, zc),
                    (0.14, (bh - seat_h) * 0.8, cw - 0.02),
                    cush,
                    rot_z(rng.uniform(5, 15)),
                )
            )
    if arm != "none":
        for s in (-1, 1):
            z = s * (L / 2 - aw / 2)
            top = ah - (aw / 2 if arm == "rolled" else 0)
            parts.append(box((0, (legs_h + top) / 2, z), (D, top - legs_h, aw), c))
            if arm == "rolled":
                parts.append(cylinder((-D / 2, top, z), (D / 2, top, z), aw / 2 + 0.01, c, 20))
    if rng.random() < 0.15:
        cd = rng.uniform(0.5, 0.8)
        zc = rng.choice([-1, 1]) * (L / 2 - aw - 0.3)
        parts.append(box((D / 2 + cd / 2, (legs_h + seat_h) / 2, zc), (cd, seat_h - legs_h, 0.6), cush))
    if legs_h > 0:
        lt = rng.uniform(0.03, 0.05)
        parts += _four_legs(rng, D / 2 - 0.06, L / 2 - 0.06, legs_h + 0.005, lt, pal.dark)
    return parts, f"arms-{arm}/{n}-seat/{'legs' if legs_h else 'plinth'}"


def cabinet(rng: np.random.Generator, pal: Palette):
    kind = choose(
        rng, {"wardrobe": 0.2, "sideboard": 0.25, "nightstand": 0.15, "drawers": 0.2, "bookcase": 0.2}
    )
    W, H, D = {
        "wardrobe": ((0.8, 1.6), (1.6, 2.1), (0.45, 0.65)),
        "sideboard": ((1.0, 2.0), (0.6, 0.95), (0.4, 0.55)),
        "nightstand": ((0.4, 0.6), (0.45, 0.7), (0.35, 0.5)),
        "drawers": ((0.4, 1.2), (0.6, 1.4), (0.4, 0.6)),
        "bookcase": ((0.6, 1.4), (0.8, 2.0), (0.25, 0.4)),
    }[kind]
    W, H, D = rng.uniform(*W), rng.uniform(*H), rng.uniform(*D)
    c, front, handle = pal.main, pal.second, pal.metal
    base = choose(rng, {"plinth": 0.4, "legs": 0.3, "none": 0.3})
    y0 = {"plinth": rng.uniform(0.04, 0.1), "legs": rng.uniform(0.08, 0.2), "none": 0.0}[base]
    parts = []
    if base == "plinth":
        parts.append(box((-0.02, y0 / 2, 0), (D - 0.04, y0, W - 0.04), pal.dark if rng.random() < 0.3 else c))
    elif base == "legs":
        parts += _four_legs(rng, D / 2 - 0.04, W / 2 - 0.04, y0 + 0.01, rng.uniform(0.03, 0.05), handle)
    if kind == "bookcase":
        t = rng.uniform(0.018, 0.035)
        parts += [box((0, (y0 + H) / 2, s * (W / 2 - t / 2)), (D, H - y0, t), c) for s in (-1, 1)]
        parts += [box((-D / 2 + t / 2, (y0 + H) / 2, 0), (t, H - y0, W), c)]
        for y in np.linspace(y0 + t / 2, H - t / 2, int(rng.integers(3, 7))):
            parts.append(box((0, y, 0), (D, t, W), c))
        return parts, f"{kind}/{base}"
    parts.append(box((0, (y0 + H) / 2, 0), (D, H - y0, W), c))
    if rng.random() < 0.3:
        parts.append(box((0.01, H + 0.015, 0), (D + 0.04, 0.03, W + 0.04), front))
    rows = {
        "wardrobe": 1,
        "sideboard": 1,
        "nightstand": int(rng.integers(1, 4)),
        "drawers": int(rng.integers(3, 7)),
    }[kind]
    cols = {"wardrobe": int(rng.integers(2, 4)), "sideboard": int(rng.integers(2, 5))}.get(kind, 1)
    gap = 0.01
    fh, fw = (H - y0) / rows, W / cols
    round_knobs = rng.random() < 0.5
    for i in range(rows):
        for j in range(cols):
            yc, zc = y0 + fh * (i + 0.5), -W / 2 + fw * (j + 0.5)
            parts.append(box((D / 2 + 0.008, yc, zc), (0.016, fh - gap, fw - gap), front))
            if kind in ("wardrobe", "sideboard"):
                hz = zc + (fw / 2 - 0.05) * (1 if j % 2 == 0 else -1) * (-1 if cols > 1 else 1)
                parts.append(
                    box(
                        (D / 2 + 0.03, yc + (0.25 * fh if kind == "wardrobe" else 0.3 * fh), hz),
                        (0.03, min(0.3, fh * 0.3), 0.02),
                        handle,
                    )
                )
            elif round_knobs:
                parts.append(cylinder((D / 2 + 0.015, yc, zc), (D / 2 + 0.04, yc, zc), 0.018, handle, 10))
            else:
                parts.append(box((D / 2 + 0.03, yc, zc), (0.025, 0.02, min(0.3, fw * 0.4)), handle))
    return parts, f"{kind}/{rows}x{cols}/{base}"
