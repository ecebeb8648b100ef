"""What a robot needs from a grasp beyond its pose: the opening to approach with and the points
where the closing fingers first meet the observed cloud.

Frames: `T_frame_hand` is the `panda_hand` pose (`gdn_core.gripper`: +z approach, fingers along
±y, left finger +y); points are in the same `frame`. The closing region is the box the finger pads
sweep from OPEN_WIDTH (`gripper.closing_region_contains`). The Panda's fingers move symmetrically
(each by width / 2), so the opening that passes around the points between them is twice their
largest |y|, which is their extent along y when they are centred between the fingers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gdn_core import gripper

# Added to the points' opening: 5 mm between each pad and the cloud while approaching (m).
WIDTH_CLEARANCE = 0.01
# Points × grasps handled at once (memory: ~24 B each).
_BATCH = 2_000_000


@dataclass(frozen=True)
class FingerContacts:
    """Per grasp (n,): `width` (m) in [0, OPEN_WIDTH]: the points' opening plus the clearance,
    OPEN_WIDTH when no point lies between the fingers (`found` False); `left`, `right` (n, 3):
    the observed points the left (+y) and right (−y) fingers meet first when closing, in
    `frame` (NaN where not found)."""

    width: np.ndarray
    left: np.ndarray
    right: np.ndarray
    found: np.ndarray


def finger_contacts(
    T_frame_hand: np.ndarray, points: np.ndarray, clearance: float = WIDTH_CLEARANCE
) -> FingerContacts:
    """Opening width and first contacts of grasps (n, 4, 4) on a cloud (P, 3), both in `frame`.

    The points inside the open gripper's closing region: the left finger, closing along −y,
    meets the one of largest y first, the right finger the one of smallest y.
    """
    T = np.asarray(T_frame_hand, dtype=np.float64).reshape(-1, 4, 4)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(T)
    width = np.full(n, gripper.OPEN_WIDTH)
    left = np.full((n, 3), np.nan)
    right = np.full((n, 3), np.nan)
    found = np.zeros(n, dtype=bool)
    if n == 0 or len(p) == 0:
        return FingerContacts(width, left, right, found)
    # one pass over the cloud: only points near some grasp centre can lie in a closing region
    centres = T[:, :3, 3] + gripper.GRASP_CENTRE_Z * T[:, :3, 2]
    reach = _closing_region_radius()
    near = np.all((p >= centres.min(axis=0) - reach) & (p <= centres.max(axis=0) + reach), axis=1)
    p = p[near]
    if len(p) == 0:
        return FingerContacts(width, left, right, found)
    step = max(1, _BATCH // max(1, len(p)))
    for start in range(0, n, step):
        Tb = T[start : start + step]
        # points in each hand frame: (b, P, 3) = p R − t R, the sum over j written out (the
        # same products and order as einsum's "pj,bjk->bpk", the same bits, 2.4× faster)
        R = Tb[:, None, :3, :3]  # (b, 1, 3, 3)
        pr = p[None, :, :, None]  # (1, P, 3, 1)
        rotated = pr[:, :, 0] * R[:, :, 0] + pr[:, :, 1] * R[:, :, 1] + pr[:, :, 2] * R[:, :, 2]
        hand = rotated - np.einsum("bj,bjk->bk", Tb[:, :3, 3], Tb[:, :3, :3])[:, None, :]
        inside = gripper.closing_region_contains(hand)
        y = hand[..., 1]
        any_in = inside.any(axis=1)
        i_left = np.argmax(np.where(inside, y, -np.inf), axis=1)
        i_right = np.argmin(np.where(inside, y, np.inf), axis=1)
        rows = np.arange(len(Tb))
        reach_y = np.maximum(y[rows, i_left], -y[rows, i_right])
        w = np.clip(2.0 * reach_y + clearance, 0.0, gripper.OPEN_WIDTH)
        sl = slice(start, start + len(Tb))
        width[sl] = np.where(any_in, w, gripper.OPEN_WIDTH)
        left[sl] = np.where(any_in[:, None], p[i_left], np.nan)
        right[sl] = np.where(any_in[:, None], p[i_right], np.nan)
        found[sl] = any_in
    return FingerContacts(width, left, right, found)


def _closing_region_radius() -> float:
    """Farthest point of the open closing region from the grasp centre (m)."""
    xs, zs = gripper.closing_region_bounds()
    half = 0.5 * gripper.OPEN_WIDTH
    corners = np.array([[x, y, z] for x in xs for y in (-half, half) for z in zs])
    centre = [0.0, 0.0, gripper.GRASP_CENTRE_Z]
    return float(np.linalg.norm(corners - centre, axis=1).max()) + 1e-9
