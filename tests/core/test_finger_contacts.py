"""gdn_core.finger_contacts against a per-grasp, per-point loop, and on a box of known width."""

from __future__ import annotations

import numpy as np

from gdn_core import gripper
from gdn_core.finger_contacts import WIDTH_CLEARANCE, finger_contacts
from gdn_core.so3 import random_rotmat


def _naive(T: np.ndarray, points: np.ndarray, clearance: float):
    widths, lefts, rights = [], [], []
    (x0, x1), (z0, z1) = gripper.closing_region_bounds()
    half = 0.5 * gripper.OPEN_WIDTH
    for pose in T:
        R, t = pose[:3, :3], pose[:3, 3]
        inside = []
        for p in points:
            h = R.T @ (p - t)
            if x0 <= h[0] <= x1 and z0 <= h[2] <= z1 and abs(h[1]) <= half:
                inside.append((h[1], p))
        if not inside:
            widths.append(gripper.OPEN_WIDTH)
            lefts.append(None)
            rights.append(None)
            continue
        top = max(inside, key=lambda e: e[0])
        bottom = min(inside, key=lambda e: e[0])
        reach = max(top[0], -bottom[0])
        widths.append(min(max(2 * reach + clearance, 0.0), gripper.OPEN_WIDTH))
        lefts.append(top[1])
        rights.append(bottom[1])
    return widths, lefts, rights


def test_it_matches_a_naive_loop():
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.05, 0.05, size=(400, 3))
    n = 40
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = random_rotmat(n, rng)
    # grasp centres near the cloud, so that most closing regions hold points
    T[:, :3, 3] = rng.uniform(-0.1, 0.1, size=(n, 3)) - gripper.GRASP_CENTRE_Z * T[:, :3, 2]
    got = finger_contacts(T, points)
    widths, lefts, rights = _naive(T, points, WIDTH_CLEARANCE)
    assert 5 < got.found.sum() < n  # both cases are exercised
    np.testing.assert_allclose(got.width, widths, atol=1e-12)
    for k in range(n):
        if lefts[k] is None:
            assert not got.found[k] and np.isnan(got.left[k]).all()
        else:
            assert got.found[k]
            np.testing.assert_array_equal(got.left[k], lefts[k])
            np.testing.assert_array_equal(got.right[k], rights[k])


def test_a_box_between_the_fingers_gets_its_width_plus_clearance():
    # a 4 cm box (along the hand's y) centred in the closing region of the identity grasp
    rng = np.random.default_rng(1)
    box = rng.uniform([-0.005, -0.02, 0.08], [0.005, 0.02, 0.10], size=(500, 3))
    got = finger_contacts(np.eye(4)[None], box)
    extent = np.ptp(box[:, 1])
    assert got.found[0]
    assert extent <= got.width[0] <= gripper.OPEN_WIDTH
    np.testing.assert_allclose(got.width[0], 2 * np.abs(box[:, 1]).max() + WIDTH_CLEARANCE)
    assert got.left[0][1] == box[:, 1].max() and got.right[0][1] == box[:, 1].min()


def test_no_points_between_the_fingers_is_the_open_width():
    far = np.array([[1.0, 1.0, 1.0], [1.1, 1.0, 1.0]])
    got = finger_contacts(np.eye(4)[None], far)
    assert not got.found[0] and got.width[0] == gripper.OPEN_WIDTH


def test_a_wide_object_is_clipped_to_the_open_width():
    wide = np.array([[0.0, 0.039, 0.09], [0.0, -0.039, 0.09]])
    assert finger_contacts(np.eye(4)[None], wide).width[0] == gripper.OPEN_WIDTH
