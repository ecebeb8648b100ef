"""`gdn_core.hand_crop` against a per-grasp loop that states the definition directly."""

import numpy as np
import pytest

from gdn_core import frames, hand_crop
from gdn_core.gripper import GRASP_CENTRE_Z
from gdn_core.so3 import random_rotmat


def naive_crop(points, T, k, lo, hi):
    out, mask = np.zeros((len(T), k, 3)), np.zeros((len(T), k))
    for g, T_g in enumerate(T):
        p = frames.transform_points(frames.invert_rigid(T_g), points)
        inside = np.all((p >= lo) & (p <= hi), axis=1)
        q = p[inside] - [0, 0, GRASP_CENTRE_Z]
        q = q[np.argsort(np.linalg.norm(q, axis=1), kind="stable")][:k]
        out[g, : len(q)] = q / hand_crop.CROP_SCALE
        mask[g, : len(q)] = 1
    return out, mask


def _random_poses(n, rng, spread=0.05):
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = random_rotmat(n, rng)
    # hand origins so that the grasp centre lies near the cloud
    centre = rng.normal(scale=spread, size=(n, 3))
    T[:, :3, 3] = centre - GRASP_CENTRE_Z * T[:, :3, 2]
    return T


@pytest.mark.parametrize("k", [8, 64, 2000])
def test_matches_the_naive_crop(k):
    rng = np.random.default_rng(0)
    points = rng.normal(scale=0.04, size=(900, 3))
    T = _random_poses(20, rng)
    got, mask = hand_crop.hand_crop(points, T, k)
    want, want_mask = naive_crop(points, T, k, hand_crop.CROP_BOX_MIN, hand_crop.CROP_BOX_MAX)
    np.testing.assert_array_equal(mask, want_mask)
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert mask.sum(axis=1).min() < k or k == 8  # some crops are not full at large K


def test_far_grasps_see_nothing():
    rng = np.random.default_rng(1)
    points = rng.normal(scale=0.02, size=(300, 3))
    T = _random_poses(5, rng)
    T[:, :3, 3] += 1.0  # a metre away
    crop, mask = hand_crop.hand_crop(points, T)
    assert not mask.any() and not crop.any()


def test_rejects_bad_shapes():
    with pytest.raises(ValueError, match="points_frame"):
        hand_crop.hand_crop(np.zeros((5, 2)), np.tile(np.eye(4), (1, 1, 1)))
    with pytest.raises(ValueError, match="T_frame_hand"):
        hand_crop.hand_crop(np.zeros((5, 3)), np.eye(4))


def test_grasp_features_see_the_table_from_the_hand():
    rng = np.random.default_rng(2)
    T = _random_poses(30, rng)
    normal = np.array([0.0, 0.6, 0.8])
    f = hand_crop.grasp_features(T, 0.2, normal, 0.05)
    np.testing.assert_allclose(f[:, :9], T[:, :3, :3].reshape(30, 9), atol=1e-6)
    np.testing.assert_allclose(f[:, 9:12], T[:, :3, 3] / 0.2, atol=1e-6)
    for g in range(30):  # naive: the normal in the hand frame, the centre's height
        np.testing.assert_allclose(f[g, 12:15], T[g, :3, :3].T @ normal, atol=1e-6)
        centre = frames.transform_points(T[g], np.array([[0, 0, GRASP_CENTRE_Z]]))[0]
        height = (centre @ normal - 0.05) / hand_crop.CROP_SCALE
        assert f[g, 15] == pytest.approx(height, abs=1e-5)
    assert not hand_crop.grasp_features(T, 0.2)[:, 12:].any()
