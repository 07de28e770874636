"""Lamp and rifle grammars v2.

Same frames as v1 (``shapes_misc``: +Y up from the floor; ``shapes_rifle``: +X the muzzle, Z the
thin width). Lamps: v1's kinds plus floor lamps with a drum, empire or bell shade on a disc or tripod
base, desk lamps with a three-segment articulated arm of parallel rods, pendant clusters, flush
ceiling bowls and spot bars, table lamps with wide shades on gourd, column or candlestick bases,
globes and wall sconces. Rifles: v1's kinds plus bullpups, curved-magazine carbines, lever actions
and submachine guns.
"""

from __future__ import annotations

import numpy as np

from .materials import Palette, grey, material
from .primitives import Ellipsoid, Frustum, Hull, beam, box, cylinder
from .shapes_furniture import choose
from .shapes_misc import lamp as lamp_v1
from .shapes_rifle import rifle as rifle_v1


def _shade(rng, bottom_y: float, r_bot: float, r_top: float, height: float, color, x=0.0, z=0.0) -> Frustum:
    """An open lamp shade (a thin shell) from ``bottom_y`` up ``height``."""
    return Frustum(
        np.array([x, bottom_y, z]),
        np.array([x, bottom_y + height, z]),
        r_bot,
        r_top,
        color,
        wall=max(0.02 * height + 0.008, 0.012),
        segments=28,
    )


def _shade_shape(rng, width: float) -> tuple[float, float, float]:
    """(bottom radius, top radius, height) of a drum, empire or bell shade about ``width`` across."""
    style = choose(rng, {"drum": 0.4, "empire": 0.4, "cone": 0.2})
    rb = width / 2
    rt = {"drum": rb * rng.uniform(0.85, 1.0), "empire": rb * rng.uniform(0.5, 0.75), "cone": rb * 0.15}[
        style
    ]
    return rb, rt, rb * rng.uniform(0.6, 1.1)


def _base(rng, kind: str, y: float, metal, body):
    """A lamp's base: a disc, a square plate, a gourd, a column or a candlestick."""
    if kind == "disc":
        r = rng.uniform(0.1, 0.2)
        return [Frustum(np.zeros(3), np.array([0, 0.03, 0.0]), r, r * 0.85, metal, None, 28)]
    if kind == "plate":
        s = rng.uniform(0.18, 0.3)
        return [box((0, 0.015, 0), (s, 0.03, s), metal)]
    if kind == "gourd":
        r = y * rng.uniform(0.22, 0.35)
        return [
            Ellipsoid(np.array([0, r, 0]), (r, r, r), color=body),
            Ellipsoid(np.array([0, 2 * r + r * 0.4, 0]), (r * 0.6, r * 0.5, r * 0.6), color=body),
            cylinder((0, 2.5 * r, 0), (0, y, 0), 0.012, metal, 10),
        ]
    if kind == "column":
        r = rng.uniform(0.04, 0.08)
        return [
            Frustum(np.zeros(3), np.array([0, 0.03, 0.0]), r * 1.8, r * 1.6, body, None, 24),
            Frustum(
                np.array([0, 0.02, 0.0]), np.array([0, y, 0.0]), r, r * rng.uniform(0.6, 1.0), body, None, 24
            ),
        ]
    r = rng.uniform(0.07, 0.11)
    parts = [
        Frustum(np.zeros(3), np.array([0, 0.04, 0.0]), r, r * 0.7, body, None, 24),
        cylinder((0, 0.03, 0), (0, y, 0), 0.02, body, 12),
    ]
    for yy in np.linspace(0.2, 0.8, int(rng.integers(1, 4))) * y:
        parts.append(Ellipsoid(np.array([0, yy, 0]), (0.035, 0.02, 0.035), color=body))
    return parts


def lamp(rng: np.random.Generator, pal: Palette):
    kind = choose(
        rng,
        {
            "v1": 0.3,
            "floor": 0.13,
            "tripod": 0.06,
            "arm": 0.13,
            "cluster": 0.07,
            "ceiling": 0.07,
            "table": 0.14,
            "globe": 0.03,
            "sconce": 0.07,
        },
    )
    if kind == "v1":
        return lamp_v1(rng, pal)
    shadec = grey(rng, 0.55, 0.95) if rng.random() < 0.6 else material(rng, 0.5)
    metal = pal.metal if rng.random() < 0.6 else grey(rng, 0.08, 0.35)
    parts = []
    if kind in ("floor", "tripod"):
        H = rng.uniform(1.3, 1.8)
        if kind == "tripod":
            joint = H * rng.uniform(0.55, 0.75)
            spread = rng.uniform(0.25, 0.4)
            for k in range(3):
                a = 2 * np.pi * k / 3
                parts.append(
                    beam((0, joint, 0), (spread * np.cos(a), 0, spread * np.sin(a)), 0.025, color=pal.second)
                )
            parts.append(cylinder((0, joint - 0.05, 0), (0, H, 0), 0.015, metal, 10))
        else:
            parts += _base(rng, choose(rng, {"disc": 0.7, "plate": 0.3}), H, metal, pal.main)
            parts.append(cylinder((0, 0.02, 0), (0, H, 0), rng.uniform(0.01, 0.02), metal, 10))
        rb, rt, sh = _shade_shape(rng, rng.uniform(0.3, 0.5))
        parts.append(_shade(rng, H - sh * 0.6, rb, rt, sh, shadec))
        if rng.random() < 0.5:
            parts.append(Ellipsoid(np.array([0, H + sh * 0.4 + 0.02, 0]), (0.02, 0.03, 0.02), color=metal))
        return parts, f"{kind}/shade"
    if kind == "arm":
        clamp = rng.random() < 0.3
        if clamp:
            parts += [
                box((0, 0.02, 0), (0.08, 0.04, 0.06), metal),
                box((-0.03, -0.05, 0), (0.02, 0.12, 0.06), metal),
            ]
        else:
            parts += _base(rng, choose(rng, {"disc": 0.6, "plate": 0.4}), 0.0, metal, metal)
        joints = [np.array([0, 0.04, 0.0])]
        angles = [rng.uniform(-20, 25), rng.uniform(35, 100), rng.uniform(100, 160)]
        for a, length in zip(angles, rng.uniform(0.2, 0.4, 3)[: 2 + int(rng.random() < 0.4)], strict=False):
            t = np.deg2rad(a)
            joints.append(joints[-1] + length * np.array([np.sin(t), np.cos(t), 0]))
        r = rng.uniform(0.006, 0.01)
        for p0, p1 in zip(joints[:-1], joints[1:], strict=True):
            for dz in (-0.015, 0.015):
                parts.append(cylinder(p0 + (0, 0, dz), p1 + (0, 0, dz), r, metal, 8))
            parts.append(Ellipsoid(p1, (0.02, 0.02, 0.025), color=metal))
        head = joints[-1]
        d = np.deg2rad(angles[len(joints) - 2] + rng.uniform(40, 80))
        down = np.array([np.sin(d), np.cos(d), 0.0])
        hr, hl = rng.uniform(0.05, 0.1), rng.uniform(0.08, 0.16)
        parts.append(
            Frustum(
                head,
                head + hl * down,
                0.3 * hr,
                hr,
                shadec if rng.random() < 0.5 else metal,
                wall=0.012,
                segments=24,
            )
        )
        return parts, f"arm/{len(joints) - 1}-segment/{'clamp' if clamp else 'base'}"
    if kind in ("cluster", "ceiling"):
        top = rng.uniform(0.8, 1.2)
        canopy = rng.uniform(0.06, 0.2)
        parts.append(
            Frustum(
                np.array([0, top, 0.0]), np.array([0, top - 0.04, 0.0]), canopy, canopy * 0.9, metal, None, 24
            )
        )
        if kind == "ceiling":
            style = choose(rng, {"bowl": 0.6, "spots": 0.4})
            if style == "bowl":
                r = rng.uniform(0.15, 0.3)
                parts.append(
                    Ellipsoid(np.array([0, top - 0.04, 0]), (r, r * rng.uniform(0.25, 0.5), r), color=shadec)
                )
            else:
                n, reach = int(rng.integers(2, 5)), rng.uniform(0.3, 0.6)
                parts.append(box((0, top - 0.06, 0), (2 * reach, 0.04, 0.05), metal))
                for x in np.linspace(-reach * 0.85, reach * 0.85, n):
                    parts.append(
                        Frustum(
                            np.array([x, top - 0.06, 0]),
                            np.array([x + 0.03, top - 0.2, 0]),
                            0.04,
                            0.05,
                            shadec,
                            None,
                            16,
                        )
                    )
            return parts, f"ceiling/{style}"
        n = int(rng.integers(2, 6))
        for k in range(n):
            a, rr = 2 * np.pi * k / n, canopy * 0.8 * (n > 1)
            x, z = rr * np.cos(a), rr * np.sin(a)
            drop = rng.uniform(0.3, 0.7)
            parts.append(cylinder((x, top - 0.03, z), (x, top - drop, z), 0.006, metal, 6))
            if rng.random() < 0.5:
                r = rng.uniform(0.05, 0.1)
                parts.append(Ellipsoid(np.array([x, top - drop - r, z]), (r, r, r), color=shadec))
            else:
                rb, rt, sh = _shade_shape(rng, rng.uniform(0.1, 0.25))
                parts.append(_shade(rng, top - drop - sh, rb, max(rt, 0.02), sh, shadec, x, z))
        return parts, f"cluster/{n}"
    if kind == "table":
        y = rng.uniform(0.25, 0.5)
        base = choose(rng, {"gourd": 0.35, "column": 0.35, "candlestick": 0.3})
        parts += _base(rng, base, y, metal, pal.main)
        parts.append(cylinder((0, y - 0.02, 0), (0, y + 0.12, 0), 0.01, metal, 8))
        rb, rt, sh = _shade_shape(rng, rng.uniform(0.35, 0.6))
        parts.append(_shade(rng, y + 0.12 - sh * 0.5, rb, rt, sh, shadec))
        return parts, f"table/{base}"
    if kind == "globe":
        r = rng.uniform(0.1, 0.16)
        parts += _base(
            rng, choose(rng, {"disc": 0.5, "column": 0.5}), rng.uniform(0.2, 0.45), metal, pal.main
        )
        y = parts[-1].bounds()[1][1]
        parts.append(Ellipsoid(np.array([0, y + r * 0.9, 0]), (r, r, r), color=shadec))
        return parts, "globe"
    plate = rng.uniform(0.1, 0.2)
    parts.append(box((0, 0, 0), (0.025, plate * 1.5, plate), metal))
    reach = rng.uniform(0.15, 0.3)
    tip = np.array([reach, rng.uniform(0.0, 0.15), 0.0])
    parts.append(cylinder((0, 0, 0), tip, 0.01, metal, 8))
    rb, rt, sh = _shade_shape(rng, rng.uniform(0.15, 0.3))
    parts.append(_shade(rng, tip[1] - sh * 0.3, rb, rt, sh, shadec, tip[0]))
    return parts, "sconce"


def rifle(rng: np.random.Generator, pal: Palette):
    kind = choose(rng, {"v1": 0.5, "bullpup": 0.12, "carbine": 0.14, "lever": 0.12, "smg": 0.12})
    if kind == "v1":
        return rifle_v1(rng, pal)
    metal = grey(rng, 0.08, 0.35)
    wood = material(rng, 0.4) if rng.random() < 0.5 else grey(rng, 0.2, 0.6)
    furn = wood if kind == "lever" else (metal if rng.random() < 0.6 else pal.main)
    rw = rng.uniform(0.045, 0.06)
    bl = rng.uniform(0.3, 0.5) * (0.6 if kind == "smg" else 1.0)
    br = rng.uniform(0.013, 0.019)
    parts = []
    if kind == "bullpup":
        body_l = rng.uniform(0.5, 0.65)
        prof = np.array(
            [
                [-body_l / 2, -0.06],
                [-body_l / 2, 0.05],
                [body_l / 2, 0.05],
                [body_l / 2, -0.02],
                [body_l * 0.1, -0.06],
            ]
        )
        parts.append(
            Hull(np.concatenate([np.c_[prof, np.full(5, -rw / 2)], np.c_[prof, np.full(5, rw / 2)]]), furn)
        )
        parts.append(
            cylinder((body_l / 2 - 0.02, 0.015, 0), (body_l / 2 + bl * 0.6, 0.015, 0), br, metal, 12)
        )
        parts.append(beam((body_l * 0.05, -0.05, 0), (body_l * 0.02, -0.16, 0), 0.035, rw * 0.9, furn))
        parts.append(beam((-body_l * 0.25, -0.05, 0), (-body_l * 0.22, -0.17, 0), 0.045, rw * 0.8, metal))
        parts.append(box((0.0, 0.08, 0), (body_l * 0.5, 0.03, 0.025), metal))
        return parts, "bullpup"
    rl, rh = rng.uniform(0.22, 0.3), rng.uniform(0.07, 0.09)
    parts.append(box((0, 0, 0), (rl, rh, rw), metal))
    parts.append(cylinder((rl / 2 - 0.01, 0.01, 0), (rl / 2 + bl, 0.01, 0), br, metal, 12))
    if kind == "lever":
        parts.append(cylinder((rl / 2, -0.015, 0), (rl / 2 + bl * 0.85, -0.015, 0), br * 0.8, metal, 10))
        parts.append(box((rl / 2 + bl * 0.2, -0.01, 0), (bl * 0.4, rh * 0.6, rw * 0.9), wood))
        parts += [
            beam((-rl / 4, -rh / 2, 0), (-rl / 4 - 0.03, -rh / 2 - 0.06, 0), 0.02, rw * 0.5, metal),
            beam((-rl / 4 - 0.03, -rh / 2 - 0.06, 0), (rl / 4, -rh / 2 - 0.05, 0), 0.02, rw * 0.5, metal),
        ]
    else:
        parts.append(box((rl / 2 + bl * 0.22, 0.0, 0), (bl * 0.45, rh * 0.8, rw * 1.05), furn))
        ml = rng.uniform(0.12, 0.2)
        top = np.array([rl / 4 if kind == "carbine" else rl / 3, -rh / 2 + 0.01, 0])
        mid = top + (0.02, -ml / 2, 0)
        parts += [
            beam(top, mid, 0.045, rw * 0.8, metal),
            beam(mid, mid + (0.05 if kind == "carbine" else 0.0, -ml / 2, 0), 0.045, rw * 0.8, metal),
        ]
        parts.append(
            beam((-rl / 2 + 0.05, -rh / 2, 0), (-rl / 2 + 0.02, -rh / 2 - 0.1, 0), 0.035, rw * 0.9, furn)
        )
    sl, drop = rng.uniform(0.2, 0.34) * (0.7 if kind == "smg" else 1.0), rng.uniform(0.02, 0.07)
    if kind == "smg" and rng.random() < 0.5:
        parts += [
            cylinder((-rl / 2, rh * 0.3, s * 0.02), (-rl / 2 - sl, rh * 0.2, s * 0.02), 0.007, metal, 6)
            for s in (-1, 1)
        ]
        parts.append(box((-rl / 2 - sl, 0.0, 0), (0.02, 0.09, rw), metal))
    else:
        stock = [
            [x, y, z]
            for z in (-rw / 2, rw / 2)
            for x, y in (
                (-rl / 2 + 0.01, rh / 2),
                (-rl / 2 + 0.01, -rh / 2 - 0.02),
                (-rl / 2 - sl, rh / 2 - drop),
                (-rl / 2 - sl, -rh / 2 - drop - rng.uniform(0.05, 0.09)),
            )
        ]
        parts.append(Hull(np.array(stock), furn))
    if rng.random() < 0.4:
        sr = rng.uniform(0.015, 0.025)
        parts += [
            cylinder((-rl / 3, rh / 2 + sr + 0.015, 0), (rl / 2, rh / 2 + sr + 0.015, 0), sr, metal, 12),
            box((0, rh / 2 + 0.008, 0), (0.03, 0.02, 0.02), metal),
        ]
    return parts, kind
