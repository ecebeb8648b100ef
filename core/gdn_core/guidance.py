"""Object-collision cost guidance for grasp diffusion, in NumPy.

The paper (section "Object Collision Cost-Guided Grasp Diffusion") covers the gripper with S
spheres (`gdn_core.gripper`) and the partial point cloud with N spheres of one radius r_j, and
penalises every overlapping pair within a safety margin ε ≥ 0:

    C(G) = Σ_m Σ_j relu(−‖x_m(G) − x_j‖ + r_m + r_j + ε).

C is in metres and grows with the cloud's density, since every point inside a gripper sphere
adds its own term.

Its gradient is taken in the paper's 3-prismatic + 3-revolute joint parameterisation
q = (p, e). We use it locally: around the current pose G = [R, t],

    G(q) = [Rz(e₃) Ry(e₂) Rx(e₁) R,  t + p],

i.e. a world-frame translation p and world-frame xyz Euler angles e applied about the hand
origin t, where a revolute chain mounted after the prismatic one rotates (`apply_joint_step`).
Evaluating at q = 0 avoids gimbal lock, and there the Euler derivative equals the world-frame
angular gradient: ∂C/∂p = Σ_m ∂C/∂x_m and ∂C/∂e = Σ_m (x_m − t) × ∂C/∂x_m. Rotating about the
hand origin rather than the grasp centre moves the grasp centre by 0.105 m × angle (≈ 9 mm at 5°).

A guidance step is Δq = −λ ∇C with the translation and rotation parts clipped independently to
(δ_p, δ_r), directions kept (the paper's step-size adaptation; its ablation uses 3 cm and 5°).
The paper shifts the DDPM posterior mean by λ Σ_i g with λ ← λ Σ_i⁻¹ so guidance does not vanish
as Σ_i → 0; the two factors cancel, so the sampler passes the step size already scaled and
`guidance_step` applies the plain clipped step. `guide_poses` runs M such steps, recomputing the
gradient each time (the paper's intermediate gradient steps).

Poses and cloud must share one metric frame: a sampler working on normalised translations
converts to metres before calling. Cost: a dense float32 pass over the pairs of the spheres near
the cloud preselects the overlaps, which alone are recomputed in float64 (chunks of grasps bound
the memory). A `PreparedCloud` holds what depends on the cloud alone, so a request's many cost
evaluations build it once. A large cloud of the surroundings (a request's scene: the other
objects and the table, up to hundreds of thousands of points) is an `IndexedCloud` instead: a
cell list finds each sphere's candidate points among those of the 27 cells around it, so the
work grows with the points near the gripper rather than with all of them. `guidance_step` and
`guide_poses` add its cost to the object cloud's (`scene`).
"""

from __future__ import annotations

import math

import numpy as np

from gdn_core.gripper import OPEN_WIDTH, sphere_centres, sphere_radii
from gdn_core.table import TABLE_MARGIN, TablePlane, table_cost_and_gradient

CLOUD_RADIUS = 0.005
# The gripper spheres already reach up to 6 mm (fingers) and 16 mm (hand) beyond the collision
# meshes, and at open width the finger spheres reach 4.6 mm into the closing region, so a 1 cm
# margin would push away grasps of objects wider than ~4 cm; 5 mm still activates the cost before
# contact, which keeps a guided grasp clear of the cloud under the sampler's remaining small noise.
MARGIN = 0.005
MAX_TRANSLATION = 0.03
MAX_ROTATION = math.radians(5.0)
# Grasps are processed in chunks so the dense sphere × point arrays stay below this many entries.
_MAX_PAIRS = 8_000_000
# Cells of the occupancy grid that skips spheres far from the cloud (beyond: no grid), and its
# cells per largest reach.
_MAX_GRID_CELLS = 2_000_000
_GRID_SUBDIVISIONS = 4
# Empty cells around the occupied ones: the border cells lie farther than _GRID_SUBDIVISIONS
# cells from every point, so their level is the cap.
_GRID_PADDING = _GRID_SUBDIVISIONS + 1
# Pairs are preselected in float32 (half the memory traffic of the dense sphere × point pass) with
# a slack on d² − thr² that bounds its rounding (inputs, |x|², |c|² and the 5-term product are
# each off by a few ε₃₂ relative to |x|² + |c|² + thr²); the candidates are then recomputed exactly.
_PRESELECT_SLACK = 32.0 * float(np.finfo(np.float32).eps)


def _check_poses(T_frame_hand: np.ndarray) -> np.ndarray:
    T = np.asarray(T_frame_hand, dtype=float)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T_frame_hand must have shape (B, 4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError("T_frame_hand must be finite")
    return T


def _check_cloud(cloud_frame: np.ndarray) -> np.ndarray:
    cloud = np.asarray(cloud_frame, dtype=float)
    if cloud.ndim != 2 or cloud.shape[1] != 3 or len(cloud) == 0:
        raise ValueError(f"cloud_frame must have shape (N, 3) with N ≥ 1, got {cloud.shape}")
    if not np.all(np.isfinite(cloud)):
        raise ValueError("cloud_frame must be finite")
    return cloud


class PreparedCloud:
    """A cloud prepared once for many cost evaluations against it (one request's guidance steps,
    filter and ranking): centred on its mean (which keeps the preselection's rounding small far
    from the origin), |c|², the float32 factor of the pair preselection, and the occupancy grids
    that skip spheres far from the cloud (one per largest reach, built on first use).

    Every function here taking `cloud_frame` accepts one in its place, and so do the service's
    collision filter and ranking (`gdn_inference.filters`, `gdn_inference.ranking`): one request
    builds it once and shares it between guidance, filter and ranking. `cloud` is the (N, 3)
    float64 cloud it was built from, unchanged.
    """

    def __init__(self, cloud_frame: np.ndarray):
        cloud = _check_cloud(cloud_frame)
        self.cloud = cloud
        self.centre = cloud.mean(axis=0)
        self.points = cloud - self.centre  # (N, 3)
        self.c2 = np.einsum("ij,ij->i", self.points, self.points)  # (N,)
        self.c2_max = float(self.c2.max())
        n = len(cloud)
        self.rhs32 = np.vstack([-2.0 * self.points.T, np.ones(n), self.c2]).astype(np.float32)
        self._grids: dict[float, tuple[np.ndarray, float, np.ndarray] | None] = {}

    def __len__(self) -> int:
        return len(self.points)

    @property
    def dense_width(self) -> int:
        """Candidate pairs one sphere may bring (the chunks of grasps are sized by it)."""
        return len(self.points)

    def candidate_pairs(
        self, centres: np.ndarray, thresholds: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`_candidate_pairs`: the dense float32 preselection over every point."""
        return _dense_candidate_pairs(centres, self, thresholds)

    def near(self, centres: np.ndarray, reach: float | np.ndarray) -> np.ndarray:
        """(M,) False for centred centres (M, 3) certainly farther than their reach from every
        point; reach: float or (M,) per centre.

        A grid of cell size h = max reach / _GRID_SUBDIVISIONS holds each cell's Chebyshev
        distance in cells to the nearest occupied one (capped): a point within reach r of a
        centre lies at most ⌈r / h⌉ cells from the centre's cell along each axis (conservative).
        Cells finer than the reach, and a reach per centre, drop the small finger spheres far
        sooner than one coarse cell of the largest reach would (2.7× fewer spheres in the
        guidance's dense pass on the benchmark view).
        """
        reach = np.broadcast_to(np.asarray(reach, dtype=float), (len(centres),))
        reach_max = float(reach.max()) if len(reach) else 0.0
        if reach_max <= 0.0:
            return np.zeros(len(centres), dtype=bool)
        if reach_max not in self._grids:
            self._grids[reach_max] = self._distance_grid(reach_max / _GRID_SUBDIVISIONS)
        grid = self._grids[reach_max]
        if grid is None:  # a huge sparse extent: no grid
            return np.ones(len(centres), dtype=bool)
        lo, cell, level = grid
        # ⌈S · r / r_max⌉ ≤ S exactly (r / r_max ≤ 1 rounds to at most 1); 0 for r ≤ 0.
        cells_needed = np.ceil(_GRID_SUBDIVISIONS * (reach / reach_max))
        q = np.floor((centres - lo) / cell).astype(np.int64) + _GRID_PADDING
        # A centre outside the grid is clipped onto its border, where level exceeds every need.
        index = np.ravel_multi_index(q.T, level.shape, mode="clip")
        return level.ravel()[index] <= cells_needed

    def _distance_grid(self, cell: float) -> tuple[np.ndarray, float, np.ndarray] | None:
        """(lo, cell, level): level[c] = the Chebyshev distance in cells from c to the nearest
        occupied cell, capped at _GRID_SUBDIVISIONS + 1; None where the grid would be too big."""
        lo = self.points.min(axis=0)
        cells = np.floor((self.points - lo) / cell).astype(np.int64) + _GRID_PADDING
        dims = cells.max(axis=0) + _GRID_PADDING + 1
        if np.prod(dims) > _MAX_GRID_CELLS:
            return None
        grown = np.zeros(dims, dtype=bool)
        grown[cells[:, 0], cells[:, 1], cells[:, 2]] = True
        level = np.full(dims, _GRID_SUBDIVISIONS + 1, dtype=np.int8)
        level[grown] = 0
        for k in range(1, _GRID_SUBDIVISIONS + 1):
            for axis in range(3):  # separable 3 × 3 × 3 dilation: one more cell per round
                shifted = grown.copy()
                lead = [slice(None)] * 3
                trail = [slice(None)] * 3
                lead[axis], trail[axis] = slice(1, None), slice(None, -1)
                shifted[tuple(lead)] |= grown[tuple(trail)]
                shifted[tuple(trail)] |= grown[tuple(lead)]
                grown = shifted
            level[grown & (level > k)] = k
        return lo, cell, level


# The 3 × 3 × 3 cells around a sphere's own: an `IndexedCloud`'s candidates of it.
_NEIGHBOUR_CELLS = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), axis=-1).reshape(
    -1, 3
)
# Candidate pairs per block of spheres an `IndexedCloud` gathers before the exact distances
# thin them out (memory), and the candidates per sphere the chunks of grasps are sized for.
_INDEX_BLOCK_PAIRS = 4_000_000
_INDEX_DENSE_WIDTH = 2048
# (lo, cell, dims, sorted cell keys, point order)
_CellList = tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray]


class IndexedCloud(PreparedCloud):
    """A `PreparedCloud` whose candidate pairs come from a cell list instead of a dense pass over
    every point: for large clouds of the surroundings (a request's scene points). A query of
    largest threshold r sorts the points by cells of size r (once per r): a point within r of a
    sphere lies in one of the 27 cells around the sphere's, so only those are gathered, and their
    exact float64 distances kept where below the threshold. Same cost, gradient and clearance
    as a `PreparedCloud` of the points (the same pairs; sums in another order), at work that
    grows with the points near the spheres, not with all of them.
    """

    def __init__(self, cloud_frame: np.ndarray):
        cloud = _check_cloud(cloud_frame)
        self.cloud = cloud
        self.centre = cloud.mean(axis=0)
        self.points = cloud - self.centre
        self.c2 = np.einsum("ij,ij->i", self.points, self.points)
        self.c2_max = float(self.c2.max())
        self._grids = {}
        self._lists: dict[float, _CellList] = {}

    @property
    def dense_width(self) -> int:
        return min(len(self.points), _INDEX_DENSE_WIDTH)

    def _cell_list(self, reach: float) -> _CellList:
        """(lo, cell, dims, sorted cell keys, point order) for cells ≥ reach, one empty cell of
        padding on each side."""
        if reach not in self._lists:
            cell = reach * (1.0 + 1e-9)  # a pair closer than reach: at most one cell apart
            lo = self.points.min(axis=0) - cell
            q = np.floor((self.points - lo) / cell).astype(np.int64)
            dims = q.max(axis=0) + 2
            keys = np.ravel_multi_index(q.T, dims)
            order = np.argsort(keys, kind="stable")
            self._lists[reach] = (lo, cell, dims, keys[order], order)
        return self._lists[reach]

    def candidate_pairs(
        self, centres: np.ndarray, thresholds: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`_candidate_pairs` from the cell list: the pairs closer than their threshold."""
        m = len(centres)
        reach = float(thresholds.max()) if m else 0.0
        if reach <= 0.0:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros(0)
        lo, cell, dims, keys, order = self._cell_list(reach)
        # A centre more than a cell outside the padded grid has no point within reach: clipped
        # onto the border it gathers only candidates the exact distance drops.
        q = np.clip(np.floor((centres - lo) / cell).astype(np.int64), 0, dims - 1)
        around = q[:, None, :] + _NEIGHBOUR_CELLS  # (M, 27, 3)
        inside = np.all((around >= 0) & (around < dims), axis=2)
        cells = np.ravel_multi_index(around.reshape(-1, 3).T, dims, mode="clip")
        start = np.searchsorted(keys, cells, "left")
        counts = np.where(inside.ravel(), np.searchsorted(keys, cells, "right") - start, 0)
        # blocks of consecutive centres of at most _INDEX_BLOCK_PAIRS candidates (or one centre)
        total = np.cumsum(counts.reshape(m, -1).sum(axis=1))
        rows_out, diff_out, d_out = [], [], []
        first = 0
        while first < m:
            base = total[first - 1] if first else 0
            last = int(np.searchsorted(total, base + _INDEX_BLOCK_PAIRS, "right"))
            last = max(last, first + 1)
            cell_slice = slice(first * len(_NEIGHBOUR_CELLS), last * len(_NEIGHBOUR_CELLS))
            c = counts[cell_slice]
            n = int(c.sum())
            if n:
                owner = np.repeat(np.arange(first, last), len(_NEIGHBOUR_CELLS))
                rows = np.repeat(owner, c)
                at = np.repeat(start[cell_slice] - np.cumsum(c) + c, c) + np.arange(n)
                diff = np.take(centres, rows, axis=0) - np.take(self.points, order[at], axis=0)
                d = np.sqrt(np.einsum("ij,ij->i", diff, diff))
                close = d < np.take(thresholds, rows)
                rows_out.append(rows[close])
                diff_out.append(diff[close])
                d_out.append(d[close])
            first = last
        if not rows_out:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros(0)
        return np.concatenate(rows_out), np.concatenate(diff_out), np.concatenate(d_out)


def prepare_scene(cloud_frame: np.ndarray | PreparedCloud) -> PreparedCloud:
    """A `PreparedCloud` (an `IndexedCloud` among them) as is, or an `IndexedCloud` of an
    (N, 3) cloud of the surroundings."""
    return cloud_frame if isinstance(cloud_frame, PreparedCloud) else IndexedCloud(cloud_frame)


def prepare_cloud(cloud_frame: np.ndarray | PreparedCloud) -> PreparedCloud:
    """A `PreparedCloud` as is, or one built from an (N, 3) cloud."""
    return cloud_frame if isinstance(cloud_frame, PreparedCloud) else PreparedCloud(cloud_frame)


_prepared = prepare_cloud


def cloud_points(cloud_frame: np.ndarray | PreparedCloud) -> np.ndarray:
    """The (N, 3) cloud of an array or of a `PreparedCloud` (the array it was built from)."""
    return cloud_frame.cloud if isinstance(cloud_frame, PreparedCloud) else cloud_frame


def _check_scalar(value: float, name: str, positive: bool = False) -> float:
    """A finite real ≥ 0 (> 0 if positive) as float; anything else raises ValueError."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v) or v < 0.0 or (positive and v == 0.0):
        raise ValueError(f"{name} must be finite and {'>' if positive else '≥'} 0, got {value}")
    return v


def _sphere_cloud_terms(
    centres: np.ndarray, cloud: PreparedCloud, thresholds: np.ndarray, with_gradient: bool
) -> tuple[np.ndarray, np.ndarray | None]:
    """Cost and ∂C/∂x_m per gripper sphere, over the overlapping pairs only.

    Args:
        centres: (M, 3) sphere centres, centred like the cloud. thresholds: (M,) r_m + r_j + ε.
    Returns:
        cost (M,) and, if with_gradient, ∂C/∂x_m (M, 3), else None.
    """
    m = len(centres)
    near = cloud.near(centres, thresholds)
    if not near.all():
        # Spheres far from every point add nothing: evaluate only those near the cloud.
        cost = np.zeros(m)
        grad = np.zeros((m, 3)) if with_gradient else None
        if near.any():
            c, g = _sphere_cloud_terms_dense(centres[near], cloud, thresholds[near], with_gradient)
            cost[near] = c
            if grad is not None:
                grad[near] = g
        return cost, grad
    return _sphere_cloud_terms_dense(centres, cloud, thresholds, with_gradient)


def _candidate_pairs(
    centres: np.ndarray, cloud: PreparedCloud, thresholds: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sphere × point pairs that may lie closer than the sphere's threshold, exactly: none
    with d < thr is missed, and others may come along (their overlap is ≤ 0).

    Args:
        centres: (M, 3) sphere centres, centred like the cloud. thresholds: (M,) distances.
    Returns:
        rows (P,) sphere indices in ascending order, diff (P, 3) = x_m − x_j, d (P,) = ‖diff‖.
    """
    return cloud.candidate_pairs(centres, thresholds)


def _dense_candidate_pairs(
    centres: np.ndarray, cloud: PreparedCloud, thresholds: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`_candidate_pairs` of a `PreparedCloud`: one dense float32 matrix product preselects the
    pairs (conservatively); they are then recomputed in float64, so rounding never changes a
    value."""
    m, n = len(centres), len(cloud)
    x2 = np.einsum("ij,ij->i", centres, centres)
    thr2 = thresholds**2
    slack = _PRESELECT_SLACK * (x2 + cloud.c2_max + thr2)
    # d² − thr² − slack as one matrix product: [x, |x|² − thr² − slack, 1] · [−2c, 1, |c|²]ᵀ
    # (written into float32 column by column: the same rounding as a float64 stack's astype).
    lhs = np.empty((m, 5), dtype=np.float32)
    lhs[:, :3] = centres
    lhs[:, 3] = x2 - thr2 - slack
    lhs[:, 4] = 1.0
    # flatnonzero + divmod is several times faster than a 2-D nonzero on the mask.
    rows, cols = np.divmod(np.flatnonzero(lhs @ cloud.rhs32 < 0.0), n)
    # (np.take gathers rows about twice as fast as fancy indexing.)
    diff = np.take(centres, rows, axis=0) - np.take(cloud.points, cols, axis=0)
    return rows, diff, np.sqrt(np.einsum("ij,ij->i", diff, diff))


def _sphere_cloud_terms_dense(
    centres: np.ndarray, cloud: PreparedCloud, thresholds: np.ndarray, with_gradient: bool
) -> tuple[np.ndarray, np.ndarray | None]:
    """`_sphere_cloud_terms` over every sphere × point pair (see `_candidate_pairs`)."""
    m = len(centres)
    rows, diff, d = _candidate_pairs(centres, cloud, thresholds)
    overlap = np.take(thresholds, rows) - d
    active = overlap > 0.0
    cost = np.bincount(rows, weights=np.where(active, overlap, 0.0), minlength=m)
    if not with_gradient:
        return cost, None
    # ∂relu(thr − d)/∂x_m = −(x_m − x_j) / d; a coincident pair (d = 0) has no direction.
    scale = np.where(active & (d > 0.0), -1.0 / np.where(d > 0.0, d, 1.0), 0.0)
    grad = np.stack([np.bincount(rows, weights=diff[:, k] * scale, minlength=m) for k in range(3)])
    return cost, grad.T


def _cost_and_gradient(
    T_frame_hand: np.ndarray,
    cloud_frame: np.ndarray | PreparedCloud,
    cloud_radius: float,
    margin: float,
    width: float | np.ndarray,
    with_gradient: bool,
) -> tuple[np.ndarray, np.ndarray | None]:
    T = _check_poses(T_frame_hand)
    cloud = _prepared(cloud_frame)
    cloud_radius = _check_scalar(cloud_radius, "cloud_radius")
    margin = _check_scalar(margin, "margin")
    centre = cloud.centre
    x = sphere_centres(T, width) - centre  # (B, S, 3)
    B, S = x.shape[:2]
    thresholds = sphere_radii() + cloud_radius + margin  # (S,)
    chunk = max(1, _MAX_PAIRS // (S * cloud.dense_width))
    tiled = np.tile(thresholds, min(B, chunk))  # (chunk · S,) one chunk's sphere thresholds
    cost = np.zeros(B)
    grad = np.zeros((B, 6)) if with_gradient else None
    for start in range(0, B, chunk):
        xs = x[start : start + chunk]
        b = len(xs)
        c, g = _sphere_cloud_terms(xs.reshape(-1, 3), cloud, tiled[: b * S], with_gradient)
        cost[start : start + b] = c.reshape(b, S).sum(axis=1)
        if grad is not None:
            g = g.reshape(b, S, 3)
            lever = xs - (T[start : start + b, :3, 3] - centre)[:, None, :]
            grad[start : start + b, :3] = g.sum(axis=1)
            grad[start : start + b, 3:] = _cross(lever, g).sum(axis=1)
    return cost, grad


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross of (..., 3) arrays, the same formula and bits, without its axis handling (a few
    µs a call, which adds up over a request's guidance passes)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def collision_cost(
    T_frame_hand: np.ndarray,
    cloud_frame: np.ndarray | PreparedCloud,
    cloud_radius: float = CLOUD_RADIUS,
    margin: float = MARGIN,
    width: float | np.ndarray = OPEN_WIDTH,
) -> np.ndarray:
    """The paper's collision cost C(G) of gripper poses against a point cloud.

    Args:
        T_frame_hand: (B, 4, 4) hand poses.
        cloud_frame: (N, 3) point-cloud sphere centres, N ≥ 1, in the same frame.
        cloud_radius: r_j in metres, ≥ 0. margin: ε in metres, ≥ 0.
        width: float or (B,) gripper opening in [0, OPEN_WIDTH] m.
    Returns:
        (B,) cost in metres (sum of the overlaps of all sphere pairs within the margin).
    """
    return _cost_and_gradient(T_frame_hand, cloud_frame, cloud_radius, margin, width, False)[0]


def collision_cost_and_gradient(
    T_frame_hand: np.ndarray,
    cloud_frame: np.ndarray | PreparedCloud,
    cloud_radius: float = CLOUD_RADIUS,
    margin: float = MARGIN,
    width: float | np.ndarray = OPEN_WIDTH,
) -> tuple[np.ndarray, np.ndarray]:
    """C(G) and its gradient in the local joint parameterisation q = (p, e) at q = 0.

    Args: as `collision_cost`.
    Returns:
        cost (B,) and grad (B, 6) = [∂C/∂p, ∂C/∂e]: ∂C/∂p is dimensionless (a sum of unit
        vectors over the overlapping pairs), ∂C/∂e in metres per radian, for `apply_joint_step`.
    """
    return _cost_and_gradient(T_frame_hand, cloud_frame, cloud_radius, margin, width, True)


def in_collision(
    T_frame_hand: np.ndarray,
    cloud_frame: np.ndarray | PreparedCloud,
    cloud_radius: float = CLOUD_RADIUS,
    margin: float = 0.0,
    width: float | np.ndarray = OPEN_WIDTH,
) -> np.ndarray:
    """Whether any gripper sphere overlaps any cloud sphere (closer than r_m + r_j + margin).

    Args: as `collision_cost`, with margin 0 by default (touching is not a collision).
    Returns:
        (B,) bool.
    """
    return collision_cost(T_frame_hand, cloud_frame, cloud_radius, margin, width) > 0.0


def euler_xyz_to_rotmat(e: np.ndarray) -> np.ndarray:
    """Rz(e₃) Ry(e₂) Rx(e₁): rotations about the fixed x, then y, then z axes.

    Args:
        e: (..., 3) angles in radians.
    Returns:
        (..., 3, 3).
    """
    e = np.asarray(e, dtype=float)
    if e.ndim < 1 or e.shape[-1] != 3:
        raise ValueError(f"e must have shape (..., 3), got {e.shape}")
    cx, cy, cz = np.cos(e[..., 0]), np.cos(e[..., 1]), np.cos(e[..., 2])
    sx, sy, sz = np.sin(e[..., 0]), np.sin(e[..., 1]), np.sin(e[..., 2])
    rows = [
        cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx,
        sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx,
        -sy, cy * sx, cy * cx,
    ]  # fmt: skip
    return np.stack(rows, axis=-1).reshape(*e.shape[:-1], 3, 3)


def apply_joint_step(T_frame_hand: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """Move poses by joint steps: R' = Rz(e₃) Ry(e₂) Rx(e₁) R, t' = t + p (about the hand origin).

    Args:
        T_frame_hand: (B, 4, 4) hand poses. dq: (B, 6) = [p, e], p in metres in `frame`, e the
            world-frame xyz Euler angles in radians.
    Returns:
        (B, 4, 4) new poses; a zero step returns the pose bit for bit.
    """
    T = _check_poses(T_frame_hand)
    dq = np.asarray(dq, dtype=float)
    if dq.shape != (len(T), 6):
        raise ValueError(f"dq must have shape {(len(T), 6)}, got {dq.shape}")
    out = T.copy()
    out[:, :3, :3] = euler_xyz_to_rotmat(dq[:, 3:]) @ T[:, :3, :3]
    out[:, :3, 3] = T[:, :3, 3] + dq[:, :3]
    return out


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """Scale each row of v (B, k) down to norm ≤ limit, keeping its direction."""
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    return v * np.minimum(1.0, limit / np.maximum(norm, np.finfo(float).tiny))


def guidance_step(
    T_frame_hand: np.ndarray,
    cloud_frame: np.ndarray | PreparedCloud,
    step_size: float,
    cloud_radius: float = CLOUD_RADIUS,
    margin: float = MARGIN,
    width: float | np.ndarray = OPEN_WIDTH,
    max_translation: float = MAX_TRANSLATION,
    max_rotation: float = MAX_ROTATION,
    table: TablePlane | None = None,
    table_margin: float = TABLE_MARGIN,
    scene: np.ndarray | PreparedCloud | None = None,
) -> np.ndarray:
    """One clipped gradient-descent step on the collision cost: T ← T(clip(−λ ∇C)).

    Args:
        T_frame_hand: (B, 4, 4) hand poses. cloud_frame: (N, 3).
        step_size: λ ≥ 0, already scaled by the sampler (see the module docstring).
        cloud_radius, margin, width: as `collision_cost`.
        max_translation: δ_p > 0, bound of ‖p‖ in metres. max_rotation: δ_r > 0, bound of ‖e‖ in
            radians; the angle of the composed Euler rotation exceeds ‖e‖ by a relative
            ≤ ‖e‖ / (6√3) (second-order cross terms; 0.8 % at 5°).
        table: a plane in the same frame: its half-space cost (`gdn_core.table`, at
            table_margin) joins the cloud's, so grasps are pushed off the table too.
        scene: (N, 3) points of the surroundings in the same frame (or their `IndexedCloud`):
            their collision cost, at the same radius and margin, joins the cloud's.
    Returns:
        (B, 4, 4) guided poses; poses with zero cost are returned unchanged.
    """
    step_size = _check_scalar(step_size, "step_size")
    max_translation = _check_scalar(max_translation, "max_translation", True)
    max_rotation = _check_scalar(max_rotation, "max_rotation", True)
    _, grad = collision_cost_and_gradient(T_frame_hand, cloud_frame, cloud_radius, margin, width)
    if table is not None:
        grad = grad + table_cost_and_gradient(T_frame_hand, table, table_margin, width)[1]
    if scene is not None:
        scene_grad = collision_cost_and_gradient(
            T_frame_hand, prepare_scene(scene), cloud_radius, margin, width
        )[1]
        grad = grad + scene_grad
    dq = -step_size * grad
    dq = np.concatenate(
        [_clip_norm(dq[:, :3], max_translation), _clip_norm(dq[:, 3:], max_rotation)], axis=1
    )
    return apply_joint_step(T_frame_hand, dq)


def guide_poses(
    T_frame_hand: np.ndarray,
    cloud_frame: np.ndarray | PreparedCloud,
    num_steps: int,
    step_size: float,
    cloud_radius: float = CLOUD_RADIUS,
    margin: float = MARGIN,
    width: float | np.ndarray = OPEN_WIDTH,
    max_translation: float = MAX_TRANSLATION,
    max_rotation: float = MAX_ROTATION,
    table: TablePlane | None = None,
    table_margin: float = TABLE_MARGIN,
    scene: np.ndarray | PreparedCloud | None = None,
) -> np.ndarray:
    """M = num_steps guidance steps, each at the gradient of the pose the last one reached.

    Args:
        T_frame_hand: (B, 4, 4). cloud_frame: (N, 3). num_steps: M ≥ 0.
        The other arguments as `guidance_step`.
    Returns:
        (B, 4, 4) guided poses.
    """
    if isinstance(num_steps, bool) or not isinstance(num_steps, int | np.integer) or num_steps < 0:
        raise ValueError(f"num_steps must be an integer ≥ 0, got {num_steps!r}")
    T = _check_poses(T_frame_hand).copy()
    cloud = _prepared(cloud_frame)
    scene = None if scene is None else prepare_scene(scene)
    per_grasp = np.ndim(width) > 0
    widths = np.broadcast_to(np.asarray(width, dtype=float), (len(T),)) if per_grasp else width
    moving = np.arange(len(T))  # the grasps the last step moved
    for _ in range(num_steps):
        stepped = guidance_step(
            T[moving],
            cloud,
            step_size,
            cloud_radius,
            margin,
            widths[moving] if per_grasp else width,
            max_translation,
            max_rotation,
            table,
            table_margin,
            scene,
        )
        # A step depends on the grasp's own pose (and width) alone, so one it left in place (at
        # zero cost, most of them) would stay there: the next steps evaluate only those moved.
        moved = np.any(stepped != T[moving], axis=(1, 2))
        T[moving] = stepped
        moving = moving[moved]
        if not len(moving):
            break
    return T


def sphere_clearance(
    T_frame_hand: np.ndarray,
    cloud_frame: np.ndarray | PreparedCloud,
    cap: float,
    width: float | np.ndarray = OPEN_WIDTH,
) -> np.ndarray:
    """The smallest gap between a gripper sphere's surface and a point, capped at cap.

    Args:
        T_frame_hand: (B, 4, 4). cloud_frame: (N, 3). cap: metres > 0. width: as collision_cost.
    Returns:
        (B,) in [−max radius, cap]: negative where a point lies inside a sphere.
    """
    T = _check_poses(T_frame_hand)
    prepared = _prepared(cloud_frame)
    cap = _check_scalar(cap, "cap", positive=True)
    x = (sphere_centres(T, width) - prepared.centre).reshape(-1, 3)  # (B·S, 3)
    radii = np.tile(sphere_radii(), len(T))
    reach = radii + cap
    gap = np.full(len(x), cap)
    near = np.flatnonzero(prepared.near(x, reach))
    step = max(1, _MAX_PAIRS // prepared.dense_width)
    for start in range(0, len(near), step):
        r = near[start : start + step]
        # Spheres without a candidate have every point beyond radius + cap: their gap is cap.
        rows, _, d = _candidate_pairs(x[r], prepared, reach[r])
        if len(rows):
            first = np.flatnonzero(np.diff(rows, prepend=-1))  # rows ascend: segment starts
            hit = r[rows[first]]
            gap[hit] = np.minimum(cap, np.minimum.reduceat(d, first) - radii[hit])
    return gap.reshape(len(T), -1).min(axis=1)
