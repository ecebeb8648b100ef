"""PointNet++ neighbourhoods: ball query against a naive loop, the FPS-prefix property of
preprocessed clouds, the two-level indexing, rigid invariance and the argument checks."""

import numpy as np
import pytest

from gdn_core.pointcloud import farthest_point_sampling, preprocess_points
from gdn_core.pointnet_groups import (
    GroupingLevel,
    ball_query,
    batch_pointnet_groups,
    pointnet_groups,
)
from gdn_core.so3 import random_rotmat

# the configs/ci.toml levels, and larger ones (more centroids, neighbourhoods often short)
CI_LEVELS = [GroupingLevel(128, 0.03, 16), GroupingLevel(32, 0.06, 16)]
LARGE_LEVELS = [GroupingLevel(256, 0.02, 32), GroupingLevel(64, 0.05, 32)]


def _naive_ball_query(points: np.ndarray, centroids: np.ndarray, radius: float, k: int):
    """One centroid at a time: the first k points within radius in point order, padded with
    the first of them; the nearest point k times when none is within radius."""
    out = np.empty((len(centroids), k), dtype=np.int64)
    for s, c in enumerate(centroids):
        inside = [j for j, p in enumerate(points) if np.sum((c - p) ** 2) <= radius * radius]
        if not inside:
            out[s] = int(np.argmin(np.sum((points - c) ** 2, axis=1)))
            continue
        row = inside[:k]
        out[s] = row + [row[0]] * (k - len(row))
    return out


def _object_like_cloud(rng: np.random.Generator, n: int = 3000) -> np.ndarray:
    """A raw partial view stand-in: a noisy half cylinder (12 cm tall, r = 4 cm) plus a plane,
    in metres, so that neighbourhoods at 2–6 cm are neither empty nor the whole cloud."""
    u = rng.uniform(-np.pi / 2, np.pi / 2, n // 2)
    z = rng.uniform(0.0, 0.12, n // 2)
    cylinder = np.column_stack([0.04 * np.sin(u), -0.04 * np.cos(u), z])
    plane = np.column_stack([rng.uniform(-0.1, 0.1, n - n // 2), rng.uniform(0.0, 0.1, n - n // 2)])
    plane = np.column_stack([plane, np.zeros(len(plane))])
    cloud = np.vstack([cylinder, plane]) + 0.001 * rng.standard_normal((n, 3))
    return cloud + np.array([0.05, -0.02, 0.6])  # in front of a camera


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ball_query_matches_a_naive_loop(seed):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-0.1, 0.1, (300, 3))
    # centroids: some of the points (never empty), and free points, some far outside the cloud
    centroids = np.vstack(
        [points[rng.choice(300, 40, replace=False)], rng.uniform(-0.3, 0.3, (40, 3))]
    )
    for radius, k in [(0.01, 4), (0.03, 16), (0.05, 32), (0.2, 8), (1.0, 400)]:
        got = ball_query(points, centroids, radius, k)
        assert got.dtype == np.int64 and got.shape == (80, k)
        np.testing.assert_array_equal(got, _naive_ball_query(points, centroids, radius, k))


def test_every_neighbour_lies_within_the_radius_unless_none_does():
    rng = np.random.default_rng(3)
    points = rng.uniform(-0.1, 0.1, (500, 3))
    centroids = rng.uniform(-0.25, 0.25, (200, 3))
    radius, k = 0.04, 16
    idx = ball_query(points, centroids, radius, k)
    d2 = np.sum((points[idx] - centroids[:, None, :]) ** 2, axis=-1)  # (S, k)
    all_d2 = np.sum((points[None] - centroids[:, None, :]) ** 2, axis=-1)  # (S, P)
    empty = ~np.any(all_d2 <= radius**2, axis=1)
    assert 10 < empty.sum() < 190  # both cases occur
    assert np.all(d2[~empty] <= radius**2)
    # no point within radius: the row is the nearest point, repeated
    nearest = np.argmin(all_d2, axis=1)
    np.testing.assert_array_equal(idx[empty], np.repeat(nearest[empty, None], k, axis=1))
    # a full neighbourhood has k distinct members; a short one repeats only its first
    for row, count in zip(idx[~empty], np.sum(all_d2[~empty] <= radius**2, axis=1), strict=True):
        assert len(set(row.tolist())) == min(count, k)
        assert np.all(row[min(count, k) :] == row[0])


def test_ball_query_with_fewer_points_than_k_pads_to_k():
    points = np.array([[0.0, 0, 0], [0.01, 0, 0], [1.0, 0, 0]])
    idx = ball_query(points, np.array([[0.002, 0, 0], [2.0, 0, 0]]), 0.05, 5)
    np.testing.assert_array_equal(idx, [[0, 1, 0, 0, 0], [2, 2, 2, 2, 2]])


@pytest.mark.parametrize("levels", [CI_LEVELS, LARGE_LEVELS], ids=["ci", "large"])
def test_centroids_of_a_preprocessed_cloud_are_its_prefix(levels):
    """The documented property: preprocess_points returns FPS order, so each level's FPS picks
    the first S points (of the cloud, then of the level-1 centroids)."""
    rng = np.random.default_rng(4)
    for _ in range(3):
        cloud = preprocess_points(_object_like_cloud(rng, int(rng.integers(2000, 9000))), 1024)
        (c1, n1), (c2, n2) = pointnet_groups(cloud, levels)
        np.testing.assert_array_equal(c1, np.arange(levels[0].num_centroids))
        np.testing.assert_array_equal(c2, np.arange(levels[1].num_centroids))
        assert n1.shape == (levels[0].num_centroids, levels[0].num_neighbours)
        assert n2.shape == (levels[1].num_centroids, levels[1].num_neighbours)


def test_level_two_indexes_the_level_one_centroids():
    rng = np.random.default_rng(5)
    # a random order: FPS picks are then not a prefix, so a mix-up of the two index spaces shows
    cloud = rng.permutation(preprocess_points(_object_like_cloud(rng), 1024))
    (c1, n1), (c2, n2) = pointnet_groups(cloud, CI_LEVELS)
    assert not np.array_equal(c1, np.arange(len(c1)))
    assert len(set(c1.tolist())) == len(c1) and len(set(c2.tolist())) == len(c2)
    level1 = cloud[c1]
    assert n1.max() < len(cloud) and c2.max() < len(c1) and n2.max() < len(c1)
    np.testing.assert_array_equal(n1, _naive_ball_query(cloud, level1, 0.03, 16))
    np.testing.assert_array_equal(n2, _naive_ball_query(level1, level1[c2], 0.06, 16))
    # each level samples its own input: level 2 the level-1 centroids, level 1 the cloud
    np.testing.assert_array_equal(c1, farthest_point_sampling(cloud, 128))
    np.testing.assert_array_equal(c2, farthest_point_sampling(level1, 32))


def test_groups_are_invariant_to_a_rigid_transform_of_the_cloud():
    rng = np.random.default_rng(6)
    cloud = preprocess_points(_object_like_cloud(rng), 1024)
    want = pointnet_groups(cloud, LARGE_LEVELS)
    for R in random_rotmat(3, rng):
        moved = cloud @ R.T + rng.uniform(-1.0, 1.0, 3)
        for (c, n), (c_want, n_want) in zip(
            pointnet_groups(moved, LARGE_LEVELS), want, strict=True
        ):
            np.testing.assert_array_equal(c, c_want)
            np.testing.assert_array_equal(n, n_want)


def test_batch_groups_stack_the_per_cloud_groups():
    rng = np.random.default_rng(7)
    clouds = np.stack([preprocess_points(_object_like_cloud(rng), 1024) for _ in range(3)])
    batch = batch_pointnet_groups(clouds, CI_LEVELS)
    per_cloud = [pointnet_groups(c, CI_LEVELS) for c in clouds]
    for level, (c, n) in enumerate(batch):
        assert c.shape == (3, CI_LEVELS[level].num_centroids)
        assert n.shape == (3, CI_LEVELS[level].num_centroids, CI_LEVELS[level].num_neighbours)
        for b in range(3):
            np.testing.assert_array_equal(c[b], per_cloud[b][level][0])
            np.testing.assert_array_equal(n[b], per_cloud[b][level][1])


def test_grouping_level_metadata_round_trips():
    level = GroupingLevel(64, 0.05, 32)
    assert level.to_metadata() == {"num_centroids": 64, "radius": 0.05, "num_neighbours": 32}
    assert GroupingLevel.from_metadata(level.to_metadata()) == level


def test_bad_arguments_raise():
    points = np.zeros((10, 3))
    for bad in (dict(num_centroids=0), dict(num_neighbours=0), dict(radius=0.0)):
        args = dict(num_centroids=4, radius=0.1, num_neighbours=4) | bad
        with pytest.raises(ValueError, match="must be"):
            GroupingLevel(**args)
    with pytest.raises(ValueError, match="radius"):
        GroupingLevel(4, float("nan"), 4)
    with pytest.raises(ValueError, match="points"):
        ball_query(np.zeros((10, 2)), np.zeros((2, 3)), 0.1, 4)
    with pytest.raises(ValueError, match="points"):
        ball_query(np.zeros((0, 3)), np.zeros((2, 3)), 0.1, 4)
    with pytest.raises(ValueError, match="centroids"):
        ball_query(points, np.zeros(3), 0.1, 4)
    with pytest.raises(ValueError, match="k must"):
        ball_query(points, np.zeros((2, 3)), 0.1, 0)
    with pytest.raises(ValueError, match="points"):
        pointnet_groups(np.zeros((10, 3, 1)), CI_LEVELS)
    with pytest.raises(ValueError, match="128 centroids of 100 points"):
        pointnet_groups(np.random.default_rng(0).random((100, 3)), CI_LEVELS)
    # level 2 asks for more centroids than level 1 produced
    with pytest.raises(ValueError, match="64 centroids of 32 points"):
        pointnet_groups(
            np.random.default_rng(0).random((100, 3)),
            [GroupingLevel(32, 0.1, 4), GroupingLevel(64, 0.1, 4)],
        )
    with pytest.raises(ValueError, match=r"\(B, P, 3\)"):
        batch_pointnet_groups(points, CI_LEVELS)
