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

from gdn_core import frames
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
    n, k = len(T), num_points
    T_hand_frame = frames.invert_rigid(T)
    # (n, P, 3): the cloud in each hand frame
    p = points @ np.swapaxes(T_hand_frame[:, :3, :3], 1, 2) + T_hand_frame[:, None, :3, 3]
    p[..., 2] -= GRASP_CENTRE_Z
    lo = np.array(box_min) - [0.0, 0.0, GRASP_CENTRE_Z]
    hi = np.array(box_max) - [0.0, 0.0, GRASP_CENTRE_Z]
    # axis by axis on (n, P) slices: np.all over a last axis of 3 is ~6× slower
    inside = (p[..., 0] >= lo[0]) & (p[..., 0] <= hi[0])
    inside &= (p[..., 1] >= lo[1]) & (p[..., 1] <= hi[1])
    inside &= (p[..., 2] >= lo[2]) & (p[..., 2] <= hi[2])
    d2 = np.where(inside, np.einsum("npc,npc->np", p, p), np.inf)
    if d2.shape[1] > k:
        nearest = np.argpartition(d2, k - 1, axis=1)[:, :k]
    else:
        nearest = np.broadcast_to(np.arange(d2.shape[1]), (n, d2.shape[1]))
    # nearest first: a stable order of the slots
    order = np.take_along_axis(nearest, np.argsort(np.take_along_axis(d2, nearest, 1), 1), 1)
    chosen = np.take_along_axis(p, order[..., None], 1)
    valid = np.isfinite(np.take_along_axis(d2, order, 1))
    out = np.zeros((n, k, 3), dtype=np.float32)
    mask = np.zeros((n, k), dtype=np.float32)
    m = order.shape[1]
    out[:, :m] = np.where(valid[..., None], chosen / CROP_SCALE, 0.0)
    mask[:, :m] = valid
    return out, mask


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
