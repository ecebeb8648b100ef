"""Mask-free requests: the object at a target, segmented from the whole view by the service.

A robot without an instance segmenter sends the whole depth image (or the whole scene cloud) and
a target: a pixel (u, v), a 2-D box, or a 3-D point in the base frame. The object is then
1. the view's points above the table (the plane given, or fitted to the view) by more than its
   band: `TABLE_BAND`, or three times the table's own noise where that is more (measured on the
   view's points below the plane, which only the table's noise puts there), so that a noisy
   table's points above the band are too few to connect into a web;
2. split into connected parts (cells of `part_size` touching: `gdn_core.pointcloud.
   connected_parts`);
3. the part at the target: the pixel's own point's part; the part with most points inside the
   box; the part with a point nearest the 3-D point, within `reach`.
Everything else in the view (the other parts, the table) is the scene, so the grasps keep off
it. A target off the image, on the table or on nothing is an `InputError` naming its field.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gdn_core import frames
from gdn_core.pointcloud import connected_parts
from gdn_core.table import TablePlane
from gdn_inference.errors import InputError

# Points at most this high above the table are the table's (at the least: the band grows with the
# table's measured noise); a phone lying flat (9 mm) keeps its top.
TABLE_BAND = 0.005
NOISE_BANDS = 3.0  # the band is at least this many σ of the table's noise
PART_SIZE = 0.01
REACH = 0.02  # a 3-D target's nearest object point must be this near (m)
MIN_OBJECT_POINTS = 16


@dataclass(frozen=True)
class Target:
    """One of: pixel (u, v) (column, row), box (u_min, v_min, u_max, v_max) in pixels, point
    (3,) in the base frame; reach: how near the point the object must come (m)."""

    pixel: tuple[float, float] | None = None
    box: tuple[float, float, float, float] | None = None
    point: np.ndarray | None = None
    reach: float = REACH


@dataclass(frozen=True)
class Segmented:
    """object_camera (n, 3): the target's part; scene_camera (m, 3): the rest of the view (the
    other parts and the table), both camera frame."""

    object_camera: np.ndarray
    scene_camera: np.ndarray


def segment_at_target(
    points_camera: np.ndarray,
    pixels: np.ndarray | None,
    T_base_camera: np.ndarray,
    table: TablePlane,
    target: Target,
) -> Segmented:
    """The object at `target` in a whole view (module docstring).

    Args:
        points_camera: (n, 3) the view's points, camera frame. pixels: (n, 2) their (u, v)
            (a depth image's; None for a sent cloud, which takes point targets only).
        T_base_camera: (4, 4). table: the table plane in the base frame.
    """
    # the heights from the plane in the camera frame: one pass, the view is not transformed
    heights = table.expressed_in(T_base_camera).heights(points_camera)
    above = heights > table_band(heights)
    idx = np.flatnonzero(above)
    if len(idx) < MIN_OBJECT_POINTS:
        raise InputError(_field(target), "the view holds nothing above the table")
    parts = connected_parts(points_camera[idx], PART_SIZE)
    chosen = _chosen_part(points_camera, T_base_camera, pixels, target, idx, parts, above)
    on_object = np.zeros(len(points_camera), dtype=bool)
    on_object[idx[parts == chosen]] = True
    if on_object.sum() < MIN_OBJECT_POINTS:
        raise InputError(
            _field(target),
            f"the part at the target holds {int(on_object.sum())} points, fewer than "
            f"{MIN_OBJECT_POINTS}: a speck, not an object",
        )
    return Segmented(points_camera[on_object], points_camera[~on_object])


def table_band(heights: np.ndarray) -> float:
    """The height (m) under which a view's point is the table's: TABLE_BAND, or NOISE_BANDS σ
    of the table's noise, σ² the mean square of the heights below the plane within 5 cm (a
    half-normal's: only noise puts a point below the table) where there are enough of them."""
    below = heights[(heights < 0.0) & (heights > -0.05)]
    if len(below) < 50:
        return TABLE_BAND
    return max(TABLE_BAND, NOISE_BANDS * float(np.sqrt(np.mean(below**2))))


def _field(target: Target) -> str:
    if target.pixel is not None:
        return "target.pixel"
    return "target.box" if target.box is not None else "target.point"


def _chosen_part(
    points_camera: np.ndarray,
    T_base_camera: np.ndarray,
    pixels: np.ndarray | None,
    target: Target,
    idx: np.ndarray,
    parts: np.ndarray,
    above: np.ndarray,
) -> int:
    """The label (of `parts`, over the view's points idx) of the part at the target; the
    view's points (n, 3) in the camera frame, its pose, their pixels (n, 2: whole numbers) or
    None."""
    if target.pixel is not None:
        u, v = target.pixel
        hit = np.flatnonzero((pixels[:, 0] == np.rint(u)) & (pixels[:, 1] == np.rint(v)))
        if not len(hit):
            raise InputError("target.pixel", f"({u:g}, {v:g}) has no depth")
        if not above[hit[0]]:
            raise InputError("target.pixel", f"({u:g}, {v:g}) is on the table")
        return int(parts[np.searchsorted(idx, hit[0])])
    if target.box is not None:
        u0, v0, u1, v1 = target.box
        px = pixels[idx]
        inside = (px[:, 0] >= u0) & (px[:, 0] <= u1) & (px[:, 1] >= v0) & (px[:, 1] <= v1)
        if not inside.any():
            raise InputError("target.box", "holds no point above the table")
        return int(np.bincount(parts[inside]).argmax())
    # distances are the same in either frame: the target goes to the camera's
    point = frames.transform_points(
        frames.invert_rigid(T_base_camera), np.asarray(target.point, dtype=np.float64)[None]
    )[0]
    d = np.linalg.norm(points_camera - point, axis=1)
    nearest = int(np.argmin(d))
    if d[nearest] > target.reach:
        raise InputError(
            "target.point",
            f"the nearest point of the view is {d[nearest]:.3f} m away, farther than "
            f"target.reach ({target.reach:g} m): on nothing",
        )
    if not above[nearest]:
        raise InputError("target.point", "is on the table")
    return int(parts[np.searchsorted(idx, nearest)])
