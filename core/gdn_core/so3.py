"""SO(3) in NumPy: Exp/Log, geodesic interpolation, the continuous 6D representation, quaternions.

Conventions (shared with the torch twin `gdn_train.so3`):
- a rotation is a matrix `(..., 3, 3)`; a tangent vector (axis-angle, "rotvec") is `(..., 3)`;
- `rotvec_to_rotmat` is Exp, `rotmat_to_rotvec` is Log, with angles in [0, π];
- quaternions are `[x, y, z, w]` (scalar last, as PyBullet and ROS).
"""

from __future__ import annotations

import numpy as np

# Below this angle Exp/Log switch to Taylor expansions: the closed forms divide by θ and sin θ.
_SMALL_ANGLE = 1e-4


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


def _sum3(x: np.ndarray) -> np.ndarray:
    """x[..., 0] + x[..., 1] + x[..., 2]: np.sum(x, axis=-1)'s value for 3 entries (NumPy sums
    fewer than 8 entries in order), without the reduction's overhead on small batches."""
    return x[..., 0] + x[..., 1] + x[..., 2]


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

    Args:
        v: (..., 3) axis × angle.
    Returns:
        (..., 3, 3).
    """
    v = _as_float(v)
    _check_shape(v, (3,), "v")
    theta2 = _sum3(v * v)
    theta = np.sqrt(theta2)
    small = theta < _SMALL_ANGLE
    # a = sin θ / θ, b = (1 − cos θ) / θ²; Taylor series below _SMALL_ANGLE. Without a small
    # angle (the usual batch) the closed forms alone: the values np.where would pick.
    if small.any():
        safe = np.where(small, 1.0, theta)
        a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
        b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    else:
        a = np.sin(theta) / theta
        b = (1.0 - np.cos(theta)) / (theta * theta)
    K = skew(v)
    # I + a K + b K², summed in that order, in place (+ is commutative, signed zeros included)
    out = a[..., None, None] * K
    out += np.eye(3, dtype=out.dtype)
    KK = K @ K
    KK *= b[..., None, None]
    out += KK
    return out


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices to unit quaternions [x, y, z, w] with w ≥ 0 (Shepperd's method).

    Args:
        R: (..., 3, 3).
    Returns:
        (..., 4).
    """
    R = _as_float(R)
    _check_shape(R, (3, 3), "R")
    with np.errstate(divide="ignore", invalid="ignore"):
        return _rotmat_to_quat(R)


# Shepperd's four candidate formulas, each well conditioned when its denominator s is the
# largest: the quaternion is [x, y, z, w] = parts[_QUAT_PARTS[k]] / s_k, except the entry
# _QUAT_DIAGONAL[k], which is s_k / 4. parts = [m21 − m12, m02 − m20, m10 − m01, m01 + m10,
# m02 + m20, m12 + m21]; the diagonal slots' 0 is a placeholder overwritten by s_k / 4.
_QUAT_PARTS = np.array([[0, 1, 2, 0], [0, 3, 4, 0], [3, 0, 5, 1], [4, 5, 0, 2]])
_QUAT_DIAGONAL = np.array([3, 0, 1, 2])
# part p = m[_PART_FIRST[p]] + _PART_SIGN[p] · m[_PART_SECOND[p]] in the row-major flat matrix
# (a + (−1)·b is a − b exactly), so each formula's entries are gathered from m directly: for
# formula k, _QUAT_GATHER[k] holds the four first then the four second operands' positions.
_PART_FIRST = np.array([7, 2, 3, 1, 2, 5])
_PART_SECOND = np.array([5, 6, 1, 3, 6, 7])
_PART_SIGN = np.array([-1.0, -1.0, -1.0, 1.0, 1.0, 1.0])
_QUAT_GATHER = np.concatenate([_PART_FIRST[_QUAT_PARTS], _PART_SECOND[_QUAT_PARTS]], axis=-1)
_QUAT_SIGN = _PART_SIGN[_QUAT_PARTS]


def _rotmat_to_quat(m: np.ndarray) -> np.ndarray:
    # Only the chosen formula is evaluated per matrix (its entries gathered, rather than all four
    # quaternions computed and one selected), on the flat (n, 9) matrices with few small array
    # operations; the arithmetic is the stacked formulas' above, operation for operation.
    batch = m.shape[:-2]
    f = m.reshape(-1, 9)
    rows = np.arange(len(f))
    m00, m11, m22 = f[:, 0], f[:, 4], f[:, 8]
    tr = m00 + m11 + m22
    d = np.empty((len(f), 4), dtype=f.dtype)
    d[:, 0] = tr
    d[:, 1:] = f[:, ::4]
    choice = np.argmax(d, axis=-1)
    # the radicands 1 + tr, 1 + m00 − m11 − m22, 1 + m11 − m00 − m22, 1 + m22 − m00 − m11
    d[:, 0] = 1.0 + tr
    d[:, 1:] = ((1.0 + d[:, 1:]) - f[:, [4, 0, 0]]) - f[:, [8, 8, 4]]
    s = np.sqrt(np.maximum(d[rows, choice], 1e-300)) * 2.0  # (n,)
    g = f[rows[:, None], _QUAT_GATHER[choice]]
    sign = _QUAT_SIGN[choice]
    q = g[:, :4] + (sign if sign.dtype == f.dtype else sign.astype(f.dtype)) * g[:, 4:]
    q /= s[:, None]
    q[rows, _QUAT_DIAGONAL[choice]] = 0.25 * s
    qq = q * q
    q /= np.sqrt(qq[:, 0] + qq[:, 1] + qq[:, 2] + qq[:, 3])[:, None]  # np.linalg.norm's sum
    np.negative(q, out=q, where=q[:, 3:4] < 0)
    return q.reshape(*batch, 4)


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
    arccos((tr R − 1)/2), which loses all precision near 0 and π.

    Args:
        R: (..., 3, 3).
    Returns:
        (..., 3).
    """
    q = rotmat_to_quat(R)
    v, w = q[..., :3], q[..., 3]
    s = np.sqrt(_sum3(v * v))  # np.linalg.norm(v, axis=-1)
    theta = 2.0 * np.arctan2(s, w)
    small = s < 1e-12
    # θ / sin(θ/2), with its limit 2 (+θ²/12) when the rotation is near identity.
    if small.any():
        scale = np.where(small, 2.0 + theta * theta / 12.0, theta / np.where(small, 1.0, s))
    else:
        scale = theta / s
    return v * scale[..., None]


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
