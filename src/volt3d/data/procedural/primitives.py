"""Analytic solid primitives: each gives a triangle mesh (to render) and an exact inside test (to voxelise).

Objects of the procedural ShapeNet are unions of these parts. Voxelising the union as "any part
contains the point" is exact where parts overlap, which ray parity on a concatenated mesh is not.
A part also carries its flat material colour (RGB in [0, 1]).

Three kinds cover every family:
- ``Hull``: the convex hull of a point set (boxes, wedges, wings, hulls of cars and boats); flat shaded.
- ``Frustum``: a round cylinder or cone between two end points, optionally a hollow shell (legs,
  poles, barrels, masts, wheels, lamp shades); smooth shaded sides, flat caps.
- ``Ellipsoid``: a rotated ellipsoid (noses, cushions, bulbs); smooth shaded.

All of them support a similarity transform ``x -> s R x + t``, so builders compose groups of parts
in local frames (a chair back tilted about its lower edge, an arm lamp's segments).
"""

from __future__ import annotations

import dataclasses
from functools import cached_property

import numpy as np
from scipy.spatial import ConvexHull

Mesh = tuple[np.ndarray, np.ndarray, np.ndarray]  # vertices (V, 3), normals (V, 3), faces (F, 3) int


def rot_x(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _perpendicular_frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors that make a right-handed orthonormal frame with ``axis``."""
    helper = np.array([0.0, 1.0, 0.0]) if abs(axis[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    a = _unit(np.cross(axis, helper))
    return a, np.cross(axis, a)


@dataclasses.dataclass(frozen=True, eq=False)
class Hull:
    """Convex hull of ``points`` (P, 3). Inside: every facet plane n·x + c <= 0."""

    points: np.ndarray
    color: tuple[float, float, float] = (0.6, 0.6, 0.6)

    @cached_property
    def _facets(self) -> tuple[np.ndarray, np.ndarray]:
        """(simplices (F, 3), facet equations (F, 4) with unit normals) of the hull."""
        hull = ConvexHull(np.asarray(self.points, dtype=np.float64))
        return hull.simplices, hull.equations

    @cached_property
    def _planes(self) -> np.ndarray:
        eq = self._facets[1]
        _, keep = np.unique(np.round(eq, 9), axis=0, return_index=True)
        return eq[np.sort(keep)]

    @cached_property
    def axis_box(self) -> np.ndarray | None:
        """(2, 3) min/max corner if the hull is an axis-aligned box (voxelised separably), else None."""
        planes = self._planes
        if planes.shape[0] != 6 or not np.allclose(np.abs(planes[:, :3]).max(axis=1), 1.0, atol=1e-9):
            return None
        pts = np.asarray(self.points, dtype=np.float64)
        return np.stack([pts.min(axis=0), pts.max(axis=0)])

    def bound(self, p: np.ndarray) -> np.ndarray:
        """(P,) max over facets of the signed plane distance: <= 0 inside, 1-Lipschitz."""
        planes = self._planes
        return (p @ planes[:, :3].T + planes[:, 3]).max(axis=1)

    def contains(self, p: np.ndarray) -> np.ndarray:
        """p (P, 3) -> bool (P,)."""
        return self.bound(p) <= 1e-9

    def mesh(self) -> Mesh:
        return self._mesh

    @cached_property
    def _mesh(self) -> Mesh:
        simplices, equations = self._facets
        pts = np.asarray(self.points, dtype=np.float64)
        tri = simplices.copy()
        normals = equations[:, :3]
        cross = np.cross(pts[tri[:, 1]] - pts[tri[:, 0]], pts[tri[:, 2]] - pts[tri[:, 0]])
        flip = (cross * normals).sum(axis=1) < 0
        tri[flip] = tri[flip][:, ::-1]
        verts = pts[tri].reshape(-1, 3)
        return verts, np.repeat(normals, 3, axis=0), np.arange(verts.shape[0]).reshape(-1, 3)

    def bounds(self) -> np.ndarray:
        pts = np.asarray(self.points)
        return np.stack([pts.min(axis=0), pts.max(axis=0)])

    def min_width(self) -> float:
        """Smallest extent of the part along any of its facet normals (its thinnest direction)."""
        proj = np.asarray(self.points) @ self._planes[:, :3].T
        return float((proj.max(axis=0) - proj.min(axis=0)).min())

    def transform(self, R: np.ndarray, t=(0.0, 0.0, 0.0), s: float = 1.0) -> Hull:
        """The hull under x -> s R x + t (R orthogonal, s > 0); its facets carry over, not recomputed."""
        R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)
        out = Hull(s * np.asarray(self.points) @ R.T + t, self.color)
        simplices, eq = self._facets
        normals = eq[:, :3] @ R.T
        out.__dict__["_facets"] = (simplices, np.c_[normals, s * eq[:, 3] - normals @ t])
        return out

    def thickened(self, width: float) -> Hull:
        """The hull stretched about its centre along its thinnest facet normal to at least ``width``."""
        pts = np.asarray(self.points, dtype=np.float64)
        normals = self._planes[:, :3]
        proj = pts @ normals.T
        widths = proj.max(axis=0) - proj.min(axis=0)
        k = int(widths.argmin())
        if widths[k] >= width:
            return self
        n = normals[k]
        mid = 0.5 * (proj[:, k].max() + proj[:, k].min())
        return Hull(pts + ((width / widths[k] - 1.0) * (proj[:, k] - mid))[:, None] * n, self.color)


@dataclasses.dataclass(frozen=True, eq=False)
class Frustum:
    """Solid of revolution between p0 and p1: radius r0 at p0, r1 at p1 (linear), round cross-section.

    With ``wall`` set, a hollow shell of that thickness (open at both ends, like a lamp shade).
    """

    p0: np.ndarray
    p1: np.ndarray
    r0: float
    r1: float
    color: tuple[float, float, float] = (0.6, 0.6, 0.6)
    wall: float | None = None
    segments: int = 20

    @property
    def _axis(self) -> tuple[np.ndarray, float]:
        d = np.asarray(self.p1, dtype=np.float64) - np.asarray(self.p0, dtype=np.float64)
        length = float(np.linalg.norm(d))
        return d / length, length

    def bound(self, p: np.ndarray) -> np.ndarray:
        """(P,) <= 0 exactly inside, 1-Lipschitz: the max of the end planes' signed distances and the
        radial excess divided by the Lipschitz constant 1 + |dr/dt| of ``radial - r(t)``."""
        u, length = self._axis
        d = p - np.asarray(self.p0, dtype=np.float64)
        t = d @ u
        radial = np.sqrt(np.maximum((d * d).sum(axis=1) - t * t, 0.0))
        slope = (self.r1 - self.r0) / length
        r = self.r0 + slope * t
        lip = 1.0 + abs(slope)
        g = np.maximum(np.maximum(-t, t - length), (radial - r) / lip)
        if self.wall is not None:
            g = np.maximum(g, (r - self.wall - radial) / lip)
        return g

    def contains(self, p: np.ndarray) -> np.ndarray:
        return self.bound(p) <= 0.0

    def _ring(self, center: np.ndarray, radius: float, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        ang = np.linspace(0.0, 2 * np.pi, self.segments, endpoint=False)
        return center + radius * (np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b)

    def mesh(self) -> Mesh:
        return self._mesh

    @cached_property
    def _mesh(self) -> Mesh:
        u, length = self._axis
        a, b = _perpendicular_frame(u)
        p0, p1 = np.asarray(self.p0, dtype=np.float64), np.asarray(self.p1, dtype=np.float64)
        n = self.segments
        ang = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        radial = np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b
        slope = (self.r0 - self.r1) / length
        side_n = _unit(radial + slope * u)
        idx = np.arange(n)
        nxt = (idx + 1) % n
        quads = np.stack([idx, nxt, n + nxt, idx, n + nxt, n + idx], axis=1).reshape(-1, 3)
        verts, norms, faces = [], [], []

        def add(v, nm, f):
            faces.append(f + sum(x.shape[0] for x in verts))
            verts.append(v)
            norms.append(nm)

        add(
            np.concatenate([p0 + self.r0 * radial, p1 + self.r1 * radial]),
            np.concatenate([side_n, side_n]),
            quads,
        )
        if self.wall is None:
            for c, r, sign in ((p0, self.r0, -1.0), (p1, self.r1, 1.0)):
                if r <= 0:
                    continue
                ring = np.concatenate([c[None], c + r * radial])
                fan = np.stack([np.zeros(n, int), 1 + idx, 1 + nxt], axis=1)
                add(ring, np.tile(sign * u, (n + 1, 1)), fan if sign > 0 else fan[:, ::-1])
        else:
            q0, q1 = max(self.r0 - self.wall, 0.0), max(self.r1 - self.wall, 0.0)
            add(
                np.concatenate([p0 + q0 * radial, p1 + q1 * radial]),
                -np.concatenate([side_n, side_n]),
                quads[:, ::-1],
            )
            for c, r, q, sign in ((p0, self.r0, q0, -1.0), (p1, self.r1, q1, 1.0)):
                rim = np.concatenate([c + r * radial, c + q * radial])
                add(rim, np.tile(sign * u, (2 * n, 1)), quads)
        return np.concatenate(verts), np.concatenate(norms), np.concatenate(faces)

    def bounds(self) -> np.ndarray:
        u, _ = self._axis
        spread = np.sqrt(np.clip(1.0 - u * u, 0.0, 1.0))
        lo = np.minimum(np.asarray(self.p0) - self.r0 * spread, np.asarray(self.p1) - self.r1 * spread)
        hi = np.maximum(np.asarray(self.p0) + self.r0 * spread, np.asarray(self.p1) + self.r1 * spread)
        return np.stack([lo, hi])

    def min_width(self) -> float:
        _, length = self._axis
        width = min(length, 2.0 * max(self.r0, self.r1))
        return width if self.wall is None else min(width, self.wall)

    def thickened(self, width: float) -> Frustum:
        """Radii, wall and length raised so that the part is at least ``width`` across everywhere."""
        u, length = self._axis
        if self.min_width() >= width:
            return self
        scale = max(0.5 * width / max(self.r0, self.r1), 1.0)
        grow = 0.5 * max(width - length, 0.0) * u
        return dataclasses.replace(
            self,
            p0=np.asarray(self.p0) - grow,
            p1=np.asarray(self.p1) + grow,
            r0=self.r0 * scale,
            r1=self.r1 * scale,
            wall=None if self.wall is None else max(self.wall, width),
        )

    def transform(self, R: np.ndarray, t=(0.0, 0.0, 0.0), s: float = 1.0) -> Frustum:
        R, t = np.asarray(R), np.asarray(t)
        return dataclasses.replace(
            self,
            p0=s * R @ np.asarray(self.p0) + t,
            p1=s * R @ np.asarray(self.p1) + t,
            r0=s * self.r0,
            r1=s * self.r1,
            wall=None if self.wall is None else s * self.wall,
        )


@dataclasses.dataclass(frozen=True, eq=False)
class Ellipsoid:
    """Ellipsoid with semi-axes ``radii`` along the columns of ``rot`` (3, 3), centred at ``center``."""

    center: np.ndarray
    radii: tuple[float, float, float]
    rot: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))
    color: tuple[float, float, float] = (0.6, 0.6, 0.6)
    rings: int = 10
    segments: int = 18

    def bound(self, p: np.ndarray) -> np.ndarray:
        """(P,) min radius x (|q| - 1) for q the point in the unit-sphere frame: <= 0 inside, 1-Lipschitz."""
        local = (p - np.asarray(self.center)) @ np.asarray(self.rot) / np.asarray(self.radii)
        return min(self.radii) * (np.sqrt((local * local).sum(axis=1)) - 1.0)

    def contains(self, p: np.ndarray) -> np.ndarray:
        return self.bound(p) <= 0.0

    def mesh(self) -> Mesh:
        return self._mesh

    @cached_property
    def _mesh(self) -> Mesh:
        theta = np.linspace(0.0, np.pi, self.rings + 1)
        phi = np.linspace(0.0, 2 * np.pi, self.segments, endpoint=False)
        th, ph = np.meshgrid(theta, phi, indexing="ij")
        sphere = np.stack([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)], axis=-1).reshape(
            -1, 3
        )
        radii, rot = np.asarray(self.radii, dtype=np.float64), np.asarray(self.rot)
        verts = (sphere * radii) @ rot.T + np.asarray(self.center)
        normals = _unit((sphere / radii) @ rot.T)
        m = self.segments
        i, j = np.meshgrid(np.arange(self.rings), np.arange(m), indexing="ij")
        a = (i * m + j).ravel()
        b = (i * m + (j + 1) % m).ravel()
        c, d = a + m, b + m
        faces = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
        return verts, normals, faces

    def bounds(self) -> np.ndarray:
        half = np.sqrt(((np.asarray(self.rot) * np.asarray(self.radii)) ** 2).sum(axis=1))
        c = np.asarray(self.center)
        return np.stack([c - half, c + half])

    def min_width(self) -> float:
        return 2.0 * float(min(self.radii))

    def thickened(self, width: float) -> Ellipsoid:
        return dataclasses.replace(self, radii=tuple(max(r, 0.5 * width) for r in self.radii))

    def transform(self, R: np.ndarray, t=(0.0, 0.0, 0.0), s: float = 1.0) -> Ellipsoid:
        R = np.asarray(R)
        return dataclasses.replace(
            self,
            center=s * R @ np.asarray(self.center) + np.asarray(t),
            radii=tuple(s * r for r in self.radii),
            rot=R @ np.asarray(self.rot),
        )


Part = Hull | Frustum | Ellipsoid


def box(center, size, color=(0.6, 0.6, 0.6), rot: np.ndarray | None = None) -> Hull:
    """An (optionally rotated) box of full side lengths ``size`` centred at ``center``."""
    corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    corners = corners * np.asarray(size, dtype=np.float64)
    if rot is not None:
        corners = corners @ np.asarray(rot).T
    return Hull(corners + np.asarray(center, dtype=np.float64), color)


def prism(outline, z0: float, z1: float, color=(0.6, 0.6, 0.6)) -> Hull:
    """A convex outline (K, 2) in the x-y plane extruded from z = z0 to z = z1."""
    outline = np.asarray(outline, dtype=np.float64)
    k = outline.shape[0]
    pts = np.concatenate([np.c_[outline, np.full(k, z0)], np.c_[outline, np.full(k, z1)]])
    return Hull(pts, color)


def cylinder(p0, p1, r: float, color=(0.6, 0.6, 0.6), segments: int = 16) -> Frustum:
    return Frustum(
        np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64), r, r, color, None, segments
    )


def transform_parts(parts: list, R: np.ndarray | None = None, t=(0.0, 0.0, 0.0), s: float = 1.0) -> list:
    R = np.eye(3) if R is None else R
    return [p.transform(R, t, s) for p in parts]


def mirror_z(parts: list) -> list:
    """Mirror image of parts through the plane z = 0 (for left/right-symmetric objects)."""
    out = []
    for p in parts:
        if isinstance(p, Hull):
            out.append(p.transform(np.diag([1.0, 1.0, -1.0])))
        elif isinstance(p, Frustum):
            out.append(
                dataclasses.replace(p, p0=np.asarray(p.p0) * [1, 1, -1], p1=np.asarray(p.p1) * [1, 1, -1])
            )
        else:
            rot = np.diag([1.0, 1.0, -1.0]) @ np.asarray(p.rot)
            out.append(dataclasses.replace(p, center=np.asarray(p.center) * [1, 1, -1], rot=rot))
    return out


def beam(p0, p1, width: float, depth: float | None = None, color=(0.6, 0.6, 0.6)) -> Hull:
    """A square (or width x depth) section bar from p0 to p1, its faces aligned with the world axes
    as far as the bar's direction allows (a slanted chair leg, a stretcher, a rail)."""
    p0, p1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    a, b = _perpendicular_frame(_unit(p1 - p0))
    depth = width if depth is None else depth
    offs = np.array([sa * 0.5 * width * a + sb * 0.5 * depth * b for sa in (-1, 1) for sb in (-1, 1)])
    return Hull(np.concatenate([p0 + offs, p1 + offs]), color)
