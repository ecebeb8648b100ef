"""What the fingers will meet: the cloud's points in and around a grasp's closing region, in the
hand frame (`panda_hand`: +z approach, fingers along ±y, grasp centre at z = 0.105 m).

The learned evaluator's local input (design (b)): per grasp, the K observed points inside a box
around the open gripper's fingers and closing region nearest the grasp centre, with a mask for
the slots left empty. Training (`gdn_train.evaluator`) and the service (`gdn_inference.evaluator`)
both call `hand_crop`, so the evaluator sees the same crop in both; its box and K are written into
the evaluator's metadata and read back from there.
"""

from __future__ import annotations

import numpy as np

from gdn_core import frames, loops
from gdn_core.gripper import GRASP_CENTRE_Z

CROP_POINTS = 32
# The box around the open fingers (±0.04 m apart, 2 cm wide pads, 5 cm long) with 1–2 cm around:
# the palm's front below, the fingertips' reach above, the outer faces of the fingers beside.
CROP_BOX_MIN = (-0.03, -0.07, 0.04)
CROP_BOX_MAX = (0.03, 0.07, 0.13)
# Coordinates enter the network divided by this (order 1), centred on the grasp centre.
CROP_SCALE = 0.05


def hand_crop(
    points_frame: np.ndarray,
    T_frame_hand: np.ndarray,
    num_points: int = CROP_POINTS,
    box_min: tuple[float, float, float] = CROP_BOX_MIN,
    box_max: tuple[float, float, float] = CROP_BOX_MAX,
) -> tuple[np.ndarray, np.ndarray]:
    """The crop of one cloud for each grasp.

    Args:
        points_frame: (P, 3) the cloud, in the frame of the poses.
        T_frame_hand: (n, 4, 4) grasps.
    Returns:
        (points (n, K, 3) float32: the crop's points in the hand frame relative to the grasp
        centre, divided by CROP_SCALE, nearest the centre first, zeros in the empty slots;
        mask (n, K) float32: 1 where a slot holds a point).
    """
    points = np.asarray(points_frame, dtype=np.float64)
    T = np.asarray(T_frame_hand, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points_frame must have shape (P, 3), got {points.shape}")
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T_frame_hand must have shape (n, 4, 4), got {T.shape}")
    k = num_points
    lo = np.array(box_min) - [0.0, 0.0, GRASP_CENTRE_Z]
    hi = np.array(box_max) - [0.0, 0.0, GRASP_CENTRE_Z]
    # each grasp's crop in its hand frame about the centre, nearest first (`gdn_core.loops`)
    crop, count = loops.hand_crop_points(points, frames.invert_rigid(T), k, lo, hi, GRASP_CENTRE_Z)
    mask = (np.arange(k) < count[:, None]).astype(np.float32)
    return (crop / CROP_SCALE).astype(np.float32), mask


GRASP_FEATURES = 16


def grasp_features(
    T_frame_hand: np.ndarray,
    translation_scale: float,
    table_normal: np.ndarray | None = None,
    table_offset: float = 0.0,
) -> np.ndarray:
    """The evaluator's per-grasp vector (n, 16) float32: the generator's layout [R flat (9),
    t / scale (3)], then the table seen from the hand: its normal in the hand frame (3) and the
    grasp centre's height above it / CROP_SCALE (1); zeros without a table (a real normal is a
    unit vector, so zeros cannot be mistaken for one).

    Args:
        T_frame_hand: (n, 4, 4) grasps. table_normal (3,), table_offset: the plane n·x = offset
            in the same frame, or None.
    """
    T = np.asarray(T_frame_hand, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T_frame_hand must have shape (n, 4, 4), got {T.shape}")
    out = np.zeros((len(T), GRASP_FEATURES), dtype=np.float32)
    out[:, :9] = T[:, :3, :3].reshape(len(T), 9)
    out[:, 9:12] = T[:, :3, 3] / translation_scale
    if table_normal is not None:
        n = np.asarray(table_normal, dtype=np.float64)
        if n.shape != (3,):
            raise ValueError(f"table_normal must have shape (3,), got {n.shape}")
        out[:, 12:15] = np.einsum("nji,j->ni", T[:, :3, :3], n)  # Rᵀ n
        centre = T[:, :3, 3] + GRASP_CENTRE_Z * T[:, :3, 2]
        out[:, 15] = (centre @ n - table_offset) / CROP_SCALE
    return out
