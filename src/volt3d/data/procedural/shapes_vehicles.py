"""Vehicle families: car, watercraft (the aeroplane is in ``shapes_aeroplane``).

Frame: +Y up, +X the front (nose, bow), Z the width; sizes in arbitrary units before
normalisation, which raises any part thinner than ``shapes.MIN_WIDTH`` (masts, fins) to that width.
"""

from __future__ import annotations

import numpy as np

from .materials import Palette, colour, grey, material
from .primitives import Ellipsoid, Frustum, Hull, box, cylinder
from .shapes_furniture import choose


def _side_profile(
    profile_xy: np.ndarray, half_width: float, taper: float = 1.0, color=(0.5, 0.5, 0.5)
) -> Hull:
    """Extrude a convex side profile (K, 2) in x-y to ±half_width in z; the top of the profile is
    narrowed by ``taper`` (tumblehome of a car body, the flare of a hull)."""
    y = profile_xy[:, 1]
    frac = (y - y.min()) / max(np.ptp(y), 1e-9)
    w = half_width * (1.0 + (taper - 1.0) * frac)
    pts = np.concatenate([np.c_[profile_xy, w], np.c_[profile_xy, -w]])
    return Hull(pts, color)


def car(rng: np.random.Generator, pal: Palette):
    kind = choose(
        rng, {"sedan": 0.3, "hatchback": 0.15, "suv": 0.2, "van": 0.1, "pickup": 0.1, "sports": 0.15}
    )
    L = rng.uniform(3.8, 5.0) if kind not in ("van", "pickup") else rng.uniform(4.6, 5.6)
    W = L * rng.uniform(0.37, 0.43)
    rw = {"suv": 0.38, "pickup": 0.4, "van": 0.34, "sports": 0.32}.get(kind, 0.31) * rng.uniform(0.92, 1.08)
    clear = rw * rng.uniform(0.35, 0.6)
    belt = {"sports": 0.95, "suv": 1.2, "pickup": 1.2, "van": 1.05}.get(kind, 1.0) * rng.uniform(0.9, 1.0)
    roof = belt + {"sports": 0.32, "suv": 0.6, "pickup": 0.55, "van": 0.95}.get(kind, 0.48) * rng.uniform(
        0.9, 1.1
    )
    bodyc = material(rng, 0.5)
    glass = tuple(float(v) for v in np.clip(np.asarray(grey(rng, 0.06, 0.3)) * (0.9, 0.95, 1.1), 0, 1))
    nose = rng.uniform(0.05, 0.15)
    prof = np.array(
        [
            [-L / 2, clear],
            [-L / 2, belt - 0.05],
            [-L / 2 + 0.15, belt],
            [L / 2 - 0.25, belt - nose],
            [L / 2, belt - nose - 0.2],
            [L / 2 - 0.05, clear],
            [L / 2 - 0.3, clear - 0.05],
            [-L / 2 + 0.3, clear - 0.05],
        ]
    )
    parts = [_side_profile(prof, W / 2, 0.96, bodyc)]
    cab = {
        "sedan": (-0.33, 0.2, 0.4, 0.45),
        "hatchback": (-0.48, 0.18, 0.47, 0.5),
        "suv": (-0.48, 0.15, 0.47, 0.7),
        "van": (-0.5, 0.4, 0.5, 0.6),
        "pickup": (-0.05, 0.2, -0.06, 0.35),
        "sports": (-0.25, 0.12, 0.3, 0.55),
    }[kind]
    x_rear, x_front = cab[0] * L, cab[1] * L
    roof_rear, roof_len = cab[2] * L, cab[3] * (x_front - x_rear)
    if kind in ("hatchback", "suv", "van"):
        roof_rear = x_rear + 0.05 * L
    elif kind == "pickup":
        roof_rear = x_rear
    else:
        roof_rear = x_rear + 0.25 * (x_front - x_rear)
    roof_front = roof_rear + max(roof_len, 0.25 * L)
    roof_front = min(roof_front, x_front - 0.05 * L)
    cabin = np.array([[x_rear, belt - 0.02], [x_front, belt - 0.02], [roof_front, roof], [roof_rear, roof]])
    parts.append(_side_profile(cabin, W / 2 * 0.93, 0.85, glass))
    parts.append(
        _side_profile(
            np.array(
                [
                    [roof_rear + 0.02, roof - 0.01],
                    [roof_front - 0.02, roof - 0.01],
                    [roof_front - 0.06, roof + 0.035],
                    [roof_rear + 0.06, roof + 0.035],
                ]
            ),
            W / 2 * 0.93 * 0.86,
            1.0,
            bodyc,
        )
    )
    if kind == "pickup":
        bed_x0, bed_x1 = -L / 2 + 0.05, x_rear - 0.05
        wall = 0.05
        parts += [
            box(
                ((bed_x0 + bed_x1) / 2, belt + 0.2, s * (W / 2 - wall)),
                (bed_x1 - bed_x0, 0.4, wall * 2),
                bodyc,
            )
            for s in (-1, 1)
        ]
        parts.append(box((bed_x0 + wall, belt + 0.2, 0), (wall * 2, 0.4, W - 0.02), bodyc))
    tyre, hub = pal.dark, grey(rng, 0.3, 0.7)
    wb_front = L / 2 - rng.uniform(0.75, 1.0)
    wb_rear = -L / 2 + rng.uniform(0.7, 1.05)
    tw = rng.uniform(0.18, 0.26)
    for x in (wb_front, wb_rear):
        for s in (-1, 1):
            z_out = s * (W / 2 + 0.01)
            parts.append(cylinder((x, rw, z_out), (x, rw, z_out - s * tw), rw, tyre, 20))
            parts.append(cylinder((x, rw, z_out + s * 0.015), (x, rw, z_out - s * 0.02), rw * 0.6, hub, 16))
    if rng.random() < 0.4:
        parts += [
            box((s * (L / 2 - 0.02), clear + 0.15, 0), (0.12, 0.16, W * 0.98), pal.dark) for s in (-1, 1)
        ]
    return parts, kind


def watercraft(rng: np.random.Generator, pal: Palette):
    kind = choose(rng, {"sailboat": 0.3, "motorboat": 0.25, "ship": 0.25, "canoe": 0.12, "submarine": 0.08})
    L = 1.0
    B = L * {"canoe": rng.uniform(0.1, 0.15), "ship": rng.uniform(0.12, 0.18)}.get(
        kind, rng.uniform(0.22, 0.35)
    )
    Hh = L * {"ship": rng.uniform(0.1, 0.14), "canoe": rng.uniform(0.05, 0.07)}.get(
        kind, rng.uniform(0.08, 0.13)
    )
    hullc = pal.main if rng.random() < 0.5 else grey(rng, 0.2, 0.9)
    deckc = grey(rng, 0.5, 0.9) if rng.random() < 0.6 else pal.second
    if kind == "submarine":
        r = L * rng.uniform(0.05, 0.07)
        parts = [
            cylinder((-0.3 * L, 0, 0), (0.3 * L, 0, 0), r, hullc, 24),
            Ellipsoid(np.array([0.3 * L, 0, 0]), (0.2 * L, r, r), color=hullc),
            Frustum(np.array([-0.3 * L, 0, 0]), np.array([-0.5 * L, 0, 0]), r, 0.2 * r, hullc, None, 24),
            box((0.1 * L, r + 0.04 * L, 0), (0.12 * L, 0.1 * L, 0.035 * L), hullc),
            box((-0.46 * L, 0, 0), (0.05 * L, 0.18 * L, 0.02 * L), hullc),
            box((-0.46 * L, 0, 0), (0.05 * L, 0.02 * L, 0.18 * L), hullc),
        ]
        return parts, kind
    stern_w = B / 2 * (0.15 if kind == "canoe" else rng.uniform(0.6, 0.9))
    stern_x = -L / 2 if kind != "canoe" else -L / 2
    deck = np.array(
        [
            [L / 2, 0.0],
            [0.2 * L, B / 2 * 0.9],
            [-0.1 * L, B / 2],
            [-0.35 * L, B / 2 * 0.95],
            [stern_x, stern_w],
        ]
    )
    deck = np.concatenate([deck, deck[1:][::-1] * [1, -1]])
    sheer = Hh * (1.0 + rng.uniform(0.1, 0.4) * (deck[:, 0] / L + 0.5) ** 2)
    keel_w = B / 2 * rng.uniform(0.05, 0.3)
    bottom = np.array(
        [[0.35 * L, 0.0], [0.2 * L, keel_w], [-0.45 * L, keel_w], [-0.45 * L, -keel_w], [0.2 * L, -keel_w]]
    )
    pts = np.concatenate(
        [np.c_[deck[:, 0], sheer, deck[:, 1]], np.c_[bottom[:, 0], np.zeros(5), bottom[:, 1]]]
    )
    parts = [Hull(pts, hullc)]
    dy = Hh
    if kind == "sailboat":
        mast_x = rng.uniform(0.0, 0.15) * L
        mast_h = rng.uniform(0.6, 1.1) * L
        mr = 0.008 * L
        parts.append(cylinder((mast_x, dy, 0), (mast_x, dy + mast_h, 0), mr, pal.metal, 10))
        boom_y = dy + rng.uniform(0.08, 0.14) * L
        boom_len = rng.uniform(0.3, 0.45) * L
        parts.append(cylinder((mast_x, boom_y, 0), (mast_x - boom_len, boom_y, 0), mr, pal.metal, 10))
        sail = grey(rng, 0.75, 0.95) if rng.random() < 0.8 else colour(rng)
        st = 0.01 * L
        parts.append(
            Hull(
                np.array(
                    [[mast_x - mr, boom_y + 0.01, z] for z in (-st, st)]
                    + [[mast_x - boom_len, boom_y + 0.01, z] for z in (-st, st)]
                    + [[mast_x - mr, dy + mast_h * 0.95, z] for z in (-st, st)]
                ),
                sail,
            )
        )
        if rng.random() < 0.7:
            parts.append(
                Hull(
                    np.array(
                        [[mast_x + mr, dy + 0.03, z] for z in (-st, st)]
                        + [[0.42 * L, dy + 0.03, z] for z in (-st, st)]
                        + [[mast_x + mr, dy + mast_h * 0.8, z] for z in (-st, st)]
                    ),
                    sail,
                )
            )
        parts.append(box((-0.1 * L, dy + 0.03 * L, 0), (0.25 * L, 0.06 * L, B * 0.5), deckc))
        parts.append(box((0.0, -0.07 * L, 0), (0.12 * L, 0.14 * L, 0.02 * L), hullc))
    elif kind == "motorboat":
        cl = rng.uniform(0.25, 0.45) * L
        cx = rng.uniform(-0.15, 0.05) * L
        ch = rng.uniform(0.05, 0.1) * L
        parts.append(
            _side_profile(
                np.array(
                    [
                        [cx - cl / 2, dy - 0.01],
                        [cx + cl / 2, dy - 0.01],
                        [cx + cl / 2 - ch * 0.8, dy + ch],
                        [cx - cl / 2, dy + ch],
                    ]
                ),
                B * 0.38,
                0.9,
                deckc,
            )
        )
        if rng.random() < 0.5:
            parts.append(box((cx - cl * 0.1, dy + ch + 0.025 * L, 0), (cl * 0.6, 0.05 * L, B * 0.5), deckc))
            parts.append(
                cylinder((cx, dy + ch + 0.05 * L, 0), (cx, dy + ch + 0.15 * L, 0), 0.007 * L, pal.metal, 8)
            )
    elif kind == "ship":
        levels = int(rng.integers(1, 4))
        hx = rng.uniform(-0.3, 0.1) * L
        hl = rng.uniform(0.2, 0.4) * L
        y = dy
        for k in range(levels):
            lh = 0.045 * L
            parts.append(box((hx, y + lh / 2, 0), (hl * (1 - 0.2 * k), lh, B * (0.8 - 0.1 * k)), deckc))
            y += lh
        if rng.random() < 0.7:
            for k in range(int(rng.integers(1, 3))):
                fx = hx - 0.05 * L - 0.08 * L * k
                parts.append(
                    Frustum(
                        np.array([fx, y - 0.01, 0]),
                        np.array([fx - 0.02 * L, y + 0.08 * L, 0]),
                        0.025 * L,
                        0.022 * L,
                        pal.accent,
                        None,
                        16,
                    )
                )
        parts.append(
            cylinder(
                (hx + 0.05 * L, y, 0),
                (hx + 0.05 * L, y + rng.uniform(0.1, 0.2) * L, 0),
                0.006 * L,
                pal.metal,
                8,
            )
        )
        if rng.random() < 0.5:
            cc = material(rng, 0.7)
            for x in np.arange(hx + hl / 2 + 0.03 * L, 0.35 * L, 0.07 * L):
                parts.append(box((x, dy + 0.03 * L, 0), (0.06 * L, 0.06 * L, B * 0.7), cc))
    elif kind == "canoe":
        for x in np.linspace(-0.25, 0.25, int(rng.integers(2, 4))) * L:
            parts.append(box((x, dy * 0.85, 0), (0.03 * L, 0.02 * L, B * 0.8), deckc))
    return parts, kind
