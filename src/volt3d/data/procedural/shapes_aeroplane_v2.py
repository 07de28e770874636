"""Aeroplane grammar v2, widened toward ShapeNet's variety.

Same frame as ``shapes_aeroplane`` (+Y up, +X the nose, Z the span; a fuselage of unit length). Keeps
v1's kinds (the v1 builder, with some probability) and adds wide-bodies with four engines and
winglets, business jets with rear engines and a T-tail, high-wing turboprops, deltas with canards,
cargo lifters with an upswept tail, high-wing light aircraft with struts and fixed gear, biplanes
and flying wings.
"""

from __future__ import annotations

import numpy as np

from . import shapes_aeroplane as v1
from .materials import Palette, grey
from .primitives import Ellipsoid, Frustum, beam, box, cylinder, mirror_z
from .shapes_aeroplane import _wing
from .shapes_furniture import choose


def _fuselage(rng, r: float, color, nose: float, tail_up: float, fat: float = 1.0):
    """A unit-length fuselage along x: nose cone, barrel and an upswept tail cone."""
    return [
        cylinder((-0.25, 0, 0), (0.3, 0, 0), r, color, 20),
        Ellipsoid(np.array([0.3, 0, 0]), (nose, r, r), color=color),
        Frustum(np.array([-0.25, 0, 0]), np.array([-0.5, tail_up * r, 0]), r, 0.3 * r / fat, color, None, 20),
    ]


def _pod(x, y, z, r, length, color):
    return Frustum(np.array([x, y, z]), np.array([x - length, y, z]), r, 0.75 * r, color, None, 16)


def _propeller(x, y, z, blade, color, crossed: bool):
    parts = [box((x, y, z), (0.012, 2 * blade, 0.025), color)]
    if crossed:
        parts.append(box((x, y, z), (0.012, 0.025, 2 * blade), color))
    return parts


def aeroplane(rng: np.random.Generator, pal: Palette):
    kind = choose(
        rng,
        {
            "v1": 0.3,
            "widebody": 0.13,
            "bizjet": 0.1,
            "turboprop": 0.1,
            "delta": 0.12,
            "cargo": 0.07,
            "light": 0.1,
            "biplane": 0.04,
            "flying_wing": 0.04,
        },
    )
    if kind == "v1":
        return v1.aeroplane(rng, pal)
    body = pal.main if rng.random() < 0.4 else grey(rng, 0.5, 0.9)
    wingc = body if rng.random() < 0.7 else pal.second
    eng = pal.accent if rng.random() < 0.4 else grey(rng, 0.3, 0.8)
    if kind == "flying_wing":
        span, chord, sweep = rng.uniform(0.8, 1.0), rng.uniform(0.35, 0.5), rng.uniform(30, 40)
        w = _wing(
            np.array([0.25, 0, 0]),
            span / 2,
            chord,
            chord * 0.2,
            span / 2 * np.tan(np.deg2rad(sweep)),
            0,
            0.05,
            wingc,
        )
        parts = [w] + mirror_z([w]) + [Ellipsoid(np.array([0.05, 0.03, 0]), (0.25, 0.05, 0.12), color=body)]
        return parts, "flying_wing"
    r = {
        "widebody": rng.uniform(0.055, 0.075),
        "bizjet": rng.uniform(0.04, 0.05),
        "cargo": rng.uniform(0.07, 0.09),
        "light": rng.uniform(0.045, 0.06),
        "biplane": rng.uniform(0.045, 0.06),
    }.get(kind, rng.uniform(0.04, 0.055))
    parts = _fuselage(rng, r, body, rng.uniform(0.08, 0.2), 0.5 if kind != "cargo" else 1.0)
    high = kind in ("turboprop", "cargo", "light")
    wy = 0.75 * r if high else (-0.55 * r if kind != "delta" else 0.0)
    if kind == "delta":
        cr = rng.uniform(0.45, 0.6)
        half = rng.uniform(0.22, 0.32)
        w = _wing(
            np.array([0.1, wy, 0]),
            half,
            cr,
            rng.uniform(0.02, 0.08),
            cr * rng.uniform(0.75, 0.95),
            0,
            0.025,
            wingc,
        )
        parts += [w] + mirror_z([w])
        parts.append(Ellipsoid(np.array([0.22, 0.8 * r, 0]), (0.1, 0.55 * r, 0.55 * r), color=pal.dark))
        if rng.random() < 0.45:
            c = _wing(np.array([0.3, 0.2 * r, 0]), 0.08, 0.08, 0.03, 0.05, 0, 0.015, wingc)
            parts += [c] + mirror_z([c])
        parts += [box((0.0, -0.2 * r, s * 1.1 * r), (0.25, 1.2 * r, 0.6 * r), body) for s in (-1, 1)]
        fins = 2 if rng.random() < 0.35 else 1
        for s in (-1, 1) if fins == 2 else (0,):
            parts.append(
                _wing(
                    np.array([-0.3, 0.6 * r, s * 0.9 * r]),
                    rng.uniform(0.12, 0.18),
                    0.17,
                    0.05,
                    0.12,
                    0,
                    0.02,
                    wingc,
                    "y",
                )
            )
        parts.append(cylinder((-0.52, 0, 0), (-0.45, 0, 0), 0.8 * r, pal.dark, 16))
        return parts, f"delta/{fins}-fin"
    straight = kind in ("turboprop", "light", "biplane", "cargo")
    half_span = rng.uniform(0.45, 0.62) if kind != "light" else rng.uniform(0.5, 0.6)
    cr = rng.uniform(0.12, 0.2) if kind != "bizjet" else rng.uniform(0.12, 0.16)
    ct = cr * (rng.uniform(0.5, 0.9) if straight else rng.uniform(0.25, 0.4))
    sweep = half_span * np.tan(np.deg2rad(rng.uniform(-2, 6) if straight else rng.uniform(22, 38)))
    wx = rng.uniform(0.08, 0.18) if kind != "bizjet" else rng.uniform(0.0, 0.08)
    thick = max(0.12 * cr, 0.025)
    wing = _wing(
        np.array([wx, wy, 0]), half_span, cr, ct, sweep, rng.uniform(0, 6) if not high else 0, thick, wingc
    )
    parts += [wing] + mirror_z([wing])
    winglets = kind in ("widebody", "bizjet") and rng.random() < 0.6
    if winglets:
        tip = np.array([wx - sweep, wy, half_span])
        wl = _wing(tip + (0, 0, -0.01), rng.uniform(0.05, 0.08), ct, ct * 0.5, ct * 0.4, 0, 0.015, wingc, "y")
        parts += [wl] + mirror_z([wl])
    if kind == "biplane":
        top = _wing(np.array([wx + 0.03, wy + 0.25, 0]), half_span, cr, cr, 0, 0, thick, wingc)
        parts += [top] + mirror_z([top])
        for z in (-0.6 * half_span, 0.6 * half_span, -0.15, 0.15):
            parts += [
                beam((wx - 0.02, wy, z), (wx + 0.01, wy + 0.25, z), 0.012, color=wingc),
                beam((wx - cr + 0.03, wy, z), (wx - cr + 0.06, wy + 0.25, z), 0.012, color=wingc),
            ]
    if kind in ("light", "turboprop", "biplane") or (kind == "cargo" and rng.random() < 0.5):
        props = kind in ("turboprop", "cargo")
        if props:
            for f in (0.35,) if rng.random() < 0.6 else (0.3, 0.6):
                ex, ez = wx - f * sweep + 0.06, f * half_span
                for s in (-1, 1):
                    parts.append(_pod(ex, wy - 0.5 * r, s * ez, 0.035, 0.22, eng))
                    parts += _propeller(
                        ex + 0.01, wy - 0.5 * r, s * ez, rng.uniform(0.08, 0.11), pal.dark, rng.random() < 0.5
                    )
        else:
            parts.append(Frustum(np.array([0.46, 0, 0]), np.array([0.52, 0, 0]), 0.4 * r, 0.05 * r, pal.dark))
            parts += _propeller(0.48, 0, 0, rng.uniform(0.1, 0.14), pal.dark, rng.random() < 0.5)
    else:
        per_side = 2 if kind in ("widebody", "cargo") and rng.random() < 0.6 else 1
        er = rng.uniform(0.028, 0.04) if kind != "bizjet" else rng.uniform(0.022, 0.03)
        if kind == "bizjet":
            for s in (-1, 1):
                parts.append(_pod(-0.25, 0.6 * r, s * (r + er + 0.01), er, 0.16, eng))
                parts.append(beam((-0.33, 0.6 * r, 0), (-0.33, 0.6 * r, s * (r + er)), 0.05, 0.015, eng))
        else:
            for k in range(per_side):
                f = 0.35 if per_side == 1 else 0.27 + 0.35 * k
                ex, ez = wx - f * sweep + 0.06, f * half_span
                ey = wy - er - 0.5 * thick - (0.01 if not high else -0.5 * thick)
                for s in (-1, 1):
                    parts.append(_pod(ex, ey, s * ez, er, 0.15, eng))
                    parts.append(box((ex - 0.07, ey + er, s * ez), (0.09, er, 0.018), eng))
    if kind == "light":
        for s in (-1, 1):
            parts.append(
                beam(
                    (0.05, -0.8 * r, s * r * 0.8), (wx - cr / 2, wy, s * 0.55 * half_span), 0.012, color=wingc
                )
            )
            parts += [
                beam((0.0, -0.8 * r, s * r), (-0.02, -2.2 * r, s * 2.2 * r), 0.012, color=pal.dark),
                cylinder(
                    (-0.02, -2.4 * r, s * 2.4 * r), (-0.02, -2.4 * r, s * 2.0 * r), 0.6 * r, pal.dark, 12
                ),
            ]
        parts.append(cylinder((0.3, -2.4 * r, 0.2 * r), (0.3, -2.4 * r, -0.2 * r), 0.5 * r, pal.dark, 12))
        parts.append(beam((0.3, -0.8 * r, 0), (0.3, -2.0 * r, 0), 0.012, color=pal.dark))
    t_tail = kind in ("bizjet", "cargo") or (kind == "turboprop" and rng.random() < 0.5)
    fin_h, fin_c = rng.uniform(0.12, 0.2), rng.uniform(0.12, 0.2)
    fin_sweep = fin_h * np.tan(
        np.deg2rad(rng.uniform(25, 45) if not straight or kind == "cargo" else rng.uniform(5, 30))
    )
    tail_x = -0.48
    parts.append(
        _wing(
            np.array([tail_x + fin_c, 0.5 * r, 0]),
            fin_h,
            fin_c,
            fin_c * 0.55,
            fin_sweep,
            0,
            0.022,
            pal.accent if rng.random() < 0.3 else wingc,
            "y",
        )
    )
    hs_span, hs_c = rng.uniform(0.13, 0.22), rng.uniform(0.07, 0.11)
    hs_y = 0.5 * r + fin_h if t_tail else 0.5 * r
    hs_x = tail_x + hs_c + (fin_sweep * 0.95 if t_tail else 0.01)
    stab = _wing(
        np.array([hs_x, hs_y, 0]),
        hs_span,
        hs_c,
        hs_c * 0.5,
        hs_span * (0.15 if straight else 0.4),
        3,
        0.02,
        wingc,
    )
    parts += [stab] + mirror_z([stab])
    return parts, f"{kind}/{'t-tail' if t_tail else 'tail'}{'/winglets' if winglets else ''}"
