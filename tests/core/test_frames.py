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


def _roll(angle: float) -> np.ndarray:
    T = np.eye(4)
    T[:2, :2] = [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
    return T


def _tilted_camera(rng) -> np.ndarray:
    """T_base_camera at a random position, its optical axis 20°–80° below the horizon, any roll."""
    elevation, azimuth = rng.uniform(np.radians(20), np.radians(80)), rng.uniform(0, 2 * np.pi)
    z = -np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), 0])
    z[2] = -np.sin(elevation)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = frames.level_axes(z), rng.normal(size=3)
    return T @ _roll(rng.uniform(0, 2 * np.pi))


def test_model_frame_centres_the_cloud_and_levels_the_camera():
    rng = np.random.default_rng(2)
    p = rng.normal(loc=[0.1, -0.2, 0.7], scale=0.05, size=(300, 3))
    for _ in range(20):
        T_base_camera = _tilted_camera(rng)
        p_model, T_camera_model = frames.points_camera_to_model(p, T_base_camera)
        np.testing.assert_allclose(frames.transform_points(T_camera_model, p_model), p, atol=1e-12)
        np.testing.assert_allclose(p_model.mean(axis=0), 0.0, atol=1e-12)
        # z stays the optical axis; x is level in the base frame, y points down
        np.testing.assert_allclose(T_camera_model[:3, 2], [0.0, 0.0, 1.0], atol=1e-12)
        R_base_model = T_base_camera[:3, :3] @ T_camera_model[:3, :3]
        assert abs(R_base_model[:, 0] @ frames.UP_BASE) < 1e-12
        assert R_base_model[:, 1] @ frames.UP_BASE < 0.0


def test_level_axes_match_a_search_over_rolls():
    # naive: of 36000 rolls of an arbitrary frame about z, the one whose x is most level with y
    # pointing down
    rng = np.random.default_rng(5)
    for _ in range(10):
        z = rng.normal(size=3)
        z /= np.linalg.norm(z)
        a = np.cross(z, rng.normal(size=3))
        a /= np.linalg.norm(a)
        start = np.stack([a, np.cross(z, a), z], axis=1)  # any right-handed frame with this z
        angles = np.linspace(0.0, 2 * np.pi, 36000, endpoint=False)
        rolled = np.stack([start @ _roll(a)[:3, :3] for a in angles])
        score = -np.abs(rolled[:, :, 0] @ frames.UP_BASE) - (rolled[:, :, 1] @ frames.UP_BASE > 0)
        np.testing.assert_allclose(frames.level_axes(z), rolled[np.argmax(score)], atol=2e-4)


def test_a_camera_at_any_roll_gives_the_same_model_cloud():
    rng = np.random.default_rng(3)
    p = rng.normal(loc=[0.0, 0.1, 0.6], scale=0.05, size=(200, 3))
    T_base_camera = _tilted_camera(rng)
    p_model, T_camera_model = frames.points_camera_to_model(p, T_base_camera)
    for angle in np.radians([90.0, 180.0, -37.0, 5.0]):
        T_camera_rolled = _roll(angle)
        p_rolled = frames.transform_points(frames.invert_rigid(T_camera_rolled), p)
        T_base_rolled = T_base_camera @ T_camera_rolled
        q_model, T_rolled_model = frames.points_camera_to_model(p_rolled, T_base_rolled)
        np.testing.assert_allclose(q_model, p_model, atol=1e-12)
        np.testing.assert_allclose(
            T_base_rolled @ T_rolled_model, T_base_camera @ T_camera_model, atol=1e-12
        )


def test_an_upright_or_vertical_camera_keeps_its_orientation():
    rng = np.random.default_rng(4)
    upright = np.eye(4)
    upright[:3, :3] = frames.level_axes([0.3, -0.8, -0.4])
    np.testing.assert_allclose(frames.upright_camera_rotation(upright), np.eye(3), atol=1e-12)
    # looking straight down (any roll is as upright as any other): the camera's own roll
    down = np.eye(4)
    down[:3, :3] = np.diag([1.0, -1.0, -1.0])
    down = down @ _roll(rng.uniform(0, 2 * np.pi))
    np.testing.assert_array_equal(frames.upright_camera_rotation(down), np.eye(3))
    with pytest.raises(ValueError, match="parallel to up"):
        frames.level_axes([0.0, 0.0, -1.0])
    with pytest.raises(ValueError, match="shape"):
        frames.level_axes([1.0, 0.0])


def test_rigidity_error_flags_a_reflection():
    T = np.diag([1.0, 1.0, -1.0, 1.0])
    ortho, det = frames.rigidity_error(T)
    assert ortho < 1e-12 and det == pytest.approx(2.0)


@pytest.mark.parametrize("shape", [(3, 3), (4, 3), (2, 4)])
def test_bad_shapes_raise(shape):
    with pytest.raises(ValueError, match="shape"):
        frames.invert_rigid(np.zeros(shape))


def test_roll_about_optical_axis_is_the_rotation_about_z():
    for angle in (0.0, 0.3, np.pi / 2, -2.0):
        T = frames.roll_about_optical_axis(angle)
        R = so3.rotvec_to_rotmat(np.array([0.0, 0.0, angle]))
        np.testing.assert_allclose(T[:3, :3], R, atol=1e-15)
        np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
        np.testing.assert_array_equal(T[:3, 3], 0.0)
