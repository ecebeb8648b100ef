"""Convex decomposition: each part's pieces follow its construction (a revolved profile, a
swept tube, a slab), so they are exact up to merges and angular splits bounded by a tolerance."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np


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


def profile_bands(profile: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


def wedge_count(radius: float, tolerance: float, sections: int) -> int:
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


def revolved_pieces(profile: np.ndarray, sections: int, tolerance: float) -> list[np.ndarray]:
    """Convex pieces of `trimesh.creation.revolve(profile, sections=sections)`.

    The enclosed region is cut into horizontal trapezoids, and consecutive ones are merged while
    their hull strays under tolerance / 2 (a bottle's body and shoulder, a cup's straight wall
    and rim). A run reaching the axis revolves into one convex solid (a floor, a bottle's neck),
    exact on the mesh's own sections. Any other run (a wall) is cut into wedges, each the hull of
    the run's outline at two angles; their number keeps the chords within tolerance / 2 at the
    run's largest radius. At tolerance 0 the pieces are exact: the mesh's bands and sections.
    """
    from scipy.spatial import ConvexHull

    bands, on_axis = profile_bands(profile)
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
        n = wedge_count(outline[:, 0].max(), half, sections)
        pushed = outline * [1.0 if n == sections else 2.0 / (1.0 + np.cos(np.pi / n)), 1.0]
        edges = 2 * np.pi * np.arange(n + 1) / n
        pieces.extend(_ring_points(pushed, edges[k : k + 2]) for k in range(n))
    return pieces


def tube_pieces(rings: np.ndarray, tolerance: float) -> list[np.ndarray]:
    """Convex pieces of a tube through `rings` (n, sides, 3): runs of consecutive segments, each
    the hull of its rings, grown while the hull strays under `tolerance` (bends and waists end a
    run, straight stretches make one)."""

    def fits(i: int, j: int) -> bool:
        return _hull_depth(rings[i : j + 1].reshape(-1, 3)) <= tolerance

    return [rings[i : j + 1].reshape(-1, 3) for i, j in _greedy_runs(len(rings) - 1, fits)]


def slab_pieces(top: np.ndarray, bottom: np.ndarray, tolerance: float) -> list[np.ndarray]:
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
