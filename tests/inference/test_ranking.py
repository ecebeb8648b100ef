"""The ranking's score: bounded, zero without support, and higher when the object is centred."""

from __future__ import annotations

import numpy as np

from gdn_core import gripper
from gdn_core.so3 import rotvec_to_rotmat
from gdn_inference import ranking


def _slab(rng: np.random.Generator, half_thickness: float = 0.01) -> np.ndarray:
    """Both faces y = ±half_thickness of a 10 cm × 10 cm slab."""
    faces = rng.uniform(-0.05, 0.05, (1024, 3))
    faces[:, 1] = np.where(np.arange(1024) % 2 == 0, half_thickness, -half_thickness)
    return faces


def _hand_at(centre: np.ndarray, R: np.ndarray) -> np.ndarray:
    """T_model_hand whose grasp centre (z = GRASP_CENTRE_Z in panda_hand) lies at centre."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = centre - gripper.GRASP_CENTRE_Z * R[:, 2]
    return T


# approach along −z, onto the slab's top edge (z = 0.05), fingers closing along ±y
DOWN = rotvec_to_rotmat(np.array([np.pi, 0.0, 0.0]))


def test_a_centred_grasp_outranks_one_holding_the_slab_off_centre():
    slab = _slab(np.random.default_rng(0))
    centred = _hand_at(np.array([0.0, 0.0, 0.04]), DOWN)
    # 2.5 cm sideways: one finger now sits 1.5 cm from the slab's face
    off = _hand_at(np.array([0.0, 0.025, 0.04]), DOWN)
    scores = ranking.score_grasps(np.stack([centred, off]), slab)
    assert scores.shape == (2,)
    assert np.all((scores >= 0.0) & (scores <= 1.0))
    assert scores[0] > 0.8
    assert scores[1] < 0.6 * scores[0]


def test_a_grasp_without_points_between_the_fingers_scores_zero():
    slab = _slab(np.random.default_rng(1))
    far = _hand_at(np.array([0.0, 0.0, 1.0]), DOWN)
    assert ranking.score_grasps(far[None], slab)[0] == 0.0
    assert ranking.score_grasps(np.zeros((0, 4, 4)), slab).shape == (0,)
