"""Pinhole camera geometry: intrinsics, roll-free look-at poses, pixel rays and back-projection.

Conventions:
- The camera frame is OpenCV's optical frame (as `gdn_core.frames`): x right, y down, z forward
  along the optical axis. `T_world_camera` maps camera-frame points into the world frame.
- Pixel (u, v) is column u, row v; its centre has image coordinates (u, v), so a centred principal
  point is ((W − 1)/2, (H − 1)/2) and the image spans [−0.5, W − 0.5] × [−0.5, H − 0.5].
  A camera point (x, y, z) projects to u = fx x/z + cx, v = fy y/z + cy.
- Depth is z, the distance along the optical axis (not along the ray); 0 means "no return".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gdn_core.frames import level_axes


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics (pixels) of a width × height image; see the module for the conventions."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_fov(cls, fov_y_deg: float, width: int, height: int) -> Intrinsics:
        """Square pixels, centred principal point, vertical field of view fov_y_deg."""
        if not 0.0 < fov_y_deg < 180.0:
            raise ValueError(f"fov_y_deg must be in (0, 180), got {fov_y_deg}")
        if width < 1 or height < 1:
            raise ValueError(f"image size must be positive, got {width}×{height}")
        f = 0.5 * height / np.tan(0.5 * np.deg2rad(fov_y_deg))
        return cls(
            float(f), float(f), 0.5 * (width - 1), 0.5 * (height - 1), int(width), int(height)
        )

    @property
    def fov_y_deg(self) -> float:
        return float(np.rad2deg(2.0 * np.arctan(0.5 * self.height / self.fy)))

    def resized(self, width: int, height: int) -> Intrinsics:
        """The same camera (same fields of view) imaged at another resolution."""
        if width < 1 or height < 1:
            raise ValueError(f"image size must be positive, got {width}×{height}")
        sx, sy = width / self.width, height / self.height
        # scale about the image corner (−0.5, −0.5): pixel centres move, the image edges do not
        return Intrinsics(
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
            int(width),
            int(height),
        )

    def as_array(self) -> np.ndarray:
        """(6,) [fx, fy, cx, cy, width, height], the stored form; inverse of `from_array`."""
        return np.array([self.fx, self.fy, self.cx, self.cy, self.width, self.height])

    @classmethod
    def from_array(cls, a: np.ndarray) -> Intrinsics:
        a = np.asarray(a, dtype=np.float64)
        if a.shape != (6,):
            raise ValueError(f"intrinsics array must have shape (6,), got {a.shape}")
        return cls(float(a[0]), float(a[1]), float(a[2]), float(a[3]), int(a[4]), int(a[5]))


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_camera (4, 4) of a roll-free camera at eye whose optical axis passes through target
    (`gdn_core.frames.level_axes`).

    Raises ValueError when the optical axis is (nearly) parallel to up: the roll is undefined.
    """
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    z = target - eye
    if np.linalg.norm(z) < 1e-9:
        raise ValueError("eye and target coincide")
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = level_axes(z, up / np.linalg.norm(up)), eye
    return T


def pixel_rays(intrinsics: Intrinsics) -> np.ndarray:
    """(H, W, 3) camera-frame ray directions ((u − cx)/fx, (v − cy)/fy, 1) through pixel centres.

    Scaled so that z = 1: a point at depth z along the ray of pixel (u, v) is z · ray[v, u].
    """
    u = (np.arange(intrinsics.width) - intrinsics.cx) / intrinsics.fx
    v = (np.arange(intrinsics.height) - intrinsics.cy) / intrinsics.fy
    rays = np.ones((intrinsics.height, intrinsics.width, 3))
    rays[..., 0] = u[None, :]
    rays[..., 1] = v[:, None]
    return rays


def depth_to_points(depth: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """(n, 3) float32 camera-frame points of the pixels with depth > 0, in row-major pixel order."""
    depth = np.asarray(depth)
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(
            f"depth must have shape {(intrinsics.height, intrinsics.width)}, got {depth.shape}"
        )
    rows, cols = np.nonzero(depth > 0)
    return pixels_to_points(rows, cols, depth[rows, cols], intrinsics)


def pixels_to_points(
    rows: np.ndarray, cols: np.ndarray, z: np.ndarray, intrinsics: Intrinsics
) -> np.ndarray:
    """(n, 3) float32 camera-frame points of the pixels (rows (n,), cols (n,)) at depths z (n,)
    along the optical axis: `depth_to_points` of the image holding z at those pixels."""
    # the rays of these pixels only (`pixel_rays(intrinsics)[rows, cols]`, the same products):
    # a 1920 × 1200 image's full ray grid alone is 55 MB
    u = (np.arange(intrinsics.width) - intrinsics.cx) / intrinsics.fx
    v = (np.arange(intrinsics.height) - intrinsics.cy) / intrinsics.fy
    points = np.empty((len(z), 3), dtype=np.float32)
    points[:, 0] = u[cols] * z
    points[:, 1] = v[rows] * z
    points[:, 2] = z
    return points


def points_to_pixels(points_camera: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """(..., 2) image coordinates (u, v) of camera-frame points (..., 3) with z > 0."""
    p = np.asarray(points_camera, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise ValueError(f"points_camera must have shape (..., 3), got {p.shape}")
    z = p[..., 2]
    return np.stack(
        [
            intrinsics.fx * p[..., 0] / z + intrinsics.cx,
            intrinsics.fy * p[..., 1] / z + intrinsics.cy,
        ],
        axis=-1,
    )
