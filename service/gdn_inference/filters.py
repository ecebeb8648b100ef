"""Steps 6–7 of the pipeline: reject grasps that reach the table or collide with the cloud.

Both take the gripper at the open width, the approach (`gdn_core.gripper`). The table filter tests
the collision meshes' convex-hull vertices against the table plane (`gdn_core.table`): each
part is convex, so its lowest point is a vertex and the test is exact (the spheres overshoot the
finger tips by 4.9 mm along the approach). The collision filter tests the observed points against
the collision spheres (`gdn_core.guidance.in_collision` with point-size spheres: a point inside a
gripper sphere), the cover the guidance was built on.
"""

from __future__ import annotations

import numpy as np

from gdn_core import gripper, guidance, table
from gdn_core.table import TablePlane


def estimate_table_height(points_base: np.ndarray) -> float:
    """The table under an object cloud: its lowest base-frame z (the object rests on it)."""
    return float(points_base[:, 2].min())


def above_table(T_frame_hand: np.ndarray, plane: TablePlane, margin: float) -> np.ndarray:
    """Which grasps keep the whole open gripper ≥ margin above the table plane.

    Exact: the lowest point of the open gripper's collision meshes (their convex hulls, as PyBullet
    collides them without its 1 mm margin) is one of the hull vertices (`gdn_core.table`).

    Args:
        T_frame_hand: (..., 4, 4) grasp poses in the plane's frame.
        plane: the table. margin: clearance required between the lowest hull vertex and it (m).
    Returns:
        (...,) bool.
    """
    return table.clears_plane(T_frame_hand, plane, margin, gripper.OPEN_WIDTH)


def clear_of_cloud(
    T_model_hand: np.ndarray, points_model: np.ndarray | guidance.PreparedCloud
) -> np.ndarray:
    """(n,) True where no observed point lies inside a gripper sphere; the cloud (P, 3) or the
    request's `guidance.PreparedCloud` of it."""
    return ~guidance.in_collision(T_model_hand, points_model, cloud_radius=0.0, margin=0.0)
