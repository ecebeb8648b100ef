"""The table plane: frames, the half-space cost against finite differences and the exact filter,
guidance that lifts grasps off the table, and the RANSAC fit on known planes."""

from __future__ import annotations

import numpy as np
import pytest

from gdn_core import gripper, guidance
from gdn_core.table import (
    NoPlaneError,
    TablePlane,
    clears_plane,
    cloud_with_table,
    fit_table_plane,
    plane_patch,
    table_cost_and_gradient,
)

TOP_DOWN = np.diag([1.0, -1.0, -1.0])


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def _poses(rng: np.random.Generator, n: int, z: tuple[float, float]) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    for k in range(n):
        T[k, :3, :3] = _rotation(rng)
    T[:, :3, 3] = np.c_[rng.normal(scale=0.1, size=(n, 2)), rng.uniform(*z, size=n)]
    return T


def test_a_plane_moves_between_frames_with_its_points():
    rng = np.random.default_rng(0)
    plane = TablePlane(np.array([0.0, 0.6, 0.8]), 0.3)
    T_a_b = np.eye(4)
    T_a_b[:3, :3], T_a_b[:3, 3] = _rotation(rng), rng.normal(size=3)
    points_b = rng.normal(size=(50, 3))
    points_a = points_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]
    in_b = plane.expressed_in(T_a_b)
    np.testing.assert_allclose(in_b.heights(points_b), plane.heights(points_a), atol=1e-12)
    assert TablePlane.horizontal(0.2).heights(np.array([0.5, -1.0, 0.7])) == pytest.approx(0.5)


def test_a_plane_refuses_a_normal_that_is_not_a_unit_vector():
    with pytest.raises(ValueError, match="unit vector"):
        TablePlane(np.array([0.0, 0.0, 2.0]), 0.0)
    with pytest.raises(ValueError, match="finite"):
        TablePlane(np.array([0.0, np.nan, 1.0]), 0.0)


def test_the_cost_is_zero_exactly_where_the_filter_passes_at_its_margin():
    rng = np.random.default_rng(1)
    T = _poses(rng, 300, (-0.05, 0.25))
    plane, margin = TablePlane(np.array([0.0, 0.0, 1.0]), 0.02), 0.003
    cost, _ = table_cost_and_gradient(T, plane, margin)
    passes = clears_plane(T, plane, margin)
    assert 50 < passes.sum() < 250  # both kinds occur
    np.testing.assert_array_equal(cost == 0.0, passes)
    # the cost is the summed depth of the hull vertices under plane + margin (naive loop)
    vertices = gripper.hull_vertices(T, gripper.OPEN_WIDTH)
    naive = [sum(max(0.0, margin - (v[2] - 0.02)) for v in vs) for vs in vertices]
    np.testing.assert_allclose(cost, naive, atol=1e-12)


def test_the_gradient_matches_finite_differences_of_the_joint_step():
    rng = np.random.default_rng(2)
    plane = TablePlane(np.array([0.0, 0.0, 1.0]), 0.0)
    T = _poses(rng, 40, (0.02, 0.12))
    cost, grad = table_cost_and_gradient(T, plane, 0.002)
    T, grad = T[cost > 0], grad[cost > 0]
    assert len(T) > 10
    h = 1e-7
    for j in range(6):
        dq = np.zeros((len(T), 6))
        dq[:, j] = h
        up = table_cost_and_gradient(guidance.apply_joint_step(T, dq), plane, 0.002)[0]
        down = table_cost_and_gradient(guidance.apply_joint_step(T, -dq), plane, 0.002)[0]
        # piecewise linear: away from a vertex crossing the plane, central differences are exact
        np.testing.assert_allclose((up - down) / (2 * h), grad[:, j], atol=1e-5)


def test_guidance_with_the_table_lifts_grasps_off_it():
    """Top-down grasps whose fingers reach 2 cm into the table, a cloud far away: the cloud's cost
    is zero, so only the table's moves them, and they end clear of the plane."""
    rng = np.random.default_rng(3)
    T = np.tile(np.eye(4), (20, 1, 1))
    T[:, :3, :3] = TOP_DOWN
    T[:, :3, 3] = np.c_[rng.normal(scale=0.05, size=(20, 2)), np.full(20, 0.08)]
    plane = TablePlane.horizontal(0.0)
    cloud = np.array([[5.0, 5.0, 5.0], [5.0, 5.1, 5.0], [5.1, 5.0, 5.0]])
    assert not clears_plane(T, plane, 0.001).any()
    unguided = guidance.guide_poses(T, cloud, 10, guidance.GuidanceStep(0.01))
    np.testing.assert_array_equal(unguided, T)  # without the table nothing moves
    guided = guidance.guide_poses(
        T, cloud, 10, guidance.GuidanceStep(0.01, table_margin=0.001), table=plane
    )
    assert clears_plane(guided, plane, 0.001).all()
    # pushed up, not swung away: the approach still points down
    assert (guided[:, 2, 2] < -0.9).all()


def test_ransac_recovers_a_tilted_table_among_outliers():
    rng = np.random.default_rng(4)
    normal = np.array([0.1, -0.2, 1.0])
    normal /= np.linalg.norm(normal)
    e1 = np.cross(normal, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    uv = rng.uniform(-0.3, 0.3, size=(1500, 2))
    table = (
        0.7 * normal
        + uv[:, :1] * e1
        + uv[:, 1:] * e2
        + rng.normal(scale=0.001, size=(1500, 1)) * normal
    )
    clutter = rng.uniform([-0.3, -0.3, 0.7], [0.3, 0.3, 1.0], size=(900, 3))  # above it
    plane = fit_table_plane(np.vstack([table, clutter]), rng)
    assert np.degrees(np.arccos(plane.normal @ normal)) < 0.5
    assert plane.offset == pytest.approx(0.7, abs=1e-3)


def test_ransac_says_why_there_is_no_table():
    rng = np.random.default_rng(5)
    sphere = rng.normal(size=(800, 3))
    sphere /= np.linalg.norm(sphere, axis=1, keepdims=True) * 10.0  # 10 cm ball: no plane
    with pytest.raises(NoPlaneError, match="best plane holds"):
        fit_table_plane(sphere, rng)
    with pytest.raises(NoPlaneError, match="at least 30"):
        fit_table_plane(sphere[:10], rng)
    wall = np.c_[np.zeros(500), rng.uniform(-1, 1, size=(500, 2))]  # a vertical plane x = 0
    with pytest.raises(NoPlaneError, match="tilted 90°"):
        fit_table_plane(wall, rng)


def test_a_plane_patch_is_an_even_disc_on_the_plane_about_the_centres_foot():
    plane = TablePlane(np.array([0.0, 0.6, 0.8]), 0.1)
    centre = np.array([0.2, -0.1, 0.5])
    patch = plane_patch(plane, centre, 0.2, 200)
    np.testing.assert_allclose(plane.heights(patch), 0.0, atol=1e-12)
    foot = centre - plane.heights(centre) * plane.normal
    radii = np.linalg.norm(patch - foot, axis=1)
    assert radii.max() <= 0.2 and np.mean(radii) == pytest.approx(2 / 3 * 0.2, rel=0.02)
    np.testing.assert_allclose(patch.mean(axis=0), foot, atol=5e-3)


def test_the_encoders_cloud_ends_with_the_table_or_repeats_the_object():
    rng = np.random.default_rng(6)
    obj = rng.normal(scale=0.03, size=(896, 3)) + np.array([0.0, 0.0, 0.05])
    plane = TablePlane.horizontal(0.0)
    with_table = cloud_with_table(obj, plane, 128)
    assert with_table.shape == (1024, 3)
    np.testing.assert_array_equal(with_table[:896], obj)
    np.testing.assert_allclose(with_table[896:, 2], 0.0, atol=1e-12)
    without = cloud_with_table(obj, None, 128)
    np.testing.assert_array_equal(without[896:], obj[:128])
    assert cloud_with_table(obj, plane, 0) is obj
    with pytest.raises(ValueError, match="fewer than"):
        cloud_with_table(obj[:100], plane, 128)


def _table_cost_and_gradient_every_row(T, plane, margin, width=gripper.OPEN_WIDTH):
    """The naive form: every pose's vertices moved into the plane's frame, one pull −n per
    active vertex and one torque per vertex, summed (before the fast form skipped the poses
    clear of the margin and summed the active vertices in the hand frame)."""
    vertices = gripper.hull_vertices(T, width)
    depth = margin - (vertices @ plane.normal - plane.offset)
    active = depth > 0.0
    cost = np.where(active, depth, 0.0).sum(axis=1)
    g = np.where(active[..., None], -plane.normal, 0.0)
    grad = np.zeros((len(T), 6))
    grad[:, :3] = g.sum(axis=1)
    grad[:, 3:] = np.cross(vertices - T[:, None, :3, 3], g).sum(axis=1)
    return cost, grad


@pytest.mark.parametrize("tilt", [0.0, 0.3])
def test_the_fast_table_term_agrees_with_the_naive_one(tilt):
    rng = np.random.default_rng(5)
    plane = TablePlane(np.array([0.0, np.sin(tilt), np.cos(tilt)]), 0.01)
    T = _poses(rng, 300, (-0.05, 0.3))  # some through the table, most clear of it
    widths = rng.uniform(0.0, gripper.OPEN_WIDTH, 300)
    for width in (gripper.OPEN_WIDTH, widths):
        cost, grad = table_cost_and_gradient(T, plane, 0.005, width)
        cost_ref, grad_ref = _table_cost_and_gradient_every_row(T, plane, 0.005, width)
        touching = (grad_ref != 0.0).any(axis=1)
        assert 0 < touching.sum() < len(T)
        # the same poses touch (the rows clear of the margin are exact zeros) ...
        assert np.array_equal((grad != 0.0).any(axis=1), touching)
        assert np.array_equal(grad[~touching], grad_ref[~touching])
        assert np.array_equal(cost == 0.0, cost_ref == 0.0)
        # ... and the sums, taken in another order, agree to rounding
        np.testing.assert_allclose(cost, cost_ref, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(grad, grad_ref, rtol=1e-12, atol=1e-13)
    assert np.array_equal(table_cost_and_gradient(T[:0], plane)[1], np.zeros((0, 6)))


def test_no_hull_vertex_reaches_farther_than_hull_reach():
    """The bound the table term skips far poses by: every vertex at every opening within it."""
    for width in np.linspace(0.0, gripper.OPEN_WIDTH, 9):
        reach = np.linalg.norm(gripper.hand_to_hull_vertices(width), axis=1)
        assert reach.max() <= gripper.HULL_REACH
    extremes = [gripper.hand_to_hull_vertices(w) for w in (0.0, gripper.OPEN_WIDTH)]
    assert max(np.linalg.norm(v, axis=1).max() for v in extremes) == gripper.HULL_REACH


def test_labels_on_tables_are_held_and_clear_of_each_rests_table():
    """Row 0 the floating labels; row r a grasp that holds and whose open gripper, with the
    object at rest r, stays above z = 0 — checked one grasp and one rest at a time."""
    from gdn_core import so3
    from gdn_core.table import labels_on_tables

    rng = np.random.default_rng(3)
    T = np.tile(np.eye(4), (60, 1, 1))
    T[:, :3, :3] = so3.random_rotmat(60, rng)
    T[:, :3, 3] = rng.normal(scale=0.08, size=(60, 3))
    labels = rng.random(60) < 0.7
    rests = np.tile(np.eye(4), (2, 1, 1))
    rests[:, :3, :3] = so3.random_rotmat(2, rng)
    rests[:, 2, 3] = (0.05, 0.12)
    got = labels_on_tables(T, labels, rests)
    assert got.shape == (3, 60)
    np.testing.assert_array_equal(got[0], labels)
    table = TablePlane.horizontal(0.0)
    for r, T_table_obj in enumerate(rests, 1):
        for m in range(60):
            clear = bool(clears_plane((T_table_obj @ T[m])[None], table, 0.0)[0])
            assert got[r, m] == (labels[m] and clear)
    assert got[1:].sum() < labels.sum() * 2  # some grasps reach a table
    assert got[1:].any()
