"""IGSO(3) sampling in torch, the twin of `gdn_core.igso3` (parameterisation in its docstring).

The quantile table is the NumPy one (`gdn_core.igso3.igso3_inverse_cdf_table`), copied once per
device and dtype, and interpolated by the same rule: linear in u between knots, log ω linear in
log ε between rows, ω ∝ ε below the grid, the Haar row above it. So the same uniforms give the
same angles as the NumPy sampler (to rounding), and the service and training share one law.
"""

from __future__ import annotations

import functools

import numpy as np
import torch
from torch import Tensor

from gdn_core.igso3 import igso3_inverse_cdf_table
from gdn_train.so3 import _eager, rotvec_to_rotmat


@functools.lru_cache(maxsize=8)
def _table(device: torch.device, dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor]:
    eps_grid, u_grid, omega = igso3_inverse_cdf_table()
    as_t = functools.partial(torch.tensor, device=device, dtype=dtype)
    # The logs are taken in NumPy float64, as the NumPy sampler does, before the cast.
    return as_t(np.log(eps_grid)), as_t(u_grid), as_t(omega)


def _check_floating(x: Tensor, name: str) -> None:
    if not torch.is_tensor(x) or not x.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor")


def igso3_angle_from_uniform(eps: Tensor, u: Tensor) -> Tensor:
    """Quantile ω = F_ε⁻¹(u) of the IGSO(3) angle from the shared table.

    Args:
        eps: (...) scales ≥ 0 (0 gives ω = 0 exactly).
        u: (...) levels in [0, 1], broadcast against eps; same dtype and device as eps.
    Returns:
        (...) angles in [0, π], eps's dtype and device.
    """
    _check_floating(eps, "eps")
    _check_floating(u, "u")
    if _eager():
        if bool((~torch.isfinite(eps) | (eps < 0)).any()):
            raise ValueError("eps must be finite and >= 0")
        if bool((~((u >= 0) & (u <= 1))).any()):
            raise ValueError("u must lie in [0, 1]")
    eps, u = torch.broadcast_tensors(eps, u)
    log_grid, u_grid, table = _table(eps.device, eps.dtype)
    n_eps, n_u = table.shape
    eps_grid = igso3_inverse_cdf_table()[0]
    eps_min, eps_max = float(eps_grid[0]), float(eps_grid[-1])

    j = (torch.searchsorted(u_grid, u.contiguous(), right=True) - 1).clamp(0, n_u - 2)
    u0, u1 = u_grid[j], u_grid[j + 1]
    wu = (u - u0) / (u1 - u0)
    log_eps = torch.log(eps.clamp(eps_min, eps_max))
    step = (log_grid[-1] - log_grid[0]) / (n_eps - 1)
    i = torch.floor((log_eps - log_grid[0]) / step).long().clamp(0, n_eps - 2)
    t = ((log_eps - log_grid[i]) / (log_grid[i + 1] - log_grid[i])).clamp(0, 1)

    flat = table.reshape(-1)
    row_lo, row_up = i * n_u + j, (i + 1) * n_u + j
    lo = flat[row_lo] + wu * (flat[row_lo + 1] - flat[row_lo])
    up = flat[row_up] + wu * (flat[row_up + 1] - flat[row_up])
    return lo ** (1 - t) * up**t * (eps.clamp(max=eps_min) / eps_min)


def sample_igso3_rotvec(eps: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """Tangent vectors Log R of R ~ IGSO(3)(I, ε): uniform axis × inverse-CDF angle.

    Args:
        eps: (...) scales ≥ 0; a batch may mix different ε.
        generator: optional random source on eps's device.
    Returns:
        (..., 3), eps's dtype and device.
    """
    _check_floating(eps, "eps")
    kw = {"dtype": eps.dtype, "device": eps.device, "generator": generator}
    axis = torch.randn(*eps.shape, 3, **kw)
    axis = axis / torch.linalg.vector_norm(axis, dim=-1, keepdim=True)
    omega = igso3_angle_from_uniform(eps, torch.rand(eps.shape, **kw))
    return axis * omega[..., None]


def sample_igso3(
    eps: Tensor, generator: torch.Generator | None = None, mean: Tensor | None = None
) -> Tensor:
    """Rotations R ~ IGSO(3)(mean, ε) = mean · Exp(v), v from `sample_igso3_rotvec`.

    Args:
        eps: (...) scales ≥ 0.
        generator: optional random source on eps's device.
        mean: optional (..., 3, 3) mean rotations; the batch is the broadcast of both.
    Returns:
        (..., 3, 3).
    """
    _check_floating(eps, "eps")
    if mean is None:
        return rotvec_to_rotmat(sample_igso3_rotvec(eps, generator))
    if mean.ndim < 2 or tuple(mean.shape[-2:]) != (3, 3):
        raise ValueError(f"mean must have shape (..., 3, 3), got {tuple(mean.shape)}")
    eps = eps.expand(torch.broadcast_shapes(eps.shape, mean.shape[:-2]))
    return mean @ rotvec_to_rotmat(sample_igso3_rotvec(eps, generator))
