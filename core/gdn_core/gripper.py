"""The Franka Panda hand: collision spheres and hulls, control points and constants, in NumPy.

One definition for data generation, training, guidance, table filtering and the executor, read once
from `assets/panda_gripper.json` and `assets/panda_hull.json` (both written by `gdn gripper fit`,
see `gdn_core.gripper_fit`). Models record `GRIPPER_VERSION`, which changes with any change of
panda_gripper.json's contents; `HULL_VERSION` is panda_hull.json's.

Frames: `hand` is the `panda_hand` link of pybullet_data's franka_panda/panda.urdf: +z is the
approach, the fingers move along ±y (left finger +y), their joints sit at z = FINGER_JOINT_Z =
0.0584 m and the grasp centre (panda_grasptarget) at z = GRASP_CENTRE_Z = 0.105 m. An opening
`width` is the distance between the finger pads, 0 to OPEN_WIDTH = 0.08 m; each finger travels
width / 2 (MAX_FINGER_TRAVEL = 0.04 m). Batched functions take poses `T_frame_hand` (..., 4, 4)
and return points in `frame`.

Spheres, and the hull vertices, come in the order: hand, left finger, right finger
(`sphere_labels`, `hull_labels`). The spheres are a smooth, conservative cover for guidance and
point collisions (they reach up to 4.9 mm beyond the meshes); the hull vertices are the collision
meshes' convex hulls, the bodies PyBullet collides (less its 1 mm margin), so a convex test such as
a plane's is exact on them. Control points (K = 5, as Contact-GraspNet's): 0 the hand origin on
the approach axis, 1 / 2 the left / right finger's pad at the joint height (base), 3 / 4 the left /
right pad at the grasp-centre height (tip).
"""

from __future__ import annotations

import hashlib
import json
from importlib import resources

import numpy as np


def _load_asset(name: str) -> tuple[dict, str]:
    """An asset's JSON and its version: name-hash of the canonical JSON, so formatting or line
    endings of the file do not matter."""
    data = json.loads(resources.files("gdn_core").joinpath(f"assets/{name}").read_text())
    canonical = json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return data, f"{data['name']}-{hashlib.sha256(canonical.encode()).hexdigest()[:12]}"


_DATA, GRIPPER_VERSION = _load_asset("panda_gripper.json")
_HULL, HULL_VERSION = _load_asset("panda_hull.json")

OPEN_WIDTH: float = float(_DATA["constants"]["open_width"])
MAX_FINGER_TRAVEL: float = float(_DATA["constants"]["max_finger_travel"])
FINGER_JOINT_Z: float = float(_DATA["constants"]["finger_joint_z"])
GRASP_CENTRE_Z: float = float(_DATA["constants"]["grasp_centre_z"])

_KIN = _DATA["finger_kinematics"]
_JOINT_ORIGIN = np.array(_KIN["joint_origin"])
_LEFT_AXIS, _RIGHT_AXIS = np.array(_KIN["left_axis"]), np.array(_KIN["right_axis"])
_RIGHT_FROM_LEFT = np.array(_KIN["right_from_left"])


def _finger_points_to_hand(
    hand: np.ndarray, finger: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hand points (H, 3) and left-finger-link points (F, 3) at width 0, in panda_hand.

    Returns positions at width 0 (H + 2F, 3), the direction each moves per metre of finger travel
    (H + 2F, 3), and labels (H + 2F,) in order hand, left finger, right finger.
    """
    left = finger + _JOINT_ORIGIN
    right = finger @ _RIGHT_FROM_LEFT.T + _JOINT_ORIGIN
    base = np.concatenate([hand, left, right])
    direction = np.concatenate(
        [
            np.zeros_like(hand),
            np.broadcast_to(_LEFT_AXIS, left.shape),
            np.broadcast_to(_RIGHT_AXIS, right.shape),
        ]
    )
    labels = np.array(["hand"] * len(hand) + ["left"] * len(left) + ["right"] * len(right))
    return base, direction, labels


_HAND_SPHERES = np.array(_DATA["hand_spheres"]).reshape(-1, 4)
_FINGER_SPHERES = np.array(_DATA["finger_spheres"]).reshape(-1, 4)
_SPHERE_BASE, _SPHERE_DIRECTION, _SPHERE_LABELS = _finger_points_to_hand(
    _HAND_SPHERES[:, :3], _FINGER_SPHERES[:, :3]
)
_SPHERE_RADII = np.concatenate([_HAND_SPHERES[:, 3], _FINGER_SPHERES[:, 3], _FINGER_SPHERES[:, 3]])

_HULL_BASE, _HULL_DIRECTION, _HULL_LABELS = _finger_points_to_hand(
    np.array(_HULL["hand_vertices"]).reshape(-1, 3),
    np.array(_HULL["finger_vertices"]).reshape(-1, 3),
)

# The farthest any hull vertex lies from the hand origin at any opening: a vertex moves along a
# line as the fingers open, and its distance from the origin is convex along it, so the largest
# is at closed or fully open.
HULL_REACH: float = float(
    max(
        np.linalg.norm(_HULL_BASE + s * _HULL_DIRECTION, axis=1).max()
        for s in (0.0, 0.5 * OPEN_WIDTH)
    )
)

_CP = _DATA["control_points"]
_cp_base, _cp_direction, _ = _finger_points_to_hand(
    np.array([_CP["hand_base"]]), np.array([_CP["finger_base"], _CP["finger_tip"]])
)
# _finger_points_to_hand orders [hand, left base, left tip, right base, right tip]; reorder to
# [hand, left base, right base, left tip, right tip].
_CP_ORDER = [0, 1, 3, 2, 4]
_CP_BASE, _CP_DIRECTION = _cp_base[_CP_ORDER], _cp_direction[_CP_ORDER]
_CP_SWAP = [0, 2, 1, 4, 3]  # left ↔ right

_CLOSING_X = tuple(_DATA["closing_region"]["x"])
_CLOSING_Z = tuple(_DATA["closing_region"]["z"])

for _a in (
    _SPHERE_BASE, _SPHERE_DIRECTION, _SPHERE_RADII, _SPHERE_LABELS,
    _HULL_BASE, _HULL_DIRECTION, _HULL_LABELS, _CP_BASE, _CP_DIRECTION,
):  # fmt: skip
    _a.setflags(write=False)


def _check_width(width: float | np.ndarray) -> np.ndarray:
    if isinstance(width, float):  # one opening (most calls, ~100 a request): no array checks
        if not 0.0 <= width <= OPEN_WIDTH:  # NaN fails it too
            raise ValueError(f"width must lie in [0, {OPEN_WIDTH}] m, got {width}")
        return np.asarray(width, dtype=float)
    w = np.asarray(width, dtype=float)
    if not np.all(np.isfinite(w)) or np.any(w < 0.0) or np.any(w > OPEN_WIDTH):
        raise ValueError(f"width must lie in [0, {OPEN_WIDTH}] m, got {width}")
    return w


def _check_transform(T_frame_hand: np.ndarray) -> np.ndarray:
    T = np.asarray(T_frame_hand, dtype=float)
    if T.ndim < 2 or T.shape[-2:] != (4, 4):
        raise ValueError(f"T_frame_hand must have shape (..., 4, 4), got {T.shape}")
    return T


def _hand_points(base: np.ndarray, direction: np.ndarray, width: float | np.ndarray) -> np.ndarray:
    w = _check_width(width)
    return base + (0.5 * w)[..., None, None] * direction


def _hand_to_frame(T_frame_hand: np.ndarray, points_hand: np.ndarray) -> np.ndarray:
    """points (..., P, 3) in hand → (..., P, 3) in frame, batch shapes broadcast."""
    T = _check_transform(T_frame_hand)
    return points_hand @ np.swapaxes(T[..., :3, :3], -1, -2) + T[..., None, :3, 3]


def sphere_radii() -> np.ndarray:
    """(S,) sphere radii in metres (read-only), in the order of `sphere_labels`."""
    return _SPHERE_RADII


def sphere_labels() -> np.ndarray:
    """(S,) the part each sphere belongs to: 'hand', 'left' or 'right' (read-only)."""
    return _SPHERE_LABELS


def hand_to_sphere_centres(width: float | np.ndarray) -> np.ndarray:
    """Sphere centres in the panda_hand frame at opening width.

    Args:
        width: float or (...) opening in [0, OPEN_WIDTH] m.
    Returns:
        (..., S, 3).
    """
    return _hand_points(_SPHERE_BASE, _SPHERE_DIRECTION, width)


def sphere_centres(T_frame_hand: np.ndarray, width: float | np.ndarray) -> np.ndarray:
    """Sphere centres of gripper poses in `frame` (batched forward kinematics).

    Args:
        T_frame_hand: (..., 4, 4) hand poses.
        width: float or (...) opening in [0, OPEN_WIDTH] m; broadcasts with T's batch shape.
    Returns:
        (..., S, 3) with ... the broadcast batch shape.
    """
    return _hand_to_frame(T_frame_hand, hand_to_sphere_centres(width))


def hull_labels() -> np.ndarray:
    """(V,) the part each hull vertex belongs to: 'hand', 'left' or 'right' (read-only)."""
    return _HULL_LABELS


def hand_to_hull_vertices(width: float | np.ndarray) -> np.ndarray:
    """Collision-hull vertices in the panda_hand frame at opening width.

    Args:
        width: float or (...) opening in [0, OPEN_WIDTH] m.
    Returns:
        (..., V, 3): the hand's hull vertices, then the left finger's, then the right finger's.
    """
    return _hand_points(_HULL_BASE, _HULL_DIRECTION, width)


def hull_vertices(T_frame_hand: np.ndarray, width: float | np.ndarray) -> np.ndarray:
    """Collision-hull vertices of gripper poses in `frame` (batched forward kinematics).

    Each part is convex, so the gripper's extent along any direction (its lowest point above a
    plane, say) is attained at one of these vertices.

    Args:
        T_frame_hand: (..., 4, 4) hand poses.
        width: float or (...) opening in [0, OPEN_WIDTH] m; broadcasts with T's batch shape.
    Returns:
        (..., V, 3) with ... the broadcast batch shape.
    """
    return _hand_to_frame(T_frame_hand, hand_to_hull_vertices(width))


def hand_to_control_points(width: float | np.ndarray = OPEN_WIDTH) -> np.ndarray:
    """Control points in the panda_hand frame at opening width (order in the module docstring).

    Args:
        width: float or (...) opening in [0, OPEN_WIDTH] m.
    Returns:
        (..., K, 3), K = 5.
    """
    return _hand_points(_CP_BASE, _CP_DIRECTION, width)


def control_points(T_frame_hand: np.ndarray, width: float | np.ndarray = OPEN_WIDTH) -> np.ndarray:
    """Control points of gripper poses in `frame`, for grasp losses and metrics.

    Args:
        T_frame_hand: (..., 4, 4) hand poses.
        width: float or (...) opening in [0, OPEN_WIDTH] m; broadcasts with T's batch shape.
    Returns:
        (..., K, 3), K = 5: hand base, left base, right base, left tip, right tip.
    """
    return _hand_to_frame(T_frame_hand, hand_to_control_points(width))


def control_points_symmetric(
    T_frame_hand: np.ndarray, width: float | np.ndarray = OPEN_WIDTH
) -> np.ndarray:
    """`control_points` with the fingers swapped: the grasp turned by π about its approach axis.

    Args:
        T_frame_hand: (..., 4, 4) hand poses.
        width: float or (...) opening in [0, OPEN_WIDTH] m.
    Returns:
        (..., K, 3): hand base, right base, left base, right tip, left tip.
    """
    return control_points(T_frame_hand, width)[..., _CP_SWAP, :]


def closing_region_bounds() -> tuple[tuple[float, float], tuple[float, float]]:
    """((x_min, x_max), (z_min, z_max)) of the closing region in panda_hand (m); |y| ≤ width / 2."""
    return _CLOSING_X, _CLOSING_Z


def closing_region_contains(
    points_hand: np.ndarray, width: float | np.ndarray = OPEN_WIDTH
) -> np.ndarray:
    """Which points lie in the box the finger pads sweep when closing from width.

    The box, in panda_hand: x over the finger's width, |y| ≤ width / 2, z from the palm to the
    finger tips.

    Args:
        points_hand: (..., 3) points in the panda_hand frame.
        width: float or (...) opening in [0, OPEN_WIDTH] m; broadcasts with the points' batch shape.
    Returns:
        (...,) bool.
    """
    p = np.asarray(points_hand, dtype=float)
    if p.ndim < 1 or p.shape[-1] != 3:
        raise ValueError(f"points_hand must have shape (..., 3), got {p.shape}")
    half = 0.5 * _check_width(width)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    in_x = (x >= _CLOSING_X[0]) & (x <= _CLOSING_X[1])
    in_z = (z >= _CLOSING_Z[0]) & (z <= _CLOSING_Z[1])
    return in_x & in_z & (np.abs(y) <= half)
