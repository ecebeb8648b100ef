"""The compiled loops of `_loops.c`, through ctypes: what NumPy array passes cannot do fast.

Parts of the service's stages were bound by the count of NumPy passes, not by their arithmetic:
the guidance's sphere × point sums (26 passes a request, ~10⁴ pairs each, ~23 ms of small array
operations), farthest-point sampling (one pass per pick, ~1000 picks), SO(3) Exp and Log on
batches of 100 (~80 calls a request, ~40 array operations each) and the table's cost (26 calls).
Their nine loops are plain C on float64 / int64 arrays: `pip install` compiles `_loops.c` with
the package where it finds a C compiler (setup.py: an optional extension; without one the
install warns and goes on). This module loads the library once and checks every array's dtype,
shape, layout and finiteness before a call (a cell list's once, when it is built), so a wrong
argument is a ValueError here rather than a read out of bounds there. Where the library is not
built, or GDN_NATIVE_LOOPS=0, each loop runs its NumPy twin (`gdn_core.loops_numpy`, slower)
after the same checks, with a warning at import. The callers: `gdn_core.guidance`,
`gdn_core.pointcloud`, `gdn_core.so3`, `gdn_core.igso3`, `gdn_core.table` and
`gdn_core.hand_crop` (the evaluator's crops: 13 per grasp when the evaluator guides the sampler).

The sphere sums (the guidance cost, its gradient, the spheres' clearance) visit, for each
sphere, only the points of the cells within its threshold: a `CellList` sorts the cloud by
cells once. The sums run sphere by sphere in the points' cell order, so they differ from a
dense NumPy sum in the last bits only (tests/core/test_guidance.py and test_loops.py hold them
to a naive double loop and a dense NumPy sum at 1e-12).
"""

from __future__ import annotations

import ctypes
import importlib.util
import os
import warnings

import numpy as np

from gdn_core import loops_numpy

# GDN_NATIVE_LOOPS=0 runs the NumPy twins even where the library is built (what an install
# without a C compiler runs; tests/core/test_loops.py compares the two).
NATIVE_SETTING = "GDN_NATIVE_LOOPS"


def _load_library() -> ctypes.CDLL | None:
    """The compiled `_loops.c`, or None (with a warning) where it is not built or turned off."""
    if os.environ.get(NATIVE_SETTING, "1").strip() == "0":
        return None
    spec = importlib.util.find_spec("gdn_core._loops")
    if spec is None or spec.origin is None:
        warnings.warn(
            "gdn_core._loops is not built (no C compiler at install time?): the NumPy loops run "
            "instead, a request several times slower. Install a C compiler and reinstall "
            "(pip install -e .) for the compiled ones.",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    lib = ctypes.CDLL(spec.origin)
    # Arrays go as their data pointers (c_void_p): ndpointer's own checks cost ~5 µs an
    # argument. `_array` checks dtype, layout and shape instead.
    P, N, D = ctypes.c_void_p, ctypes.c_int64, ctypes.c_double
    cells = [P, P, P, D, P]  # a cell list: points (N, 3), starts (cells + 1,), lo, cell, dims
    signatures = {
        "overlap_terms": [P, N, N, P, P, *cells, P, P],
        "sphere_gaps": [P, N, P, D, *cells, P],
        "farthest_points": [P, N, P, N, P],
        "table_terms": [P, N, P, D, D, P, N, ctypes.c_int, D, P, P],
        "igso3_quantiles": [P, P, N, P, P, N, P, N, P, P],
        "rotvec_to_rotmat": [P, N, P],
        "rotmat_to_quat": [P, N, P],
        "rotmat_to_rotvec": [P, N, P],
        "hand_crop_points": [P, N, P, N, N, P, P, D, P, P, P, P],
    }
    for name, argtypes in signatures.items():
        getattr(lib, name).argtypes = argtypes
        getattr(lib, name).restype = None
    return lib


_lib = _load_library()
NATIVE = _lib is not None  # False: every loop below runs its NumPy twin (`gdn_core.loops_numpy`)


def _array(a: np.ndarray, shape: tuple[int, ...], dtype: type, name: str) -> np.ndarray:
    """a as a C-contiguous array of dtype and shape, finite, or ValueError."""
    out = np.ascontiguousarray(a, dtype=dtype)
    if out.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {out.shape}")
    return _finite(out, name)


def _finite(a: np.ndarray, name: str) -> np.ndarray:
    """a, or ValueError when it holds NaN or ±inf: the loops index cells and tables by their
    inputs (C casts them to integers), so a non-finite value is refused here rather than
    met there (`_loops.c` visits no cell for one, as a second line)."""
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite, got {int((~np.isfinite(a)).sum())} NaN or inf")
    return a


def _finite_scalar(value: float, name: str) -> float:
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


# A cell list's cells (its `starts` array: 8 bytes each) stay below this; a cloud spread wider
# than that at the asked cell size gets larger cells (the sums are the same, only slower).
MAX_CELLS = 2_000_000


class CellList:
    """A cloud sorted by cells, for the sphere loops: points[starts[c] : starts[c + 1]] lie in
    cell c (row-major over dims, anchored at lo, cells of side `cell`). A sphere of threshold r
    visits the (2⌈r / cell⌉ + 1)³ cells around its own. The arrays are checked against each
    other once, here (the C loops index starts by dims and points by starts), and their
    pointers kept for the calls (valid while the list lives). `build_cell_list` makes one."""

    def __init__(
        self,
        points: np.ndarray,
        starts: np.ndarray,
        lo: np.ndarray,
        cell: float,
        dims: np.ndarray,
    ):
        self.dims = _array(dims, (3,), np.int64, "dims")
        if np.any(self.dims < 1):
            raise ValueError(f"dims must be ≥ 1, got {self.dims}")
        self.starts = _array(starts, (int(np.prod(self.dims)) + 1,), np.int64, "starts")
        if self.starts[0] != 0 or np.any(np.diff(self.starts) < 0):
            raise ValueError("starts must ascend from 0")
        self.points = _array(points, (int(self.starts[-1]), 3), np.float64, "points")
        if not 0.0 < cell < np.inf:
            raise ValueError(f"cell must be > 0 and finite, got {cell}")
        self.cell = float(cell)
        self.lo = _array(lo, (3,), np.float64, "lo")
        self.args = (self.points.ctypes.data, self.starts.ctypes.data, self.lo.ctypes.data,
                     self.cell, self.dims.ctypes.data)  # fmt: skip


def build_cell_list(points: np.ndarray, cell: float) -> CellList:
    """The `CellList` of (N, 3) points at cells of side ≥ cell (larger where the cloud's extent
    would need more than MAX_CELLS cells). N ≥ 1, cell > 0."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"points must have shape (N, 3) with N ≥ 1, got {points.shape}")
    _finite(points, "points")
    if not 0.0 < cell < np.inf:
        raise ValueError(f"cell must be > 0 and finite, got {cell}")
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
    return CellList(points[order], starts, lo, cell, dims)


def overlap_terms(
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
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 3:
        raise ValueError(f"x must have shape (B, S, 3), got {x.shape}")
    _finite(x, "x")
    B, S = x.shape[:2]
    thresholds = _array(thresholds, (S,), np.float64, "thresholds")
    levers = _array(levers, (B, 3), np.float64, "levers")
    if _lib is None:
        return loops_numpy.overlap_terms(x, thresholds, levers, cells)
    cost, grad = np.empty(B), np.empty((B, 6))
    _lib.overlap_terms(
        x.ctypes.data, B, S, thresholds.ctypes.data, levers.ctypes.data, *cells.args,
        cost.ctypes.data, grad.ctypes.data,
    )  # fmt: skip
    return cost, grad


def sphere_gaps(x: np.ndarray, radii: np.ndarray, cap: float, cells: CellList) -> np.ndarray:
    """The gap between each sphere's surface and its nearest point, capped at cap.

    Args:
        x: (M, 3) sphere centres in the cell list's frame. radii: (M,) ≥ 0. cap: > 0.
    Returns:
        (M,) min(cap, min_j ‖x_m − p_j‖ − r_m): negative where a point lies inside a sphere.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"x must have shape (M, 3), got {x.shape}")
    _finite(x, "x")
    radii = _array(radii, (len(x),), np.float64, "radii")
    cap = _finite_scalar(cap, "cap")
    if _lib is None:
        return loops_numpy.sphere_gaps(x, radii, cap, cells)
    out = np.empty(len(x))
    _lib.sphere_gaps(x.ctypes.data, len(x), radii.ctypes.data, cap, *cells.args, out.ctypes.data)
    return out


def farthest_points(p: np.ndarray, start_index: int, m: int) -> np.ndarray:
    """`_loops.c`'s farthest_points: p (3, n) coordinates by axis → order (m,) from start_index,
    1 ≤ m ≤ n."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] != 3:
        raise ValueError(f"p must have shape (3, n), got {p.shape}")
    _finite(p, "p")
    n = p.shape[1]
    if not 1 <= m <= n or not 0 <= start_index < n:
        raise ValueError(f"need 1 ≤ m ≤ n and 0 ≤ start_index < n, got m={m}, n={n}")
    if _lib is None:
        return loops_numpy.farthest_points(p, start_index, m)
    order = np.empty(m, dtype=np.int64)
    order[0] = start_index
    min_d2 = np.full(n, np.inf)
    _lib.farthest_points(p.ctypes.data, n, order.ctypes.data, m, min_d2.ctypes.data)
    return order


def table_terms(
    T: np.ndarray,
    normal: np.ndarray,
    offset: float,
    margin: float,
    vertices: np.ndarray,
    reach: float,
) -> tuple[np.ndarray, np.ndarray]:
    """`_loops.c`'s table_terms: T (B, 4, 4), the plane's normal (3,) and offset, margin, the
    hand-frame hull vertices (V, 3) or (B, V, 3), reach → cost (B,), grad (B, 6)."""
    T = np.ascontiguousarray(T, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T must have shape (B, 4, 4), got {T.shape}")
    _finite(T, "T")
    B = len(T)
    normal = _array(normal, (3,), np.float64, "normal")
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    per_pose = vertices.ndim == 3
    V = vertices.shape[-2] if vertices.ndim >= 2 else 0
    if vertices.shape != ((B, V, 3) if per_pose else (V, 3)):
        raise ValueError(f"vertices must have shape (V, 3) or ({B}, V, 3), got {vertices.shape}")
    _finite(vertices, "vertices")
    offset, margin = _finite_scalar(offset, "offset"), _finite_scalar(margin, "margin")
    reach = _finite_scalar(reach, "reach")
    if _lib is None:
        return loops_numpy.table_terms(T, normal, offset, margin, vertices, reach)
    cost, grad = np.empty(B), np.empty((B, 6))
    _lib.table_terms(
        T.ctypes.data, B, normal.ctypes.data, float(offset), float(margin),
        vertices.ctypes.data, V, int(per_pose), float(reach), cost.ctypes.data,
        grad.ctypes.data,
    )  # fmt: skip
    return cost, grad


def igso3_quantiles(
    eps: np.ndarray,
    u: np.ndarray,
    eps_grid: np.ndarray,
    log_grid: np.ndarray,
    u_grid: np.ndarray,
    table: np.ndarray,
) -> np.ndarray:
    """`_loops.c`'s igso3_quantiles: eps and u of one shape, flattened, and the inverse-CDF
    table (E,), (E,), (U,), (E, U) → ω (n,), flat."""
    eps = _finite(np.ascontiguousarray(eps, dtype=np.float64).ravel(), "eps")
    u = _array(np.ravel(u), eps.shape, np.float64, "u")
    E, U = len(eps_grid), len(u_grid)
    if E < 2 or U < 2:
        raise ValueError(f"the table needs ≥ 2 rows and columns, got {E} × {U}")
    eps_grid = _array(eps_grid, (E,), np.float64, "eps_grid")
    log_grid = _array(log_grid, (E,), np.float64, "log_grid")
    u_grid = _array(u_grid, (U,), np.float64, "u_grid")
    table = _array(table, (E, U), np.float64, "table")
    if _lib is None:
        return loops_numpy.igso3_quantiles(eps, u, eps_grid, log_grid, u_grid, table)
    out = np.empty(len(eps))
    _lib.igso3_quantiles(
        eps.ctypes.data, u.ctypes.data, len(eps), eps_grid.ctypes.data, log_grid.ctypes.data,
        E, u_grid.ctypes.data, U, table.ctypes.data, out.ctypes.data,
    )  # fmt: skip
    return out


def _so3(name: str, x: np.ndarray, tail_in: tuple[int, ...], tail_out: tuple[int, ...]):
    """One of the SO(3) loops over a batch (..., *tail_in) of float64 → (..., *tail_out)."""
    x = np.asarray(x)
    if x.ndim < len(tail_in) or x.shape[x.ndim - len(tail_in) :] != tail_in:
        raise ValueError(f"the array must have shape (..., {tail_in}), got {x.shape}")
    batch = x.shape[: x.ndim - len(tail_in)]
    flat = _finite(np.ascontiguousarray(x, dtype=np.float64).reshape(-1, *tail_in), "the array")
    if _lib is None:
        out = getattr(loops_numpy, name)(flat)
    else:
        out = np.empty((len(flat), *tail_out))
        getattr(_lib, name)(flat.ctypes.data, len(flat), out.ctypes.data)
    return out.reshape(*batch, *tail_out)


def rotvec_to_rotmat(v: np.ndarray) -> np.ndarray:
    """`_loops.c`'s SO(3) Exp: (..., 3) float64 → (..., 3, 3)."""
    return _so3("rotvec_to_rotmat", v, (3,), (3, 3))


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """`_loops.c`'s Shepperd quaternion: (..., 3, 3) float64 → (..., 4) [x, y, z, w], w ≥ 0."""
    return _so3("rotmat_to_quat", R, (3, 3), (4,))


def rotmat_to_rotvec(R: np.ndarray) -> np.ndarray:
    """`_loops.c`'s SO(3) Log: (..., 3, 3) float64 → (..., 3)."""
    return _so3("rotmat_to_rotvec", R, (3, 3), (3,))


def hand_crop_points(
    points: np.ndarray,
    T_hand_frame: np.ndarray,
    k: int,
    lo: np.ndarray,
    hi: np.ndarray,
    centre_z: float,
) -> tuple[np.ndarray, np.ndarray]:
    """`_loops.c`'s hand_crop_points: the cloud points (P, 3) in each hand frame T_hand_frame
    (n, 4, 4), z less centre_z; of those inside [lo, hi] (3,) the k ≥ 1 nearest the origin,
    nearest first → crop (n, k, 3) float64 (zeros past each count), count (n,) int64."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (P, 3), got {points.shape}")
    _finite(points, "points")
    T = np.ascontiguousarray(T_hand_frame, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T_hand_frame must have shape (n, 4, 4), got {T.shape}")
    _finite(T, "T_hand_frame")
    lo, hi = _array(lo, (3,), np.float64, "lo"), _array(hi, (3,), np.float64, "hi")
    centre_z = _finite_scalar(centre_z, "centre_z")
    if k < 1:
        raise ValueError(f"k must be ≥ 1, got {k}")
    if _lib is None:
        return loops_numpy.hand_crop_points(points, T, k, lo, hi, centre_z)
    n = len(T)
    crop = np.zeros((n, k, 3))
    count = np.zeros(n, dtype=np.int64)
    scratch_d2, scratch_index = np.empty(len(points)), np.empty(len(points), dtype=np.int64)
    _lib.hand_crop_points(
        points.ctypes.data,
        len(points),
        T.ctypes.data,
        n,
        k,
        lo.ctypes.data,
        hi.ctypes.data,
        centre_z,
        crop.ctypes.data,
        count.ctypes.data,
        scratch_d2.ctypes.data,
        scratch_index.ctypes.data,
    )
    return crop, count
