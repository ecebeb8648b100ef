"""The table: a plane in some frame, a RANSAC fit of one from points, and the half-space cost that
pushes grasps off it.

A `TablePlane` is {x : n·x = offset} with unit normal n pointing to the free side (up, in the
base frame); the signed height of a point above it is n·x − offset. The gripper's lowest point
above a plane is one of its collision hulls' vertices (`gdn_core.gripper.hull_vertices`, each
part is convex), so both the table filter and the table cost use those vertices: the cost is 0
exactly where the filter passes a grasp at the same margin.

The cost, for hull vertices v_k(G) of the open gripper and a margin ε ≥ 0:

    C_table(G) = Σ_k relu(ε − (n·v_k − offset)),

the total depth of the vertices below the plane lifted by ε. Its gradient in the guidance's
local joint parameterisation (`gdn_core.guidance`) is ∂C/∂p = −n · (active vertices) and
∂C/∂e = Σ_active (v_k − t) × (−n).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gdn_core import gripper, loops
from gdn_core.defaults import TABLE_MARGIN
from gdn_core.frames import UP_BASE

# A request's scene points at most this high above the table plane are the table's (m: depth
# noise, RANSAC_THRESHOLD and the table's flatness): the plane filters grasps against it exactly,
# where the scene's spheres would reject every grasp whose finger tips come near it.
SCENE_TABLE_BAND = 0.01
# RANSAC: a point within this distance of a candidate plane supports it (m: depth noise and a
# table's flatness); a fit needs this share of the points and at least MIN_TABLE_POINTS of them.
RANSAC_THRESHOLD = 0.004
RANSAC_ITERATIONS = 200
# Hypotheses are scored on at most this many of the points (memory: iterations × this).
RANSAC_SCORE_POINTS = 2000
MIN_INLIER_FRACTION = 0.3
MIN_TABLE_POINTS = 30
# A table's normal lies within this angle of the base frame's +z (gravity is known).
MAX_TABLE_TILT_DEG = 30.0
# A model that sees the table as points (metadata `table_points` > 0) gets them on a disc of this
# radius (m) about the foot of the object cloud's mean on the plane (`cloud_with_table`).
TABLE_PATCH_RADIUS = 0.2


@dataclass(frozen=True)
class TablePlane:
    """The plane n·x = offset in one frame, n (3,) a unit vector towards the free side."""

    normal: np.ndarray
    offset: float

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, dtype=np.float64)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or not np.isfinite(self.offset):
            raise ValueError(
                f"a plane needs a finite normal (3,) and offset, got {n}, {self.offset}"
            )
        norm = float(np.linalg.norm(n))
        if abs(norm - 1.0) > 1e-6:
            raise ValueError(f"the plane's normal must be a unit vector, its norm is {norm:g}")
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "offset", float(self.offset))

    @classmethod
    def horizontal(cls, height: float) -> TablePlane:
        """The plane z = height of the base frame, facing up."""
        return cls(UP_BASE.copy(), height)

    def expressed_in(self, T_this_other: np.ndarray) -> TablePlane:
        """The same plane in frame `other`, given T_this_other (4, 4) from `other` to this
        plane's frame: n·(R x + t) = offset ⇔ (Rᵀn)·x = offset − n·t."""
        T = np.asarray(T_this_other, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"T_this_other must have shape (4, 4), got {T.shape}")
        return TablePlane(T[:3, :3].T @ self.normal, self.offset - float(self.normal @ T[:3, 3]))

    @property
    def tilt_deg(self) -> float:
        """The angle between the normal and the base frame's +z (a level table: 0)."""
        return float(np.degrees(np.arccos(np.clip(self.normal @ UP_BASE, -1.0, 1.0))))

    def heights(self, points: np.ndarray) -> np.ndarray:
        """Signed heights (...,) of points (..., 3) above the plane."""
        return np.asarray(points) @ self.normal - self.offset


def clears_plane(
    T_frame_hand: np.ndarray,
    plane: TablePlane,
    margin: float,
    width: float | np.ndarray = gripper.OPEN_WIDTH,
) -> np.ndarray:
    """Which poses keep the gripper's collision hulls ≥ margin above the plane (exact: the
    lowest point of a convex hull is one of its vertices).

    Args:
        T_frame_hand: (..., 4, 4) hand poses in the plane's frame. margin: m. width: opening.
    Returns:
        (...,) bool: min over the hull vertices of n·v ≥ offset + margin.
    """
    lowest = (gripper.hull_vertices(T_frame_hand, width) @ plane.normal).min(axis=-1)
    return lowest >= plane.offset + margin


def labels_on_tables(
    T_obj_hand: np.ndarray, labels: np.ndarray, T_table_obj: np.ndarray
) -> np.ndarray:
    """A table-scene dataset's labels of grasps with each rest's table present: a grasp holds
    (its floating label) and its open gripper clears the table z = 0.

    Args:
        T_obj_hand: (M, 4, 4) grasps in the object frame. labels: (M,) bool, floating.
        T_table_obj: (R, 4, 4) the object's rests in the table's frame.
    Returns:
        (R + 1, M) bool: row 0 the floating labels, row r those with rest r's table.
    """
    table = TablePlane.horizontal(0.0)
    rows = [labels] + [labels & clears_plane(T @ T_obj_hand, table, 0.0) for T in T_table_obj]
    return np.stack(rows)


def table_cost_and_gradient(
    T_frame_hand: np.ndarray,
    plane: TablePlane,
    margin: float = TABLE_MARGIN,
    width: float | np.ndarray = gripper.OPEN_WIDTH,
) -> tuple[np.ndarray, np.ndarray]:
    """C_table (module docstring) and its gradient in the local joint parameterisation.

    Args:
        T_frame_hand: (B, 4, 4) hand poses in the plane's frame.
        plane: the table. margin: ε ≥ 0 (m). width: float or (B,) opening.
    Returns:
        cost (B,) in metres and grad (B, 6) = [∂C/∂p, ∂C/∂e], as
        `gdn_core.guidance.collision_cost_and_gradient`'s.
    """
    T = np.asarray(T_frame_hand, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T_frame_hand must have shape (B, 4, 4), got {T.shape}")
    if not margin >= 0.0:
        raise ValueError(f"margin must be ≥ 0, got {margin}")
    # A loop in C (`gdn_core.loops`; 26 calls a request, ~25 array operations each as NumPy).
    # A vertex lies at most HULL_REACH from the hand origin: a pose whose origin stands that far
    # above the margin has no vertex within it (during guidance most do) and is skipped; the
    # others' heights are taken in the hand frame, (Rᵀn)·v + (n·t − offset), and the torque of
    # their active vertices as (R Σ v) × (−n).
    v_hand = gripper.hand_to_hull_vertices(width)  # (V, 3), or (B, V, 3) for per-pose widths
    if v_hand.ndim == 3 and len(v_hand) != len(T):
        raise ValueError(f"width must be a float or ({len(T)},), got {np.shape(width)}")
    return loops.table_terms(T, plane.normal, plane.offset, margin, v_hand, gripper.HULL_REACH)


def plane_patch(plane: TablePlane, centre: np.ndarray, radius: float, n: int) -> np.ndarray:
    """(n, 3) points on the plane, a sunflower disc of `radius` about the foot of `centre` (3,):
    deterministic, evenly spread (point k at radius √((k + ½)/n), the golden angle apart)."""
    foot = np.asarray(centre, dtype=np.float64) - plane.heights(centre) * plane.normal
    helper = np.eye(3)[int(np.argmin(np.abs(plane.normal)))]
    e1 = np.cross(plane.normal, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(plane.normal, e1)
    k = np.arange(n) + 0.5
    r = radius * np.sqrt(k / n)
    theta = k * np.pi * (3.0 - np.sqrt(5.0))
    return foot + (r * np.cos(theta))[:, None] * e1 + (r * np.sin(theta))[:, None] * e2


def cloud_with_table(
    points_object: np.ndarray, plane: TablePlane | None, table_points: int
) -> np.ndarray:
    """The encoder's cloud of a model that sees the table as points: the object's points (P, 3)
    then `table_points` points of the plane (`plane_patch` about their mean) or, without a table,
    the first `table_points` object points again (as the floating views were trained)."""
    if table_points == 0:
        return points_object
    if len(points_object) < table_points:
        raise ValueError(f"{len(points_object)} object points, fewer than {table_points}")
    if plane is None:
        extra = points_object[:table_points]
    else:
        extra = plane_patch(plane, points_object.mean(axis=0), TABLE_PATCH_RADIUS, table_points)
    return np.concatenate([points_object, extra.astype(points_object.dtype)])


class NoPlaneError(ValueError):
    """The points hold no table plane (too few points, too few on one plane, or too steep)."""


def fit_table_plane(
    points_base: np.ndarray,
    rng: np.random.Generator,
    threshold: float = RANSAC_THRESHOLD,
    iterations: int = RANSAC_ITERATIONS,
) -> TablePlane:
    """RANSAC: the plane through 3 random points with the most points within `threshold`,
    refitted by least squares to those inliers, its normal turned up (+z of the base frame).

    Args:
        points_base: (N, 3) points in the base frame (table points, maybe with others).
    Raises:
        NoPlaneError: fewer than MIN_TABLE_POINTS points or inliers, inliers under
            MIN_INLIER_FRACTION of the points, or a normal more than MAX_TABLE_TILT_DEG from +z.
    """
    p = np.asarray(points_base, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points_base must have shape (N, 3), got {p.shape}")
    if len(p) < MIN_TABLE_POINTS:
        raise NoPlaneError(f"{len(p)} points, a table plane needs at least {MIN_TABLE_POINTS}")
    triples = rng.integers(0, len(p), size=(iterations, 3))
    a, b, c = p[triples[:, 0]], p[triples[:, 1]], p[triples[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-12
    if not ok.any():
        raise NoPlaneError("the points are collinear: they span no plane")
    normals, a = normals[ok] / norms[ok, None], a[ok]
    scored = p[rng.choice(len(p), min(len(p), RANSAC_SCORE_POINTS), replace=False)]
    support = (
        np.abs(np.einsum("hpk,hk->hp", scored[None] - a[:, None], normals)) <= threshold
    ).sum(1)
    best = int(np.argmax(support))
    inliers = np.abs((p - a[best]) @ normals[best]) <= threshold
    # least squares on the inliers: the normal is the direction of least spread
    centre = p[inliers].mean(axis=0)
    normal = np.linalg.svd(p[inliers] - centre, full_matrices=False)[2][-1]
    inliers = np.abs((p - centre) @ normal) <= threshold
    count = int(inliers.sum())
    if count < max(MIN_TABLE_POINTS, MIN_INLIER_FRACTION * len(p)):
        raise NoPlaneError(
            f"the best plane holds {count} of {len(p)} points within {1000 * threshold:g} mm"
            f" (a table needs {MIN_INLIER_FRACTION:.0%} and at least {MIN_TABLE_POINTS})"
        )
    if normal @ UP_BASE < 0:
        normal = -normal
    normal = normal / np.linalg.norm(normal)
    plane = TablePlane(normal, float(normal @ centre))
    if plane.tilt_deg > MAX_TABLE_TILT_DEG:
        raise NoPlaneError(
            f"the best plane is tilted {plane.tilt_deg:.0f}° from the base frame's +z (a table"
            f" is within {MAX_TABLE_TILT_DEG:g}°)"
        )
    return plane
