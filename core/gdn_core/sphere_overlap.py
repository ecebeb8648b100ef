"""Gripper spheres against a point cloud, as compiled loops over a cell list.

The guidance cost, its gradient and the spheres' clearance (`gdn_core.guidance`) sum over the
sphere × point pairs closer than a threshold. Written as NumPy array passes they are bound by
the passes' count, not the arithmetic: a request's 26 guidance passes took ~23 ms of small array
operations over ~10⁴ pairs each. Here one loop visits, for each sphere, only the points of the
cells within its threshold: a `CellList` sorts the cloud by cells of side `cell` once, and a
sphere of threshold r looks at the (2⌈r / cell⌉ + 1)³ cells around its own.

Everything is float64 (the loops: `gdn_core.loops`, C). The sums run sphere by sphere in the
points' cell order, so they differ from a dense NumPy sum in the last bits only
(tests/core/test_guidance.py holds them to a naive double loop and a dense NumPy sum at 1e-12).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gdn_core import loops

# The cell list's cells (its `starts` array: 8 bytes each) stay below this; a cloud spread wider
# than that at the asked cell size gets larger cells (the sums are the same, only slower).
MAX_CELLS = 2_000_000


class CellList(NamedTuple):
    """A cloud sorted by cells: points[starts[c] : starts[c + 1]] lie in cell c (row-major over
    dims, anchored at lo)."""

    points: np.ndarray  # (N, 3) float64, in cell order
    starts: np.ndarray  # (prod(dims) + 1,) int64
    lo: np.ndarray  # (3,) the grid's corner
    cell: float  # the cells' side
    dims: np.ndarray  # (3,) int64 cells along each axis
    arguments: loops.CellArguments  # the same, checked, for the compiled loops


def build_cell_list(points: np.ndarray, cell: float) -> CellList:
    """The `CellList` of (N, 3) points at cells of side ≥ cell (larger where the cloud's extent
    would need more than MAX_CELLS cells). N ≥ 1, cell > 0."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"points must have shape (N, 3) with N ≥ 1, got {points.shape}")
    if not cell > 0.0:
        raise ValueError(f"cell must be > 0, got {cell}")
    lo = points.min(axis=0)
    extent = points.max(axis=0) - lo
    # cells of side c cover the extent with floor(extent / c) + 1 cells per axis
    while np.prod(np.floor(extent / cell) + 1.0) > MAX_CELLS:
        cell *= 2.0
    q = np.floor((points - lo) / cell).astype(np.int64)
    dims = q.max(axis=0) + 1
    keys = (q[:, 0] * dims[1] + q[:, 1]) * dims[2] + q[:, 2]
    order = np.argsort(keys, kind="stable")
    starts = np.zeros(int(np.prod(dims)) + 1, dtype=np.int64)
    np.cumsum(np.bincount(keys, minlength=len(starts) - 1), out=starts[1:])
    points = np.ascontiguousarray(points[order])
    arguments = loops.CellArguments(points, starts, lo, cell, dims)
    return CellList(points, starts, lo, float(cell), dims, arguments)


def overlap_cost_and_gradient(
    x: np.ndarray, thresholds: np.ndarray, levers: np.ndarray, cells: CellList
) -> tuple[np.ndarray, np.ndarray]:
    """Σ over the pairs of relu(thr_s − ‖x_bs − p_j‖) per pose, and its gradient.

    Args:
        x: (B, S, 3) sphere centres, in the cell list's frame. thresholds: (S,) per sphere
            (any size is exact; ≤ 2 · cells.cell visits the fewest cells).
        levers: (B, 3) the point each pose's torque is taken about (the hand origin).
        cells: the cloud's `CellList`.
    Returns:
        cost (B,) and grad (B, 6) = [Σ_s ∂C/∂x_s, Σ_s (x_s − lever) × ∂C/∂x_s].
    """
    return loops.overlap_terms(x, thresholds, levers, cells.arguments)


def sphere_gaps(x: np.ndarray, radii: np.ndarray, cap: float, cells: CellList) -> np.ndarray:
    """The gap between each sphere's surface and its nearest point, capped at cap.

    Args:
        x: (M, 3) sphere centres in the cell list's frame. radii: (M,) ≥ 0. cap: > 0.
    Returns:
        (M,) min(cap, min_j ‖x_m − p_j‖ − r_m): negative where a point lies inside a sphere.
    """
    return loops.sphere_gaps(x, radii, cap, cells.arguments)
