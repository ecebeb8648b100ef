"""Steps 6–7 of the pipeline: reject grasps that reach the table or collide with the cloud.

Both take the gripper at the open width, the approach (`gdn_core.gripper`). The table filter tests
the collision meshes' convex-hull vertices against the plane z = height in the base frame: each
part is convex, so its lowest point is a vertex and the test is exact (the spheres overshoot the
finger tips by 4.9 mm along the approach). The collision filter tests the observed points against
the collision spheres (`gdn_core.guidance.in_collision` with point-size spheres: a point inside a
gripper sphere), the cover the guidance was built on.
"""

from __future__ import annotations

import numpy as np

from gdn_core import gripper, guidance


def estimate_table_height(points_base: np.ndarray) -> float:
    """The table under an object cloud: its lowest base-frame z (the object rests on it)."""
    return float(points_base[:, 2].min())


def above_table(T_base_hand: np.ndarray, height: float, margin: float) -> np.ndarray:
    """Which grasps keep the whole gripper ≥ margin above the plane z = height.

    Exact: the lowest point of the open gripper's collision meshes (their convex hulls, as PyBullet
    collides them without its 1 mm margin) is one of the hull vertices.

    Args:
        T_base_hand: (..., 4, 4) grasp poses in the base frame.
        height: z of the table plane in the base frame (m).
        margin: clearance required between the lowest hull vertex and the plane (m).
    Returns:
        (...,) bool: min z over the hull vertices ≥ height + margin.
    """
    lowest = gripper.hull_vertices(T_base_hand, gripper.OPEN_WIDTH)[..., 2].min(axis=-1)
    return lowest >= height + margin


def clear_of_cloud(T_model_hand: np.ndarray, points_model: np.ndarray) -> np.ndarray:
    """(n,) True where no observed point lies inside a gripper sphere."""
    return ~guidance.in_collision(T_model_hand, points_model, cloud_radius=0.0, margin=0.0)
