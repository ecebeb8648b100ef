"""Step 8 of the pipeline: score ∈ [0, 1] per grasp, from the observed points between the fingers.

A grasp is likely to hold when the fingers close on observed surface (support), when that surface
sits centred between the fingers (the hand does not have to pull the object sideways), and when
the open gripper keeps clear of the other points (clearance). score = support × centring ×
clearance, each in [0, 1]:
- support   = 1 − exp(−c / 10), c the cloud points inside the closing region;
- centring  = 1 − |mean y of those points| / (width / 2) (fingers move along ±y);
- clearance = 0.5 + 0.5 · min(1, d / 1 cm), d the smallest gap between a gripper sphere and a
  point (0 in contact).
"""

from __future__ import annotations

import numpy as np

from gdn_core import frames, gripper, guidance

SUPPORT_POINTS = 10.0
CLEARANCE_SCALE = 0.01


def score_grasps(T_model_hand: np.ndarray, points_model: np.ndarray) -> np.ndarray:
    """(n, 4, 4) grasps and the (P, 3) cloud, both in the model frame → (n,) scores."""
    n = len(T_model_hand)
    if n == 0:
        return np.zeros(0)
    T_hand_model = frames.invert_rigid(T_model_hand)
    # cloud in each hand frame: (n, P, 3)
    p_hand = (
        points_model @ np.swapaxes(T_hand_model[:, :3, :3], 1, 2) + T_hand_model[:, None, :3, 3]
    )
    inside = gripper.closing_region_contains(p_hand, gripper.OPEN_WIDTH)  # (n, P)
    count = inside.sum(axis=1)
    support = 1.0 - np.exp(-count / SUPPORT_POINTS)
    mean_y = np.where(count > 0, (p_hand[..., 1] * inside).sum(axis=1) / np.maximum(count, 1), 0)
    centring = np.clip(1.0 - np.abs(mean_y) / (0.5 * gripper.OPEN_WIDTH), 0.0, 1.0)
    gap = guidance.sphere_clearance(T_model_hand, points_model, CLEARANCE_SCALE)
    clearance = 0.5 + 0.5 * np.clip(gap / CLEARANCE_SCALE, 0.0, 1.0)
    return support * centring * clearance
