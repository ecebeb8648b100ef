"""Step 8 of the pipeline: score ∈ [0, 1] per grasp, from the observed points between the fingers.

A grasp is likely to hold when the fingers close on observed surface (support), when the pads
meet that surface face-on (antipodal: its normals along the closing axis, so friction holds it
instead of squeezing it out sideways), and when the open gripper keeps clear of the other points
(clearance). score = support × antipodal² × clearance, each in [0, 1]:
- support   = 1 − exp(−c / 10), c the cloud points inside the closing region;
- antipodal = mean |n · y| over those points, n the cloud's normals
  (`gdn_core.pointcloud.estimate_normals`, 1 cm cells) and y the closing axis;
- clearance = 0.5 + 0.5 · min(1, d / 1 cm), d the smallest gap between a gripper sphere and a
  point (0 in contact).

Each factor earns its place (`gdn rank-check`: 240 views of 120 random training-split objects,
DDIM(10) + guidance grasps labelled by the dataset's physics test; the test split is left to
`gdn eval`): top-1 success of the ranked list 94.6 %, 88.8 % without clearance, 84.2 % without
antipodal, 82.1 % without support, against 45.0 % for the mean kept grasp. A factor for the
points' centring between the fingers (in an earlier score) added nothing once antipodal was in.
MODEL.md has the table.
"""

from __future__ import annotations

import numpy as np

from gdn_core import frames, gripper, guidance
from gdn_core.pointcloud import estimate_normals

SUPPORT_POINTS = 10.0
CLEARANCE_SCALE = 0.01
NORMAL_CELL = 0.01  # m: a point's normal comes from the points in the 3 × 3 × 3 cells around it
ANTIPODAL_POWER = 2.0
TERMS = ("support", "antipodal", "clearance")


def score_terms(
    T_model_hand: np.ndarray, points_model: np.ndarray | guidance.PreparedCloud
) -> dict[str, np.ndarray]:
    """The score's factors, each (n,) in [0, 1]: "support", "antipodal" (already squared),
    "clearance". (n, 4, 4) grasps and the (P, 3) cloud (or the request's `PreparedCloud` of
    it), both in the model frame."""
    prepared, points_model = points_model, guidance.cloud_points(points_model)
    n = len(T_model_hand)
    if n == 0:
        return {name: np.zeros(0) for name in TERMS}
    T_hand_model = frames.invert_rigid(T_model_hand)
    # cloud in each hand frame: (n, P, 3)
    p_hand = (
        points_model @ np.swapaxes(T_hand_model[:, :3, :3], 1, 2) + T_hand_model[:, None, :3, 3]
    )
    inside = gripper.closing_region_contains(p_hand, gripper.OPEN_WIDTH)  # (n, P)
    count = inside.sum(axis=1)
    # |n · y| with y = R[:, 1], the hand's closing axis in the model frame: (n, P)
    normals = estimate_normals(points_model, NORMAL_CELL)
    along_closing = np.abs(T_model_hand[:, :3, 1] @ normals.T)
    antipodal = (along_closing * inside).sum(axis=1) / np.maximum(count, 1)
    gap = guidance.sphere_clearance(T_model_hand, prepared, CLEARANCE_SCALE)
    return {
        "support": 1.0 - np.exp(-count / SUPPORT_POINTS),
        "antipodal": antipodal**ANTIPODAL_POWER,
        "clearance": 0.5 + 0.5 * np.clip(gap / CLEARANCE_SCALE, 0.0, 1.0),
    }


def score_grasps(
    T_model_hand: np.ndarray, points_model: np.ndarray | guidance.PreparedCloud
) -> np.ndarray:
    """(n, 4, 4) grasps and the (P, 3) cloud (or its `PreparedCloud`), model frame → (n,) scores."""
    return np.prod(list(score_terms(T_model_hand, points_model).values()), axis=0)
