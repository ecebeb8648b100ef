import time

import numpy as np
import pytest
from scipy import integrate, stats

from gdn_core import igso3, so3

KS_EPS = [0.02, 0.2, 1.0, 1.5]
N_KS = 20000


def _naive_pdf(omega, eps, l_max=3000):
    # The series exactly as written in Leach et al., summed far past convergence.
    ell = np.arange(l_max + 1)
    w = np.asarray(omega, dtype=np.float64)[..., None]
    terms = (
        (2 * ell + 1) * np.exp(-ell * (ell + 1) * eps**2) * np.sin((ell + 0.5) * w) / np.sin(w / 2)
    )
    return (1 - np.cos(omega)) / np.pi * terms.sum(-1)


def _ks(samples, eps):
    return stats.kstest(samples, lambda w: igso3.igso3_angle_cdf(w, eps)).pvalue


@pytest.mark.parametrize("eps", [1e-3, 0.02, 0.2, 0.49, 0.5, 1.0, 1.5, 3.0])
def test_pdf_integrates_to_one_and_cdf_is_its_integral(eps):
    peak = min(np.pi, 2 * eps)
    total, _ = integrate.quad(
        igso3.igso3_angle_pdf, 0, np.pi, args=(eps,), points=[peak], limit=400
    )
    assert abs(total - 1) < 1e-9
    for omega in (0.5 * peak, peak, min(np.pi, 3 * eps), np.pi):
        part, _ = integrate.quad(igso3.igso3_angle_pdf, 0, omega, args=(eps,), limit=400)
        assert abs(igso3.igso3_angle_cdf(omega, eps) - part) < 1e-9


@pytest.mark.parametrize("eps", [0.02, 0.05, 0.2, 0.4, 0.5, 0.8, 1.2, 2.0])
def test_pdf_matches_the_naive_series(eps):
    # Below ε = 0.5 this checks the closed form, above it the truncated series.
    omega = np.linspace(1e-3, np.pi - 1e-3, 500)
    ref = _naive_pdf(omega, eps)
    np.testing.assert_allclose(igso3.igso3_angle_pdf(omega, eps), ref, atol=1e-10 * ref.max())


def test_closed_form_agrees_with_series_where_both_converge():
    omega = np.linspace(0, np.pi, 400)
    # The module switches at 0.5; 0.4 … 0.8 is where both its series (l ≤ 16) and closed form
    # (images |k| ≤ 1) are converged.
    for eps in np.linspace(0.4, 0.8, 9):
        e = np.full_like(omega, eps)
        series = igso3._pdf_series(omega, e)
        closed = igso3._pdf_closed_form(omega, e)
        np.testing.assert_allclose(closed, series, atol=1e-13)
        np.testing.assert_allclose(
            igso3._cdf_closed_form(omega, e), igso3._cdf_series(omega, e), atol=1e-13
        )


def test_small_eps_limit_is_maxwell_with_scale_sqrt2_eps():
    # Log R ≈ N(0, 2ε² I) for small ε, so the angle is Maxwell with scale √2·ε.
    eps = 1e-3
    omega = np.linspace(0, 10 * eps, 200)
    ref = stats.maxwell(scale=np.sqrt(2) * eps)
    np.testing.assert_allclose(
        igso3.igso3_angle_pdf(omega, eps), ref.pdf(omega), rtol=1e-5, atol=1e-9
    )
    np.testing.assert_allclose(igso3.igso3_angle_cdf(omega, eps), ref.cdf(omega), atol=1e-7)


def test_large_eps_is_haar():
    omega = np.linspace(0, np.pi, 200)
    np.testing.assert_allclose(
        igso3.igso3_angle_pdf(omega, 5.0), (1 - np.cos(omega)) / np.pi, atol=1e-14
    )
    np.testing.assert_allclose(
        igso3.igso3_angle_cdf(omega, 5.0), (omega - np.sin(omega)) / np.pi, atol=1e-14
    )


def test_pdf_cdf_outside_support_and_at_eps_zero():
    assert igso3.igso3_angle_pdf(-0.1, 0.3) == 0 and igso3.igso3_angle_pdf(3.2, 0.3) == 0
    assert igso3.igso3_angle_cdf(-0.1, 0.3) == 0 and igso3.igso3_angle_cdf(3.2, 0.3) == 1
    np.testing.assert_array_equal(igso3.igso3_angle_cdf([0.0, 1.0], 0.0), [1.0, 1.0])
    np.testing.assert_array_equal(igso3.igso3_angle_pdf([0.0, 1.0], 0.0), [np.inf, 0.0])


def test_table_is_cached_read_only_and_builds_fast():
    # CPU time, not wall time: the machine is shared, and the build is single-threaded.
    t0 = time.process_time()
    eps_grid, u_grid, table = igso3.igso3_inverse_cdf_table.__wrapped__()
    build = time.process_time() - t0
    print(f"IGSO(3) table {table.shape} built in {build:.3f} s CPU")
    assert build < 1.0  # ~0.3 s measured
    assert igso3.igso3_inverse_cdf_table() is igso3.igso3_inverse_cdf_table()
    with pytest.raises(ValueError):
        igso3.igso3_inverse_cdf_table()[2][0, 0] = 1.0
    assert u_grid[0] == 0 and u_grid[-1] == 1 and np.all(np.diff(u_grid) > 0)
    assert np.all(np.diff(table, axis=1) > 0)
    # Every knot is a quantile of its row, checked against the independent CDF.
    for i in range(0, eps_grid.size, 23):
        err = np.abs(igso3.igso3_angle_cdf(table[i, 1:-1], eps_grid[i]) - u_grid[1:-1]).max()
        assert err < 1e-7, (eps_grid[i], err)


def test_quantiles_between_the_grid_points_are_accurate():
    rng = np.random.default_rng(0)
    eps = np.exp(rng.uniform(np.log(1e-5), np.log(8.0), 20000))
    u = rng.random(20000)
    omega = igso3.igso3_angle_from_uniform(eps, u)
    assert np.all((omega >= 0) & (omega <= np.pi))
    err = np.abs(igso3.igso3_angle_cdf(omega, eps) - u)
    # Measured: 7e-5 at worst (ε ≈ 1, the knee between ω ∝ ε and Haar), 1.1e-6 below ε = 0.3,
    # where log ω is nearly linear in log ε (a linear rule in ω would give ~3e-5 there).
    assert err.max() < 1e-4
    assert err[eps < 0.3].max() < 3e-6
    # Monotone in u for a fixed ε.
    levels = np.linspace(0, 1, 5001)
    for e in (3e-4, 0.07, 0.77, 2.2):
        assert np.all(np.diff(igso3.igso3_angle_from_uniform(e, levels)) > 0)


@pytest.mark.parametrize("eps", KS_EPS)
def test_sampled_angles_match_the_density(eps):
    rng = np.random.default_rng(10 + KS_EPS.index(eps))
    v = igso3.sample_igso3_rotvec(eps, rng, shape=N_KS)
    p = _ks(np.linalg.norm(v, axis=-1), eps)
    print(f"KS eps={eps}: p={p:.3f}")
    assert p > 0.01


def test_mixed_eps_in_one_call_reproduces_each_distribution():
    rng = np.random.default_rng(1)
    eps = np.tile(np.array(KS_EPS), N_KS)
    rng.shuffle(eps)
    omega = np.linalg.norm(igso3.sample_igso3_rotvec(eps, rng), axis=-1)
    for e in KS_EPS:
        p = _ks(omega[eps == e], e)
        print(f"KS mixed call eps={e}: p={p:.3f}")
        assert p > 0.01


def test_axis_is_uniform():
    rng = np.random.default_rng(2)
    v = igso3.sample_igso3_rotvec(0.2, rng, shape=N_KS)
    axis = v / np.linalg.norm(v, axis=-1, keepdims=True)
    # Per-component standard error: √(1/3 / n) ≈ 0.004 (mean), ≈ 0.002 (second moment).
    assert np.all(np.abs(axis.mean(0)) < 0.017)
    np.testing.assert_allclose(axis.T @ axis / N_KS, np.eye(3) / 3, atol=0.012)


def test_small_eps_tangent_is_gaussian_with_variance_2eps2():
    rng = np.random.default_rng(3)
    eps = 0.02
    v = so3.rotmat_to_rotvec(igso3.sample_igso3(eps, rng, shape=N_KS))
    cov = v.T @ v / N_KS
    # The variance estimate has a relative standard error of √(2/n) = 1 %.
    np.testing.assert_allclose(np.diag(cov), 2 * eps**2, rtol=0.04)
    assert np.abs(cov - np.diag(np.diag(cov))).max() < 0.04 * 2 * eps**2
    assert np.abs(v.mean(0)).max() < 4 * np.sqrt(2 * eps**2 / N_KS)
    for k in range(3):
        assert stats.kstest(v[:, k], stats.norm(scale=np.sqrt(2) * eps).cdf).pvalue > 0.01


def test_mean_rotation_is_applied_on_the_left():
    rng = np.random.default_rng(4)
    M = so3.random_rotmat(N_KS, rng)
    R = igso3.sample_igso3(0.2, np.random.default_rng(5), mean=M)
    assert R.shape == (N_KS, 3, 3) and np.all(so3.is_rotmat(R, atol=1e-12))
    np.testing.assert_allclose(
        R, M @ igso3.sample_igso3(0.2, np.random.default_rng(5), shape=N_KS), atol=1e-15
    )
    p = _ks(so3.geodesic_distance(M, R), 0.2)
    print(f"KS geodesic distance to the mean, eps=0.2: p={p:.3f}")
    assert p > 0.01
    one = so3.random_rotmat(1, rng)[0]
    R1 = igso3.sample_igso3(1.0, rng, mean=one, shape=N_KS)
    assert _ks(so3.geodesic_distance(one, R1), 1.0) > 0.01


def test_eps_zero_is_the_identity_exactly():
    rng = np.random.default_rng(6)
    eps = np.array([0.0, 0.3, 0.0])
    v = igso3.sample_igso3_rotvec(eps, rng, shape=(50, 3))
    assert np.all(v[:, [0, 2]] == 0) and np.all(np.linalg.norm(v[:, 1], axis=-1) > 0)
    R = igso3.sample_igso3(0.0, rng, shape=10)
    np.testing.assert_array_equal(R, np.broadcast_to(np.eye(3), (10, 3, 3)))
    np.testing.assert_array_equal(igso3.igso3_angle_from_uniform(0.0, [0.0, 0.5, 1.0]), 0.0)


def test_limits_below_and_above_the_table():
    u = np.linspace(0.001, 0.999, 999)
    # Below the table's smallest ε the angle is Maxwell(√2 ε).
    eps = 1e-5
    omega = igso3.igso3_angle_from_uniform(eps, u)
    np.testing.assert_allclose(stats.maxwell(scale=np.sqrt(2) * eps).cdf(omega), u, atol=5e-6)
    # Far above the largest, Haar.
    omega = igso3.igso3_angle_from_uniform(50.0, u)
    np.testing.assert_allclose((omega - np.sin(omega)) / np.pi, u, atol=5e-6)


def test_shapes_and_errors():
    rng = np.random.default_rng(7)
    eps = np.full((2, 3), 0.1)
    assert igso3.sample_igso3_rotvec(eps, rng).shape == (2, 3, 3)
    assert igso3.sample_igso3_rotvec(eps, rng, shape=(4, 2, 3)).shape == (4, 2, 3, 3)
    assert igso3.sample_igso3(eps, rng, mean=np.eye(3)).shape == (2, 3, 3, 3)
    assert igso3.sample_igso3(0.1, rng, mean=so3.random_rotmat(7, rng)).shape == (7, 3, 3)
    with pytest.raises(ValueError, match="broadcast"):
        igso3.sample_igso3_rotvec(eps, rng, shape=(4, 5))
    with pytest.raises(ValueError, match="mean"):
        igso3.sample_igso3(0.1, rng, mean=np.eye(4))
    for bad in (-1e-3, np.nan, np.inf):
        with pytest.raises(ValueError, match="eps"):
            igso3.sample_igso3_rotvec(np.array([0.1, bad]), rng)
        with pytest.raises(ValueError, match="eps"):
            igso3.igso3_angle_pdf(0.1, bad)
        with pytest.raises(ValueError, match="eps"):
            igso3.igso3_angle_cdf(0.1, bad)
    with pytest.raises(ValueError, match="u must"):
        igso3.igso3_angle_from_uniform(0.1, 1.5)
