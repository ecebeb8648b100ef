"""The loops of `_loops.c` in NumPy: what `gdn_core.loops` runs where the library is not built
(an install without a C compiler) or is turned off (GDN_NATIVE_LOOPS=0).

Each function takes the arguments `gdn_core.loops` has already checked (dtypes, shapes, layout,
finite values) and returns what its C loop returns, to the last bits or close to them (sums in
another order): tests/core/test_loops.py holds every one to the C loop. The sphere sums visit
the same cells as the C loops (pairs gathered from the cell list, summed by `np.bincount`), a
dense sum in chunks where a sphere would visit too many; a request is several times slower than
with the library (docker/test-image.sh NATIVE=0 times one).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class CellList(Protocol):
    """What the twins read of a `gdn_core.loops.CellList` (not imported: loops imports this)."""

    points: np.ndarray
    starts: np.ndarray
    lo: np.ndarray
    cell: float
    dims: np.ndarray


# Sphere × point pairs per chunk of the dense sums (8 bytes × 3 coordinates each: ~50 MB).
_PAIRS_PER_CHUNK = 2_000_000


def _chunks(count: int, per_item: int) -> list[slice]:
    """Slices of range(count), each of at most _PAIRS_PER_CHUNK / per_item items (≥ 1)."""
    step = max(1, _PAIRS_PER_CHUNK // max(per_item, 1))
    return [slice(i, min(i + step, count)) for i in range(0, count, step)]


# A sphere visits at most this many cells through the cell list ((2r + 1)³, r = ⌈reach / cell⌉);
# past it (a reach many cells wide) the pairs are summed densely.
_MAX_CELLS_VISITED = 343


def _candidate_pairs(
    x: np.ndarray, reach: float, cells: CellList
) -> tuple[np.ndarray, np.ndarray] | None:
    """(sphere index, point index) of every point in the cells within `reach` of each sphere
    centre x (M, 3), as `_loops.c`'s cell rows visit them (a superset of the points within
    reach, in cell order per sphere); None where that many cells would be dense's work."""
    r = int(np.ceil(reach / cells.cell)) if reach > 0 else 0
    if (2 * r + 1) ** 3 > _MAX_CELLS_VISITED:
        return None
    q = np.floor((x - cells.lo) / cells.cell).astype(np.int64)  # (M, 3), may lie outside
    span = np.arange(-r, r + 1)
    offsets = np.stack(np.meshgrid(span, span, span, indexing="ij"), axis=-1).reshape(-1, 3)
    near = q[:, None, :] + offsets[None]  # (M, K, 3)
    inside = np.all((near >= 0) & (near < cells.dims), axis=-1)
    key = (near[..., 0] * cells.dims[1] + near[..., 1]) * cells.dims[2] + near[..., 2]
    key = np.where(inside, key, 0)
    first = cells.starts[key]
    count = np.where(inside, cells.starts[key + 1] - first, 0).ravel()
    total = int(count.sum())
    sphere = np.repeat(np.arange(len(x)), offsets.shape[0])
    pair_sphere = np.repeat(sphere, count)
    begin = np.repeat(first.ravel(), count)
    before = np.repeat(np.cumsum(count) - count, count)
    return pair_sphere, begin + np.arange(total) - before


def overlap_terms(
    x: np.ndarray, thresholds: np.ndarray, levers: np.ndarray, cells: CellList
) -> tuple[np.ndarray, np.ndarray]:
    """`loops.overlap_terms`: cost (B,) and grad (B, 6) of x (B, S, 3) against the cloud."""
    B, S = x.shape[:2]
    flat_x, flat_thr = x.reshape(-1, 3), np.tile(thresholds, B)
    pairs = _candidate_pairs(flat_x, float(thresholds.max(initial=0.0)), cells)
    if pairs is None:
        cost, force = _dense_overlap(flat_x, flat_thr, cells.points)
    else:
        sphere, point = pairs
        diff = flat_x[sphere] - cells.points[point]
        d2 = (diff**2).sum(axis=1)
        thr = flat_thr[sphere]
        active = (d2 < thr * thr) & (thr > 0.0)
        sphere, diff, thr = sphere[active], diff[active], thr[active]
        d = np.sqrt(d2[active])
        cost = np.bincount(sphere, weights=thr - d, minlength=len(flat_x))
        unit = diff / np.where(d > 0.0, d, np.inf)[:, None]  # none at d = 0
        force = -np.stack(
            [np.bincount(sphere, weights=unit[:, a], minlength=len(flat_x)) for a in range(3)],
            axis=1,
        )
    force, cost = force.reshape(B, S, 3), cost.reshape(B, S)
    torque = np.cross(x - levers[:, None], force).sum(axis=1)
    return cost.sum(axis=1), np.concatenate([force.sum(axis=1), torque], axis=1)


def _dense_overlap(
    x: np.ndarray, thresholds: np.ndarray, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per sphere of x (M, 3): Σ_j relu(thr − d) (M,) and −Σ_j unit(x − p_j) (M, 3), over
    every point (in chunks)."""
    cost, force = np.zeros(len(x)), np.zeros((len(x), 3))
    for part in _chunks(len(x), len(points)):
        diff = x[part, None, :] - points[None]  # (m, N, 3)
        d2 = (diff**2).sum(axis=-1)
        d = np.sqrt(d2)
        thr = thresholds[part, None]
        active = (d2 < thr * thr) & (thr > 0.0)
        cost[part] = np.where(active, thr - d, 0.0).sum(axis=1)
        pull = active & (d > 0.0)
        unit = diff / np.where(pull, d, 1.0)[..., None]
        force[part] = -np.where(pull[..., None], unit, 0.0).sum(axis=1)
    return cost, force


def sphere_gaps(x: np.ndarray, radii: np.ndarray, cap: float, cells: CellList) -> np.ndarray:
    """`loops.sphere_gaps`: min(cap, min_j ‖x_m − p_j‖ − r_m) for x (M, 3), radii (M,)."""
    points = cells.points
    pairs = _candidate_pairs(x, float(radii.max(initial=0.0)) + cap, cells)
    if pairs is not None:
        sphere, point = pairs
        best = np.full(len(x), np.inf)
        np.minimum.at(best, sphere, ((x[sphere] - points[point]) ** 2).sum(axis=1))
        return np.minimum(np.sqrt(best) - radii, cap)
    out = np.empty(len(x))
    for part in _chunks(len(x), len(points)):
        d2 = ((x[part, None, :] - points[None]) ** 2).sum(axis=-1).min(axis=1)
        out[part] = np.minimum(np.sqrt(d2) - radii[part], cap)
    return out


def farthest_points(p: np.ndarray, start_index: int, m: int) -> np.ndarray:
    """`loops.farthest_points`: p (3, n) → order (m,) from start_index; each pick the point
    farthest from those before, ties to the lowest index, a pick never picked again."""
    x, y, z = p
    n = p.shape[1]
    order = np.empty(m, dtype=np.int64)
    order[0] = last = start_index
    min_d2 = np.full(n, np.inf)
    for i in range(1, m):
        min_d2[last] = -np.inf
        d = (x - x[last]) ** 2 + (y - y[last]) ** 2 + (z - z[last]) ** 2
        np.minimum(min_d2, d, out=min_d2, where=min_d2 != -np.inf)
        order[i] = last = int(np.argmax(min_d2))
    return order


def table_terms(
    T: np.ndarray,
    normal: np.ndarray,
    offset: float,
    margin: float,
    vertices: np.ndarray,
    reach: float,
) -> tuple[np.ndarray, np.ndarray]:
    """`loops.table_terms`: the table's half-space cost (B,) and joint gradient (B, 6) of the
    hull vertices (V, 3) or (B, V, 3) at T (B, 4, 4); poses higher than margin + reach: 0."""
    B = len(T)
    R, t = T[:, :3, :3], T[:, :3, 3]
    lift = t @ normal - offset  # (B,)
    heights_dir = np.einsum("bij,i->bj", R, normal)  # Rᵀ n, (B, 3)
    v = vertices if vertices.ndim == 3 else np.broadcast_to(vertices, (B, *vertices.shape))
    depth = margin - (np.einsum("bvj,bj->bv", v, heights_dir) + lift[:, None])
    active = (depth > 0.0) & (lift < margin + reach)[:, None]
    cost = np.where(active, depth, 0.0).sum(axis=1)
    count = active.sum(axis=1).astype(float)
    lever = np.einsum("bij,bj->bi", R, np.where(active[..., None], v, 0.0).sum(axis=1))
    grad = np.concatenate([-count[:, None] * normal, np.cross(lever, -normal)], axis=1)
    return cost, grad


def igso3_quantiles(
    eps: np.ndarray,
    u: np.ndarray,
    eps_grid: np.ndarray,
    log_grid: np.ndarray,
    u_grid: np.ndarray,
    table: np.ndarray,
) -> np.ndarray:
    """`loops.igso3_quantiles`: ω = F_ε⁻¹(u) for flat eps, u (n,) from the inverse-CDF table:
    bilinear in u, geometric in ε between rows uniform in log ε, ω ∝ ε below the grid."""
    E, U = len(eps_grid), len(u_grid)
    j = np.clip(np.searchsorted(u_grid, u, side="right") - 1, 0, U - 2)
    wu = (u - u_grid[j]) / (u_grid[j + 1] - u_grid[j])
    log_eps = np.log(np.clip(eps, eps_grid[0], eps_grid[-1]))
    step = (log_grid[-1] - log_grid[0]) / (E - 1)
    i = np.clip(np.floor((log_eps - log_grid[0]) / step), 0, E - 2).astype(np.int64)
    t = np.clip((log_eps - log_grid[i]) / (log_grid[i + 1] - log_grid[i]), 0.0, 1.0)
    lo = table[i, j] + wu * (table[i, j + 1] - table[i, j])
    up = table[i + 1, j] + wu * (table[i + 1, j + 1] - table[i + 1, j])
    return lo ** (1.0 - t) * up**t * (np.minimum(eps, eps_grid[0]) / eps_grid[0])


def rotvec_to_rotmat(v: np.ndarray) -> np.ndarray:
    """SO(3) Exp (Rodrigues) of flat v (n, 3) → (n, 3, 3), the Taylor series below 1e-4."""
    x, y, z = v.T
    t2 = x * x + y * y + z * z
    t = np.sqrt(t2)
    small = t < 1e-4
    safe = np.where(small, 1.0, t)
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    R = np.empty((len(v), 3, 3))
    R[:, 0, 0] = 1.0 + b * (-z * z - y * y)
    R[:, 0, 1] = a * -z + b * (x * y)
    R[:, 0, 2] = a * y + b * (x * z)
    R[:, 1, 0] = a * z + b * (x * y)
    R[:, 1, 1] = 1.0 + b * (-z * z - x * x)
    R[:, 1, 2] = a * -x + b * (y * z)
    R[:, 2, 0] = a * -y + b * (x * z)
    R[:, 2, 1] = a * x + b * (y * z)
    R[:, 2, 2] = 1.0 + b * (-y * y - x * x)
    return R


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """Shepperd's quaternion [x, y, z, w], w ≥ 0, of flat R (n, 3, 3) → (n, 4): per matrix
    the formula whose denominator is largest (the first of tr, m00, m11, m22 that is)."""
    m = R.reshape(-1, 9)
    tr = m[:, 0] + m[:, 4] + m[:, 8]
    k = np.argmax(np.stack([tr, m[:, 0], m[:, 4], m[:, 8]], axis=1), axis=1)
    radicand = np.select(
        [k == 0, k == 1, k == 2],
        [1.0 + tr, ((1.0 + m[:, 0]) - m[:, 4]) - m[:, 8], ((1.0 + m[:, 4]) - m[:, 0]) - m[:, 8]],
        ((1.0 + m[:, 8]) - m[:, 0]) - m[:, 4],
    )
    s = np.sqrt(np.maximum(radicand, 1e-300)) * 2.0
    p0, p1, p2 = m[:, 7] - m[:, 5], m[:, 2] - m[:, 6], m[:, 3] - m[:, 1]
    p3, p4, p5 = m[:, 1] + m[:, 3], m[:, 2] + m[:, 6], m[:, 5] + m[:, 7]
    quarter = 0.25 * s
    q = np.select(
        [(k == c)[:, None] for c in range(3)],
        [
            np.stack([p0 / s, p1 / s, p2 / s, quarter], axis=1),
            np.stack([quarter, p3 / s, p4 / s, p0 / s], axis=1),
            np.stack([p3 / s, quarter, p5 / s, p1 / s], axis=1),
        ],
        np.stack([p4 / s, p5 / s, quarter, p2 / s], axis=1),
    )
    norm = np.sqrt((q * q).sum(axis=1, keepdims=True))
    sign = np.where(q[:, 3:] < 0.0, -1.0, 1.0)
    return sign * (q / norm)


def rotmat_to_rotvec(R: np.ndarray) -> np.ndarray:
    """SO(3) Log of flat R (n, 3, 3) → (n, 3) through the quaternion: θ = 2 atan2(|q_xyz|, w),
    v = q_xyz θ / |q_xyz| (2 + θ²/12 near the identity)."""
    q = rotmat_to_quat(R)
    s = np.sqrt((q[:, :3] ** 2).sum(axis=1))
    theta = 2.0 * np.arctan2(s, q[:, 3])
    scale = np.where(s < 1e-12, 2.0 + theta * theta / 12.0, theta / np.where(s < 1e-12, 1.0, s))
    return q[:, :3] * scale[:, None]


def hand_crop_points(
    points: np.ndarray,
    T: np.ndarray,
    k: int,
    lo: np.ndarray,
    hi: np.ndarray,
    centre_z: float,
) -> tuple[np.ndarray, np.ndarray]:
    """`loops.hand_crop_points`, dense: every point in every hand frame (n, P, 3), then the k
    nearest inside the box, nearest first, ties to the lower index."""
    n = len(T)
    # (n, P, 3): the cloud in each hand frame, row by row as the C loop sums it
    R, t = T[:, :3, :3], T[:, :3, 3]
    p = np.einsum("nij,pj->npi", R, points) + t[:, None, :]
    p[..., 2] -= centre_z
    # axis by axis on (n, P) slices: np.all over a last axis of 3 is ~6× slower
    inside = (p[..., 0] >= lo[0]) & (p[..., 0] <= hi[0])
    inside &= (p[..., 1] >= lo[1]) & (p[..., 1] <= hi[1])
    inside &= (p[..., 2] >= lo[2]) & (p[..., 2] <= hi[2])
    d2 = np.where(inside, np.einsum("npc,npc->np", p, p), np.inf)
    if d2.shape[1] > k:
        nearest = np.argpartition(d2, k - 1, axis=1)[:, :k]
    else:
        nearest = np.broadcast_to(np.arange(d2.shape[1]), (n, d2.shape[1]))
    # nearest first, ties to the lower index (the C loop's insertion order)
    keys = np.take_along_axis(d2, nearest, 1)
    order = np.take_along_axis(nearest, np.lexsort((nearest, keys), axis=1), 1)
    m = order.shape[1]
    valid = np.isfinite(np.take_along_axis(d2, order, 1))
    crop = np.zeros((n, k, 3))
    crop[:, :m] = np.where(valid[..., None], np.take_along_axis(p, order[..., None], 1), 0.0)
    return crop, valid.sum(axis=1).astype(np.int64)
