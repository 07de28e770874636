"""The rifle family: receiver, barrel, stock, grip, magazine; optional scope, handguard and bipod.

Frame: +Y up, +X the muzzle, Z the (thin) width; sizes in metres-like units before normalisation.
Variants: hunting rifles and shotguns (one-piece stock), assault rifles (buffer tube, pistol grip,
raked magazine) and sniper rifles (scope, bipod).
"""

from __future__ import annotations

import numpy as np

from .materials import Palette, colour, grey
from .primitives import Frustum, Hull, beam, box, cylinder
from .shapes_furniture import choose


def rifle(rng: np.random.Generator, pal: Palette):
    kind = choose(rng, {"hunting": 0.3, "assault": 0.35, "sniper": 0.2, "shotgun": 0.15})
    metal = grey(rng, 0.08, 0.35)
    wood = colour(rng) if rng.random() < 0.3 else grey(rng, 0.2, 0.6)
    furn = wood if kind in ("hunting", "shotgun") else (metal if rng.random() < 0.6 else pal.main)
    rl, rh, rw = rng.uniform(0.22, 0.32), rng.uniform(0.075, 0.1), rng.uniform(0.045, 0.06)
    parts = [box((0, 0, 0), (rl, rh, rw), metal)]
    bl = rng.uniform(0.35, 0.55) * (1.2 if kind == "sniper" else 1.0)
    br = rng.uniform(0.014, 0.02) * (1.3 if kind == "shotgun" else 1.0)
    parts.append(cylinder((rl / 2 - 0.01, 0.01, 0), (rl / 2 + bl, 0.01, 0), br, metal, 12))
    if rng.random() < 0.5:
        parts.append(
            cylinder((rl / 2 + bl - 0.04, 0.01, 0), (rl / 2 + bl + 0.01, 0.01, 0), br * 1.5, metal, 12)
        )
    gl = bl * rng.uniform(0.35, 0.6)
    if kind in ("hunting", "shotgun", "sniper") or rng.random() < 0.5:
        parts.append(box((rl / 2 + gl / 2, -0.01, 0), (gl, rh * 0.75, rw * 0.95), furn))
    if kind in ("hunting", "shotgun", "sniper"):
        drop = rng.uniform(0.03, 0.08)
        sl = rng.uniform(0.28, 0.36)
        parts.append(
            Hull(
                np.array(
                    [
                        [x, y, z]
                        for z in (-rw / 2, rw / 2)
                        for x, y in (
                            (-rl / 2 + 0.01, rh / 2),
                            (-rl / 2 + 0.01, -rh / 2 - 0.04),
                            (-rl / 2 - sl, rh / 2 - drop),
                            (-rl / 2 - sl, -rh / 2 - drop - rng.uniform(0.06, 0.1)),
                        )
                    ]
                ),
                furn,
            )
        )
        parts.append(
            beam((-rl / 2 + 0.02, -rh / 2, 0), (-rl / 2 - 0.05, -rh / 2 - 0.07, 0), 0.035, rw * 0.9, furn)
        )
    else:
        tube = rng.uniform(0.2, 0.28)
        parts.append(cylinder((-rl / 2 + 0.01, rh * 0.2, 0), (-rl / 2 - tube, rh * 0.2, 0), 0.018, metal, 12))
        parts.append(box((-rl / 2 - tube + 0.04, rh * 0.2 - 0.04, 0), (0.08, 0.14, rw), furn))
        parts.append(
            beam((-rl / 2 + 0.06, -rh / 2, 0), (-rl / 2 + 0.02, -rh / 2 - 0.1, 0), 0.035, rw * 0.9, furn)
        )
    if kind in ("assault", "sniper") or rng.random() < 0.3:
        ml = rng.uniform(0.1, 0.2)
        rake = rng.uniform(0.0, 0.07) if kind == "assault" else 0.0
        parts.append(
            beam((rl / 4, -rh / 2 + 0.01, 0), (rl / 4 + rake, -rh / 2 - ml, 0), 0.045, rw * 0.8, metal)
        )
    if kind == "sniper" or rng.random() < 0.3:
        sr = rng.uniform(0.018, 0.028)
        sy = rh / 2 + sr + 0.02
        parts += [
            cylinder((-rl / 2 + 0.02, sy, 0), (rl / 2 + 0.05, sy, 0), sr, metal, 14),
            Frustum(
                np.array([rl / 2 + 0.05, sy, 0]),
                np.array([rl / 2 + 0.12, sy, 0]),
                sr,
                sr * 1.4,
                metal,
                None,
                14,
            ),
            box((0, rh / 2 + 0.01, 0), (0.03, 0.03, 0.02), metal),
            box((rl / 4, rh / 2 + 0.01, 0), (0.03, 0.03, 0.02), metal),
        ]
    if kind == "sniper" and rng.random() < 0.6:
        fx = rl / 2 + gl
        for s in (-1, 1):
            parts.append(cylinder((fx, -0.01, 0), (fx + 0.05, -0.2, s * 0.06), 0.008, metal, 8))
    return parts, kind
