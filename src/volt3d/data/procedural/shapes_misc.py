"""Electronics and lighting families: display, lamp, speaker, telephone.

Frame: +Y up (floor at y = 0), +X the front (the side a screen, a driver or a keypad faces), Z the
width; sizes in metres before normalisation.
"""

from __future__ import annotations

import numpy as np

from .materials import Palette, colour, grey, material
from .primitives import Ellipsoid, Frustum, Hull, beam, box, cylinder, rot_z, transform_parts
from .shapes_furniture import choose


def _rounded_slab(width: float, height: float, thick: float, radius: float, color, n: int = 5) -> Hull:
    """A slab in the z-y plane (width along z, height along y, thickness along x) with rounded corners."""
    radius = min(radius, 0.49 * min(width, height))
    pts = []
    for cz, cy, a0 in ((1, 1, 0.0), (-1, 1, 90.0), (-1, -1, 180.0), (1, -1, 270.0)):
        ang = np.deg2rad(a0 + np.linspace(0, 90, n))
        z = cz * (width / 2 - radius) + radius * np.cos(ang)
        y = cy * (height / 2 - radius) + radius * np.sin(ang)
        pts += [np.c_[np.full(n, sx * thick / 2), y, z] for sx in (-1, 1)]
    return Hull(np.concatenate(pts), color)


def display(rng: np.random.Generator, pal: Palette):
    kind = choose(rng, {"monitor": 0.5, "tv": 0.25, "crt": 0.12, "allinone": 0.13})
    W = {"monitor": (0.45, 0.7), "tv": (0.8, 1.4), "crt": (0.35, 0.5), "allinone": (0.5, 0.7)}[kind]
    W = rng.uniform(*W)
    H = W * (rng.uniform(0.72, 0.8) if kind == "crt" else rng.uniform(0.52, 0.68))
    D = {"crt": W * rng.uniform(0.8, 1.0), "allinone": rng.uniform(0.03, 0.06)}.get(
        kind, rng.uniform(0.015, 0.05)
    )
    bezel = grey(rng, 0.05, 0.35) if rng.random() < 0.7 else material(rng, 0.3)
    glass = grey(rng, 0.02, 0.2) if rng.random() < 0.85 else colour(rng)
    stand = choose(rng, {"neck": 0.55, "feet": 0.2, "none": 0.15, "arm": 0.1})
    if kind == "crt":
        stand = "neck" if rng.random() < 0.5 else "none"
    base_h = {
        "none": 0.0,
        "feet": rng.uniform(0.04, 0.1),
        "neck": rng.uniform(0.08, 0.2),
        "arm": rng.uniform(0.1, 0.2),
    }
    yc = base_h[stand] + H / 2
    b = rng.uniform(0.01, 0.04) * W
    screen = [
        box((0, 0, 0), (D if kind != "crt" else 0.12 * D, H, W), bezel),
        box((D / 2 if kind != "crt" else 0.06 * D, 0, 0), (0.008, H - 2 * b, W - 2 * b), glass),
    ]
    if kind == "crt":
        back = np.array(
            [
                [x, y, z]
                for x, s in ((-0.06 * D, 1.0), (-D, 0.55))
                for y in (-H / 2 * s, H / 2 * s)
                for z in (-W / 2 * s, W / 2 * s)
            ]
        )
        screen.append(Hull(back, bezel))
    if kind == "allinone" or (kind == "monitor" and rng.random() < 0.3):
        screen.append(box((-D / 2 - 0.015, -0.05 * H, 0), (0.03, H * 0.5, W * 0.4), bezel))
    tilt = rng.uniform(0, 8)
    parts = transform_parts(screen, rot_z(tilt), (0.0, yc, 0.0))
    standc = bezel if rng.random() < 0.6 else grey(rng, 0.4, 0.85)
    back_x = -D / 2 - (0.02 if kind != "crt" else 0.0)
    if stand == "neck":
        plate = choose(rng, {"rect": 0.5, "disc": 0.3, "oval": 0.2})
        bw, bd = rng.uniform(0.3, 0.6) * W, rng.uniform(0.15, 0.25)
        if plate == "rect":
            parts.append(box((back_x, 0.01, 0), (bd, 0.02, bw), standc))
        else:
            ang = np.linspace(0, 2 * np.pi, 28, endpoint=False)
            rz, rx = (bd / 2, bd / 2) if plate == "disc" else (bw / 2, bd / 2)
            ring = np.c_[rx * np.cos(ang) + back_x, rz * np.sin(ang)]
            parts.append(
                Hull(
                    np.concatenate([np.c_[ring[:, 0], np.full(28, y), ring[:, 1]] for y in (0.0, 0.02)]),
                    standc,
                )
            )
        nw = rng.uniform(0.04, 0.1)
        top = yc - 0.1 * H if kind != "crt" else yc - H / 2 + 0.01
        parts.append(
            beam((back_x, 0.01, 0), (back_x, top, 0), nw, 0.025, standc)
            if kind != "crt"
            else box((back_x * 0.5, top / 2, 0), (D * 0.5, top, W * 0.5), standc)
        )
    elif stand == "feet":
        for s in (-1, 1):
            z = s * W * rng.uniform(0.3, 0.42)
            parts.append(beam((0.0, base_h["feet"] + 0.02, z), (0.06, 0.0, z), 0.03, 0.03, standc))
            parts.append(beam((0.0, base_h["feet"] + 0.02, z), (-0.1, 0.0, z), 0.03, 0.03, standc))
    elif stand == "arm":
        parts += [
            box((back_x - 0.08, 0.01, 0), (0.22, 0.02, 0.22 * W + 0.1), standc),
            beam((back_x - 0.12, 0.01, 0), (back_x - 0.1, yc, 0), 0.035, color=standc),
            beam((back_x - 0.1, yc, 0), (back_x, yc, 0), 0.035, color=standc),
        ]
    return parts, f"{kind}/{stand}"


def _shade(rng, top: np.ndarray, r_top: float, r_bot: float, height: float, color) -> Frustum:
    """A hollow lamp shade hanging below ``top`` (a thin open shell, as real shades are)."""
    return Frustum(
        np.asarray(top, float) - (0, height, 0),
        np.asarray(top, float),
        r_bot,
        r_top,
        color,
        wall=max(0.02 * height + 0.008, 0.012),
        segments=28,
    )


def lamp(rng: np.random.Generator, pal: Palette):
    kind = choose(rng, {"table": 0.3, "floor": 0.25, "desk": 0.25, "pendant": 0.1, "chandelier": 0.1})
    shadec = grey(rng, 0.55, 0.95) if rng.random() < 0.6 else material(rng, 0.5)
    metal = pal.metal if rng.random() < 0.6 else grey(rng, 0.08, 0.35)
    parts = []
    if kind == "table":
        bh = rng.uniform(0.2, 0.4)
        bodyc = pal.main
        if rng.random() < 0.5:
            rx = rng.uniform(0.07, 0.12)
            parts.append(Ellipsoid(np.array([0, bh * 0.45, 0]), (rx, bh * 0.45, rx), color=bodyc))
        else:
            r0 = rng.uniform(0.06, 0.12)
            parts.append(
                Frustum(np.zeros(3), np.array([0, bh, 0.0]), r0, r0 * rng.uniform(0.4, 1.0), bodyc, None, 24)
            )
        neck = rng.uniform(0.08, 0.2)
        parts.append(cylinder((0, bh * 0.9, 0), (0, bh + neck, 0), 0.01, metal, 10))
        sh = rng.uniform(0.18, 0.3)
        rb = rng.uniform(0.14, 0.24)
        parts.append(_shade(rng, (0, bh + neck + sh * 0.6, 0), rb * rng.uniform(0.55, 0.95), rb, sh, shadec))
    elif kind == "floor":
        H = rng.uniform(1.4, 1.8)
        br = rng.uniform(0.16, 0.24)
        parts.append(Frustum(np.zeros(3), np.array([0, 0.03, 0.0]), br, br * 0.9, metal, None, 28))
        style = choose(rng, {"shade": 0.5, "torchiere": 0.25, "arc": 0.25})
        if style == "arc":
            reach = rng.uniform(0.5, 0.9)
            pts = [np.array([0, 0.02, 0])]
            for a in np.linspace(0, 90, 7):
                t = np.deg2rad(a)
                pts.append(np.array([reach * (1 - np.cos(t)), H * 0.75 + 0.25 * H * np.sin(t), 0.0]))
            pts[1] = np.array([0, H * 0.75, 0])
            for p0, p1 in zip(pts[:-1], pts[1:], strict=True):
                parts.append(cylinder(p0, p1, 0.014, metal, 10))
            tip = pts[-1]
            parts.append(cylinder(tip, tip - (0, 0.1, 0), 0.01, metal, 8))
            parts.append(
                _shade(rng, tip - (0, 0.08, 0), 0.05, rng.uniform(0.15, 0.25), rng.uniform(0.12, 0.2), shadec)
            )
        else:
            parts.append(cylinder((0, 0.02, 0), (0, H, 0), rng.uniform(0.015, 0.025), metal, 12))
            sh = rng.uniform(0.2, 0.35)
            if style == "shade":
                rb = rng.uniform(0.16, 0.25)
                parts.append(_shade(rng, (0, H + 0.05, 0), rb * rng.uniform(0.5, 0.9), rb, sh, shadec))
            else:
                parts.append(
                    _shade(rng, (0, H + sh * 0.7, 0), rng.uniform(0.18, 0.25), 0.06, sh * 0.7, shadec)
                )
    elif kind == "desk":
        br = rng.uniform(0.07, 0.12)
        if rng.random() < 0.6:
            parts.append(Frustum(np.zeros(3), np.array([0, 0.03, 0.0]), br, br * 0.85, metal, None, 24))
        else:
            parts.append(box((0, 0.02, 0), (2 * br, 0.04, 1.6 * br), metal))
        a1, a2 = rng.uniform(-25, 25), rng.uniform(40, 110)
        l1, l2 = rng.uniform(0.25, 0.4), rng.uniform(0.25, 0.4)
        j0 = np.array([0, 0.035, 0.0])
        j1 = j0 + l1 * np.array([np.sin(np.deg2rad(a1)), np.cos(np.deg2rad(a1)), 0])
        j2 = j1 + l2 * np.array([np.sin(np.deg2rad(a2)), np.cos(np.deg2rad(a2)), 0])
        r = rng.uniform(0.009, 0.014)
        parts += [
            cylinder(j0, j1, r, metal, 10),
            cylinder(j1, j2, r, metal, 10),
            Ellipsoid(j1, (1.8 * r,) * 3, color=metal),
        ]
        hr, hl = rng.uniform(0.05, 0.09), rng.uniform(0.08, 0.16)
        down = np.array([np.sin(np.deg2rad(a2 + 60)), np.cos(np.deg2rad(a2 + 60)), 0])
        parts.append(
            Frustum(
                j2 - 0.01 * down,
                j2 + hl * down,
                0.25 * hr,
                hr,
                shadec if rng.random() < 0.5 else metal,
                wall=0.012,
                segments=24,
            )
        )
        parts.append(Ellipsoid(j2, (1.8 * r,) * 3, color=metal))
    else:
        top = rng.uniform(0.9, 1.3)
        drop = rng.uniform(0.3, 0.7)
        parts.append(cylinder((0, top, 0), (0, top - drop, 0), 0.008, metal, 8))
        parts.append(
            Frustum(np.array([0, top, 0.0]), np.array([0, top - 0.03, 0.0]), 0.06, 0.06, metal, None, 16)
        )
        if kind == "pendant":
            rb = rng.uniform(0.15, 0.3)
            parts.append(
                _shade(rng, (0, top - drop, 0), rng.uniform(0.04, 0.1), rb, rng.uniform(0.12, 0.3), shadec)
            )
        else:
            n = int(rng.integers(3, 7))
            hub = np.array([0, top - drop, 0.0])
            parts.append(Ellipsoid(hub, (0.05, 0.07, 0.05), color=metal))
            reach = rng.uniform(0.25, 0.45)
            for k in range(n):
                a = 2 * np.pi * k / n
                tip = hub + (reach * np.cos(a), rng.uniform(0.02, 0.1), reach * np.sin(a))
                parts.append(cylinder(hub, tip, 0.01, metal, 8))
                parts.append(_shade(rng, tip + (0, 0.1, 0), 0.05, 0.07, 0.1, shadec))
    return parts, kind


def speaker(rng: np.random.Generator, pal: Palette):
    kind = choose(
        rng, {"floor": 0.3, "bookshelf": 0.3, "sub": 0.12, "soundbar": 0.1, "round": 0.1, "stand": 0.08}
    )
    W, H, D = {
        "floor": ((0.18, 0.3), (0.8, 1.1), (0.25, 0.35)),
        "bookshelf": ((0.15, 0.25), (0.25, 0.38), (0.2, 0.3)),
        "sub": ((0.3, 0.45), (0.3, 0.45), (0.3, 0.45)),
        "soundbar": ((0.8, 1.1), (0.06, 0.12), (0.08, 0.14)),
        "round": ((0.15, 0.3), (0.2, 0.4), (0.15, 0.3)),
        "stand": ((0.15, 0.22), (0.22, 0.32), (0.2, 0.26)),
    }[kind]
    W, H, D = rng.uniform(*W), rng.uniform(*H), rng.uniform(*D)
    body = grey(rng, 0.05, 0.4) if rng.random() < 0.6 else material(rng, 0.35)
    cone, ring = grey(rng, 0.05, 0.5), pal.dark
    y0 = (
        rng.uniform(0.5, 0.7)
        if kind == "stand"
        else (rng.uniform(0.02, 0.05) if kind == "floor" and rng.random() < 0.5 else 0.0)
    )
    parts = []
    if kind == "round":
        top = W / 2 * rng.uniform(0.7, 1.0)
        parts.append(Frustum(np.array([0, 0, 0.0]), np.array([0, H, 0.0]), W / 2, top, body, None, 28))
        r = 0.38 * min(W / 2, top)
        face = min(W / 2, top)
        back = np.sqrt(max(face**2 - r**2, 0.0)) - 0.005
        drivers, zs = [(H * 0.55, r)], [0.0]
    else:
        taper = rng.uniform(0.75, 1.0) if rng.random() < 0.3 else 1.0
        pts = np.array(
            [
                [x, y, z]
                for x in (-D / 2, D / 2)
                for y, s in ((y0, 1.0), (y0 + H, taper))
                for z in (-W / 2 * s, W / 2 * s)
            ]
        )
        parts.append(Hull(pts, body))
        face = back = D / 2
        if kind == "soundbar":
            drivers = [(y0 + H / 2, H * 0.3)]
            zs = np.linspace(-W * 0.38, W * 0.38, int(rng.integers(3, 6)))
        else:
            n = 1 if kind == "sub" else int(rng.integers(2, 5 if kind == "floor" else 3))
            woofer = min(0.4 * W * taper, 0.9 * H / (2 * n)) * rng.uniform(0.8, 1.0)
            sizes = [0.45 * woofer] + [woofer] * (n - 1) if n > 1 else [woofer]
            gap = (H - 2 * sum(sizes)) / (n + 1)
            drivers, y = [], y0 + H - gap
            for size in sizes:
                drivers.append((y - size, size))
                y -= 2 * size + gap
            zs = [0.0]
    if kind == "stand":
        parts += [
            box((0, 0.015, 0), (0.28, 0.03, 0.28), pal.metal),
            cylinder((0, 0.02, 0), (0, y0, 0), 0.025, pal.metal, 12),
            box((0, y0 - 0.01, 0), (D * 0.9, 0.02, W * 0.9), pal.metal),
        ]
    grille = kind != "round" and rng.random() < 0.2
    if grille:
        parts.append(box((face + 0.008, y0 + H / 2, 0), (0.016, H * 0.96, W * 0.96), grey(rng, 0.05, 0.3)))
        return parts, f"{kind}/grille"
    for y, r in drivers:
        for z in zs:
            c = np.array([face, y, z])
            parts += [
                Frustum(np.array([back - 0.01, y, z]), c + (0.012, 0, 0), r, r, ring, None, 24),
                Frustum(c + (0.012, 0, 0), c + (0.004, 0, 0), r * 0.85, r * 0.25, cone, None, 24),
                Ellipsoid(c + (0.01, 0, 0), (0.015 + 0.1 * r, 0.25 * r, 0.25 * r), color=cone),
            ]
    if kind in ("floor", "bookshelf") and rng.random() < 0.4:
        parts.append(
            cylinder((face - 0.01, y0 + H * 0.12, 0), (face + 0.008, y0 + H * 0.12, 0), 0.025, pal.dark, 12)
        )
    return parts, kind


def telephone(rng: np.random.Generator, pal: Palette):
    kind = choose(rng, {"smartphone": 0.55, "candybar": 0.15, "flip": 0.1, "desk": 0.2})
    body = grey(rng, 0.05, 0.9) if rng.random() < 0.7 else colour(rng)
    screen = grey(rng, 0.02, 0.25) if rng.random() < 0.85 else colour(rng)
    keys = grey(rng, 0.2, 0.9)
    if kind == "desk":
        W, D = rng.uniform(0.18, 0.25), rng.uniform(0.18, 0.24)
        hf, hb = rng.uniform(0.03, 0.05), rng.uniform(0.07, 0.11)
        pts = np.array(
            [[x, y, z] for x, h in ((D / 2, hf), (-D / 2, hb)) for y in (0.0, h) for z in (-W / 2, W / 2)]
        )
        parts = [Hull(pts, body)]
        slope = np.rad2deg(np.arctan2(hb - hf, D))
        pad = []
        for i in range(4):
            for j in range(3):
                pad.append(
                    box((0.02 - i * 0.025, 0.005, -0.03 + j * 0.025 + W * 0.15), (0.018, 0.012, 0.018), keys)
                )
        parts += transform_parts(pad, rot_z(slope), (0.01, (hf + hb) / 2, 0))
        hz = -W * 0.25
        hy = hb + 0.02
        parts += [
            beam((-D / 2 + 0.02, hy, hz), (D / 2 - 0.02, hy - 0.01, hz), 0.035, 0.045, body),
            Ellipsoid(np.array([D / 2 - 0.03, hy - 0.005, hz]), (0.035, 0.025, 0.03), color=body),
            Ellipsoid(np.array([-D / 2 + 0.03, hy + 0.005, hz]), (0.035, 0.025, 0.03), color=body),
        ]
        return parts, kind
    H = {"smartphone": (0.12, 0.16), "candybar": (0.1, 0.13), "flip": (0.08, 0.1)}[kind]
    H = rng.uniform(*H)
    W = H * rng.uniform(0.42, 0.52)
    T = {
        "smartphone": rng.uniform(0.007, 0.011),
        "candybar": rng.uniform(0.013, 0.02),
        "flip": rng.uniform(0.01, 0.014),
    }[kind]
    corner = W * rng.uniform(0.05, 0.2)
    if kind == "smartphone":
        parts = [_rounded_slab(W, H, T, corner, body)]
        b = W * rng.uniform(0.02, 0.08)
        parts.append(
            _rounded_slab(W - 2 * b, H - 2 * b - rng.uniform(0, 0.02), 0.004, corner * 0.6, screen).transform(
                np.eye(3), (T / 2, 0, 0)
            )
        )
        if rng.random() < 0.5:
            parts.append(box((-T / 2, H * 0.38, W * 0.25), (0.006, 0.025, 0.025), pal.dark))
        parts = transform_parts(parts, np.eye(3), (0, H / 2, 0))
        return parts, kind
    if kind == "candybar":
        parts = [
            _rounded_slab(W, H, T, corner, body).transform(np.eye(3), (0, H / 2, 0)),
            box((T / 2, H * 0.7, 0), (0.004, H * 0.35, W * 0.75), screen),
        ]
        for i in range(4):
            for j in range(3):
                parts.append(
                    box((T / 2, H * (0.12 + 0.09 * i), (j - 1) * W * 0.28), (0.004, H * 0.06, W * 0.2), keys)
                )
        return parts, kind
    lower = [_rounded_slab(W, H, T, corner, body).transform(np.eye(3), (0, H / 2, 0))]
    for i in range(4):
        for j in range(3):
            lower.append(
                box((T / 2, H * (0.15 + 0.2 * i), (j - 1) * W * 0.28), (0.004, H * 0.12, W * 0.2), keys)
            )
    upper = [
        _rounded_slab(W, H, T, corner, body).transform(np.eye(3), (0, H / 2, 0)),
        box((T / 2, H * 0.55, 0), (0.004, H * 0.7, W * 0.8), screen),
    ]
    upper = transform_parts(upper, rot_z(rng.uniform(8, 25)), (0, H, 0))
    return lower + upper, kind
