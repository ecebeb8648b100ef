"""Steps 6–7 of the pipeline: reject grasps that reach the table or collide with the cloud.

Both use the gripper's collision spheres at the open width (`gdn_core.gripper`): the table filter
against the plane z = height in the base frame, the collision filter against the observed points
(`gdn_core.guidance.in_collision` with point-size spheres: a point inside a gripper sphere).
"""

from __future__ import annotations

import numpy as np

from gdn_core import gripper, guidance


def estimate_table_height(points_base: np.ndarray) -> float:
    """The table under an object cloud: its lowest base-frame z (the object rests on it)."""
    return float(points_base[:, 2].min())


def above_table(T_base_hand: np.ndarray, height: float, margin: float) -> np.ndarray:
    """(n,) True where every gripper sphere stays ≥ margin above the plane z = height."""
    centres = gripper.sphere_centres(T_base_hand, gripper.OPEN_WIDTH)  # (n, S, 3)
    lowest = (centres[..., 2] - gripper.sphere_radii()).min(axis=-1)
    return lowest >= height + margin


def clear_of_cloud(T_model_hand: np.ndarray, points_model: np.ndarray) -> np.ndarray:
    """(n,) True where no observed point lies inside a gripper sphere."""
    return ~guidance.in_collision(T_model_hand, points_model, cloud_radius=0.0, margin=0.0)
