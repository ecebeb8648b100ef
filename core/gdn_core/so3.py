"""SO(3) in NumPy: Exp/Log, geodesic interpolation, the continuous 6D representation, quaternions.

Conventions (shared with the torch twin `gdn_train.so3`):
- a rotation is a matrix `(..., 3, 3)`; a tangent vector (axis-angle, "rotvec") is `(..., 3)`;
- `rotvec_to_rotmat` is Exp, `rotmat_to_rotvec` is Log, with angles in [0, π];
- quaternions are `[x, y, z, w]` (scalar last, as PyBullet and ROS).
"""

from __future__ import annotations

import numpy as np

from gdn_core import loops


def _check_shape(x: np.ndarray, tail: tuple[int, ...], name: str) -> None:
    if x.shape[x.ndim - len(tail) :] != tail or x.ndim < len(tail):
        raise ValueError(
            f"{name} must have shape (..., {', '.join(map(str, tail))}), got {x.shape}"
        )


def _as_float(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x)
    return x if np.issubdtype(x.dtype, np.floating) else x.astype(np.float64)


# [v]× flattened row-major: slot _SKEW_SLOTS[k] holds _SKEW_SIGNS[k] · v[_SKEW_SOURCES[k]]
# ([[0, −z, y], [z, 0, −x], [−y, x, 0]]); the diagonal stays +0.
_SKEW_SLOTS = np.array([1, 2, 3, 5, 6, 7])
_SKEW_SOURCES = np.array([2, 1, 2, 0, 1, 0])
_SKEW_SIGNS = np.array([-1, 1, 1, -1, -1, 1], dtype=np.int8)


def skew(v: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrices [v]× with [v]× w = v × w.

    Args:
        v: (..., 3).
    Returns:
        (..., 3, 3).
    """
    v = np.asarray(v)
    _check_shape(v, (3,), "v")
    # one gather and one product instead of nine stacked pieces (×1 and ×−1 are exact: the
    # same values, signed zeros included, as [0, −z, y, z, 0, −x, −y, x, 0])
    K = np.zeros((*v.shape[:-1], 9), dtype=v.dtype)
    K[..., _SKEW_SLOTS] = v[..., _SKEW_SOURCES] * _SKEW_SIGNS.astype(v.dtype)
    return K.reshape(*v.shape[:-1], 3, 3)


def rotvec_to_rotmat(v: np.ndarray) -> np.ndarray:
    """Exp: axis-angle vectors to rotation matrices (Rodrigues), stable near angle 0.

    I + a K + b K² with K = [v]×, a = sin θ / θ, b = (1 − cos θ) / θ², their Taylor series below
    θ = 1e-4. A loop in C (`gdn_core.loops`; ~80 calls a request); float64 inside, the input's
    float dtype out.

    Args:
        v: (..., 3) axis × angle.
    Returns:
        (..., 3, 3).
    """
    v = _as_float(v)
    _check_shape(v, (3,), "v")
    return loops.rotvec_to_rotmat(v).astype(v.dtype, copy=False)


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices to unit quaternions [x, y, z, w] with w ≥ 0 (Shepperd's method: of the
    four formulas, the one whose denominator — 1 + tr R, or 1 + 2 R_kk − tr R — is largest).
    A loop in C (`gdn_core.loops`); float64 inside, the input's float dtype out.

    Args:
        R: (..., 3, 3).
    Returns:
        (..., 4).
    """
    R = _as_float(R)
    _check_shape(R, (3, 3), "R")
    return loops.rotmat_to_quat(R).astype(R.dtype, copy=False)


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Quaternions [x, y, z, w] (normalised here; must be non-zero) to rotation matrices.

    Args:
        q: (..., 4).
    Returns:
        (..., 3, 3).
    """
    q = np.asarray(q)
    _check_shape(q, (4,), "q")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n == 0):
        raise ValueError("q must be non-zero quaternions")
    x, y, z, w = np.moveaxis(q / n, -1, 0)
    return np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - z * w),
            2 * (x * z + y * w),
            2 * (x * y + z * w),
            1 - 2 * (x * x + z * z),
            2 * (y * z - x * w),
            2 * (x * z - y * w),
            2 * (y * z + x * w),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    ).reshape(*q.shape[:-1], 3, 3)


def rotmat_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Log: rotation matrices to axis-angle vectors with angle in [0, π], stable near 0 and π.

    Goes through the quaternion: θ = 2·atan2(|v|, w) is well conditioned everywhere, unlike
    arccos((tr R − 1)/2), which loses all precision near 0 and π; θ / sin(θ/2) → 2 + θ²/12 near
    the identity. A loop in C (`gdn_core.loops`); float64 inside, the input's float dtype out.

    Args:
        R: (..., 3, 3).
    Returns:
        (..., 3).
    """
    R = _as_float(R)
    _check_shape(R, (3, 3), "R")
    return loops.rotmat_to_rotvec(R).astype(R.dtype, copy=False)


def rotmat_to_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle in [0, π] of each matrix (the norm of Log R). (..., 3, 3) → (...)."""
    return np.linalg.norm(rotmat_to_rotvec(R), axis=-1)


def geodesic_distance(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """Angle of R1ᵀR2 in radians. (..., 3, 3), (..., 3, 3) → (...)."""
    return rotmat_to_angle(np.swapaxes(R1, -1, -2) @ R2)


def geodesic_interpolate(gamma: np.ndarray | float, R: np.ndarray) -> np.ndarray:
    """λ(γ, R) = Exp(γ·Log R): the point at fraction γ of the geodesic from I to R.

    Args:
        gamma: scalar or (...), broadcast against R's batch shape.
        R: (..., 3, 3).
    Returns:
        (..., 3, 3).
    """
    gamma = np.asarray(gamma)
    return rotvec_to_rotmat(gamma[..., None] * rotmat_to_rotvec(R))


def rotmat_to_sixd(R: np.ndarray) -> np.ndarray:
    """Continuous 6D representation (Zhou et al.): the first two columns [r1, r2]. → (..., 6)."""
    R = np.asarray(R)
    _check_shape(R, (3, 3), "R")
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def sixd_to_rotmat(x: np.ndarray) -> np.ndarray:
    """6D representation to rotation matrices by Gram–Schmidt. (..., 6) → (..., 3, 3).

    Raises ValueError when the two 3-vectors are (near) parallel or zero: there is no rotation.
    """
    x = np.asarray(x)
    _check_shape(x, (6,), "x")
    a1, a2 = x[..., :3], x[..., 3:]
    n1 = np.linalg.norm(a1, axis=-1, keepdims=True)
    b1 = a1 / np.where(n1 > 0, n1, 1.0)
    u2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    n2 = np.linalg.norm(u2, axis=-1, keepdims=True)
    if np.any(n1 < 1e-12) or np.any(n2 < 1e-12):
        raise ValueError("6D rotation has a zero or parallel column pair")
    b2 = u2 / n2
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def random_rotmat(shape: int | tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """Rotations uniform on SO(3) (Haar), from normalised Gaussian quaternions. → (*shape, 3, 3)."""
    shape = (shape,) if isinstance(shape, int) else tuple(shape)
    return quat_to_rotmat(rng.standard_normal((*shape, 4)))


def is_rotmat(R: np.ndarray, atol: float = 1e-6) -> np.ndarray:
    """Whether each matrix is orthonormal with det +1 within atol. (..., 3, 3) → (...) bool."""
    R = np.asarray(R)
    _check_shape(R, (3, 3), "R")
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-1, -2))
    return (err <= atol) & (np.abs(np.linalg.det(R) - 1.0) <= atol)
