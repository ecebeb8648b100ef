import numpy as np
import pytest
import torch
from scipy import stats
from scipy.spatial.transform import Rotation

from gdn_core import igso3 as np_igso3
from gdn_core import so3 as np_so3
from gdn_train import igso3 as t_igso3
from gdn_train import so3 as t_so3

TOL = 1e-6  # the parity bound (float64); most functions agree to ~1e-15
EDGE_ANGLES = [0.0, 1e-9, 1e-6, 1e-4, np.pi - 1e-6, np.pi - 1e-9, np.pi]


def _rotations(seed, n=300):
    # Random rotations plus rotations at (and within 1e-9, 1e-6 of) angle 0 and π.
    rng = np.random.default_rng(seed)
    axis = rng.standard_normal((len(EDGE_ANGLES) * 20, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    edge = Rotation.from_rotvec(axis * np.repeat(EDGE_ANGLES, 20)[:, None]).as_matrix()
    return np.concatenate([np_so3.random_rotmat(n, rng), edge])


def _t(x):
    return torch.from_numpy(np.ascontiguousarray(x))


def _close(a, b, tol=TOL):
    np.testing.assert_allclose(a.detach().numpy() if torch.is_tensor(a) else a, b, atol=tol, rtol=0)


def test_rotmat_functions_match_numpy_in_float64():
    R = _rotations(0)
    R2 = np_so3.random_rotmat(R.shape[0], np.random.default_rng(1))
    _close(t_so3.rotmat_to_angle(_t(R)), np_so3.rotmat_to_angle(R))
    _close(t_so3.geodesic_distance(_t(R), _t(R2)), np_so3.geodesic_distance(R, R2))
    _close(t_so3.rotmat_to_sixd(_t(R)), np_so3.rotmat_to_sixd(R))
    _close(
        t_so3.sixd_to_rotmat(_t(np_so3.rotmat_to_sixd(R))),
        np_so3.sixd_to_rotmat(np_so3.rotmat_to_sixd(R)),
    )
    # Quaternions and Log are sign-ambiguous only at exactly π (w = 0): compare there up to sign.
    q_t, q_n = t_so3.rotmat_to_quat(_t(R)).numpy(), np_so3.rotmat_to_quat(R)
    v_t, v_n = t_so3.rotmat_to_rotvec(_t(R)).numpy(), np_so3.rotmat_to_rotvec(R)
    at_pi = np.isclose(np_so3.rotmat_to_angle(R), np.pi, atol=1e-12)
    flip = np.where(at_pi & (np.sum(q_t * q_n, -1) < 0), -1.0, 1.0)[:, None]
    _close(q_t * flip, q_n)
    _close(v_t * flip, v_n)
    assert np.abs(q_t[~at_pi] - q_n[~at_pi]).max() < 1e-14


def test_rotvec_functions_match_numpy_in_float64():
    rng = np.random.default_rng(2)
    v = rng.standard_normal((500, 3))
    v *= rng.uniform(0, np.pi, (500, 1)) / np.linalg.norm(v, axis=-1, keepdims=True)
    v[:20] *= 1e-8
    v[20] = 0
    _close(t_so3.rotvec_to_rotmat(_t(v)), np_so3.rotvec_to_rotmat(v), 1e-14)
    _close(t_so3.skew(_t(v)), np_so3.skew(v), 0)
    q = rng.standard_normal((500, 4))
    _close(t_so3.quat_to_rotmat(_t(q)), np_so3.quat_to_rotmat(q), 1e-14)
    R = np_so3.rotvec_to_rotmat(v)
    gamma = rng.uniform(0, 1, 500)
    _close(t_so3.geodesic_interpolate(_t(gamma), _t(R)), np_so3.geodesic_interpolate(gamma, R))
    _close(t_so3.geodesic_interpolate(0.5, _t(R)), np_so3.geodesic_interpolate(0.5, R))
    x = rng.standard_normal((500, 6))
    _close(t_so3.sixd_to_rotmat(_t(x)), np_so3.sixd_to_rotmat(x), 1e-14)


def test_exp_log_roundtrip_near_0_and_pi_in_torch():
    R = _t(_rotations(3))
    _close(t_so3.rotvec_to_rotmat(t_so3.rotmat_to_rotvec(R)), R.numpy(), 1e-13)


def test_log_of_exp_has_identity_jacobian_at_zero():
    # d Log(Exp v)/dv = I; a NaN or a wrong small-angle branch shows up here.
    for v0 in (np.zeros(3), np.array([1e-9, -2e-9, 0.0]), np.array([3e-5, 1e-5, -2e-5])):
        J = torch.autograd.functional.jacobian(
            lambda v: t_so3.rotmat_to_rotvec(t_so3.rotvec_to_rotmat(v)), _t(v0)
        )
        _close(J, np.eye(3), 1e-9)


def test_gradients_are_finite_at_identity():
    R = torch.eye(3, dtype=torch.float64).expand(4, 3, 3).clone().requires_grad_(True)
    for loss in (
        lambda R: t_so3.rotmat_to_rotvec(R).sum(),
        lambda R: t_so3.rotmat_to_angle(R).sum(),
        lambda R: t_so3.geodesic_distance(R, R.detach()).sum(),
        lambda R: t_so3.rotmat_to_quat(R).sum(),
        lambda R: t_so3.geodesic_interpolate(0.3, R).sum(),
        lambda R: t_so3.sixd_to_rotmat(t_so3.rotmat_to_sixd(R)).sum(),
    ):
        (g,) = torch.autograd.grad(loss(R), R)
        assert torch.isfinite(g).all()
    v = torch.zeros(4, 3, dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(t_so3.rotvec_to_rotmat(v).sum(), v)
    assert torch.isfinite(g).all()


def test_gradcheck_through_exp_log_and_distance():
    gen = torch.Generator().manual_seed(4)
    v = torch.randn(6, 3, dtype=torch.float64, generator=gen)
    v[:2] *= 1e-6  # the small-angle branches
    v[2:] *= 2.0 / torch.linalg.vector_norm(v[2:], dim=-1, keepdim=True)
    v.requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda v: t_so3.rotmat_to_rotvec(t_so3.rotvec_to_rotmat(v)), (v,)
    )
    target = t_so3.rotvec_to_rotmat(torch.randn(6, 3, dtype=torch.float64, generator=gen))
    assert torch.autograd.gradcheck(
        lambda v: t_so3.geodesic_distance(t_so3.rotvec_to_rotmat(v), target), (v,)
    )
    x = torch.randn(6, 6, dtype=torch.float64, generator=gen, requires_grad=True)
    assert torch.autograd.gradcheck(t_so3.sixd_to_rotmat, (x,))


def test_dtype_and_batch_shape_are_kept():
    v = torch.randn(2, 5, 3, generator=torch.Generator().manual_seed(10))
    v = v * (3.0 / torch.linalg.vector_norm(v, dim=-1, keepdim=True).clamp_min(3.0))  # |v| < π
    R = t_so3.rotvec_to_rotmat(v)
    assert R.dtype == torch.float32 and R.shape == (2, 5, 3, 3)
    for out, shape in (
        (t_so3.rotmat_to_rotvec(R), (2, 5, 3)),
        (t_so3.rotmat_to_quat(R), (2, 5, 4)),
        (t_so3.rotmat_to_angle(R), (2, 5)),
        (t_so3.rotmat_to_sixd(R), (2, 5, 6)),
        (t_so3.geodesic_distance(R, R[:1]), (2, 5)),
    ):
        assert out.dtype == torch.float32 and out.shape == shape
    # float32 stays accurate enough for training losses.
    np.testing.assert_allclose(t_so3.rotmat_to_rotvec(R).numpy(), v.numpy(), atol=1e-5)


@pytest.mark.parametrize(
    ("fn", "shape"),
    [
        (t_so3.skew, (4,)),
        (t_so3.rotvec_to_rotmat, (5, 2)),
        (t_so3.rotmat_to_rotvec, (3, 4)),
        (t_so3.rotmat_to_quat, (9,)),
        (t_so3.quat_to_rotmat, (2, 3)),
        (t_so3.rotmat_to_sixd, (3, 2)),
        (t_so3.sixd_to_rotmat, (2, 5)),
        (t_so3.rotmat_to_angle, (3,)),
    ],
)
def test_bad_shapes_raise(fn, shape):
    with pytest.raises(ValueError, match="shape"):
        fn(torch.zeros(shape))


def test_degenerate_inputs_raise_in_eager_mode():
    with pytest.raises(ValueError, match="non-zero"):
        t_so3.quat_to_rotmat(torch.zeros(2, 4))
    with pytest.raises(ValueError, match="parallel"):
        t_so3.sixd_to_rotmat(torch.tensor([1.0, 0, 0, 2.0, 0, 0]))


def test_igso3_angles_from_the_same_uniforms_match_numpy():
    rng = np.random.default_rng(5)
    eps = np.exp(rng.uniform(np.log(1e-5), np.log(8.0), 50000))
    eps[:6] = [0.0, 1e-3, 4.0, 0.5, 1e-7, 100.0]
    u = rng.random(50000)
    u[:3] = [0.0, 1.0, 0.5]
    ref = np_igso3.igso3_angle_from_uniform(eps, u)
    _close(t_igso3.igso3_angle_from_uniform(_t(eps), _t(u)), ref)
    # float32 (training): same table, errors from float32 rounding of u and ε only.
    out32 = t_igso3.igso3_angle_from_uniform(_t(eps).float(), _t(u).float())
    assert out32.dtype == torch.float32
    ref32 = np_igso3.igso3_angle_from_uniform(
        _t(eps).float().double().numpy(), _t(u).float().double().numpy()
    )
    assert np.median(np.abs(out32.numpy() - ref32) / np.maximum(ref32, 1e-30)) < 1e-6


def test_torch_sampler_matches_the_density_for_mixed_eps():
    levels = [0.02, 0.2, 1.0, 1.5]
    eps = torch.tensor(levels, dtype=torch.float64).repeat(20000)
    gen = torch.Generator().manual_seed(6)
    v = t_igso3.sample_igso3_rotvec(eps, gen)
    assert v.shape == (80000, 3) and v.dtype == torch.float64
    omega = torch.linalg.vector_norm(v, dim=-1).numpy()
    for k, e in enumerate(levels):
        p = stats.kstest(omega[k::4], lambda w, e=e: np_igso3.igso3_angle_cdf(w, e)).pvalue
        print(f"torch KS mixed call eps={e}: p={p:.3f}")
        assert p > 0.01
    axis = (v / torch.linalg.vector_norm(v, dim=-1, keepdim=True)).numpy()
    assert np.abs(axis.mean(0)).max() < 0.01
    np.testing.assert_allclose(axis.T @ axis / len(axis), np.eye(3) / 3, atol=0.006)


def test_torch_sample_igso3_mean_zero_eps_and_reproducibility():
    gen = torch.Generator().manual_seed(7)
    M = t_so3.rotvec_to_rotmat(torch.randn(5000, 3, dtype=torch.float64, generator=gen))
    eps = torch.full((5000,), 0.3, dtype=torch.float64)
    R = t_igso3.sample_igso3(eps, torch.Generator().manual_seed(8), mean=M)
    R0 = t_igso3.sample_igso3(eps, torch.Generator().manual_seed(8))
    torch.testing.assert_close(R, M @ R0, rtol=0, atol=1e-15)
    d = t_so3.geodesic_distance(M, R).numpy()
    assert stats.kstest(d, lambda w: np_igso3.igso3_angle_cdf(w, 0.3)).pvalue > 0.01
    assert t_igso3.sample_igso3(torch.tensor(0.2, dtype=torch.float64), mean=M[:3]).shape == (
        3,
        3,
        3,
    )
    identity = t_igso3.sample_igso3(torch.zeros(10, dtype=torch.float64))
    assert torch.equal(identity, torch.eye(3, dtype=torch.float64).expand(10, 3, 3))
    with pytest.raises(ValueError, match="eps"):
        t_igso3.sample_igso3_rotvec(torch.tensor([0.1, -0.1]))
    with pytest.raises(ValueError, match="u must"):
        t_igso3.igso3_angle_from_uniform(torch.tensor([0.1]), torch.tensor([1.1]))
    with pytest.raises(ValueError, match="mean"):
        t_igso3.sample_igso3(eps, mean=torch.eye(4, dtype=torch.float64))
    with pytest.raises(TypeError):
        t_igso3.sample_igso3_rotvec(torch.tensor([1, 2]))


def test_twins_export_with_torch_export():
    # The data-dependent checks must not break graph capture (ONNX export uses torch.export).
    class Head(torch.nn.Module):
        def forward(self, x, q):
            return t_so3.rotmat_to_rotvec(t_so3.sixd_to_rotmat(x)), t_so3.quat_to_rotmat(q)

    gen = torch.Generator().manual_seed(9)
    x, q = torch.randn(5, 6, generator=gen), torch.randn(5, 4, generator=gen)
    exported = torch.export.export(Head(), (x, q)).module()
    for got, want in zip(exported(x, q), Head()(x, q), strict=True):
        torch.testing.assert_close(got, want)
