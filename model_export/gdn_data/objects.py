"""Procedural watertight objects for the ten CAT10 categories, and the `random_urdfs` category.

Every mesh is in metres, in its object frame: the origin is the centre of the mesh's axis-aligned
bounding box and +z is up in the object's natural resting pose on a table (bottles, cups, bowls,
mugs, caps and shampoo stand upright; books, phones, hammers and scissors lie flat). Meshes are
built without booleans (manifold3d is not installed): each part is a single watertight solid (a
revolved (r, z) profile, a swept tube, or a convex hull) and a multi-part object is the
concatenation of its parts. Parts overlap where they join (a mug's handle ends sit inside the wall,
a hammer's handle runs into the head), so the union is watertight with consistent outward winding,
but `mesh.volume` counts the overlaps twice and the overlapping faces lie inside the solid. That is
fine for rendering (rays hit the outer surface first) and for physics (each part is a closed solid).

Open containers (cup, bowl, mug, the cap's crown) are thin shells: one closed profile with an outer
wall, a rounded rim and an inner wall, revolved, so the cavity is open at the rim.

For physics, whose bodies collide as unions of convex pieces, `generate_object_parts` and
`load_convex_parts` cut each part along its own construction: horizontal bands of a revolved
profile (whole where they reach the axis, angular wedges of a wall elsewhere), runs of a tube's
segments, blocks of a slab's cells; convex parts stay whole. Bands, segments and cells merge, and
wedges widen, only while the union stays within `PIECE_TOLERANCE` (0.5 mm) of the solid, where
V-HACD's voxels thicken thin walls by millimetres.

Real-world parameter ranges sampled per category (metres; "U" = uniform, D = diameter):

=========  ===================================================================================
category   parameters
=========  ===================================================================================
book       height 0.15-0.30 (x), width 0.62-0.80 x height (y), thickness 0.015-0.05 (z);
           paperback (one rounded box) or hardcover (2-3 mm boards, 2-4 mm overhang, round spine)
bottle     height 0.18-0.33, body D 0.055-0.09, neck D 0.022-0.032, neck 0.02-0.09 long,
           shoulder round / conical / S-shaped, screw cap 12-22 mm or foil capsule 25-40 mm,
           optional waist
bowl       rim D 0.11-0.22, height 0.30-0.50 x D (0.04-0.10), wall 3-6 mm, optional foot ring
cap        crown 0.18-0.21 long, 0.82-0.92 x long wide, 0.085-0.115 high, wall 2-4 mm;
           brim 0.06-0.085 beyond the crown, 3-6 mm thick, drooping 0-15 mm; top button
cellphone  width 0.06-0.078 (y), length 1.9-2.2 x width (x), thickness 7-11 mm (z), plan corner
           radius 6-12 mm, optional camera bump 0.8-2 mm
cup        rim D 0.06-0.095, height 0.06-0.13; paper (wall 1.5-2.5 mm, bottom/rim D 0.62-0.80,
           rolled lip) or tumbler (wall 2.5-5 mm, bottom/rim D 0.75-0.97, base 5-15 mm)
hammer     length 0.25-0.36 (x), head 0.095-0.135 long (y); claw, ball-peen or mallet head
           (mallet D 0.04-0.06); oval handle 22-32 x 14-26 mm before its grip swell
mug        body D 0.07-0.095, height 0.08-0.115, wall 3-6 mm; D-shaped handle reaching
           22-40 mm from the body, oval tube 8-13 mm thick
scissors   length 0.13-0.25 (x), blades 0.5-0.6 x length, blade 1.5-2.5 mm thick; two finger rings
           (hole D 18-28 mm), handles 4-7 mm thick; opened 0-20 degrees
shampoo    height 0.14-0.25, width 0.055-0.09 (x), depth 0.40-0.65 x width, 0.03-0.055 (y);
           flip cap on top (D 24-40 mm) or "tottle" standing on a wide oval cap
=========  ===================================================================================

`EXTENT_RANGES` gives the resulting bounding-box extents per axis, which the tests check.

Every object has a part the Panda's 8 cm opening can close on: `graspable_width_ok` looks for
antipodal surface point pairs narrower than 7.5 cm (see there).

The 11th category, "random", is a deterministic subset of `pybullet_data/random_urdfs` (1000
objects, each a set of 1-127 touching or overlapping convex parts in one .obj).
`load_random_urdf_mesh` applies the URDF's mesh scale, keeps each convex part as its own watertight
solid, rescales to a grasp-plausible size (largest extent 5-20 cm, smallest at most 7.5 cm) and
rejects objects that are not closed, have a piece floating apart from the rest, are degenerate
(thinner than 5 mm) or are not graspable.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import os
import xml.etree.ElementTree as ET
import zlib
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import trimesh

CATEGORIES = (
    "book",
    "bottle",
    "bowl",
    "cap",
    "cellphone",
    "cup",
    "hammer",
    "mug",
    "scissors",
    "shampoo",
)
RANDOM_CATEGORY = "random"

# Panda's maximum opening, and the width a graspable part must stay under (5 mm of clearance).
PANDA_MAX_WIDTH = 0.08
GRASP_WIDTH_LIMIT = 0.075

# Bounding-box extents (x, y, z) in metres that the generators stay within, per category.
EXTENT_RANGES: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "book": ((0.15, 0.30), (0.093, 0.24), (0.015, 0.05)),
    "bottle": ((0.055, 0.09), (0.055, 0.09), (0.18, 0.33)),
    "bowl": ((0.11, 0.22), (0.11, 0.22), (0.04, 0.10)),
    "cap": ((0.24, 0.30), (0.15, 0.21), (0.085, 0.135)),
    "cellphone": ((0.114, 0.172), (0.06, 0.078), (0.007, 0.013)),
    "cup": ((0.06, 0.095), (0.06, 0.095), (0.06, 0.13)),
    "hammer": ((0.25, 0.36), (0.095, 0.135), (0.02, 0.06)),
    "mug": ((0.095, 0.14), (0.07, 0.095), (0.078, 0.117)),
    "scissors": ((0.12, 0.25), (0.06, 0.12), (0.005, 0.01)),
    "shampoo": ((0.055, 0.09), (0.03, 0.055), (0.14, 0.25)),
}

# Plausibility limits applied to random_urdfs objects after the URDF's own scale.
RANDOM_MAX_EXTENT_RANGE = (0.05, 0.20)
RANDOM_MIN_EXTENT_MAX = GRASP_WIDTH_LIMIT
RANDOM_MIN_EXTENT_FLOOR = 0.005

_SECTIONS = 64

# How far (m) the union of an object's convex pieces may stray from its solid (see
# `generate_object_parts`): a third of the grasp sampler's 1.5 mm clearance, so a cleared grasp
# does not become a collision. Halving it about doubles the pieces of a wide bowl or a cap
# (~240 and ~390 at 0.5 mm, which slow PyBullet to ~55 ms a grasp against ~35 ms for a cup).
PIECE_TOLERANCE = 0.0005


# ---------------------------------------------------------------------------------------------
# Geometry helpers


def _outward(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Flip a closed part whose faces point inwards (a reversed profile or a mirror)."""
    if mesh.volume < 0:
        mesh.invert()
    return mesh


@dataclasses.dataclass
class _Part:
    """One watertight solid of an object, and the recipe of its convex decomposition.

    mesh: the solid where it sits in the object.
    pieces: tolerance (m, construction frame) -> point sets (k, 3), in the frame the solid was
    built in, whose convex hulls make up the solid; run only when the pieces are asked for.
    transform: (4, 4) from the construction frame to where `mesh` is now; every move of the
    mesh goes through `_transformed`, which moves both.
    """

    mesh: trimesh.Trimesh
    pieces: Callable[[float], list[np.ndarray]]
    transform: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))

    def convex_points(self, tolerance: float) -> list[np.ndarray]:
        """Point sets (k, 3) in the object frame, whose hulls match the solid within
        `tolerance` (m) there: a stretching transform gets a finer split."""
        stretch = float(np.linalg.norm(self.transform[:3, :3], 2))
        return [
            trimesh.transform_points(points, self.transform)
            for points in self.pieces(tolerance / stretch)
        ]


def _convex(mesh: trimesh.Trimesh) -> _Part:
    """A part that is convex already: its own single piece."""
    points = np.array(mesh.vertices)
    return _Part(mesh, lambda tolerance: [points])


def _transformed(part: _Part, matrix: np.ndarray) -> _Part:
    part.mesh.apply_transform(matrix)
    part.transform = matrix @ part.transform
    return part


def _assemble(parts: Sequence[_Part]) -> tuple[trimesh.Trimesh, list[_Part]]:
    """Concatenate watertight parts and move the origin to the bounding-box centre, parts too."""
    for part in parts:
        if not part.mesh.is_watertight or not part.mesh.is_winding_consistent:
            raise RuntimeError("generator produced a part that is not a closed oriented surface")
    mesh = trimesh.util.concatenate([_outward(p.mesh) for p in parts])
    shift = np.eye(4)
    shift[:3, 3] = -mesh.bounds.mean(axis=0)
    mesh.apply_transform(shift)
    return mesh, [_transformed(part, shift) for part in parts]


def _revolve(profile: np.ndarray, sections: int = _SECTIONS) -> _Part:
    """Solid of revolution about +z of an (r, z) polyline (n, 2) that starts and ends on the axis
    (or is a closed loop off the axis)."""
    profile = np.asarray(profile, dtype=float)
    # Points a few microns apart (an offset curve crossing its floor next to a sample) give
    # sliver triangles that break the closed surface: keep the ends, drop the second of a pair.
    keep = np.r_[True, np.linalg.norm(np.diff(profile, axis=0), axis=1) > 1e-5]
    if not keep[-1]:
        keep[np.nonzero(keep)[0][-1]] = False
        keep[-1] = True
    kept = profile[keep]
    mesh = _outward(trimesh.creation.revolve(kept, sections=sections))
    return _Part(mesh, lambda tolerance: _revolved_pieces(kept, sections, tolerance))


def _torus(major: float, minor: float, major_sections: int, minor_sections: int) -> _Part:
    """trimesh's torus about +z: the revolved circle of `minor_sections` points."""
    mesh = trimesh.creation.torus(major, minor, major_sections, minor_sections)
    phi = np.linspace(0.0, 2 * np.pi, minor_sections + 1)
    loop = np.stack([major + minor * np.cos(phi), minor * np.sin(phi)], axis=1)
    return _Part(mesh, lambda tolerance: _revolved_pieces(loop, major_sections, tolerance))


def _arc(centre: Sequence[float], radius: float, a0: float, a1: float, n: int) -> np.ndarray:
    """(n, 2) points on a circle from angle a0 to a1 (radians)."""
    a = np.linspace(a0, a1, n)
    return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)], axis=1)


def _superellipse_quarter(
    start: Sequence[float], end: Sequence[float], exponent: float, n: int, horizontal_first: bool
) -> np.ndarray:
    """(n, 2) quarter superellipse from `start` to `end`: leaves `start` horizontally and arrives
    at `end` vertically when `horizontal_first`, else the other way round. exponent 2 is an
    ellipse, 1 a straight line, larger values square it off."""
    phi = np.linspace(0.0, np.pi / 2, n)
    s = np.sin(phi) ** (2.0 / exponent)
    c = 1.0 - np.cos(phi) ** (2.0 / exponent)
    (r0, z0), (r1, z1) = start, end
    if horizontal_first:
        return np.stack([r0 + (r1 - r0) * s, z0 + (z1 - z0) * c], axis=1)
    return np.stack([r0 + (r1 - r0) * c, z0 + (z1 - z0) * s], axis=1)


def _shell_profile(outer: np.ndarray, wall: float, bottom: float) -> np.ndarray:
    """Closed (r, z) profile of a thin-walled container open at the top.

    outer: (n, 2) outer surface from the axis at the base (r = 0) up to the rim, rising.
    The inner surface is `outer` offset inwards by `wall`, its floor `bottom` above the base, and a
    half-round rim joins the two, so revolving the result gives a watertight open shell.
    """
    outer = np.asarray(outer, dtype=float)
    if outer.ndim != 2 or outer.shape[1] != 2 or outer[0, 0] != 0.0:
        raise ValueError(f"outer must be (n, 2) starting on the axis, got {outer.shape}")
    tangent = np.gradient(outer, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal_in = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    inner = outer + wall * normal_in
    floor = outer[0, 1] + bottom
    below = np.nonzero(inner[:, 1] <= floor)[0]
    if len(below):
        k = below[-1] + 1
        a, b = inner[k - 1], inner[k]
        crossing = a + (b - a) * (floor - a[1]) / (b[1] - a[1])
        rest = np.vstack([crossing, inner[k:]])
    else:
        floor, rest = inner[0, 1], inner[1:]
    # points the offset pushed onto (or across) the axis would make degenerate triangles
    inner = np.vstack([[0.0, floor], rest[rest[:, 0] > 1e-6]])
    centre = 0.5 * (outer[-1] + inner[-1])
    across = inner[-1] - outer[-1]
    radius = 0.5 * np.linalg.norm(across)
    across /= 2 * radius
    theta = np.linspace(0.0, np.pi, 9)[1:-1, None]
    rim = centre - radius * np.cos(theta) * across + radius * np.sin(theta) * tangent[-1]
    return np.vstack([outer, rim, inner[::-1]])


def _tube(
    path: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    exponent: float | np.ndarray = 2.0,
    sides: int = 24,
) -> _Part:
    """Closed tube through `path` (n, 3) with superellipse sections of half-sizes `a` (n,) along
    `u` (n, 3) and `b` (n,) along `v` (n, 3), capped flat at both ends. exponent (scalar or (n,)):
    2 is an ellipse, larger values a rounded rectangle."""
    path = np.asarray(path, dtype=float)
    n = len(path)
    if path.shape != (n, 3) or np.shape(u) != (n, 3) or np.shape(v) != (n, 3):
        raise ValueError(f"path, u, v must be (n, 3), got {path.shape}, {np.shape(u)}")
    phi = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    e = np.broadcast_to(np.asarray(exponent, dtype=float), (n,))[:, None]
    cs = np.sign(np.cos(phi)) * np.abs(np.cos(phi)) ** (2.0 / e)
    sn = np.sign(np.sin(phi)) * np.abs(np.sin(phi)) ** (2.0 / e)
    rings = (
        path[:, None, :]
        + (np.asarray(a)[:, None] * cs)[..., None] * np.asarray(u)[:, None, :]
        + (np.asarray(b)[:, None] * sn)[..., None] * np.asarray(v)[:, None, :]
    )
    vertices = np.vstack([rings.reshape(-1, 3), path[0], path[-1]])
    i = np.arange(n - 1)[:, None] * sides
    j = np.arange(sides)[None, :]
    j1 = (j + 1) % sides
    quads_a = np.stack([i + j, i + j1, i + sides + j1], axis=-1).reshape(-1, 3)
    quads_b = np.stack([i + j, i + sides + j1, i + sides + j], axis=-1).reshape(-1, 3)
    start, end = n * sides, n * sides + 1
    cap0 = np.stack([np.full(sides, start), j1[0], j[0]], axis=-1)
    cap1 = np.stack([np.full(sides, end), (n - 1) * sides + j[0], (n - 1) * sides + j1[0]], axis=-1)
    faces = np.vstack([quads_a, quads_b, cap0, cap1])
    mesh = _outward(trimesh.Trimesh(vertices, faces, process=True))
    return _Part(mesh, lambda tolerance: _tube_pieces(rings, tolerance))


def _rounded_box(
    extents: Sequence[float], corner_radius: float, edge_radius: float, n_corner: int = 8
) -> _Part:
    """Convex box with plan corners of `corner_radius` (vertical edges) and top/bottom edges of
    `edge_radius`: the convex hull of rounded-rectangle outlines stacked along z."""
    hx, hy, hz = 0.5 * np.asarray(extents, dtype=float)
    rc = min(corner_radius, hx, hy)
    re = min(edge_radius, rc, hz)
    alpha = np.linspace(0.0, np.pi / 2, n_corner)
    psi = np.linspace(-np.pi / 2, np.pi / 2, 2 * n_corner + 1)
    points = []
    # corners counter-clockwise from +x+y, each sweeping its own quarter turn
    for quadrant, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
        cx, cy = sx * (hx - rc), sy * (hy - rc)
        ang = alpha + quadrant * np.pi / 2
        rho = (rc - re) + re * np.cos(psi)
        z = np.sign(psi) * (hz - re) + re * np.sin(psi)
        x = cx + rho[:, None] * np.cos(ang)[None, :]
        y = cy + rho[:, None] * np.sin(ang)[None, :]
        points.append(
            np.stack([x, y, np.broadcast_to(z[:, None], x.shape)], axis=-1).reshape(-1, 3)
        )
    return _convex(trimesh.convex.convex_hull(np.vstack(points)))


def _scaled(part: _Part, sx: float, sy: float, sz: float) -> _Part:
    _transformed(part, np.diag([sx, sy, sz, 1.0]))
    _outward(part.mesh)
    return part


def _translated(part: _Part, offset: Sequence[float]) -> _Part:
    matrix = np.eye(4)
    matrix[:3, 3] = offset
    return _transformed(part, matrix)


def _rotated(part: _Part, angle: float, axis: Sequence[float]) -> _Part:
    return _transformed(part, trimesh.transformations.rotation_matrix(angle, axis))


# ---------------------------------------------------------------------------------------------
# Convex decomposition: each part's pieces follow its construction (a revolved profile, a swept
# tube, a slab), so they are exact up to merges and angular splits bounded by a tolerance.


def _hull_depth(points: np.ndarray, probes: np.ndarray | None = None) -> float:
    """How deep the deepest of `probes` (default: `points` (k, d)) lies inside the convex hull
    of `points` (0 when all are on its boundary). For points on a solid's surface this is how
    far the hull bridges a concavity of the solid: it sticks out by about as much over the
    point, as long as the solid is thicker than that there."""
    from scipy.spatial import ConvexHull

    probes = points if probes is None else probes
    equations = ConvexHull(points).equations
    inside = -(probes @ equations[:, :-1].T + equations[:, -1])
    return float(inside.min(axis=1).max())


def _greedy_runs(n: int, fits: Callable[[int, int], bool]) -> list[tuple[int, int]]:
    """Cut items 0..n-1 into consecutive runs [i, j), each grown while `fits(i, j)`."""
    runs, start = [], 0
    for end in range(1, n):
        if not fits(start, end + 1):
            runs.append((start, end))
            start = end
    return [*runs, (start, n)]


def _profile_bands(profile: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal slices of the region a closed (r, z) profile (n, 2) encloses, with the axis
    closing an open profile: trapezoids (b, 4, 2) (lo, z0), (hi, z0), (hi, z1), (lo, z1) between
    consecutive vertex heights, and whether each one reaches the axis (b,).

    Raises ValueError where a height cuts the region into more than one interval.
    """
    closed = np.array_equal(profile[0], profile[-1])
    loop = profile if closed else np.vstack([profile, profile[:1]])
    a, b = loop[:-1], loop[1:]
    z_min, z_max = np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1])
    levels = np.unique(loop[:, 1])
    bands, on_axis = [], []
    for z0, z1 in itertools.pairwise(levels):
        # thinner bands come from rounding (an offset curve meeting its floor): skip them
        if z1 - z0 < 1e-9:
            continue
        sides = np.nonzero((z_min <= z0) & (z_max >= z1) & (z_max > z_min))[0]
        if len(sides) != 2:
            raise ValueError(f"profile slice at z = {z0:.6f} is not one interval")
        t = (np.array([[z0], [z1]]) - a[sides, 1]) / (b[sides, 1] - a[sides, 1])
        r = a[sides, 0] + t * (b[sides, 0] - a[sides, 0])  # (2 heights, 2 sides)
        (lo0, hi0), (lo1, hi1) = r if r[:, 0].sum() < r[:, 1].sum() else r[:, ::-1]
        bands.append([[lo0, z0], [hi0, z0], [hi1, z1], [lo1, z1]])
        on_axis.append(max(lo0, lo1) <= 1e-12)
    return np.array(bands), np.array(on_axis)


def _wedge_count(radius: float, tolerance: float, sections: int) -> int:
    """Angular wedges for a revolved piece reaching out to `radius`: a chord across 2 pi / n,
    its ends pushed out by 2 / (1 + cos(pi / n)), strays r tan^2(pi / 2n) either side of the
    circle. Past the mesh's own `sections` nothing is gained."""
    if tolerance <= 0.0:
        return sections
    if radius <= tolerance:
        return 3
    n = int(np.ceil(np.pi / (2.0 * np.arctan(np.sqrt(tolerance / radius)))))
    return int(np.clip(n, 3, sections))


def _ring_points(profile: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """(r, z) points (k, 2) revolved to each angle of `theta` (m,): (k m, 3), axis points once."""
    off = profile[profile[:, 0] > 0.0]
    xyz = np.stack(
        [
            off[:, None, 0] * np.cos(theta)[None],
            off[:, None, 0] * np.sin(theta)[None],
            np.broadcast_to(off[:, None, 1], (len(off), len(theta))),
        ],
        axis=-1,
    ).reshape(-1, 3)
    axis = profile[profile[:, 0] <= 0.0]
    return np.vstack([xyz, np.column_stack([np.zeros((len(axis), 2)), axis[:, 1]])])


def _revolved_pieces(profile: np.ndarray, sections: int, tolerance: float) -> list[np.ndarray]:
    """Convex pieces of `trimesh.creation.revolve(profile, sections=sections)`.

    The enclosed region is cut into horizontal trapezoids, and consecutive ones are merged while
    their hull strays under tolerance / 2 (a bottle's body and shoulder, a cup's straight wall
    and rim). A run reaching the axis revolves into one convex solid (a floor, a bottle's neck),
    exact on the mesh's own sections. Any other run (a wall) is cut into wedges, each the hull of
    the run's outline at two angles; their number keeps the chords within tolerance / 2 at the
    run's largest radius. At tolerance 0 the pieces are exact: the mesh's bands and sections.
    """
    from scipy.spatial import ConvexHull

    bands, on_axis = _profile_bands(profile)
    half = 0.5 * tolerance

    def fits(i: int, j: int) -> bool:
        return bool(on_axis[i] == on_axis[j - 1]) and _hull_depth(bands[i:j].reshape(-1, 2)) <= half

    pieces = []
    for i, j in _greedy_runs(len(bands), fits):
        points = bands[i:j].reshape(-1, 2)
        outline = points[ConvexHull(points).vertices]
        if on_axis[i]:
            pieces.append(_ring_points(outline, 2 * np.pi * np.arange(sections) / sections))
            continue
        n = _wedge_count(outline[:, 0].max(), half, sections)
        pushed = outline * [1.0 if n == sections else 2.0 / (1.0 + np.cos(np.pi / n)), 1.0]
        edges = 2 * np.pi * np.arange(n + 1) / n
        pieces.extend(_ring_points(pushed, edges[k : k + 2]) for k in range(n))
    return pieces


def _tube_pieces(rings: np.ndarray, tolerance: float) -> list[np.ndarray]:
    """Convex pieces of a tube through `rings` (n, sides, 3): runs of consecutive segments, each
    the hull of its rings, grown while the hull strays under `tolerance` (bends and waists end a
    run, straight stretches make one)."""

    def fits(i: int, j: int) -> bool:
        return _hull_depth(rings[i : j + 1].reshape(-1, 3)) <= tolerance

    return [rings[i : j + 1].reshape(-1, 3) for i, j in _greedy_runs(len(rings) - 1, fits)]


def _slab_pieces(top: np.ndarray, bottom: np.ndarray, tolerance: float) -> list[np.ndarray]:
    """Convex pieces of a slab between grids `top` and `bottom` (k, m, 3), `bottom` straight
    under `top`: blocks of grid cells, first bands of rows, then runs of columns in each band.

    A block's hull strays from the slab in plan, where it bridges a curved edge of the block,
    or up and down, where it bridges a sagging top or bottom. The slab is thin, so depth inside
    the 3D hull would miss both (the points stay on its top and bottom faces): each is measured
    on its own, and a block is kept while both stay within `tolerance`.
    """
    from scipy.spatial import ConvexHull

    def block(i0: int, i1: int, j0: int, j1: int) -> np.ndarray:
        rows, cols = slice(i0, i1 + 1), slice(j0, j1 + 1)
        return np.vstack([top[rows, cols].reshape(-1, 3), bottom[rows, cols].reshape(-1, 3)])

    def fits(i0: int, i1: int, j0: int, j1: int) -> bool:
        points = block(i0, i1, j0, j1)
        upper, lower = np.split(points, 2)
        equations = ConvexHull(points).equations
        normal, offset = equations[:, :3], equations[:, 3]
        # height of each face's plane over each grid point; the hull's top is the lowest of the
        # upward faces', its bottom the highest of the downward faces'
        with np.errstate(divide="ignore", invalid="ignore"):
            height = -(upper[:, :2] @ normal[:, :2].T + offset) / normal[:, 2]
        ceiling = height[:, normal[:, 2] > 1e-9].min(axis=1)
        floor = height[:, normal[:, 2] < -1e-9].max(axis=1)
        vertical = max(np.max(ceiling - upper[:, 2]), np.max(lower[:, 2] - floor))
        plan = upper[:, :2].reshape(i1 - i0 + 1, j1 - j0 + 1, 2)
        outline = np.ones(plan.shape[:2], dtype=bool)
        outline[1:-1, 1:-1] = False
        return vertical <= tolerance and _hull_depth(upper[:, :2], plan[outline]) <= tolerance

    k, m = top.shape[:2]
    pieces = []
    for i0, i1 in _greedy_runs(k - 1, lambda i, j: all(fits(i, j, c, c + 1) for c in range(m - 1))):
        for j0, j1 in _greedy_runs(m - 1, lambda a, b, i0=i0, i1=i1: fits(i0, i1, a, b)):
            pieces.append(block(i0, i1, j0, j1))
    return pieces


# ---------------------------------------------------------------------------------------------
# Category generators: each takes its own RNG and returns the parts of one object.


def _book(rng: np.random.Generator) -> list[_Part]:
    length = rng.uniform(0.15, 0.30)
    width = length * rng.uniform(0.62, 0.80)
    thick = rng.uniform(0.015, 0.05)
    if rng.random() < 0.5:
        r = rng.uniform(0.001, 0.003)
        return [_rounded_box((length, width, thick), r, r)]
    board = rng.uniform(0.002, 0.003)
    overhang = rng.uniform(0.002, 0.004)
    spine = rng.uniform(0.002, 0.004)
    parts = [
        _translated(
            _rounded_box((length, width, board), 0.002, 0.001), (0, 0, s * (thick - board) / 2)
        )
        for s in (-1, 1)
    ]
    x = np.linspace(-length / 2, length / 2, 2)
    _, ey, ez = np.eye(3)
    parts.append(
        _tube(
            np.stack([x, np.full(2, -width / 2 + spine), np.zeros(2)], axis=1),
            np.tile(ey, (2, 1)),
            np.tile(ez, (2, 1)),
            np.full(2, spine),
            np.full(2, thick / 2),
            sides=32,
        )
    )
    pages = (length - 2 * overhang, width - spine - overhang, thick - 2 * board + 0.0004)
    parts.append(_translated(_rounded_box(pages, 0.001, 0.0005), (0, (spine - overhang) / 2, 0)))
    return parts


def _cellphone(rng: np.random.Generator) -> list[_Part]:
    width = rng.uniform(0.06, 0.078)
    length = width * rng.uniform(1.9, 2.2)
    thick = rng.uniform(0.007, 0.011)
    corner = rng.uniform(0.006, 0.012)
    parts = [_rounded_box((length, width, thick), corner, thick / 2 * rng.uniform(0.5, 1.0))]
    if rng.random() < 0.7:
        bump_h = rng.uniform(0.0008, 0.002)
        bx, by = rng.uniform(0.02, 0.04), rng.uniform(0.02, 0.035)
        margin = rng.uniform(0.006, 0.012)
        bump = _rounded_box((bx, by, bump_h + 0.001), 0.006, 0.0005)
        centre = (
            length / 2 - margin - bx / 2,
            width / 2 - margin - by / 2,
            -thick / 2 - bump_h / 2 + 0.0005,
        )
        parts.append(_translated(bump, centre))
    return parts


def _bottle(rng: np.random.Generator) -> list[_Part]:
    height = rng.uniform(0.18, 0.33)
    r_body = rng.uniform(0.055, 0.09) / 2
    r_neck = rng.uniform(0.022, 0.032) / 2
    foil = rng.random() < 0.3
    cap_h = rng.uniform(0.025, 0.04) if foil else rng.uniform(0.012, 0.022)
    r_cap = r_neck + (rng.uniform(0.0003, 0.0008) if foil else rng.uniform(0.001, 0.002))
    neck_len = rng.uniform(0.02, 0.09)
    shoulder_len = np.clip((r_body - r_neck) * rng.uniform(0.8, 2.5), 0.02, 0.09)
    budget = 0.6 * height - cap_h
    if neck_len + shoulder_len > budget:
        shrink = budget / (neck_len + shoulder_len)
        neck_len, shoulder_len = neck_len * shrink, shoulder_len * shrink
    z_shoulder = height - cap_h - neck_len - shoulder_len
    z_cap = height - cap_h
    fillet = rng.uniform(0.003, 0.01)
    body_z = np.linspace(fillet, z_shoulder, 24)
    body_r = np.full_like(body_z, r_body)
    if rng.random() < 0.3:
        centre = rng.uniform(0.35, 0.65) * z_shoulder
        body_r -= (
            r_body
            * rng.uniform(0.03, 0.08)
            * np.exp(-(((body_z - centre) / (0.12 * z_shoulder)) ** 2))
        )
    style = rng.integers(3)
    u = np.linspace(0.0, 1.0, 24)[1:]
    if style == 0:  # round shoulder
        e = rng.uniform(1.6, 3.0)
        g = (1.0 - u**e) ** (1.0 / e)
    elif style == 1:  # conical
        g = 1.0 - u
    else:  # S-shaped (wine bottle)
        g = 0.5 * (1.0 + np.cos(np.pi * u))
    shoulder = np.stack([r_neck + (r_body - r_neck) * g, z_shoulder + shoulder_len * u], axis=1)
    neck = np.array([[r_neck, z_cap]])
    top = 0.0015
    cap = np.vstack(
        [
            [r_cap, z_cap],
            [r_cap, height - top],
            _arc((r_cap - top, height - top), top, 0, np.pi / 2, 4)[1:],
        ]
    )
    profile = np.vstack(
        [
            [[0.0, 0.0]],
            _arc((r_body - fillet, fillet), fillet, -np.pi / 2, 0.0, 8)[:-1],
            np.stack([body_r, body_z], axis=1),
            shoulder,
            neck,
            cap,
            [[0.0, height]],
        ]
    )
    return [_revolve(profile)]


def _cup_outer(
    r_bottom: float, r_top: float, z_top: float, fillet: float, n: int = 12
) -> np.ndarray:
    """Outer surface (r, z) of a straight-walled cup from the axis to the rim: flat base, a
    fillet ending vertical at (r_bottom, fillet), a straight wall to (r_top, z_top)."""
    arc = _arc((r_bottom - fillet, fillet), fillet, -np.pi / 2, 0.0, 8)
    u = np.linspace(0.0, 1.0, n)[1:, None]
    wall = arc[-1] + u * (np.array([r_top, z_top]) - arc[-1])
    return np.vstack([[[0.0, 0.0]], arc, wall])


def _cup(rng: np.random.Generator) -> list[_Part]:
    d_top = rng.uniform(0.06, 0.095)
    height = rng.uniform(0.06, 0.13)
    if rng.random() < 0.4:  # paper cup: thin wall, strong taper, rolled lip
        wall = rng.uniform(0.0015, 0.0025)
        lip = rng.uniform(0.0012, 0.002)
        bottom = rng.uniform(0.003, 0.006)
        taper = rng.uniform(0.62, 0.80)
    else:  # tumbler: thicker wall, heavy base
        wall = rng.uniform(0.0025, 0.005)
        lip = 0.0
        bottom = rng.uniform(0.005, 0.015)
        taper = rng.uniform(0.75, 0.97)
    r_top = d_top / 2 - lip + (wall / 2 if lip else 0.0)
    z_wall = height - lip - wall / 2
    outer = _cup_outer(r_top * taper, r_top, z_wall, rng.uniform(1.5, 3.0) * wall)
    parts = [_revolve(_shell_profile(outer, wall, bottom))]
    if lip:
        torus = _torus(r_top - wall / 2, lip, _SECTIONS, 12)
        parts.append(_translated(torus, (0, 0, height - lip)))
    return parts


def _bowl(rng: np.random.Generator) -> list[_Part]:
    radius = rng.uniform(0.11, 0.22) / 2
    height = float(np.clip(2 * radius * rng.uniform(0.3, 0.5), 0.04, 0.10))
    wall = rng.uniform(0.003, 0.006)
    foot = rng.uniform(0.004, 0.009) if rng.random() < 0.6 else 0.0
    r_base = radius * rng.uniform(0.3, 0.5)
    z_rim = height - wall / 2
    curve = _superellipse_quarter(
        (r_base, foot), (radius, z_rim), rng.uniform(1.6, 2.6), 32, horizontal_first=True
    )
    outer = np.vstack([[[0.0, foot]], curve])
    parts = [_revolve(_shell_profile(outer, wall, wall * rng.uniform(1.0, 1.5)))]
    if foot:
        r_out = r_base * rng.uniform(0.8, 1.0)
        r_in = r_out - rng.uniform(0.003, 0.006)
        top = foot + 0.5 * wall
        loop = np.array([[r_in, 0.0], [r_out, 0.0], [r_out, top], [r_in, top], [r_in, 0.0]])
        parts.append(_revolve(loop))
    return parts


def _mug(rng: np.random.Generator) -> list[_Part]:
    radius = rng.uniform(0.07, 0.095) / 2
    height = rng.uniform(0.08, 0.115)
    wall = rng.uniform(0.003, 0.006)
    narrow = radius * rng.uniform(0.85, 1.0)
    r_bottom, r_top = (narrow, radius) if rng.random() < 0.5 else (radius, narrow)
    z_wall = height - wall / 2
    outer = _cup_outer(r_bottom, r_top, z_wall, rng.uniform(1.5, 2.5) * wall)
    parts = [_revolve(_shell_profile(outer, wall, rng.uniform(0.006, 0.01)))]

    def r_at(z: float) -> float:
        return r_bottom + (r_top - r_bottom) * z / z_wall

    z_hi = height - rng.uniform(0.012, 0.02)
    z_lo = rng.uniform(0.012, 0.025)
    half = (z_hi - z_lo) / 2
    reach = rng.uniform(0.022, 0.04)
    a = rng.uniform(0.004, 0.0065)
    # The tube's flat end caps must stay inside the curved wall: limit their half-width so the
    # wall's sag across the cap stays under 0.4 wall thicknesses.
    b = min(a * rng.uniform(1.0, 1.8), np.sqrt(0.8 * wall * min(r_bottom, r_top)))
    x0 = max(r_at(z_hi), r_at(z_lo))
    e = rng.uniform(2.0, 3.0)
    theta = np.linspace(np.pi / 2, -np.pi / 2, 41)
    curve_x = x0 + reach * np.abs(np.cos(theta)) ** (2.0 / e)
    curve_z = (z_hi + z_lo) / 2 + half * np.sign(np.sin(theta)) * np.abs(np.sin(theta)) ** (2.0 / e)
    xs = np.concatenate([[r_at(z_hi) - wall / 2], curve_x, [r_at(z_lo) - wall / 2]])
    zs = np.concatenate([[z_hi], curve_z, [z_lo]])
    path = np.stack([xs, np.zeros_like(xs), zs], axis=1)
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    in_plane = np.stack([-tangent[:, 2], np.zeros(len(xs)), tangent[:, 0]], axis=1)
    across = np.tile([0.0, 1.0, 0.0], (len(xs), 1))
    parts.append(_tube(path, in_plane, across, np.full(len(xs), a), np.full(len(xs), b)))
    return parts


def _interp_keys(s: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Linear interpolation of keyframe columns keys (k, m) (first column the abscissa) at s."""
    return np.stack([np.interp(s, keys[:, 0], keys[:, c]) for c in range(1, keys.shape[1])], axis=1)


def _hammer(rng: np.random.Generator) -> list[_Part]:
    total = rng.uniform(0.25, 0.36)
    head_len = rng.uniform(0.095, 0.135)
    ay = rng.uniform(0.011, 0.016)
    az = ay * rng.uniform(0.65, 0.8)
    kind = rng.integers(3)
    ex, ey, ez = np.eye(3)
    if kind == 0:  # claw hammer: lofted along y from the claw tip to the striking face
        y_face = head_len * rng.uniform(0.45, 0.55)
        y_claw = head_len - y_face
        e_half = ay + rng.uniform(0.003, 0.006)
        eye_ax = rng.uniform(0.012, 0.016)
        eye_az = max(az + 0.002, rng.uniform(0.011, 0.014))
        r_face = rng.uniform(0.012, 0.016)
        face_len = min(rng.uniform(0.025, 0.035), y_face - e_half - 0.004)
        bend = rng.uniform(0.008, 0.02)
        # columns: s (along y), half-size x, half-size z, centre x, exponent
        keys = np.array(
            [
                [-y_claw, 0.002, 0.85 * eye_az, bend, 2.5],
                [-0.5 * (y_claw + e_half), 0.6 * eye_ax, 0.95 * eye_az, 0.25 * bend, 3.0],
                [-e_half, eye_ax, eye_az, 0.0, 4.0],
                [e_half, eye_ax, eye_az, 0.0, 4.0],
                [y_face - face_len, 0.8 * r_face, 0.8 * r_face, 0.0, 2.0],
                [y_face - 0.002, r_face, r_face, 0.0, 2.0],
                [y_face, r_face - 0.0015, r_face - 0.0015, 0.0, 2.0],
            ]
        )
        s = np.unique(np.concatenate([np.linspace(-y_claw, y_face, 60), keys[:, 0]]))
        ax_, az_, cx, e = _interp_keys(s, keys).T
        path = np.stack([cx, s, np.zeros_like(s)], axis=1)
        head = _tube(path, np.tile(ex, (len(s), 1)), np.tile(ez, (len(s), 1)), ax_, az_, e)
    else:
        if kind == 1:  # ball-peen: round face, neck, eye, neck, ball
            r_face = rng.uniform(0.012, 0.016)
            r_eye = max(az + 0.002, rng.uniform(0.011, 0.014))
            r_ball = rng.uniform(0.011, 0.015)
            e_half = ay + rng.uniform(0.003, 0.006)
            y_face = head_len - 2 * r_ball - 0.005 - e_half
            y0 = -(e_half + 0.005 + 2 * r_ball)
            ball = _arc((0.0, y0 + r_ball), r_ball, -np.pi / 2, np.pi / 3, 10)
            profile = np.vstack(
                [
                    [[0.0, y0]],
                    ball[1:],
                    [[0.8 * r_eye, -e_half - 0.002], [r_eye, -e_half], [r_eye, e_half]],
                    [[0.8 * r_face, e_half + 0.006], [r_face, y_face - 0.002]],
                    [[r_face - 0.0015, y_face], [0.0, y_face]],
                ]
            )
        else:  # mallet: chamfered cylinder
            r_m = rng.uniform(0.02, 0.03)
            c = rng.uniform(0.002, 0.004)
            h = head_len / 2
            profile = np.array(
                [[0.0, -h], [r_m - c, -h], [r_m, -h + c], [r_m, h - c], [r_m - c, h], [0.0, h]]
            )
        head = _rotated(_revolve(profile), -np.pi / 2, ex)
    handle_len = total + head.mesh.bounds[0, 0]  # the head reaches back to x = bounds[0, 0] < 0
    r_end = 1.2 * az
    # dense rings over the rounded butt end
    end = np.sin(np.linspace(0.0, np.pi / 2, 8))
    x = np.concatenate(
        [np.linspace(0.0, handle_len - r_end, 32), handle_len - r_end + r_end * end[1:]]
    )
    s = x / handle_len
    swell = 0.85 + 0.15 * s + rng.uniform(0.05, 0.15) * np.exp(-(((s - 0.8) / 0.12) ** 2))
    swell[32:] *= np.sqrt(np.maximum(1.0 - end[1:] ** 2, 0.02))
    path = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    n = len(x)
    handle = _tube(path, np.tile(ey, (n, 1)), np.tile(ez, (n, 1)), ay * swell, az * swell)
    return [head, handle]


def _scissor_piece(
    rng: np.random.Generator,
    blade_len: float,
    blade_w: float,
    blade_t: float,
    shank: float,
    handle_t: float,
) -> list[_Part]:
    """One rigid half in the z >= 0 layer: blade along +x, finger ring behind the pivot at -y,
    far enough off the axis that the other half's ring (mirrored to +y) does not touch it."""
    x = np.linspace(0.0, blade_len, 16)
    half = blade_w * (1.0 - (x / blade_len) ** rng.uniform(1.3, 2.0)) + rng.uniform(0.0, 0.0015)
    back = _arc((0.0, 0.0), blade_w, np.pi / 2, 1.5 * np.pi, 9)
    outline = np.vstack([back, np.stack([x, -half], 1), np.stack([x, half], 1)[::-1]])
    pts = np.vstack(
        [
            np.column_stack([outline, np.zeros(len(outline))]),
            np.column_stack([outline, np.full(len(outline), blade_t)]),
        ]
    )
    blade = _convex(trimesh.convex.convex_hull(pts))
    hole = rng.uniform(0.009, 0.014)
    band = rng.uniform(0.0025, 0.004)
    stretch = rng.uniform(1.0, 1.4)
    centre = np.array([-shank, -(hole + 2 * band + rng.uniform(0.001, 0.005))])
    ring = _scaled(_torus(hole + band, band, 48, 12), stretch, 1.0, handle_t / (2 * band))
    ring = _translated(ring, (centre[0], centre[1], blade_t / 2))
    toward = -centre / np.linalg.norm(centre)
    near = centre + toward * np.array([stretch, 1.0]) * (hole + band)
    discs = []
    for c, r in ((np.zeros(2), 0.85 * blade_w), (near, 1.3 * band)):
        disc = trimesh.creation.cylinder(r, handle_t, sections=24)
        discs.append(disc.vertices + np.array([c[0], c[1], blade_t / 2]))
    bar = _convex(trimesh.convex.convex_hull(np.vstack(discs)))
    return [blade, bar, ring]


def _scissors(rng: np.random.Generator) -> list[_Part]:
    length = rng.uniform(0.13, 0.25)
    blade_len = length * rng.uniform(0.5, 0.6)
    blade_w = rng.uniform(0.006, 0.011)
    blade_t = rng.uniform(0.0015, 0.0025)
    handle_t = rng.uniform(0.004, 0.007)
    opening = np.deg2rad(rng.uniform(0.0, 20.0))
    parts = []
    for sign in (1, -1):
        shank = max(length - blade_len - 0.03, 0.03)
        piece = _scissor_piece(rng, blade_len, blade_w, blade_t, shank, handle_t)
        for p in piece:
            if sign < 0:  # the other half: the same construction turned over about x
                _rotated(p, np.pi, (1, 0, 0))
            _rotated(p, sign * opening / 2, (0, 0, 1))
        parts += piece
    screw = trimesh.creation.cylinder(rng.uniform(0.0025, 0.004), 2 * blade_t + 0.001, sections=24)
    return [*parts, _convex(screw)]


def _cap(rng: np.random.Generator) -> list[_Part]:
    half_len = rng.uniform(0.09, 0.105)
    half_wid = half_len * rng.uniform(0.82, 0.92)
    crown_h = rng.uniform(0.085, 0.115)
    wall = rng.uniform(0.002, 0.004)
    # a bowl-shaped shell of the crown's outline, turned upside down
    curve = _superellipse_quarter(
        (0.0, 0.0), (half_len, crown_h - wall / 2), rng.uniform(2.0, 2.6), 40, horizontal_first=True
    )
    crown = _scaled(_revolve(_shell_profile(curve, wall, wall)), 1.0, half_wid / half_len, -1.0)
    crown = _translated(crown, (0, 0, crown_h))
    button_r = rng.uniform(0.005, 0.007)
    button = _scaled(_convex(trimesh.creation.icosphere(2, button_r)), 1.0, 1.0, 0.5)
    button = _translated(button, (0, 0, crown_h - 0.001))
    brim_len = rng.uniform(0.06, 0.085)
    brim_wid = half_wid + rng.uniform(0.003, 0.008)
    thick = rng.uniform(0.003, 0.006)
    droop = rng.uniform(0.0, 0.015)
    span = np.deg2rad(rng.uniform(75.0, 90.0))
    psi = np.linspace(-span, span, 41)
    t = np.linspace(0.0, 1.0, 9)
    a_in, b_in = half_len - wall / 2, half_wid - wall / 2
    inner = np.stack([a_in * np.cos(psi), b_in * np.sin(psi)], axis=1)
    outer = np.stack([(half_len + brim_len) * np.cos(psi), brim_wid * np.sin(psi)], axis=1)
    xy = inner[None] + t[:, None, None] * (outer - inner)[None]
    z_top = (
        thick
        - droop * t[:, None] ** 2 * np.cos(psi)[None] ** 2
        - 0.3 * droop * np.sin(psi)[None] ** 2
    )
    brim = _slab(np.concatenate([xy, z_top[..., None]], axis=-1), thick)
    return [crown, button, brim]


def _slab(top: np.ndarray, thickness: float) -> _Part:
    """Closed slab under a top surface grid (k, m, 3), `thickness` deep along -z."""
    k, m, _ = top.shape
    bottom = top - [0.0, 0.0, thickness]
    vertices = np.vstack([top.reshape(-1, 3), bottom.reshape(-1, 3)])
    idx = np.arange(k * m).reshape(k, m)
    faces = []

    def quads(a: np.ndarray, b: np.ndarray) -> None:
        # a, b: two rows of vertex indices, faces wound a0 b0 b1 / a0 b1 a1
        faces.append(np.stack([a[:-1], b[:-1], b[1:]], axis=1))
        faces.append(np.stack([a[:-1], b[1:], a[1:]], axis=1))

    off = k * m
    for i in range(k - 1):
        quads(idx[i], idx[i + 1])
        quads(idx[i + 1] + off, idx[i] + off)
    quads(idx[0] + off, idx[0])
    quads(idx[-1], idx[-1] + off)
    quads(idx[:, 0], idx[:, 0] + off)
    quads(idx[:, -1] + off, idx[:, -1])
    mesh = _outward(trimesh.Trimesh(vertices, np.vstack(faces), process=True))
    return _Part(mesh, lambda tolerance: _slab_pieces(top, bottom, tolerance))


def _shampoo(rng: np.random.Generator) -> list[_Part]:
    height = rng.uniform(0.14, 0.25)
    width = rng.uniform(0.055, 0.09)
    depth = float(np.clip(width * rng.uniform(0.4, 0.65), 0.03, 0.055))
    r = width / 2
    squash = depth / width
    if rng.random() < 0.7:  # flip cap on top
        cap_h = rng.uniform(0.018, 0.035)
        r_cap = min(rng.uniform(0.012, 0.02), 0.6 * r)
        z_body = height - cap_h + 0.002
        shoulder = rng.uniform(0.15, 0.3) * width
        narrow = r * rng.uniform(0.85, 1.0)
        r_low, r_high = (r, narrow) if rng.random() < 0.5 else (narrow, r)
        fillet = rng.uniform(0.004, 0.012)
        side_z = np.linspace(fillet, z_body - shoulder, 12)
        side_r = r_low + (r_high - r_low) * (side_z - fillet) / (side_z[-1] - fillet)
        top = _superellipse_quarter(
            (r_high, z_body - shoulder),
            (0.8 * r_cap, z_body),
            rng.uniform(1.5, 3.0),
            16,
            horizontal_first=False,
        )
        profile = np.vstack(
            [
                [[0.0, 0.0]],
                _arc((r_low - fillet, fillet), fillet, -np.pi / 2, 0.0, 8)[:-1],
                np.stack([side_r, side_z], axis=1),
                top[1:],
                [[0.0, z_body]],
            ]
        )
        body = _scaled(_revolve(profile), 1.0, squash, 1.0)
        edge = 0.002
        cap_profile = np.vstack(
            [
                [[0.0, z_body - 0.004], [r_cap, z_body - 0.004], [r_cap, height - edge]],
                _arc((r_cap - edge, height - edge), edge, 0.0, np.pi / 2, 5)[1:],
                [[0.0, height]],
            ]
        )
        cap = _scaled(_revolve(cap_profile), 1.0, min(1.0, depth / (2 * r_cap)), 1.0)
        return [body, cap]
    # "tottle": stands on a wide oval flip cap, the closed end rounded
    cap_h = rng.uniform(0.02, 0.03)
    r_cap = r * rng.uniform(0.55, 0.8)
    c = 0.002
    cap_profile = np.array(
        [[0.0, 0.0], [r_cap - c, 0.0], [r_cap, c], [r_cap, cap_h + 0.003], [0.0, cap_h + 0.003]]
    )
    cap = _scaled(
        _revolve(cap_profile), 1.0, min(1.0, depth * rng.uniform(0.85, 0.98) / (2 * r_cap)), 1.0
    )
    shoulder = rng.uniform(0.2, 0.35) * width
    round_top = rng.uniform(0.01, 0.02)
    low = _superellipse_quarter(
        (0.9 * r_cap, cap_h),
        (r, cap_h + shoulder),
        rng.uniform(1.5, 2.5),
        16,
        horizontal_first=True,
    )
    side_z = np.linspace(cap_h + shoulder, height - round_top, 12)[1:]
    profile = np.vstack(
        [
            [[0.0, cap_h]],
            low,
            np.stack([np.full_like(side_z, r), side_z], axis=1),
            _arc((r - round_top, height - round_top), round_top, 0.0, np.pi / 2, 10)[1:],
            [[0.0, height]],
        ]
    )
    body = _scaled(_revolve(profile), 1.0, squash, 1.0)
    return [body, cap]


_GENERATORS: dict[str, Callable[[np.random.Generator], list[_Part]]] = {
    "book": _book,
    "bottle": _bottle,
    "bowl": _bowl,
    "cap": _cap,
    "cellphone": _cellphone,
    "cup": _cup,
    "hammer": _hammer,
    "mug": _mug,
    "scissors": _scissors,
    "shampoo": _shampoo,
}


def _generate(category: str, seed: int) -> tuple[trimesh.Trimesh, list[_Part]]:
    if category not in _GENERATORS:
        raise ValueError(f"unknown category {category!r}; expected one of {CATEGORIES}")
    if seed < 0:
        raise ValueError(f"seed must be non-negative, got {seed}")
    # The category name enters the seed so that e.g. cup 3 and bowl 3 draw unrelated numbers.
    rng = np.random.default_rng([zlib.crc32(category.encode()), int(seed)])
    return _assemble(_GENERATORS[category](rng))


def generate_object(category: str, seed: int) -> trimesh.Trimesh:
    """A watertight mesh of one object of `category`, in metres, identical for the same seed.

    Object frame: origin at the bounding-box centre, +z up in the natural resting pose (see the
    module docstring for the per-category layout and dimension ranges).
    """
    return _generate(category, seed)[0]


def generate_object_parts(
    category: str, seed: int, tolerance: float = PIECE_TOLERANCE
) -> tuple[trimesh.Trimesh, list[trimesh.Trimesh]]:
    """`generate_object`'s mesh and convex pieces whose union is the same solid.

    Each part is split along its construction: a revolved profile into horizontal bands (whole
    solids of revolution where they reach the axis, angular wedges of a wall elsewhere), a swept
    tube into runs of segments, a slab into blocks of cells; a convex part is its own piece.
    The union strays from the solid by at most about `tolerance` (m) where a piece bridges a
    concavity or a wedge's flat face spans a curve. Pieces of one part tile it without overlap;
    pieces of different parts overlap where the parts do.
    """
    mesh, parts = _generate(category, seed)
    # On a 0.1 um grid no two points are within trimesh's merge distance (10 nm), which would
    # fuse near-coincident ones (rings a rounding apart) and leave holes in the hull.
    pieces = [
        trimesh.convex.convex_hull(np.round(points, 7))
        for part in parts
        for points in part.convex_points(tolerance)
    ]
    return mesh, pieces


# ---------------------------------------------------------------------------------------------
# Graspability


def antipodal_widths(
    mesh: trimesh.Trimesh,
    n_points: int = 1000,
    friction_angle_deg: float = 20.0,
    seed: int = 0,
) -> np.ndarray:
    """Widths (m,) of antipodal pairs found from `n_points` random surface points.

    From each sampled point p a ray goes inwards along -normal; the pair's other contact q is where
    the ray leaves the solid (entries and exits are counted, so overlapping parts of a concatenated
    mesh are one solid). The pair counts as antipodal when q's outward normal is within
    `friction_angle_deg` of the ray direction (p's normal is along the ray by construction).
    """
    points, face = trimesh.sample.sample_surface(mesh, n_points, seed=seed)
    direction = -mesh.face_normals[face]
    # start just inside so the ray does not report the face it starts on
    start = 1e-6
    origins = points + start * direction
    hit_tri, hit_ray, hit_loc = mesh.ray.intersects_id(
        origins, direction, multiple_hits=True, return_locations=True
    )
    dist = np.einsum("ij,ij->i", hit_loc - origins[hit_ray], direction[hit_ray])
    keep = dist > 1e-7
    hit_tri, hit_ray, dist = hit_tri[keep], hit_ray[keep], dist[keep]
    order = np.lexsort((dist, hit_ray))
    hit_tri, hit_ray, dist = hit_tri[order], hit_ray[order], dist[order]
    cos = np.einsum("ij,ij->i", mesh.face_normals[hit_tri], direction[hit_ray])
    step = np.where(cos < 0.0, 1, -1)
    first = np.r_[True, hit_ray[1:] != hit_ray[:-1]]
    total = np.cumsum(step)
    group_start = np.maximum.accumulate(np.where(first, np.arange(len(step)), 0))
    depth = 1 + total - total[group_start] + step[group_start]
    exits = np.nonzero(depth == 0)[0]
    _, first_exit = np.unique(hit_ray[exits], return_index=True)
    exits = exits[first_exit]
    ok = cos[exits] >= np.cos(np.deg2rad(friction_angle_deg))
    return dist[exits[ok]] + start


def graspable_width_ok(
    mesh: trimesh.Trimesh,
    max_width: float = GRASP_WIDTH_LIMIT,
    min_fraction: float = 0.01,
    n_points: int = 1000,
    seed: int = 0,
) -> bool:
    """True when at least `min_fraction` of surface points start an antipodal pair (see
    `antipodal_widths`) narrower than `max_width`: some part of the object fits between the
    Panda's fingers (8 cm opening, 7.5 cm leaves clearance) with contacts it can hold."""
    widths = antipodal_widths(mesh, n_points=n_points, seed=seed)
    return bool(np.count_nonzero(widths < max_width) >= min_fraction * n_points)


# ---------------------------------------------------------------------------------------------
# random_urdfs


def _pybullet_data_root() -> str:
    import pybullet_data

    return pybullet_data.getDataPath()


def _resolve(path: str) -> str:
    return path if os.path.isabs(path) else os.path.join(_pybullet_data_root(), path)


def _urdf_mesh_file_and_scale(urdf_path: str) -> tuple[str, np.ndarray]:
    """The collision mesh file and its <mesh scale> (3,) from a single-link URDF."""
    root = ET.parse(urdf_path).getroot()
    mesh = root.find(".//collision/geometry/mesh")
    if mesh is None:
        mesh = root.find(".//visual/geometry/mesh")
    if mesh is None:
        raise ValueError(f"{urdf_path} has no <mesh> geometry")
    scale = np.array([float(v) for v in mesh.get("scale", "1 1 1").split()])
    return os.path.join(os.path.dirname(urdf_path), mesh.get("filename")), scale


def _load_obj(obj_path: str) -> tuple[trimesh.Trimesh, np.ndarray]:
    """A Wavefront file's vertices and faces as they are (polygons fan-triangulated), and the
    index (F,) of the `o` block each face belongs to.

    The random_urdfs files hold several convex parts (`o` blocks), each closed over its own
    vertices, and the parts touch or overlap. Vertices are not merged: merging coincident
    vertices of different parts would join them along edges shared by four faces.
    """
    vertices: list[list[str]] = []
    faces: list[list[int]] = []
    block: list[int] = []
    with open(obj_path) as f:
        for line in f:
            if line.startswith("o "):
                block.append(len(faces))
            elif line.startswith("v "):
                vertices.append(line.split()[1:4])
            elif line.startswith("f "):
                idx = [int(tok.split("/")[0]) - 1 for tok in line.split()[1:]]
                faces.extend([idx[0], idx[i], idx[i + 1]] for i in range(1, len(idx) - 1))
    mesh = trimesh.Trimesh(
        np.asarray(vertices, dtype=float).reshape(-1, 3),
        np.asarray(faces, dtype=np.int64).reshape(-1, 3),
        process=False,
    )
    part = np.searchsorted(np.asarray(block or [0]), np.arange(len(faces)), side="right") - 1
    return mesh, np.maximum(part, 0)


def _has_floating_piece(mesh: trimesh.Trimesh, part: np.ndarray, gap: float = 0.0005) -> bool:
    """True when the parts (face labels `part` (F,)) fall into more than one group whose bounding
    boxes come within `gap` of each other: a rigid body with a piece floating apart from the rest.
    Bounding-box proximity is necessary for touching, so this never splits a connected object."""
    from scipy.sparse.csgraph import connected_components

    labels = np.unique(part)
    if len(labels) < 2:
        return False
    corners = [mesh.triangles[part == k].reshape(-1, 3) for k in labels]
    b = np.array([(c.min(axis=0), c.max(axis=0)) for c in corners])
    near = np.all(
        (b[:, None, 0] <= b[None, :, 1] + gap) & (b[None, :, 0] <= b[:, None, 1] + gap), axis=2
    )
    return connected_components(near, directed=False)[0] > 1


@functools.lru_cache(maxsize=2048)
def _checked_random_urdf(path: str) -> tuple[trimesh.Trimesh | None, float, str]:
    """(mesh at the URDF's scale, plausibility rescale factor, rejection reason or "")."""
    obj_path, urdf_scale = _urdf_mesh_file_and_scale(_resolve(path))
    mesh, part = _load_obj(obj_path)
    if len(mesh.faces) == 0 or not mesh.is_watertight or not mesh.is_winding_consistent:
        return None, 1.0, "not a closed oriented surface"
    mesh.apply_transform(np.diag([*urdf_scale, 1.0]))
    if not mesh.volume > 0.0:
        return None, 1.0, "no positive volume"
    if _has_floating_piece(mesh, part):
        return None, 1.0, "disconnected pieces"
    ext = mesh.extents
    lo, hi = RANDOM_MAX_EXTENT_RANGE
    scale = float(np.clip(ext.max(), lo, hi) / ext.max())
    if ext.min() * scale > RANDOM_MIN_EXTENT_MAX:
        scale = RANDOM_MIN_EXTENT_MAX / ext.min()
    if ext.min() * scale < RANDOM_MIN_EXTENT_FLOOR:
        return None, scale, "degenerate (thinner than 5 mm)"
    scaled = mesh.copy()
    scaled.apply_scale(scale)
    if not graspable_width_ok(scaled, n_points=500):
        return None, scale, "no antipodal pair under 7.5 cm"
    return mesh, scale, ""


def random_urdf_rejection(path: str) -> str:
    """Why the random_urdfs object at `path` is left out of the dataset ("" when it is kept)."""
    return _checked_random_urdf(path)[2]


def random_urdf_scale(path: str) -> float:
    """The uniform factor applied on top of the URDF's own mesh scale to make the object
    grasp-plausible: largest extent into [5, 20] cm, then smallest extent at most 7.5 cm."""
    return _checked_random_urdf(path)[1]


def load_random_urdf_mesh(path: str, scale: float | None = None) -> trimesh.Trimesh:
    """The mesh of a random_urdfs object in metres, centred on its bounding box.

    path: the .urdf, absolute or relative to pybullet_data (e.g. "random_urdfs/012/012.urdf").
    scale: factor on top of the URDF's mesh scale; None picks `random_urdf_scale(path)`.
    Each convex part of the .obj stays its own watertight solid (the parts touch or overlap).
    Raises ValueError for objects `random_urdf_rejection` leaves out.
    """
    mesh, auto_scale, reason = _checked_random_urdf(path)
    if mesh is None:
        raise ValueError(f"{path} is not usable: {reason}")
    mesh = mesh.copy()
    mesh.apply_scale(auto_scale if scale is None else scale)
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    return mesh


def random_urdf_objects(n: int = 250, seed: int = 0, skip: int = 0) -> list[str]:
    """`n` usable random_urdfs objects (URDF paths relative to pybullet_data), sorted.

    The candidates are visited in a seeded permutation and the first `n` that pass
    `random_urdf_rejection` after the first `skip` that pass are kept, so the subset depends only
    on `n`, `seed`, `skip` and the installed pybullet_data; `skip = m` gives objects disjoint from
    those of `skip = 0, n = m`.
    """
    if n < 0 or skip < 0:
        raise ValueError(f"n and skip must be non-negative, got {n}, {skip}")
    root = os.path.join(_pybullet_data_root(), "random_urdfs")
    names = sorted(
        d for d in os.listdir(root) if os.path.isfile(os.path.join(root, d, f"{d}.urdf"))
    )
    chosen = []
    for i in np.random.default_rng(seed).permutation(len(names)):
        if len(chosen) == skip + n:
            break
        path = f"random_urdfs/{names[i]}/{names[i]}.urdf"
        if not random_urdf_rejection(path):
            chosen.append(path)
    if len(chosen) < skip + n:
        raise ValueError(f"only {len(chosen)} usable random_urdfs objects, {skip} + {n} requested")
    return sorted(chosen[skip:])


# ---------------------------------------------------------------------------------------------
# Catalogue and split


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """One dataset object.

    object_id: "<category>_<index>" for procedural objects ("bottle_007"), "random_<folder>" for
    random_urdfs ones ("random_123").
    seed: `generate_object` seed (procedural), None for random_urdfs.
    source: URDF path relative to pybullet_data (random_urdfs), None for procedural.
    scale: factor on top of the source's own metric geometry (1.0 for procedural objects; for
    random_urdfs on top of the URDF's mesh scale).
    """

    object_id: str
    category: str
    seed: int | None = None
    source: str | None = None
    scale: float = 1.0

    def to_dict(self) -> dict[str, object]:
        """JSON-ready fields, as stored in a dataset manifest."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, object]) -> ObjectSpec:
        """The spec from `to_dict` output; other keys (a manifest entry's "split") are ignored."""
        missing = {"object_id", "category"} - set(d)
        if missing:
            raise ValueError(f"object spec needs {sorted(missing)}, got keys {sorted(d)}")
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def build_object_catalogue(
    per_category: int = 40,
    n_random: int = 250,
    seed: int = 0,
    first_index: int = 0,
    first_random: int = 0,
) -> list[ObjectSpec]:
    """Every dataset object: `per_category` procedural objects of each CAT10 category, indices
    from `first_index` (object i uses generate_object seed `seed * 1_000_000 + i`), and `n_random`
    random_urdfs objects after the first `first_random` usable ones (`random_urdf_objects`).

    A catalogue with `first_index = per_category` and `first_random = n_random` of another one
    (same seed) shares no object with it: the validation preset's objects follow the default's.
    """
    if min(per_category, n_random, first_index, first_random) < 0:
        raise ValueError(
            f"counts must be non-negative, got {per_category}, {n_random}, {first_index}, "
            f"{first_random}"
        )
    specs = [
        ObjectSpec(f"{category}_{i:03d}", category, seed=seed * 1_000_000 + i)
        for category in CATEGORIES
        for i in range(first_index, first_index + per_category)
    ]
    for path in random_urdf_objects(n_random, seed, first_random) if n_random else []:
        folder = path.split("/")[1]
        specs.append(
            ObjectSpec(
                f"random_{folder}", RANDOM_CATEGORY, source=path, scale=random_urdf_scale(path)
            )
        )
    return specs


def split_train_test(
    specs: Sequence[ObjectSpec], test_fraction: float = 0.15, seed: int = 0
) -> dict[str, str]:
    """object_id -> "train" | "test", round(test_fraction * n) test objects per category.

    Objects are ranked by a hash of (seed, object_id) within their category and the lowest-ranked
    go to test, so an object's side does not depend on the order of `specs`, and adding objects
    to a category moves at most the few objects needed to keep the ratio.
    """
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
    by_category: dict[str, list[str]] = {}
    for spec in specs:
        by_category.setdefault(spec.category, []).append(spec.object_id)
    split = {}
    for ids in by_category.values():
        if len(set(ids)) != len(ids):
            raise ValueError("object ids must be unique")
        ranked = sorted(ids, key=lambda i: hashlib.blake2b(f"{seed}:{i}".encode()).digest())
        n_test = min(max(1, round(test_fraction * len(ids))), len(ids) - 1) if len(ids) > 1 else 0
        split.update({i: "test" if k < n_test else "train" for k, i in enumerate(ranked)})
    return split


def load_mesh(spec: ObjectSpec) -> trimesh.Trimesh:
    """The mesh of a catalogue object (metres, bounding-box-centred object frame)."""
    if spec.category == RANDOM_CATEGORY:
        if spec.source is None:
            raise ValueError(f"{spec.object_id}: random objects need a source URDF")
        return load_random_urdf_mesh(spec.source, spec.scale)
    if spec.seed is None:
        raise ValueError(f"{spec.object_id}: procedural objects need a seed")
    mesh = generate_object(spec.category, spec.seed)
    if spec.scale != 1.0:
        mesh.apply_scale(spec.scale)
    return mesh


def load_convex_parts(
    spec: ObjectSpec, tolerance: float = PIECE_TOLERANCE
) -> list[trimesh.Trimesh]:
    """Convex pieces whose union is the solid of `load_mesh(spec)`, in the same frame: the
    collision shape for `GraspPhysics.load_object(mesh, parts=...)`.

    Procedural objects: `generate_object_parts`, within `tolerance` (m). random_urdfs objects:
    the mesh's connected parts, the convex blocks of the source .obj (all convex in the
    250-object subset), so exact.
    """
    if spec.category == RANDOM_CATEGORY:
        return list(load_mesh(spec).split(only_watertight=False))
    if spec.seed is None:
        raise ValueError(f"{spec.object_id}: procedural objects need a seed")
    _, pieces = generate_object_parts(spec.category, spec.seed, tolerance / spec.scale)
    if spec.scale != 1.0:
        for piece in pieces:
            piece.apply_scale(spec.scale)
    return pieces
