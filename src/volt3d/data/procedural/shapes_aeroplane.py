"""The aeroplane family: airliners, propeller aircraft, fighters and gliders (fuselage, wings, tail,
engines or propellers).

Frame: +Y up, +X the nose, Z the span; sizes in arbitrary units before normalisation, which raises any
part thinner than ``shapes.MIN_WIDTH`` (fins, wings' tips) to that width.
"""

from __future__ import annotations

import numpy as np

from .materials import Palette, grey
from .primitives import Ellipsoid, Frustum, Hull, box, cylinder, mirror_z
from .shapes_furniture import choose


def _wing(
    root_le: np.ndarray,
    span: float,
    root_chord: float,
    tip_chord: float,
    sweep: float,
    dihedral: float,
    thick: float,
    color,
    axis: str = "z",
) -> Hull:
    """One convex wing panel: root leading edge at ``root_le``, tip at +span along ``axis`` (z for a
    wing or tailplane, y for a fin), swept back by ``sweep`` (tip leading edge offset along -x)."""
    rt, tt = thick, max(thick * tip_chord / root_chord, 0.6 * thick)
    lift = span * np.tan(np.deg2rad(dihedral))
    pts = []
    for dx, chord, t, along, rise in ((0.0, root_chord, rt, 0.0, 0.0), (-sweep, tip_chord, tt, span, lift)):
        for x in (dx, dx - chord):
            for s in (-0.5, 0.5):
                if axis == "z":
                    pts.append(root_le + (x, rise + s * t, along))
                else:
                    pts.append(root_le + (x, along, s * t))
    return Hull(np.asarray(pts), color)


def aeroplane(rng: np.random.Generator, pal: Palette):
    kind = choose(rng, {"airliner": 0.45, "prop": 0.22, "fighter": 0.25, "glider": 0.08})
    Lf = 1.0
    r = (
        Lf
        * {
            "airliner": rng.uniform(0.045, 0.065),
            "prop": rng.uniform(0.04, 0.06),
            "fighter": rng.uniform(0.04, 0.055),
            "glider": rng.uniform(0.03, 0.045),
        }[kind]
    )
    body = pal.main if rng.random() < 0.4 else grey(rng, 0.45, 0.85)
    wingc = body if rng.random() < 0.7 else pal.second
    parts = [
        cylinder((-0.28 * Lf, 0, 0), (0.28 * Lf, 0, 0), r, body, 20),
        Ellipsoid(np.array([0.28 * Lf, 0, 0]), (rng.uniform(0.1, 0.22) * Lf, r, r), color=body),
        Frustum(np.array([-0.28 * Lf, 0, 0]), np.array([-0.5 * Lf, 0.6 * r, 0]), r, 0.35 * r, body, None, 20),
    ]
    if kind == "fighter":
        parts.append(
            Ellipsoid(np.array([0.2 * Lf, 0.8 * r, 0]), (0.12 * Lf, 0.6 * r, 0.6 * r), color=pal.dark)
        )
    spans = {"airliner": (0.45, 0.6), "prop": (0.45, 0.6), "fighter": (0.2, 0.3), "glider": (0.7, 0.9)}[kind]
    half_span = rng.uniform(*spans) * Lf
    cr = (
        Lf
        * {
            "airliner": rng.uniform(0.15, 0.24),
            "prop": rng.uniform(0.12, 0.18),
            "fighter": rng.uniform(0.35, 0.5),
            "glider": rng.uniform(0.08, 0.12),
        }[kind]
    )
    ct = (
        cr
        * {
            "airliner": rng.uniform(0.25, 0.45),
            "prop": rng.uniform(0.6, 1.0),
            "fighter": rng.uniform(0.08, 0.25),
            "glider": rng.uniform(0.3, 0.6),
        }[kind]
    )
    sweep_deg = {
        "airliner": rng.uniform(20, 35),
        "prop": rng.uniform(-3, 6),
        "fighter": rng.uniform(35, 55),
        "glider": rng.uniform(-2, 5),
    }[kind]
    sweep = half_span * np.tan(np.deg2rad(sweep_deg))
    mount = choose(rng, {"low": 0.5, "mid": 0.2, "high": 0.3}) if kind != "fighter" else "mid"
    wy = {"low": -0.6 * r, "mid": 0.0, "high": 0.75 * r}[mount]
    wx = rng.uniform(0.05, 0.15) * Lf + (0.5 * cr - 0.1 * Lf if kind == "fighter" else 0.0)
    thick = max(0.12 * cr, 0.03 * Lf) if kind != "fighter" else 0.025 * Lf
    dihedral = rng.uniform(0, 7) if mount != "high" else rng.uniform(-3, 2)
    wing = _wing(np.array([wx, wy, 0.0]), half_span, cr, ct, sweep, dihedral, thick, wingc)
    parts += [wing] + mirror_z([wing])
    tail_x = -0.5 * Lf + 0.02
    t_tail = kind in ("glider", "airliner") and rng.random() < 0.3
    fin_h = rng.uniform(0.12, 0.2) * Lf
    fin_c = rng.uniform(0.12, 0.2) * Lf
    fin_sweep = fin_h * np.tan(np.deg2rad(rng.uniform(20, 45)))
    if kind == "fighter" and rng.random() < 0.6:
        for s in (-1, 1):
            fin = _wing(
                np.array([tail_x + fin_c, 0.6 * r, s * 0.8 * r]),
                fin_h,
                fin_c,
                fin_c * 0.4,
                fin_sweep,
                0,
                0.02,
                wingc,
                "y",
            )
            parts.append(Hull(np.asarray(fin.points) @ _roll(s * 15).T, wingc))
    else:
        parts.append(
            _wing(
                np.array([tail_x + fin_c, 0.5 * r, 0.0]),
                fin_h,
                fin_c,
                fin_c * 0.5,
                fin_sweep,
                0,
                0.025 * Lf,
                pal.accent if rng.random() < 0.3 else wingc,
                "y",
            )
        )
    hs_span = rng.uniform(0.14, 0.22) * Lf
    hs_c = rng.uniform(0.07, 0.11) * Lf
    hs_y = 0.5 * r + fin_h if t_tail else 0.6 * r
    hs_x = tail_x + hs_c + (fin_sweep if t_tail else 0.01)
    stab = _wing(np.array([hs_x, hs_y, 0.0]), hs_span, hs_c, hs_c * 0.5, hs_span * 0.4, 3, 0.022 * Lf, wingc)
    parts += [stab] + mirror_z([stab])
    eng = pal.accent if rng.random() < 0.5 else grey(rng, 0.3, 0.8)
    if kind == "airliner":
        per_side = 1 if rng.random() < 0.7 else 2
        for k in range(per_side):
            f = 0.35 if per_side == 1 else 0.28 + 0.32 * k
            ex = wx - f * sweep + 0.05 * Lf
            ez = f * half_span
            er = rng.uniform(0.028, 0.04) * Lf
            ey = wy - er - 0.5 * thick
            for s in (-1, 1):
                parts.append(
                    Frustum(
                        np.array([ex, ey, s * ez]),
                        np.array([ex - 0.14 * Lf, ey, s * ez]),
                        er,
                        er * 0.75,
                        eng,
                        None,
                        16,
                    )
                )
                parts.append(box((ex - 0.06 * Lf, ey + er, s * ez), (0.08 * Lf, er, 0.02 * Lf), eng))
    elif kind == "prop":
        parts.append(
            Frustum(np.array([0.48 * Lf, 0, 0]), np.array([0.53 * Lf, 0, 0]), 0.4 * r, 0.05 * r, pal.dark)
        )
        blade = rng.uniform(0.1, 0.15) * Lf
        parts.append(box((0.49 * Lf, 0, 0), (0.015 * Lf, 2 * blade, 0.03 * Lf), pal.dark))
        if rng.random() < 0.5:
            parts.append(box((0.49 * Lf, 0, 0), (0.015 * Lf, 0.03 * Lf, 2 * blade), pal.dark))
    elif kind == "fighter":
        parts.append(cylinder((-0.52 * Lf, 0, 0), (-0.45 * Lf, 0, 0), 0.8 * r, pal.dark, 16))
    return parts, f"{kind}/{mount}-wing/{'t-tail' if t_tail else 'tail'}"


def _roll(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
