"""Procedural families beyond CAT10 that widen the shape distribution: superquadrics, CSG unions
and differences, kettles, extruded polygons, thin-walled bins and limbed toys.

Built with `primitives` (parts that carry their convex decomposition) and assembled, seeded and
cut into convex pieces by `families`' machinery (`generate_with`, `convex_pieces`), so an object
is deterministic by (category, seed), watertight, and its pieces match the solid within
`PIECE_TOLERANCE` (most parts here are exact: convex hulls and extrusions of convex polygons).

=============  ===============================================================================
category       parameters (metres)
=============  ===============================================================================
superquadric   superellipsoid, exponents eps1 (vertical) and eps2 (plan) 0.3-2.0, semi-axes
               0.025-0.10 with the smallest 0.015-0.035; optional linear taper up to 30 %.
               The exponents stop at 2 (an octahedron-like solid) to stay convex: past 2 the
               solid is pinched and would need a decomposition of its own. One convex piece.
csg            a union of 2-4 primitives (chamfered boxes, chamfered cylinders, ellipsoids,
               2-8 cm each, each one's centre on the surface of an earlier one), or a chamfered
               block 6-15 x 4-10 x 2-6 cm with a difference cut out: a rectangular through-slot,
               a round through-hole, a rectangular notch, a V-groove or a step; 2-40 pieces
kettle         revolved solid body D 0.10-0.18, height 0.09-0.18, lid and knob; a side D-handle
               or a top arch handle (oval tube 12-20 mm); a tapered spout 5-10 cm long
prism          extrusion 1.5-7 cm high (or 8-20 cm for a slim convex bar) of a random convex
               polygon, a 5-8 point star, an L, T, U or cross (arms 2-5 cm, 6-20 cm across),
               corners chamfered at random; convex pieces from merging an ear-clipping
               triangulation (Hertel-Mehlhorn), exact
bin            open box: 0.10-0.27 x 0.07-0.22 x 0.03-0.12, walls 2-5 mm, floor 2-6 mm, walls
               flared outwards 0-15 mm; optional rim flange and a divider; 5-10 pieces, exact
toy            an ellipsoid body (6-14 cm long), a round head, capsule limbs (4 legs and a
               tail, or an upright body with 2 legs and 2 arms), 6-7 convex pieces
=============  ===============================================================================

`NOVEL_EXTENT_RANGES` gives the bounding-box extents per axis the generators stay within.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import trimesh

from gdn_sim.objects.families import PIECE_TOLERANCE, Generator, convex_pieces, generate_with
from gdn_sim.objects.primitives import (
    Part,
    arc,
    convex_part,
    outward,
    revolve,
    rotated,
    scaled,
    superellipse_quarter,
    translated,
    tube,
)

NOVEL_CATEGORIES = ("bin", "csg", "kettle", "prism", "superquadric", "toy")

NOVEL_EXTENT_RANGES: dict[
    str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
] = {
    "bin": ((0.10, 0.33), (0.07, 0.28), (0.03, 0.12)),
    "csg": ((0.02, 0.30), (0.02, 0.30), (0.02, 0.30)),
    "kettle": ((0.12, 0.32), (0.10, 0.19), (0.10, 0.30)),
    "prism": ((0.02, 0.21), (0.02, 0.21), (0.015, 0.20)),
    "superquadric": ((0.03, 0.27), (0.03, 0.27), (0.03, 0.27)),
    "toy": ((0.03, 0.25), (0.03, 0.20), (0.03, 0.25)),
}


# ---------------------------------------------------------------------------------------------
# Polygons and their extrusions


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def _signed_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def ear_clip(poly: np.ndarray) -> np.ndarray:
    """Triangles (n - 2, 3) of indices into a simple counter-clockwise polygon (n, 2): ear
    clipping, never a zero-area triangle (collinear vertices end up inside a fan)."""
    poly = np.asarray(poly, dtype=float)
    idx = list(range(len(poly)))
    scale = float(np.ptp(poly, axis=0).max()) ** 2
    eps = 1e-12 * scale
    triangles = []
    while len(idx) > 3:
        n = len(idx)
        best = None
        for k in range(n):
            i, j, m = idx[k - 1], idx[k], idx[(k + 1) % n]
            a, b, c = poly[i], poly[j], poly[m]
            area = _cross(a, b, c)
            if area <= eps:
                continue
            others = [q for q in idx if q not in (i, j, m)]
            pts = poly[others]
            if len(pts):
                # inside or on the triangle (a vertex on the diagonal blocks the ear too),
                # except points that coincide with a corner
                d1 = (b[0] - a[0]) * (pts[:, 1] - a[1]) - (b[1] - a[1]) * (pts[:, 0] - a[0])
                d2 = (c[0] - b[0]) * (pts[:, 1] - b[1]) - (c[1] - b[1]) * (pts[:, 0] - b[0])
                d3 = (a[0] - c[0]) * (pts[:, 1] - c[1]) - (a[1] - c[1]) * (pts[:, 0] - c[0])
                inside = (d1 >= -eps) & (d2 >= -eps) & (d3 >= -eps)
                corner = np.min(
                    [np.linalg.norm(pts - p, axis=1) for p in (a, b, c)], axis=0
                ) < 1e-9 * np.sqrt(scale)
                if np.any(inside & ~corner):
                    continue
            # the fattest ear first keeps slivers out of the triangulation
            quality = area / max(np.sum((a - c) ** 2), 1e-300)
            if best is None or quality > best[0]:
                best = (quality, k)
        if best is None:
            raise ValueError("polygon has no ear: not simple or not counter-clockwise")
        k = best[1]
        triangles.append((idx[k - 1], idx[k], idx[(k + 1) % n]))
        del idx[k]
    if _cross(*poly[idx]) <= eps:
        raise ValueError("polygon degenerates to a sliver")
    triangles.append(tuple(idx))
    return np.array(triangles)


def _is_convex(poly: np.ndarray) -> bool:
    n = len(poly)
    scale = float(np.ptp(poly, axis=0).max()) ** 2
    return all(_cross(poly[k - 1], poly[k], poly[(k + 1) % n]) >= -1e-10 * scale for k in range(n))


def convex_polygons(poly: np.ndarray) -> list[np.ndarray]:
    """Convex polygons (each (k, 2), counter-clockwise) that tile a simple counter-clockwise
    polygon: its ear-clipping triangles merged across shared edges while the merge stays
    convex (Hertel-Mehlhorn: at most four times the fewest pieces)."""
    poly = np.asarray(poly, dtype=float)
    pieces = [list(t) for t in ear_clip(poly)]
    merged = True
    while merged:
        merged = False
        edges = {}
        for p, cycle in enumerate(pieces):
            for k in range(len(cycle)):
                edges[(cycle[k], cycle[(k + 1) % len(cycle)])] = p
        for (u, v), p in sorted(edges.items()):
            q = edges.get((v, u))
            if q is None or q == p:
                continue
            a, b = pieces[p], pieces[q]
            # a runs ... u v ..., b runs ... v u ...: a from v round to u, then b's inner part
            ia, ib = a.index(v), b.index(u)
            a_part = a[ia:] + a[:ia]  # starts at v, ends at u
            b_part = b[ib:] + b[:ib]  # starts at u, ends at v
            cycle = a_part + b_part[1:-1]
            if _is_convex(poly[cycle]):
                pieces = [c for r, c in enumerate(pieces) if r not in (p, q)] + [cycle]
                merged = True
                break
    return [poly[c] for c in pieces]


def chamfer_corners(poly: np.ndarray, size: float, convex_only: bool = True) -> np.ndarray:
    """The polygon with each (convex) corner cut `size` back along both of its edges (at most
    0.4 of the shorter edge)."""
    poly = np.asarray(poly, dtype=float)
    n = len(poly)
    out = []
    for k in range(n):
        prev, here, nxt = poly[k - 1], poly[k], poly[(k + 1) % n]
        if convex_only and _cross(prev, here, nxt) <= 0:
            out.append(here)
            continue
        d_in, d_out = here - prev, nxt - here
        c = min(size, 0.4 * np.linalg.norm(d_in), 0.4 * np.linalg.norm(d_out))
        out.append(here - c * d_in / np.linalg.norm(d_in))
        out.append(here + c * d_out / np.linalg.norm(d_out))
    return np.array(out)


def extrusion(regions: Sequence[np.ndarray], loops: Sequence[np.ndarray], height: float) -> Part:
    """A prism `height` high (z from 0) over a plan region given as simple counter-clockwise
    polygons `regions` that tile it (sharing vertices where they meet) and its boundary `loops`
    (the outline counter-clockwise, holes clockwise): the side walls follow the loops, the caps
    the regions' triangulations. Its pieces are the regions' convex polygons, extruded: exact.

    A region with a hole is two regions cut through the hole (see `_holed_block`)."""
    keys: dict[tuple[float, float], int] = {}
    plan = []

    def vid(p: np.ndarray) -> int:
        key = (round(float(p[0]), 9), round(float(p[1]), 9))
        if key not in keys:
            keys[key] = len(plan)
            plan.append(p)
        return keys[key]

    caps = []
    for region in regions:
        ids = [vid(p) for p in region]
        caps.extend([ids[a], ids[b], ids[c]] for a, b, c in ear_clip(region))
    for loop in loops:
        for p in loop:
            vid(p)
    plan_xy = np.array(plan)
    m = len(plan_xy)
    vertices = np.vstack(
        [np.column_stack([plan_xy, np.zeros(m)]), np.column_stack([plan_xy, np.full(m, height)])]
    )
    caps = np.array(caps)
    faces = [caps[:, ::-1], caps + m]
    for loop in loops:
        ids = np.array([vid(p) for p in loop])
        nxt = np.roll(ids, -1)
        faces.append(np.stack([ids, nxt, nxt + m], axis=1))
        faces.append(np.stack([ids, nxt + m, ids + m], axis=1))
    mesh = outward(trimesh.Trimesh(vertices, np.vstack(faces), process=True))
    convex = [c for region in regions for c in convex_polygons(region)]
    points = [
        np.vstack(
            [np.column_stack([c, np.zeros(len(c))]), np.column_stack([c, np.full(len(c), height)])]
        )
        for c in convex
    ]
    return Part(mesh, lambda tolerance: points)


def _prism(poly: np.ndarray, height: float) -> Part:
    poly = np.asarray(poly, dtype=float)
    if _signed_area(poly) < 0:
        poly = poly[::-1]
    return translated(extrusion([poly], [poly], height), (0.0, 0.0, -height / 2))


def _holed_block(hx: float, hy: float, hole: np.ndarray, height: float) -> Part:
    """A rectangle [-hx, hx] x [-hy, hy] with a hole, extruded: `hole` (k, 2) counter-clockwise,
    symmetric enough that its first vertex is its top (largest y, on x = x0) and some vertex is
    its bottom on the same x = x0; cut there into a left and a right region."""
    hole = np.asarray(hole, dtype=float)
    x0 = hole[0, 0]
    bottom = int(np.argmin(np.abs(hole[:, 0] - x0) + 1e3 * (hole[:, 1] > hole[0, 1] - 1e-9)))
    # counter-clockwise from the top the hole's left side comes first, down to the bottom
    left_side = hole[: bottom + 1]
    right_side = np.vstack([hole[bottom:], hole[:1]])
    top, low = np.array([x0, hy]), np.array([x0, -hy])
    right = np.vstack([low, [hx, -hy], [hx, hy], top, right_side[::-1]])
    left = np.vstack([top, [-hx, hy], [-hx, -hy], low, left_side[::-1]])
    outline = np.array([[hx, -hy], [hx, hy], top, [-hx, hy], [-hx, -hy], low])
    part = extrusion([right, left], [outline, hole[::-1]], height)
    return translated(part, (0.0, 0.0, -height / 2))


# ---------------------------------------------------------------------------------------------
# Convex primitives


def chamfered_box(extents: Sequence[float], chamfer: float) -> Part:
    """A box whose 12 edges are cut `chamfer` back (the hull of 3 points per corner)."""
    h = 0.5 * np.asarray(extents, dtype=float)
    c = min(chamfer, 0.45 * h.min())
    points = []
    for s in np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T:
        for axis in range(3):
            p = s * h
            p[axis] -= s[axis] * c
            points.append(p)
    return convex_part(trimesh.convex.convex_hull(np.array(points)))


def chamfered_cylinder(radius: float, height: float, chamfer: float) -> Part:
    """A cylinder about z, centred, its two rims chamfered (revolved: one convex piece)."""
    c = min(chamfer, 0.45 * radius, 0.45 * height)
    h = height / 2
    profile = np.array(
        [[0.0, -h], [radius - c, -h], [radius, -h + c], [radius, h - c], [radius - c, h], [0.0, h]]
    )
    return revolve(profile, sections=40)


def ellipsoid(a: float, b: float, c: float) -> Part:
    return scaled(convex_part(trimesh.creation.icosphere(3, 1.0)), a, b, c)


def capsule_between(p0: Sequence[float], p1: Sequence[float], radius: float) -> Part:
    """A capsule (convex) whose axis runs from p0 to p1."""
    p0, p1 = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    mesh = trimesh.creation.capsule(height=length, radius=radius, count=[12, 12])
    matrix = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], axis / length)
    matrix[:3, 3] = (p0 + p1) / 2
    mesh.apply_transform(matrix)
    return convex_part(mesh)


def _random_rotation(part: Part, rng: np.random.Generator) -> Part:
    matrix = trimesh.transformations.random_rotation_matrix(rng.random(3))
    angle, direction, _ = trimesh.transformations.rotation_from_matrix(matrix)
    return rotated(part, angle, direction)


# ---------------------------------------------------------------------------------------------
# Generators


def _superquadric(rng: np.random.Generator) -> list[Part]:
    eps1, eps2 = rng.uniform(0.3, 2.0, 2)
    axes = np.concatenate([[rng.uniform(0.015, 0.035)], rng.uniform(0.025, 0.10, 2)])
    a1, a2, a3 = rng.permutation(axes)
    eta = np.linspace(-np.pi / 2, np.pi / 2, 33)[:, None]
    omega = np.linspace(-np.pi, np.pi, 64, endpoint=False)[None, :]

    def signed_pow(x: np.ndarray, e: float) -> np.ndarray:
        return np.sign(x) * np.abs(x) ** e

    ce, se = signed_pow(np.cos(eta), eps1), signed_pow(np.sin(eta), eps1)
    x = a1 * ce * signed_pow(np.cos(omega), eps2)
    y = a2 * ce * signed_pow(np.sin(omega), eps2)
    z = np.broadcast_to(a3 * se, x.shape)
    if rng.random() < 0.4:
        kx, ky = rng.uniform(-0.3, 0.3, 2)
        x, y = x * (1 + kx * z / a3), y * (1 + ky * z / a3)
    # on a 1 um grid: qhull keeps no facets so thin that merging their vertices breaks the hull
    points = np.unique(np.round(np.stack([x, y, z], -1).reshape(-1, 3), 6), axis=0)
    return [convex_part(trimesh.convex.convex_hull(points))]


def _csg_union(rng: np.random.Generator) -> list[Part]:
    parts: list[Part] = []
    for k in range(int(rng.integers(2, 5))):
        kind = rng.integers(3)
        if kind == 0:
            size = rng.uniform(0.02, 0.08, 3)
            part = chamfered_box(size, rng.uniform(0.0, 0.3) * size.min())
        elif kind == 1:
            r, h = rng.uniform(0.012, 0.035), rng.uniform(0.02, 0.08)
            part = chamfered_cylinder(r, h, rng.uniform(0.0, 0.3) * min(r, h))
        else:
            part = ellipsoid(*rng.uniform(0.012, 0.04, 3))
        part = _random_rotation(part, rng)
        if k:
            anchor = parts[int(rng.integers(k))].mesh
            point = trimesh.sample.sample_surface(anchor, 1, seed=int(rng.integers(2**31)))[0][0]
            part = translated(part, point)
        parts.append(part)
    return parts


def _csg_difference(rng: np.random.Generator) -> list[Part]:
    hx, hy = rng.uniform(0.03, 0.075), rng.uniform(0.02, 0.05)
    thick = rng.uniform(0.02, 0.06)
    kind = rng.integers(5)
    if kind in (0, 1):  # through-slot or round through-hole, the block's top face pierced
        x0 = rng.uniform(-0.3, 0.3) * hx
        if kind == 0:
            sx = rng.uniform(0.25, 0.45) * hx
            sy = rng.uniform(0.3, 0.6) * hy
            hole = np.array(
                [[x0, sy], [x0 - sx, sy], [x0 - sx, -sy], [x0, -sy], [x0 + sx, -sy], [x0 + sx, sy]]
            )
        else:
            r = rng.uniform(0.3, 0.6) * min(hy, hx - abs(x0))
            t = np.pi / 2 + 2 * np.pi * np.arange(32) / 32
            hole = np.stack([x0 + r * np.cos(t), r * np.sin(t)], axis=1)
        part = _holed_block(hx, hy, hole, thick)
    else:
        w = rng.uniform(0.25, 0.5) * 2 * hx
        d = rng.uniform(0.3, 0.6) * 2 * hy
        x0 = rng.uniform(-1, 1) * (hx - w / 2 - 0.01)
        if kind == 2:  # rectangular notch from the +y side
            bite = [[x0 + w / 2, hy], [x0 + w / 2, hy - d], [x0 - w / 2, hy - d], [x0 - w / 2, hy]]
        elif kind == 3:  # V-groove
            bite = [[x0 + w / 2, hy], [x0, hy - d], [x0 - w / 2, hy]]
        else:  # step: a corner cut away
            bite = [[hx, hy - d], [hx - w, hy - d], [hx - w, hy]]
        if kind == 4:
            outline = np.array([[-hx, -hy], [hx, -hy], *bite, [-hx, hy]])
        else:
            outline = np.array([[-hx, -hy], [hx, -hy], [hx, hy], *bite, [-hx, hy]])
        if rng.random() < 0.6:
            outline = chamfer_corners(outline, rng.uniform(0.002, 0.008))
        part = _prism(outline, thick)
    if rng.random() < 0.5:  # the cut seen from the side: the block stands on its long edge
        part = rotated(part, np.pi / 2, (1, 0, 0))
    return [part]


def _csg(rng: np.random.Generator) -> list[Part]:
    return _csg_union(rng) if rng.random() < 0.5 else _csg_difference(rng)


def _star(rng: np.random.Generator) -> np.ndarray:
    n = int(rng.integers(5, 9))
    r_out = rng.uniform(0.03, 0.09)
    r_in = r_out * rng.uniform(0.4, 0.65)
    t = np.pi * np.arange(2 * n) / n + rng.uniform(0, np.pi)
    r = np.where(np.arange(2 * n) % 2 == 0, r_out, r_in)
    return np.stack([r * np.cos(t), r * np.sin(t)], axis=1)


def _letter(rng: np.random.Generator, kind: int) -> np.ndarray:
    """An L, T, U or cross outline, counter-clockwise: arms 2-5 cm wide, 6-20 cm across."""
    a = rng.uniform(0.02, 0.05)  # arm width
    lx, ly = rng.uniform(max(0.06, 2.2 * a), 0.20, 2)
    if kind == 0:  # L
        return np.array([[0, 0], [lx, 0], [lx, a], [a, a], [a, ly], [0, ly]])
    if kind == 1:  # T
        h = lx / 2
        return np.array(
            [
                [-a / 2, 0],
                [a / 2, 0],
                [a / 2, ly - a],
                [h, ly - a],
                [h, ly],
                [-h, ly],
                [-h, ly - a],
                [-a / 2, ly - a],
            ]
        )
    if kind == 2:  # U
        b = min(rng.uniform(0.02, 0.05), ly - 0.01)
        return np.array(
            [[0, 0], [lx, 0], [lx, ly], [lx - a, ly], [lx - a, b], [a, b], [a, ly], [0, ly]]
        )
    hx, hy, h = lx / 2, ly / 2, a / 2  # cross
    return np.array(
        [
            [h, -hy],
            [h, -h],
            [hx, -h],
            [hx, h],
            [h, h],
            [h, hy],
            [-h, hy],
            [-h, h],
            [-hx, h],
            [-hx, -h],
            [-h, -h],
            [-h, -hy],
        ]
    )


def _prism_family(rng: np.random.Generator) -> list[Part]:
    kind = rng.integers(6)
    height = rng.uniform(0.015, 0.07)
    if kind == 0:  # random convex polygon
        n = int(rng.integers(3, 10))
        slim = rng.random() < 0.4
        r = rng.uniform(0.02, 0.03) if slim else rng.uniform(0.03, 0.07)
        t = np.sort(rng.uniform(0, 2 * np.pi, n)) if n > 4 else 2 * np.pi * np.arange(n) / n
        t = t + rng.uniform(0, 2 * np.pi)
        pts = np.stack([r * np.cos(t), r * rng.uniform(0.6, 1.0) * np.sin(t)], axis=1)
        from scipy.spatial import ConvexHull

        poly = pts[ConvexHull(pts).vertices]
        if slim:
            height = rng.uniform(0.08, 0.20)
    elif kind == 1:
        poly = _star(rng)
    else:
        poly = _letter(rng, int(kind - 2))
    if rng.random() < 0.5:
        poly = chamfer_corners(poly, rng.uniform(0.002, 0.01))
    return [_prism(poly, height)]


def _bin(rng: np.random.Generator) -> list[Part]:
    hx, hy = rng.uniform(0.05, 0.135), rng.uniform(0.035, 0.11)
    if hy > hx:
        hx, hy = hy, hx
    height = rng.uniform(0.03, 0.12)
    wall = rng.uniform(0.002, 0.005)
    floor = rng.uniform(0.002, 0.006)
    flare = rng.uniform(0.0, min(0.015, 0.2 * height)) if rng.random() < 0.6 else 0.0
    z = np.array([0.0, height])
    ox, oy = hx + flare * z / height, hy + flare * z / height  # outer half-sizes, bottom and top

    def slab(corners: np.ndarray) -> Part:
        return convex_part(trimesh.convex.convex_hull(corners))

    parts = []
    for sign in (1, -1):
        # walls along x (at +-y) run to the outer corners; walls along y sit between them and
        # overlap them, so the frame's union is exact
        parts.append(
            slab(
                np.array(
                    [
                        [sx * ox[k], sign * (oy[k] - d), z[k]]
                        for k in (0, 1)
                        for sx in (-1, 1)
                        for d in (0.0, wall)
                    ]
                )
            )
        )
        parts.append(
            slab(
                np.array(
                    [
                        [sign * (ox[k] - d), sy * oy[k], z[k]]
                        for k in (0, 1)
                        for sy in (-1, 1)
                        for d in (0.0, wall)
                    ]
                )
            )
        )
    zf = np.array([0.0, floor])
    fx, fy = hx + flare * zf / height - 0.5 * wall, hy + flare * zf / height - 0.5 * wall
    parts.append(
        slab(
            np.array(
                [
                    [sx * fx[k], sy * fy[k], zf[k]]
                    for k in (0, 1)
                    for sx in (-1, 1)
                    for sy in (-1, 1)
                ]
            )
        )
    )
    if rng.random() < 0.4:  # a rim flange
        lip = rng.uniform(0.004, 0.012)
        t = rng.uniform(0.0015, 0.003)
        top = height
        ex, ey = ox[1] + lip, oy[1] + lip
        for sign in (1, -1):
            parts.append(
                translated(
                    chamfered_box((2 * ex, lip + wall, t), 0.0),
                    (0, sign * (ey - (lip + wall) / 2), top - t / 2),
                )
            )
            parts.append(
                translated(
                    chamfered_box((lip + wall, 2 * ey, t), 0.0),
                    (sign * (ex - (lip + wall) / 2), 0, top - t / 2),
                )
            )
    if rng.random() < 0.35:  # a divider across, a little lower than the walls
        x = rng.uniform(-0.4, 0.4) * hx
        h_div = height * rng.uniform(0.5, 0.9)
        span = hy + flare * h_div / height - 0.5 * wall
        div = chamfered_box((wall, 2 * span, h_div - 0.5 * floor), 0.0)
        parts.append(translated(div, (x, 0.0, 0.5 * floor + (h_div - 0.5 * floor) / 2)))
    return parts


def _profile_z(profile: np.ndarray, r: float) -> float:
    """Height of the upper surface of a revolved solid profile at radius r (the last crossing)."""
    best = 0.0
    for (r0, z0), (r1, z1) in itertools.pairwise(profile):
        if min(r0, r1) <= r <= max(r0, r1) and r0 != r1:
            best = max(best, z0 + (z1 - z0) * (r - r0) / (r1 - r0))
    return best


def _kettle(rng: np.random.Generator) -> list[Part]:
    r_body = rng.uniform(0.05, 0.09)
    height = rng.uniform(0.09, 0.18)
    r_base = r_body * rng.uniform(0.8, 1.0)
    r_open = r_body * rng.uniform(0.4, 0.6)
    z_shoulder = height * rng.uniform(0.45, 0.75)
    fillet = rng.uniform(0.004, 0.012)
    side_z = np.linspace(fillet, z_shoulder, 10)
    bulge = rng.uniform(0.0, 0.08) * r_body * np.sin(np.pi * side_z / z_shoulder)
    side_r = r_base + (r_body - r_base) * side_z / z_shoulder + bulge
    shoulder = superellipse_quarter(
        (r_body, z_shoulder), (r_open, height), rng.uniform(1.6, 2.6), 16, horizontal_first=False
    )
    profile = np.vstack(
        [
            [[0.0, 0.0]],
            arc((r_base - fillet, fillet), fillet, -np.pi / 2, 0.0, 6)[:-1],
            np.stack([side_r, side_z], axis=1),
            shoulder[1:],
            [[0.0, height]],
        ]
    )
    parts = [revolve(profile)]
    r_lid = r_open + rng.uniform(0.002, 0.006)
    lid_h = rng.uniform(0.008, 0.02)
    dome = superellipse_quarter(
        (r_lid, height + 0.003), (0.0, height + lid_h), rng.uniform(1.8, 3.0), 12, False
    )
    parts.append(revolve(np.vstack([[[0.0, height - 0.003], [r_lid, height - 0.003]], dome])))
    r_knob = rng.uniform(0.007, 0.014)
    h_knob = rng.uniform(0.008, 0.02)
    knob = chamfered_cylinder(r_knob, h_knob + 0.004, 0.3 * r_knob)
    parts.append(translated(knob, (0, 0, height + lid_h + h_knob / 2 - 0.002)))
    a = rng.uniform(0.006, 0.01)  # handle section half-sizes
    b = a * rng.uniform(1.0, 1.5)
    if rng.random() < 0.5:  # side D-handle on -x
        z_hi = min(z_shoulder, height - 0.02)
        z_lo = max(0.2 * height, z_hi - rng.uniform(0.05, 0.1))
        reach = rng.uniform(0.025, 0.045)
        e = rng.uniform(2.0, 3.0)
        theta = np.linspace(np.pi / 2, -np.pi / 2, 31)
        x0 = r_body
        cx = x0 + reach * np.abs(np.cos(theta)) ** (2.0 / e)
        half = (z_hi - z_lo) / 2
        cz = (z_hi + z_lo) / 2 + half * np.sign(np.sin(theta)) * np.abs(np.sin(theta)) ** (2.0 / e)
        xs = -np.concatenate([[r_body - 0.012], cx, [r_body - 0.012]])
        zs = np.concatenate([[z_hi], cz, [z_lo]])
        path = np.stack([xs, np.zeros_like(xs), zs], axis=1)
        across = np.tile([0.0, 1.0, 0.0], (len(xs), 1))
    else:  # top arch handle across y, over the lid
        rho = r_open + 0.4 * (r_body - r_open)
        z_end = _profile_z(profile, min(rho + 0.012, r_body)) - 0.012
        rise = height + lid_h + h_knob + rng.uniform(0.025, 0.05) - z_end
        t = np.linspace(0.0, np.pi, 33)
        ys = -rho * np.cos(t)
        zs = z_end + rise * np.sin(t) ** rng.uniform(0.5, 0.9)
        path = np.stack([np.zeros_like(ys), ys, zs], axis=1)
        across = np.tile([1.0, 0.0, 0.0], (len(ys), 1))
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    in_plane = np.cross(across, tangent)
    parts.append(tube(path, in_plane, across, np.full(len(path), a), np.full(len(path), b)))
    # spout on +x: from inside the body out and up, tapering
    z0 = height * rng.uniform(0.25, 0.45)
    r0 = rng.uniform(0.01, 0.016)
    r1 = rng.uniform(0.005, 0.008)
    length = rng.uniform(0.05, 0.10)
    angle = np.deg2rad(rng.uniform(30.0, 60.0))
    start = np.array([r_base * 0.5, 0.0, z0])
    exit_x = r_body + 0.5 * length * np.cos(angle)
    tip = np.array([exit_x + 0.5 * length * np.cos(angle), 0.0, z0 + length * np.sin(angle)])
    mid = np.array([r_body, 0.0, z0 + 0.25 * length * np.sin(angle)])
    s = np.linspace(0.0, 1.0, 16)[:, None]
    path = (1 - s) ** 2 * start + 2 * s * (1 - s) * mid + s**2 * tip
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    across = np.tile([0.0, 1.0, 0.0], (len(path), 1))
    radius = np.where(s[:, 0] < 0.4, r0, r0 + (r1 - r0) * (s[:, 0] - 0.4) / 0.6)
    parts.append(tube(path, np.cross(across, tangent), across, radius, radius, sides=20))
    return parts


def _toy(rng: np.random.Generator) -> list[Part]:
    a, b, c = rng.uniform(0.03, 0.07), rng.uniform(0.018, 0.04), rng.uniform(0.018, 0.035)
    r_limb = rng.uniform(0.005, 0.012)
    r_head = rng.uniform(0.6, 1.0) * max(b, c) * 0.9
    parts = []
    if rng.random() < 0.6:  # four legs and a tail, lying along x
        parts.append(ellipsoid(a, b, c))
        leg = rng.uniform(0.02, 0.05)
        for sx in (-1, 1):
            for sy in (-1, 1):
                top = np.array([sx * 0.6 * a, sy * 0.5 * b, -0.3 * c])
                foot = (
                    top + np.array([sx * rng.uniform(0, 0.3), sy * rng.uniform(0, 0.3), -1.0]) * leg
                )
                parts.append(capsule_between(top, foot, r_limb))
        head = np.array([a + 0.5 * r_head, 0.0, 0.6 * c + 0.3 * r_head])
        parts.append(translated(ellipsoid(r_head, 0.9 * r_head, 0.9 * r_head), head))
        tail_dir = np.array([-1.0, 0.0, rng.uniform(0.2, 1.0)])
        tail_dir /= np.linalg.norm(tail_dir)
        tail0 = np.array([-0.8 * a, 0.0, 0.2 * c])
        parts.append(
            capsule_between(tail0, tail0 + tail_dir * rng.uniform(0.02, 0.06), 0.7 * r_limb)
        )
    else:  # upright: two legs, two arms out to the sides, head on top
        parts.append(ellipsoid(b, c, a))
        leg = rng.uniform(0.02, 0.05)
        for sy in (-1, 1):
            hip = np.array([0.0, sy * 0.5 * c, -0.7 * a])
            parts.append(
                capsule_between(
                    hip, hip + np.array([rng.uniform(-0.3, 0.3), sy * 0.2, -1.0]) * leg, r_limb
                )
            )
            shoulder = np.array([0.0, sy * 0.6 * c, 0.4 * a])
            arm = np.array([rng.uniform(-0.5, 0.5), sy * 1.0, rng.uniform(-0.8, 0.5)])
            arm *= rng.uniform(0.025, 0.05) / np.linalg.norm(arm)
            parts.append(capsule_between(shoulder, shoulder + arm, 0.85 * r_limb))
        parts.append(translated(ellipsoid(r_head, r_head, 0.95 * r_head), (0, 0, a + 0.7 * r_head)))
    return parts


NOVEL_GENERATORS: dict[str, Generator] = {
    "bin": _bin,
    "csg": _csg,
    "kettle": _kettle,
    "prism": _prism_family,
    "superquadric": _superquadric,
    "toy": _toy,
}


def generate_novel_object(category: str, seed: int) -> trimesh.Trimesh:
    """A watertight mesh of object `seed` of a novel `category` (as `families.generate_object`:
    metres, origin at the bounding-box centre, +z up)."""
    return generate_with(NOVEL_GENERATORS, category, seed)[0]


def generate_novel_object_parts(
    category: str, seed: int, tolerance: float = PIECE_TOLERANCE
) -> tuple[trimesh.Trimesh, list[trimesh.Trimesh]]:
    """`generate_novel_object`'s mesh and convex pieces whose union is the same solid (within
    `tolerance` where a revolved or swept part is merged; exact elsewhere)."""
    mesh, parts = generate_with(NOVEL_GENERATORS, category, seed)
    return mesh, convex_pieces(parts, tolerance)
