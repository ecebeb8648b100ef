import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import kstest

from gdn_core import so3

# Angles at (and within 1e-6 and 1e-9 of) the two places where naive Log formulas break.
EDGE_ANGLES = [0.0, 1e-9, 1e-6, np.pi - 1e-6, np.pi - 1e-9, np.pi]


def _unit(rng, n):
    a = rng.standard_normal((n, 3))
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def _edge_rotvecs(rng, per_angle=50):
    return np.concatenate([_unit(rng, per_angle) * t for t in EDGE_ANGLES])


def test_exp_matches_scipy():
    rng = np.random.default_rng(0)
    v = _unit(rng, 500) * rng.uniform(0, np.pi, (500, 1))
    v = np.concatenate([v, _edge_rotvecs(rng)])
    np.testing.assert_allclose(
        so3.rotvec_to_rotmat(v), Rotation.from_rotvec(v).as_matrix(), atol=1e-14
    )


def test_log_matches_scipy_for_random_rotations():
    rng = np.random.default_rng(1)
    R = so3.random_rotmat(1000, rng)
    np.testing.assert_allclose(
        so3.rotmat_to_rotvec(R), Rotation.from_matrix(R).as_rotvec(), atol=1e-12
    )


def test_exp_log_roundtrip_random_and_near_0_and_pi():
    rng = np.random.default_rng(2)
    R = np.concatenate(
        [so3.random_rotmat(1000, rng), Rotation.from_rotvec(_edge_rotvecs(rng)).as_matrix()]
    )
    np.testing.assert_allclose(so3.rotvec_to_rotmat(so3.rotmat_to_rotvec(R)), R, atol=1e-13)


@pytest.mark.parametrize("theta", EDGE_ANGLES)
def test_log_recovers_the_angle_near_0_and_pi(theta):
    # arccos((tr R − 1)/2) would be off by ~1e-8 at 1e-9 from 0 or π; the quaternion route is not.
    rng = np.random.default_rng(3)
    axis = _unit(rng, 100)
    R = Rotation.from_rotvec(axis * theta).as_matrix()
    v = so3.rotmat_to_rotvec(R)
    np.testing.assert_allclose(np.linalg.norm(v, axis=-1), theta, atol=1e-14)
    np.testing.assert_allclose(so3.rotmat_to_angle(R), theta, atol=1e-14)
    if theta < np.pi:
        np.testing.assert_allclose(v, axis * theta, atol=1e-13)
    else:
        # At exactly π, v and −v are the same rotation.
        sign = np.sign(np.sum(v * axis, axis=-1, keepdims=True))
        np.testing.assert_allclose(v * sign, axis * theta, atol=1e-13)


def test_log_exp_roundtrip_below_pi():
    rng = np.random.default_rng(4)
    v = _unit(rng, 2000) * rng.uniform(0, np.pi - 1e-6, (2000, 1))
    v[:5] = 0.0
    np.testing.assert_allclose(so3.rotmat_to_rotvec(so3.rotvec_to_rotmat(v)), v, atol=1e-12)


def test_quaternions_match_scipy_and_roundtrip():
    rng = np.random.default_rng(5)
    R = np.concatenate(
        [so3.random_rotmat(500, rng), Rotation.from_rotvec(_edge_rotvecs(rng)).as_matrix()]
    )
    # each of Shepperd's four formulas (largest of tr R and the diagonal) is exercised
    diagonal = R[:, [0, 1, 2], [0, 1, 2]]
    branch = np.argmax(np.column_stack([diagonal.sum(axis=1), diagonal]), axis=1)
    assert set(branch) == {0, 1, 2, 3}
    q = so3.rotmat_to_quat(R)
    assert np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-15)
    ref = Rotation.from_matrix(R).as_quat()
    # Same rotation ⇔ same quaternion up to sign.
    np.testing.assert_allclose(np.abs(np.sum(q * ref, axis=-1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(so3.quat_to_rotmat(q), R, atol=1e-14)
    # An unnormalised quaternion is normalised first.
    np.testing.assert_allclose(so3.quat_to_rotmat(3.0 * q), R, atol=1e-14)
    np.testing.assert_allclose(so3.quat_to_rotmat(q), Rotation.from_quat(q).as_matrix(), atol=1e-14)


def test_geodesic_interpolation_endpoints_and_halves():
    rng = np.random.default_rng(6)
    v = _unit(rng, 300) * rng.uniform(0, np.pi - 1e-3, (300, 1))
    R = so3.rotvec_to_rotmat(v)
    eye = np.broadcast_to(np.eye(3), R.shape)
    np.testing.assert_allclose(so3.geodesic_interpolate(0.0, R), eye, atol=1e-15)
    np.testing.assert_allclose(so3.geodesic_interpolate(1.0, R), R, atol=1e-13)
    half = so3.geodesic_interpolate(0.5, R)
    np.testing.assert_allclose(half @ half, R, atol=1e-13)
    gamma = rng.uniform(0, 1, 300)
    np.testing.assert_allclose(
        so3.rotmat_to_angle(so3.geodesic_interpolate(gamma, R)),
        gamma * np.linalg.norm(v, axis=-1),
        atol=1e-12,
    )


def test_geodesic_distance_is_the_relative_angle_and_left_invariant():
    rng = np.random.default_rng(7)
    A, B, Q = (so3.random_rotmat(400, rng) for _ in range(3))
    d = so3.geodesic_distance(A, B)
    ref = Rotation.from_matrix(np.swapaxes(A, -1, -2) @ B).magnitude()
    np.testing.assert_allclose(d, ref, atol=1e-12)
    np.testing.assert_allclose(so3.geodesic_distance(B, A), d, atol=1e-12)
    np.testing.assert_allclose(so3.geodesic_distance(Q @ A, Q @ B), d, atol=1e-12)
    np.testing.assert_allclose(so3.geodesic_distance(A, A), 0.0, atol=1e-15)


def test_sixd_roundtrip_and_gram_schmidt_matches_qr():
    rng = np.random.default_rng(8)
    R = so3.random_rotmat(300, rng)
    np.testing.assert_allclose(so3.sixd_to_rotmat(so3.rotmat_to_sixd(R)), R, atol=1e-14)
    x = rng.standard_normal((300, 6))
    out = so3.sixd_to_rotmat(x)
    assert np.all(so3.is_rotmat(out, atol=1e-12))
    # Gram–Schmidt of [a1, a2] is QR with a positive diagonal; the third column is b1 × b2.
    Qm, Rm = np.linalg.qr(np.stack([x[:, :3], x[:, 3:]], axis=-1))
    Qm = Qm * np.sign(np.diagonal(Rm, axis1=-2, axis2=-1))[:, None, :]
    np.testing.assert_allclose(out[..., :2], Qm, atol=1e-12)


def test_random_rotmat_is_haar():
    # Haar angle law: P(ω ≤ x) = (x − sin x)/π; the axis is uniform.
    rng = np.random.default_rng(9)
    R = so3.random_rotmat(20000, rng)
    assert np.all(so3.is_rotmat(R, atol=1e-12))
    p = kstest(so3.rotmat_to_angle(R), lambda x: (x - np.sin(x)) / np.pi).pvalue
    assert p > 0.01
    axis = so3.rotmat_to_rotvec(R)
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    assert np.all(np.abs(axis.mean(0)) < 0.03)


def test_is_rotmat_rejects_reflections_and_non_orthogonal():
    rng = np.random.default_rng(10)
    R = so3.random_rotmat(5, rng)
    assert np.all(so3.is_rotmat(R))
    assert not np.any(so3.is_rotmat(-R))
    assert not np.any(so3.is_rotmat(R * 1.01))


def test_skew_is_the_cross_product():
    rng = np.random.default_rng(11)
    v, w = rng.standard_normal((2, 100, 3))
    np.testing.assert_allclose((so3.skew(v) @ w[..., None])[..., 0], np.cross(v, w), atol=1e-14)


def test_batch_shapes_are_kept():
    rng = np.random.default_rng(12)
    v = rng.standard_normal((2, 3, 4, 3))
    R = so3.rotvec_to_rotmat(v)
    assert R.shape == (2, 3, 4, 3, 3)
    assert so3.rotmat_to_quat(R).shape == (2, 3, 4, 4)
    assert so3.rotmat_to_sixd(R).shape == (2, 3, 4, 6)
    assert so3.geodesic_distance(R, R[:1]).shape == (2, 3, 4)


@pytest.mark.parametrize(
    ("fn", "arg"),
    [
        (so3.skew, np.zeros(4)),
        (so3.rotvec_to_rotmat, np.zeros((5, 2))),
        (so3.rotmat_to_rotvec, np.zeros((3, 4))),
        (so3.rotmat_to_quat, np.zeros(9)),
        (so3.quat_to_rotmat, np.zeros((2, 3))),
        (so3.rotmat_to_sixd, np.zeros((3, 2))),
        (so3.sixd_to_rotmat, np.zeros((2, 5))),
        (so3.is_rotmat, np.zeros((3,))),
    ],
)
def test_bad_shapes_raise(fn, arg):
    with pytest.raises(ValueError, match="shape"):
        fn(arg)


def test_degenerate_inputs_raise():
    with pytest.raises(ValueError, match="non-zero"):
        so3.quat_to_rotmat(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="parallel"):
        so3.sixd_to_rotmat(np.array([1.0, 0, 0, 2.0, 0, 0]))
    with pytest.raises(ValueError, match="parallel"):
        so3.sixd_to_rotmat(np.array([0.0, 0, 0, 0, 1, 0]))


# The stacked NumPy forms: the compiled Exp/Log/quaternion (`gdn_core.loops`, C) are held to
# them to a few ulps (the C library's sin, cos and atan2 may round differently from NumPy's).
def _reference_exp(v):
    theta2 = np.sum(v * v, axis=-1)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = np.zeros_like(x)
    K = np.stack([o, -z, y, z, o, -x, -y, x, o], axis=-1).reshape(*v.shape[:-1], 3, 3)
    eye = np.broadcast_to(np.eye(3, dtype=v.dtype), K.shape)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def _reference_quat(m):
    parts_of = np.array([[0, 1, 2, 0], [0, 3, 4, 0], [3, 0, 5, 1], [4, 5, 0, 2]])
    diagonal = np.array([3, 0, 1, 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
        d = np.stack([tr, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], axis=-1)
        choice = np.argmax(d, axis=-1)
        radicand = np.stack(
            [
                1.0 + tr,
                1.0 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                1.0 + m[..., 1, 1] - m[..., 0, 0] - m[..., 2, 2],
                1.0 + m[..., 2, 2] - m[..., 0, 0] - m[..., 1, 1],
            ],
            axis=-1,
        )
        s = np.sqrt(np.maximum(np.take_along_axis(radicand, choice[..., None], -1), 1e-300)) * 2
        parts = np.stack(
            [
                m[..., 2, 1] - m[..., 1, 2],
                m[..., 0, 2] - m[..., 2, 0],
                m[..., 1, 0] - m[..., 0, 1],
                m[..., 0, 1] + m[..., 1, 0],
                m[..., 0, 2] + m[..., 2, 0],
                m[..., 1, 2] + m[..., 2, 1],
            ],
            axis=-1,
        )
        q = np.take_along_axis(parts, parts_of[choice], axis=-1) / s
        np.put_along_axis(q, diagonal[choice][..., None], 0.25 * s, axis=-1)
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
        return np.where(q[..., 3:4] < 0, -q, q)


def _reference_log(R):
    q = _reference_quat(R)
    v, w = q[..., :3], q[..., 3]
    s = np.linalg.norm(v, axis=-1)
    theta = 2.0 * np.arctan2(s, w)
    small = s < 1e-12
    scale = np.where(small, 2.0 + theta * theta / 12.0, theta / np.where(small, 1.0, s))
    return v * scale[..., None]


def _close(a, b):
    """Same shape and dtype, equal to a few ulps of the dtype (float32: the stacked form rounds
    in float32, the compiled one in float64)."""
    tol = 1e-14 if a.dtype == np.float64 else 2e-6
    return a.shape == b.shape and a.dtype == b.dtype and np.allclose(a, b, rtol=tol, atol=tol)


def test_compiled_exp_log_match_the_stacked_forms():
    rng = np.random.default_rng(22)
    vectors = [_edge_rotvecs(rng), np.zeros((3, 3)), rng.normal(size=(2, 4, 3))]
    for batch in (1, 7, 100, 1000):
        for scale in (1e-6, 1e-3, 1.0, 3.0, 10.0):
            v = rng.normal(size=(batch, 3)) * scale
            v[::5] *= 1e-5  # batches mixing small angles and the closed form
            vectors += [v, v.astype(np.float32), rng.normal(size=(batch, 6))[:, 3:]]
    for v in vectors:
        assert _close(so3.rotvec_to_rotmat(v), _reference_exp(v))
        x, y, z = v[..., 0], v[..., 1], v[..., 2]
        o = np.zeros_like(x)
        K = np.stack([o, -z, y, z, o, -x, -y, x, o], axis=-1).reshape(*v.shape[:-1], 3, 3)
        assert np.array_equal(so3.skew(v), K)
        R = _reference_exp(v)
        assert _close(so3.rotmat_to_quat(R), _reference_quat(R))
        assert _close(so3.rotmat_to_rotvec(R), _reference_log(R))
    # not rotations, reflections, π turns, transposed (non-contiguous) batches
    for m in (
        rng.normal(size=(50, 3, 3)),
        np.diag([1.0, -1.0, -1.0]),
        np.diag([-1.0, -1.0, 1.0])[None].repeat(4, 0),
        np.swapaxes(_reference_exp(rng.normal(size=(100, 3))), -1, -2),
        np.zeros((0, 3, 3)),
    ):
        assert _close(so3.rotmat_to_quat(m), _reference_quat(m))
        assert _close(so3.rotmat_to_rotvec(m), _reference_log(m))
