"""Step 1 of the pipeline: a parsed request → checked NumPy arrays, or an `InputError` (→ 422).

Schema-level checks (types, ranges, unknown fields) are pydantic's; this module checks what a
schema cannot: finiteness, shapes, the point-count limits, degenerate clouds, rigid poses and the
limits that come from the settings. Nothing is silently repaired.
"""

from __future__ import annotations

import binascii
import re
from dataclasses import dataclass

import numpy as np

from gdn_core.frames import rigidity_error
from gdn_inference.sampling import sampler_mismatch
from gdn_service.schemas import GraspRequest
from gdn_service.settings import ServiceSettings

_BASE64 = re.compile(r"[A-Za-z0-9+/]*={0,2}")


class InputError(ValueError):
    """A request field that cannot be served, with the reason (answered as 422)."""

    def __init__(self, field: str, reason: str):
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


@dataclass(frozen=True)
class CheckedRequest:
    points_camera: np.ndarray  # (n, 3) float64
    T_base_camera: np.ndarray  # (4, 4)
    request: GraspRequest


def _decode_b64(text: str) -> np.ndarray:
    # Only the canonical encoding (RFC 4648 §4, padded) is accepted: a decoder that skipped
    # what it did not expect would serve a cloud cut short or shifted without saying so.
    if not _BASE64.fullmatch(text):
        raise InputError(
            "points_b64",
            "not valid base64: only A-Z a-z 0-9 + / and up to two '=' at the end (no "
            "whitespace or line breaks, not the URL-safe alphabet)",
        )
    if len(text) % 4:
        raise InputError(
            "points_b64", f"{len(text)} characters, not a multiple of 4 (truncated or padded?)"
        )
    raw = binascii.a2b_base64(text, strict_mode=True)
    if binascii.b2a_base64(raw, newline=False) != text.encode():
        raise InputError("points_b64", "not canonical base64: bits set past the last byte")
    if len(raw) % 12:
        raise InputError(
            "points_b64", f"{len(raw)} bytes is not a whole number of float32 xyz triples (12 B)"
        )
    return np.frombuffer(raw, dtype="<f4").reshape(-1, 3).astype(np.float64)


def check_points(points: np.ndarray, field: str, settings: ServiceSettings) -> np.ndarray:
    """(n, 3) finite, within the count limits, spanning a surface (not one point or a line)."""
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(field, f"must be a list of [x, y, z] triples, got shape {points.shape}")
    n = len(points)
    if n < settings.min_points:
        raise InputError(field, f"{n} points, fewer than the minimum {settings.min_points}")
    if n > settings.max_points:
        raise InputError(field, f"{n} points, more than the maximum {settings.max_points}")
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        first = int(np.argmax(bad))
        raise InputError(field, f"{int(bad.sum())} points are NaN or infinite (first: {first})")
    far = np.abs(points).max(axis=1) > settings.max_coordinate
    if far.any():
        first = int(np.argmax(far))
        raise InputError(
            field,
            f"{int(far.sum())} points have a coordinate beyond ±{settings.max_coordinate:g} m "
            f"(first: {first}, {points[first].tolist()}); units are metres",
        )
    centred = points - points.mean(axis=0)
    # singular values of the centred cloud: a line has one non-zero, a point none
    s = np.linalg.svd(centred[:: max(1, n // 4096)], compute_uv=False)
    if s[0] <= 1e-9:
        raise InputError(field, "all points are identical")
    if s[1] <= 1e-6 * s[0]:
        raise InputError(field, "the points are collinear: no surface to grasp")
    return points


def check_pose(pose: list[list[float]] | None, settings: ServiceSettings) -> np.ndarray:
    """camera_pose → T_base_camera (4, 4): rigid within settings.pose_tolerance."""
    if pose is None:
        return np.eye(4)
    rows = [len(row) for row in pose]
    if rows != [4, 4, 4, 4]:
        raise InputError("camera_pose", f"must be 4 × 4 (row-major), got rows of lengths {rows}")
    T = np.asarray(pose, dtype=np.float64)
    if not np.isfinite(T).all():
        raise InputError("camera_pose", "contains NaN or infinite values")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=settings.pose_tolerance):
        raise InputError("camera_pose", f"bottom row must be [0, 0, 0, 1], got {T[3].tolist()}")
    if np.linalg.det(T[:3, :3]) < 0:
        raise InputError(
            "camera_pose", "the rotation is a reflection (det R < 0): a left-handed frame?"
        )
    orth, det = rigidity_error(T)
    if orth > settings.pose_tolerance or det > settings.pose_tolerance:
        raise InputError(
            "camera_pose",
            f"rotation is not orthonormal with det 1 within {settings.pose_tolerance:g} "
            f"(max |RᵀR − I| = {orth:.2g}, |det R − 1| = {det:.2g})",
        )
    if np.abs(T[:3, 3]).max() > settings.max_coordinate:
        raise InputError(
            "camera_pose",
            f"translation {T[:3, 3].tolist()} beyond ±{settings.max_coordinate:g} m; "
            "units are metres",
        )
    return T


def check_request(
    request: GraspRequest,
    settings: ServiceSettings,
    num_diffusion_steps: int | None,
    model_kind: str = "gdn",
) -> CheckedRequest:
    """Everything `GraspRequest`'s schema cannot check; InputError names the field.

    model_kind is the served model's (`gdn`, `euclidean` or `cvae`): collision guidance needs
    GDN's SO(3) × R³ poses, and GDN-Euclidean's DDIM is deterministic.
    """
    mismatch = sampler_mismatch(
        model_kind, request.guidance.enabled, request.sampler.method, request.sampler.eta
    )
    if mismatch is not None:
        raise InputError(*mismatch)
    if (request.points is None) == (request.points_b64 is None):
        raise InputError("points", "send exactly one of points and points_b64")
    if request.top_k > request.num_grasps:
        raise InputError("top_k", f"{request.top_k} exceeds num_grasps ({request.num_grasps})")
    if request.num_grasps > settings.max_grasps:
        raise InputError(
            "num_grasps", f"{request.num_grasps} exceeds the maximum {settings.max_grasps}"
        )
    height = request.table.height
    if height is not None and abs(height) > settings.max_coordinate:
        raise InputError("table.height", f"{height:g} m is beyond ±{settings.max_coordinate:g} m")
    s = request.sampler
    if s.method == "ddpm" and s.steps is not None and s.steps != num_diffusion_steps:
        raise InputError(
            "sampler.steps",
            f"DDPM runs the model's {num_diffusion_steps} steps; got {s.steps} (use ddim)",
        )
    too_many = num_diffusion_steps is not None and (s.steps or 0) > num_diffusion_steps
    if s.method == "ddim" and too_many:
        raise InputError(
            "sampler.steps", f"{s.steps} exceeds the model's {num_diffusion_steps} steps"
        )
    if request.points is not None:
        if not all(len(p) == 3 for p in request.points):
            raise InputError("points", "every point must be [x, y, z]")
        points = np.asarray(request.points, dtype=np.float64).reshape(-1, 3)
        field = "points"
    else:
        points = _decode_b64(request.points_b64 or "")
        field = "points_b64"
    return CheckedRequest(
        points_camera=check_points(points, field, settings),
        T_base_camera=check_pose(request.camera_pose, settings),
        request=request,
    )
