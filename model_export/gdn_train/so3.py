"""SO(3) in torch: the twin of `gdn_core.so3` (same names, conventions and results).

Conventions: rotations `(..., 3, 3)`, tangent vectors (axis × angle) `(..., 3)`, Exp =
`rotvec_to_rotmat`, Log = `rotmat_to_rotvec` with angles in [0, π], quaternions `[x, y, z, w]`
with w ≥ 0. Every function is batched, keeps the input's device and dtype, and is autograd-safe:
the branches that guard 0/0 are selected with `torch.where` on *safe* operands, so no NaN
gradient leaks from the unused branch (at the identity in particular).

The data-dependent checks of the NumPy twin (a zero quaternion, a degenerate 6D vector) raise
here too in eager mode; they are skipped while tracing or compiling (ONNX export), where a
Python branch on tensor values cannot be recorded.
"""

from __future__ import annotations

import torch
from torch import Tensor

# Below this angle Exp/Log use Taylor expansions: the closed forms divide by θ and sin(θ/2).
_SMALL_ANGLE = 1e-4


def _check_shape(x: Tensor, tail: tuple[int, ...], name: str) -> None:
    if x.ndim < len(tail) or tuple(x.shape[x.ndim - len(tail) :]) != tail:
        raise ValueError(
            f"{name} must have shape (..., {', '.join(map(str, tail))}), got {tuple(x.shape)}"
        )


def _eager() -> bool:
    return not (torch.jit.is_tracing() or torch.compiler.is_compiling())


def skew(v: Tensor) -> Tensor:
    """Skew-symmetric matrices [v]× with [v]× w = v × w. (..., 3) → (..., 3, 3)."""
    _check_shape(v, (3,), "v")
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(*v.shape[:-1], 3, 3)


def rotvec_to_rotmat(v: Tensor) -> Tensor:
    """Exp: axis-angle vectors to rotation matrices (Rodrigues). (..., 3) → (..., 3, 3)."""
    _check_shape(v, (3,), "v")
    theta2 = (v * v).sum(-1)
    small = theta2 < _SMALL_ANGLE**2
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    theta = torch.sqrt(safe2)
    half = theta / 2
    # a = sin θ / θ, b = (1 − cos θ)/θ² = ½ (sin(θ/2)/(θ/2))² (no cancellation).
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, 0.5 * (torch.sin(half) / half) ** 2)
    K = skew(v)
    eye = torch.eye(3, dtype=v.dtype, device=v.device).expand(K.shape)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def rotmat_to_quat(R: Tensor) -> Tensor:
    """Rotation matrices to unit quaternions [x, y, z, w] with w ≥ 0. (..., 3, 3) → (..., 4).

    Shepperd's method in matrix form: Q = 4 q qᵀ is linear in R; the row k of the largest
    diagonal entry gives q = Q[k] / (2 √Q[k, k]). That entry is ≥ 1 (the diagonal sums to 4),
    so the square root and the division are well conditioned, also for gradients.
    """
    _check_shape(R, (3, 3), "R")
    m = R
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    d = torch.stack(
        [1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22, 1 + m00 + m11 + m22], -1
    )
    xy, xz, yz = m01 + m10, m02 + m20, m12 + m21
    xw, yw, zw = m21 - m12, m02 - m20, m10 - m01
    Q = torch.stack(
        [
            torch.stack([d[..., 0], xy, xz, xw], -1),
            torch.stack([xy, d[..., 1], yz, yw], -1),
            torch.stack([xz, yz, d[..., 2], zw], -1),
            torch.stack([xw, yw, zw, d[..., 3]], -1),
        ],
        -2,
    )
    k = d.argmax(-1, keepdim=True)
    row = torch.gather(Q, -2, k[..., None].expand(*k.shape[:-1], 1, 4)).squeeze(-2)
    q = row / (2 * torch.sqrt(torch.gather(d, -1, k)))
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return torch.where(q[..., 3:4] < 0, -q, q)


def quat_to_rotmat(q: Tensor) -> Tensor:
    """Quaternions [x, y, z, w] (normalised here; must be non-zero) to rotations. → (..., 3, 3)."""
    _check_shape(q, (4,), "q")
    n = torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    if _eager() and bool((n == 0).any()):
        raise ValueError("q must be non-zero quaternions")
    x, y, z, w = (q / n).unbind(-1)
    return torch.stack(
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
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


def rotmat_to_rotvec(R: Tensor) -> Tensor:
    """Log: rotation matrices to axis-angle vectors, angle in [0, π]. (..., 3, 3) → (..., 3).

    Through the quaternion: θ = 2·atan2(|v|, w) is well conditioned at 0 and at π. Near the
    identity θ/|v| is replaced by its series 2/w · (1 − |v|²/(3w²)), so that the gradient
    at R = I is finite (the exact Jacobian there is 2·d v/dR).
    """
    q = rotmat_to_quat(R)
    v, w = q[..., :3], q[..., 3]
    s2 = (v * v).sum(-1)
    small = s2 < _SMALL_ANGLE**2
    s = torch.sqrt(torch.where(small, torch.ones_like(s2), s2))
    w_safe = torch.where(small, w, torch.ones_like(w))
    scale = torch.where(
        small, 2 / w_safe * (1 - s2 / (3 * w_safe * w_safe)), 2 * torch.atan2(s, w) / s
    )
    return v * scale[..., None]


def rotmat_to_angle(R: Tensor) -> Tensor:
    """Rotation angle in [0, π] of each matrix. (..., 3, 3) → (...).

    The gradient at the identity, where the angle has a cone-shaped kink, is 0 (not NaN).
    """
    q = rotmat_to_quat(R)
    s2 = (q[..., :3] ** 2).sum(-1)
    pos = s2 > 0
    s = torch.where(
        pos, torch.sqrt(torch.where(pos, s2, torch.ones_like(s2))), torch.zeros_like(s2)
    )
    return 2 * torch.atan2(s, q[..., 3])


def geodesic_distance(R1: Tensor, R2: Tensor) -> Tensor:
    """Angle of R1ᵀR2 in radians. (..., 3, 3), (..., 3, 3) → (...)."""
    _check_shape(R1, (3, 3), "R1")
    _check_shape(R2, (3, 3), "R2")
    return rotmat_to_angle(R1.transpose(-1, -2) @ R2)


def geodesic_interpolate(gamma: Tensor | float, R: Tensor) -> Tensor:
    """λ(γ, R) = Exp(γ·Log R), the point at fraction γ of the geodesic from I to R.

    Args:
        gamma: scalar or (...), broadcast against R's batch shape.
        R: (..., 3, 3).
    Returns:
        (..., 3, 3).
    """
    gamma = torch.as_tensor(gamma, dtype=R.dtype, device=R.device)
    return rotvec_to_rotmat(gamma[..., None] * rotmat_to_rotvec(R))


def rotmat_to_sixd(R: Tensor) -> Tensor:
    """Continuous 6D representation (Zhou et al.): the first two columns [r1, r2]. → (..., 6)."""
    _check_shape(R, (3, 3), "R")
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def sixd_to_rotmat(x: Tensor) -> Tensor:
    """6D representation to rotation matrices by Gram–Schmidt. (..., 6) → (..., 3, 3).

    Raises ValueError (eager mode) when the two 3-vectors are (near) parallel or zero.
    """
    _check_shape(x, (6,), "x")
    a1, a2 = x[..., :3], x[..., 3:]
    n1 = torch.linalg.vector_norm(a1, dim=-1, keepdim=True)
    b1 = a1 / n1.clamp_min(1e-12)
    u2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    n2 = torch.linalg.vector_norm(u2, dim=-1, keepdim=True)
    if _eager() and bool(((n1 < 1e-12) | (n2 < 1e-12)).any()):
        raise ValueError("6D rotation has a zero or parallel column pair")
    b2 = u2 / n2.clamp_min(1e-12)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)
