"""The table filter is exact: a grasp passes iff its lowest collision-hull vertex clears the plane
by the margin, to 0.1 mm either side."""

from __future__ import annotations

import json
from importlib import resources

import numpy as np
import pytest

from gdn_core import gripper
from gdn_core.table import TablePlane
from gdn_inference import filters

HULL = json.loads(resources.files("gdn_core").joinpath("assets/panda_hull.json").read_text())
KINEMATICS = json.loads(
    resources.files("gdn_core").joinpath("assets/panda_gripper.json").read_text()
)["finger_kinematics"]
TOP_DOWN = np.diag([1.0, -1.0, -1.0])  # the approach (+z of the hand) points down


def _lowest_z_naive(T_base_hand: np.ndarray) -> float:
    """The open gripper's lowest point, vertex by vertex from the asset files (no gdn_core FK)."""
    half = 0.5 * gripper.OPEN_WIDTH
    origin = np.array(KINEMATICS["joint_origin"])
    right_from_left = np.array(KINEMATICS["right_from_left"])
    points = [np.array(v) for v in HULL["hand_vertices"]]
    for v in HULL["finger_vertices"]:
        points.append(origin + np.array(v) + half * np.array(KINEMATICS["left_axis"]))
        points.append(origin + right_from_left @ v + half * np.array(KINEMATICS["right_axis"]))
    return min((T_base_hand[:3, :3] @ q + T_base_hand[:3, 3])[2] for q in points)


def _grasp(R: np.ndarray, xy: tuple[float, float], z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [*xy, z]
    return T


@pytest.mark.parametrize("margin", [0.0, 0.001, 0.002])
def test_top_down_grasp_passes_iff_its_finger_tips_clear_the_margin(margin):
    height = 0.73
    tip = max(v[2] for v in HULL["finger_vertices"]) + KINEMATICS["joint_origin"][2]
    for delta, expected in ((1e-4, True), (-1e-4, False)):
        T = _grasp(TOP_DOWN, (0.4, -0.1), height + margin + tip + delta)
        assert _lowest_z_naive(T) == pytest.approx(height + margin + delta, abs=1e-12)
        assert filters.above_table(T[None], TablePlane.horizontal(height), margin).tolist() == [
            expected
        ]


def test_tilted_grasps_pass_iff_their_lowest_vertex_clears_the_margin():
    rng = np.random.default_rng(0)
    height, margin = -0.02, 0.0015
    q, _ = np.linalg.qr(rng.normal(size=(40, 3, 3)))
    q *= np.sign(np.linalg.det(q))[:, None, None]
    T = np.stack([_grasp(R, tuple(rng.normal(size=2)), 0.0) for R in q])
    # each grasp shifted so that its lowest vertex sits 0.1 mm above or below height + margin
    delta = np.where(np.arange(40) % 2 == 0, 1e-4, -1e-4)
    T[:, 2, 3] = height + margin + delta - np.array([_lowest_z_naive(t) for t in T])
    np.testing.assert_array_equal(
        filters.above_table(T, TablePlane.horizontal(height), margin), delta > 0
    )
    # batch shape (..., 4, 4) → (...)
    flat = TablePlane.horizontal(height)
    assert filters.above_table(T.reshape(4, 10, 4, 4), flat, margin).shape == (4, 10)


def test_a_phone_grasped_top_down_just_above_the_table_passes():
    """The case the spheres rejected: a 7 mm phone, grasp centre 8.5 mm above the table, 1 mm
    margin. The hull's finger tips sit 7.25 mm below the grasp centre, the spheres' 12.15 mm."""
    centre = 0.0085
    T = _grasp(TOP_DOWN, (0.5, 0.0), centre + gripper.GRASP_CENTRE_Z)
    assert filters.above_table(T[None], TablePlane.horizontal(0.0), 0.001).tolist() == [True]
    assert filters.above_table(T[None], TablePlane.horizontal(0.0), 0.0013).tolist() == [False]
    spheres = gripper.sphere_centres(T, gripper.OPEN_WIDTH)[:, 2] - gripper.sphere_radii()
    assert spheres.min() < 0.0  # the sphere cover would reach 3.65 mm into the table


def test_bad_pose_shape_raises():
    with pytest.raises(ValueError, match="T_frame_hand"):
        filters.above_table(np.eye(3)[None], TablePlane.horizontal(0.0), 0.001)


def test_a_tilted_table_is_the_horizontal_one_in_a_turned_frame():
    """The filter against a plane in any frame: turning poses and plane together changes nothing."""
    rng = np.random.default_rng(1)
    q, _ = np.linalg.qr(rng.normal(size=(60, 3, 3)))
    q *= np.sign(np.linalg.det(q))[:, None, None]
    T = np.stack(
        [_grasp(R, tuple(rng.normal(scale=0.1, size=2)), rng.uniform(0.0, 0.2)) for R in q]
    )
    flat = TablePlane.horizontal(0.05)
    expected = filters.above_table(T, flat, 0.001)
    assert 0 < expected.sum() < len(T)  # both verdicts occur
    turn = np.eye(4)
    turn[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    turn[:3, :3] *= np.sign(np.linalg.det(turn[:3, :3]))  # a proper rotation
    turn[:3, 3] = [0.3, -0.2, 0.5]
    # T_turned_hand = turn @ T_flat_hand; the plane in the turned frame
    tilted = flat.expressed_in(np.linalg.inv(turn))
    np.testing.assert_array_equal(filters.above_table(turn @ T, tilted, 0.001), expected)
