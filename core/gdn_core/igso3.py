"""The isotropic Gaussian on SO(3), IGSO(3)(μ, ε), in NumPy: angle density, CDF and sampler.

Parameterisation (Leach et al. 2022, "Denoising diffusion probabilistic models on SO(3)"):
the rotation angle ω ∈ [0, π] of R ~ IGSO(3)(I, ε) has the density (Haar factor included,
∫₀^π f_ε = 1)

    f_ε(ω) = (1 − cos ω)/π · Σ_{l≥0} (2l+1) exp(−l(l+1) ε²) · sin((l+½)ω) / sin(ω/2),

and the axis is uniform on S², independent of ω; R ~ IGSO(3)(μ, ε) is μ·R₀ with R₀ ~ IGSO(3)(I, ε).
ε² is heat-kernel time, so for small ε the tangent vector Log R is ≈ N(0, 2ε² I) (the angle is
then Maxwell with scale √2·ε). The diffusion draws R_noise ~ IGSO(3)(I, √(1−ᾱ_i)), so ε runs
from 0 to about 1; everything here accepts any ε ≥ 0 (ε = 0 is the identity exactly, and for
ε ≥ 4 the law is Haar to 1e-13).

Numerics:
- ε ≥ 0.5: the series above, l ≤ 16 (the first dropped term is below e^{−68}); its CDF is
  summed term by term in closed form.
- ε < 0.5, where the series needs ~ 6/ε terms: the closed form of Nikolayev & Savyolova
  (the series Poisson-summed, images k ∈ {−1, 0, 1}),
      f_ε(ω) = sin(ω/2) · ε⁻³ e^{ε²/4} / √π · Σ_k (−1)^k (ω − 2πk) exp(−(ω − 2πk)² / (4ε²)),
  which equals the series to < 1e-14 for ε ≤ 0.8 (the k = ±2 images are below e^{−9π²/(4ε²)});
  its CDF is a 64-point Gauss–Legendre integral over [0, min(ω, 16ε)] (beyond 16ε the mass is
  below 1e-27).
- Sampling inverts the CDF through a cached table of quantiles ω(ε_i, u_j) on a log-spaced ε
  grid and a Chebyshev-spaced u grid (dense at both tails). Between u knots the quantile is
  interpolated linearly in u; between ε rows, log ω is interpolated linearly in log ε, which is
  exact in both limits (ω ∝ ε for small ε, ω independent of ε near Haar). Below the grid ω is
  scaled ∝ ε (the small-ε limit), above it the last (Haar) row is used. The torch twin
  `gdn_train.igso3` reads the same table through `igso3_inverse_cdf_table`.
"""

from __future__ import annotations

import functools

import numpy as np

from gdn_core import loops
from gdn_core.so3 import rotvec_to_rotmat

# At and above this ε the series is used (11 terms already reach 1e-15 there); below it the
# closed form, which agrees with the series to 1e-15 at this ε.
_SERIES_MIN_EPS = 0.5
_SERIES_L_MAX = 16
# The closed form puts less than 1e-27 of mass beyond ω = 16ε (a Maxwell tail at 11 σ).
_TAIL_OMEGA_OVER_EPS = 16.0
_GL_X, _GL_W = np.polynomial.legendre.leggauss(64)

# Inverse-CDF table. Below 1e-3 the law is the small-ε limit ω ∝ ε to ~1e-7 (relative);
# at 4 it is Haar to e^{−2·16} ≈ 1e-14.
_TABLE_EPS_MIN = 1e-3
_TABLE_EPS_MAX = 4.0
_TABLE_N_EPS = 512
_TABLE_N_U = 1024
# Fine grid on which the CDF is integrated (4-point Gauss–Legendre per cell) and inverted.
_TABLE_CELLS = 256
_TABLE_BLOCKS = 16  # rows are tabulated in this many blocks (peak memory)


def _check_eps(eps: np.ndarray) -> np.ndarray:
    eps = np.asarray(eps, dtype=np.float64)
    if not np.all(np.isfinite(eps)) or np.any(eps < 0):
        raise ValueError("eps must be finite and >= 0")
    return eps


def _pdf_series(omega: np.ndarray, eps: np.ndarray) -> np.ndarray:
    ell = np.arange(_SERIES_L_MAX + 1, dtype=np.float64)
    # (1 − cos ω)/sin(ω/2) = 2 sin(ω/2): no division, no 0/0 at ω = 0.
    terms = (2 * ell + 1) * np.exp(-ell * (ell + 1) * eps[..., None] ** 2)
    return (
        (2 / np.pi) * np.sin(omega / 2) * np.sum(terms * np.sin((ell + 0.5) * omega[..., None]), -1)
    )


def _cdf_series(omega: np.ndarray, eps: np.ndarray) -> np.ndarray:
    # ∫₀^ω 2 sin(t/2) sin((l+½)t) dt = sin(lω)/l − sin((l+1)ω)/(l+1); for l = 0: ω − sin ω.
    ell = np.arange(1, _SERIES_L_MAX + 1, dtype=np.float64)
    w = omega[..., None]
    terms = (2 * ell + 1) * np.exp(-ell * (ell + 1) * eps[..., None] ** 2)
    series = np.sum(terms * (np.sin(ell * w) / ell - np.sin((ell + 1) * w) / (ell + 1)), -1)
    return (omega - np.sin(omega) + series) / np.pi


def _pdf_closed_form(omega: np.ndarray, eps: np.ndarray) -> np.ndarray:
    # Each image's exponent is formed in one piece: split as e^{−π²/ε²} e^{πω/ε²} it overflows.
    images = np.zeros_like(omega)
    for k in (-1, 0, 1):
        c = omega - 2 * np.pi * k
        images += (-1) ** k * c * np.exp(-c * c / (4 * eps * eps))
    return np.sin(omega / 2) * np.exp(eps * eps / 4) / (np.sqrt(np.pi) * eps**3) * images


def _cdf_closed_form(omega: np.ndarray, eps: np.ndarray) -> np.ndarray:
    b = np.minimum(omega, _TAIL_OMEGA_OVER_EPS * eps)
    t = b[..., None] * (_GL_X + 1) / 2
    return b / 2 * np.sum(_GL_W * _pdf_closed_form(t, eps[..., None]), -1)


def _by_regime(omega, eps, series, closed_form, at_zero_eps) -> np.ndarray:
    omega = np.asarray(omega, dtype=np.float64)
    eps = _check_eps(eps)
    omega, eps = np.broadcast_arrays(omega, eps)
    inside = (omega >= 0) & (omega <= np.pi)
    out = np.zeros(omega.shape)
    for sel, fn in (
        (inside & (eps >= _SERIES_MIN_EPS), series),
        (inside & (eps > 0) & (eps < _SERIES_MIN_EPS), closed_form),
        (inside & (eps == 0), at_zero_eps),
    ):
        if np.any(sel):
            out[sel] = fn(omega[sel], eps[sel])
    return out


def igso3_angle_pdf(omega: np.ndarray | float, eps: np.ndarray | float) -> np.ndarray:
    """Density f_ε(ω) of the rotation angle of IGSO(3)(·, ε); 0 outside [0, π].

    At ε = 0 the law is a point mass at ω = 0: the density is +inf there and 0 elsewhere.

    Args:
        omega: (...) angles in radians.
        eps: (...) scales ≥ 0, broadcast against omega.
    Returns:
        (...) float64.
    """
    return _by_regime(
        omega,
        eps,
        _pdf_series,
        _pdf_closed_form,
        lambda w, e: np.where(w == 0, np.inf, 0.0),
    )


def igso3_angle_cdf(omega: np.ndarray | float, eps: np.ndarray | float) -> np.ndarray:
    """P(angle ≤ ω) under IGSO(3)(·, ε): 0 below 0, 1 from π on (and from 0 on when ε = 0).

    Args:
        omega: (...) angles in radians.
        eps: (...) scales ≥ 0, broadcast against omega.
    Returns:
        (...) float64.
    """
    omega_arr = np.asarray(omega, dtype=np.float64)
    out = _by_regime(omega_arr, eps, _cdf_series, _cdf_closed_form, lambda w, e: np.ones_like(w))
    return np.where(omega_arr > np.pi, 1.0, out)


def _hermite_quantile(u, F0, F1, f0, f1, h) -> np.ndarray:
    # Solves H(τ) = u for the cubic Hermite interpolant H of the CDF on one cell (values F,
    # slopes h·f at both ends; error O(h⁴)) by Newton from the linear guess. In the first cell
    # f0 = 0 (F ∝ ω³) and Newton converges only linearly there: hence six steps.
    d0, d1, dF = h * f0, h * f1, F1 - F0
    a2 = 3 * dF - 2 * d0 - d1
    a3 = d0 + d1 - 2 * dF
    r = u - F0
    tau = np.clip(r / dF, 0.0, 1.0)
    for _ in range(6):
        H = tau * (d0 + tau * (a2 + tau * a3))
        dH = d0 + tau * (2 * a2 + 3 * a3 * tau)
        tau = np.clip(tau - (H - r) / np.maximum(dH, 1e-300), 0.0, 1.0)
    return tau


@functools.lru_cache(maxsize=1)
def igso3_inverse_cdf_table() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cached quantile table shared by the NumPy and torch samplers (read-only arrays).

    Returns:
        eps_grid: (E,) log-spaced scales; u_grid: (U,) Chebyshev-spaced levels in [0, 1]
        (u_grid[0] = 0, u_grid[-1] = 1); omega_table: (E, U) with
        F_{eps_grid[i]}(omega_table[i, j]) = u_grid[j]. The row's u = 1 entry is the end of the
        effective support, min(π, 16ε), not π, so that no sample lands in a tail of mass 1e-27.
    """
    eps = np.geomspace(_TABLE_EPS_MIN, _TABLE_EPS_MAX, _TABLE_N_EPS)
    u = (1 - np.cos(np.linspace(0.0, np.pi, _TABLE_N_U))) / 2

    # CDF and pdf on a fine grid of each row's support. Series rows: the CDF in closed form.
    # Closed-form rows: exact cell integrals of the pdf (4-point Gauss–Legendre, error O(h⁸)),
    # accumulated. Each row's ε is passed once, not per point: the series coefficients are
    # then computed once per row.
    hi = np.minimum(np.pi, _TAIL_OMEGA_OVER_EPS * eps)
    h = hi / _TABLE_CELLS
    edges = h[:, None] * np.arange(_TABLE_CELLS + 1)
    F = np.empty_like(edges)
    f = np.empty_like(edges)
    gx, gw = np.polynomial.legendre.leggauss(4)
    # in blocks of rows: the series' terms × points arrays of all rows at once took ~80 MB at
    # peak, in every service worker (each row's values do not depend on the blocking)
    for block in np.array_split(np.arange(_TABLE_N_EPS), _TABLE_BLOCKS):
        s = block[eps[block] >= _SERIES_MIN_EPS]
        F[s] = _cdf_series(edges[s], eps[s, None])
        f[s] = _pdf_series(edges[s], eps[s, None])
        c = block[eps[block] < _SERIES_MIN_EPS]
        nodes = edges[c, :-1, None] + h[c, None, None] * (gx + 1) / 2
        cells = h[c, None] / 2 * np.sum(gw * _pdf_closed_form(nodes, eps[c, None, None]), -1)
        F[c] = np.concatenate([np.zeros((cells.shape[0], 1)), np.cumsum(cells, -1)], -1)
        f[c] = _pdf_closed_form(edges[c], eps[c, None])
    # The row totals are 1 to ~1e-15; dividing makes F end at 1 exactly.
    total = F[:, -1:]
    F /= total
    f /= total

    # Locate every interior u knot in its row with one searchsorted: rows are offset by 2.
    uu = u[1:-1]
    rows = np.arange(_TABLE_N_EPS)[:, None]
    flat = (F + 2 * rows).ravel()
    pos = np.searchsorted(flat, (uu + 2 * rows).ravel(), side="right").reshape(rows.shape[0], -1)
    cell = np.clip(pos - 1 - rows * (_TABLE_CELLS + 1), 0, _TABLE_CELLS - 1)
    tau = _hermite_quantile(
        uu,
        np.take_along_axis(F, cell, -1),
        np.take_along_axis(F, cell + 1, -1),
        np.take_along_axis(f, cell, -1),
        np.take_along_axis(f, cell + 1, -1),
        h[:, None],
    )
    omega = np.empty((_TABLE_N_EPS, _TABLE_N_U))
    omega[:, 0] = 0.0
    omega[:, 1:-1] = (cell + tau) * h[:, None]
    omega[:, -1] = hi
    for a in (eps, u, omega):
        a.setflags(write=False)
    return eps, u, omega


def igso3_angle_from_uniform(eps: np.ndarray | float, u: np.ndarray | float) -> np.ndarray:
    """Quantile ω = F_ε⁻¹(u) from the cached table (inverse-CDF sampling of the angle).

    Args:
        eps: (...) scales ≥ 0 (0 gives ω = 0 exactly).
        u: (...) levels in [0, 1], broadcast against eps.
    Returns:
        (...) angles in [0, π], float64.
    """
    eps = _check_eps(eps)
    u = np.asarray(u, dtype=np.float64)
    if np.any(~((u >= 0) & (u <= 1))):
        raise ValueError("u must lie in [0, 1]")
    eps, u = np.broadcast_arrays(eps, u)
    eps_grid, u_grid, table = igso3_inverse_cdf_table()
    # A loop in C (`gdn_core.loops`; ~25 array operations as NumPy): u's cell by a binary
    # search, bilinear in u; the ε grid is uniform in log ε, so its cell is found without a
    # search; geometric in ε between rows (the module docstring), ω ∝ ε below the grid.
    omega = loops.igso3_quantiles(eps, u, eps_grid, _log_grid(), u_grid, table)
    return omega.reshape(eps.shape)


@functools.lru_cache(maxsize=1)
def _log_grid() -> np.ndarray:
    return np.log(igso3_inverse_cdf_table()[0])


def _batch_shape(eps: np.ndarray, shape: int | tuple[int, ...] | None) -> tuple[int, ...]:
    if shape is None:
        return eps.shape
    shape = (shape,) if isinstance(shape, int) else tuple(shape)
    try:
        full = np.broadcast_shapes(eps.shape, shape)
    except ValueError:
        full = None
    if full != shape:
        raise ValueError(f"eps of shape {eps.shape} does not broadcast to shape {shape}")
    return shape


def sample_igso3_rotvec(
    eps: np.ndarray | float,
    rng: np.random.Generator,
    shape: int | tuple[int, ...] | None = None,
) -> np.ndarray:
    """Tangent vectors Log R of R ~ IGSO(3)(I, ε): uniform axis × inverse-CDF angle.

    Args:
        eps: scalar or (...) scales ≥ 0; a batch may mix different ε.
        rng: the random source.
        shape: batch shape (eps is broadcast to it); defaults to eps's shape.
    Returns:
        (*shape, 3) float64, norms in [0, π].
    """
    eps = _check_eps(eps)
    batch = _batch_shape(eps, shape)
    axis = rng.standard_normal((*batch, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    omega = igso3_angle_from_uniform(np.broadcast_to(eps, batch), rng.random(batch))
    return axis * omega[..., None]


def sample_igso3(
    eps: np.ndarray | float,
    rng: np.random.Generator,
    mean: np.ndarray | None = None,
    shape: int | tuple[int, ...] | None = None,
) -> np.ndarray:
    """Rotations R ~ IGSO(3)(mean, ε), i.e. mean · Exp(v) with v from `sample_igso3_rotvec`.

    Args:
        eps: scalar or (...) scales ≥ 0.
        rng: the random source.
        mean: optional (..., 3, 3) mean rotations (identity if None).
        shape: batch shape; defaults to the broadcast of eps's and mean's batch shapes.
    Returns:
        (*shape, 3, 3) float64.
    """
    eps = _check_eps(eps)
    if mean is not None:
        mean = np.asarray(mean, dtype=np.float64)
        if mean.ndim < 2 or mean.shape[-2:] != (3, 3):
            raise ValueError(f"mean must have shape (..., 3, 3), got {mean.shape}")
        if shape is None:
            shape = np.broadcast_shapes(eps.shape, mean.shape[:-2])
    R = rotvec_to_rotmat(sample_igso3_rotvec(eps, rng, shape))
    return R if mean is None else mean @ R
