import numpy as np
import pytest

from gdn_core import frames, so3


def _random_rigid(rng, n):
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = so3.random_rotmat(n, rng)
    T[:, :3, 3] = rng.normal(size=(n, 3))
    return T


def test_invert_rigid_matches_general_inverse():
    rng = np.random.default_rng(0)
    T = _random_rigid(rng, 50)
    np.testing.assert_allclose(frames.invert_rigid(T), np.linalg.inv(T), atol=1e-12)


def test_transform_points_matches_homogeneous_product():
    rng = np.random.default_rng(1)
    T = _random_rigid(rng, 1)[0]
    p = rng.normal(size=(20, 3))
    homo = np.concatenate([p, np.ones((20, 1))], axis=1) @ T.T
    np.testing.assert_allclose(frames.transform_points(T, p), homo[:, :3], atol=1e-12)


def test_model_frame_centres_the_cloud_and_keeps_camera_orientation():
    rng = np.random.default_rng(2)
    p = rng.normal(loc=[0.1, -0.2, 0.7], scale=0.05, size=(300, 3))
    p_model, T_camera_model = frames.points_camera_to_model(p)
    np.testing.assert_allclose(frames.transform_points(T_camera_model, p_model), p, atol=1e-12)
    np.testing.assert_allclose(p_model.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_array_equal(T_camera_model[:3, :3], np.eye(3))


def test_rigidity_error_flags_a_reflection():
    T = np.diag([1.0, 1.0, -1.0, 1.0])
    ortho, det = frames.rigidity_error(T)
    assert ortho < 1e-12 and det == pytest.approx(2.0)


@pytest.mark.parametrize("shape", [(3, 3), (4, 3), (2, 4)])
def test_bad_shapes_raise(shape):
    with pytest.raises(ValueError, match="shape"):
        frames.invert_rigid(np.zeros(shape))
