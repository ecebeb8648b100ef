"""PointNet++ neighbourhoods in NumPy: the part of the encoder that ONNX cannot express.

Farthest point sampling and ball query have data-dependent loops and shapes, so the exported
encoder takes their result as integer inputs and only gathers, runs shared MLPs and max-pools.
Training's data path and the service both build those inputs with `pointnet_groups`, from the
same `GroupingLevel`s, which the model's metadata records.

Level l picks `num_centroids` of level l − 1's centroids (level 0: the cloud's points) by
farthest point sampling, then, for each centroid, the first `num_neighbours` of level l − 1's
points within `radius` (in point order; short neighbourhoods repeat their first member: the first
point within radius, or the nearest point when none is; as PointNet++'s CUDA ball query). A
global level over the last centroids follows in the network and needs no indices.

`gdn_core.pointcloud.preprocess_points` returns clouds in farthest-point order from index 0, and
the prefix of an FPS order is the FPS of that prefix, so on such clouds every level's centroids
are simply its first points. `pointnet_groups` does not rely on that; it samples explicitly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from gdn_core.pointcloud import farthest_point_sampling


@dataclass(frozen=True)
class GroupingLevel:
    """One set-abstraction level: centroids by FPS, then a ball query around each."""

    num_centroids: int
    radius: float  # metres, in the model frame
    num_neighbours: int

    def __post_init__(self) -> None:
        if self.num_centroids < 1 or self.num_neighbours < 1:
            raise ValueError(f"num_centroids and num_neighbours must be ≥ 1, got {self}")
        if not self.radius > 0.0:
            raise ValueError(f"radius must be > 0, got {self.radius}")

    def to_metadata(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_metadata(cls, metadata: dict[str, Any]) -> GroupingLevel:
        return cls(
            num_centroids=int(metadata["num_centroids"]),
            radius=float(metadata["radius"]),
            num_neighbours=int(metadata["num_neighbours"]),
        )


def ball_query(points: np.ndarray, centroids: np.ndarray, radius: float, k: int) -> np.ndarray:
    """Indices of the first k points within radius of each centroid, in point order.

    A neighbourhood with fewer than k points is padded with its first index; one with none (a
    centroid that is not one of the points) gets the nearest point.

    Args:
        points: (P, 3). centroids: (S, 3). radius: metres. k: neighbours per centroid.
    Returns:
        (S, k) int64 indices into points.
    """
    points = np.asarray(points, dtype=np.float64)
    centroids = np.asarray(centroids, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"points must have shape (P ≥ 1, 3), got {points.shape}")
    if centroids.ndim != 2 or centroids.shape[1] != 3:
        raise ValueError(f"centroids must have shape (S, 3), got {centroids.shape}")
    if k < 1:
        raise ValueError(f"k must be ≥ 1, got {k}")
    # (S, P) squared distances axis by axis: the same sum, in the same order, as np.sum over a
    # (S, P, 3) difference, without allocating it
    d2 = (centroids[:, None, 0] - points[None, :, 0]) ** 2
    d2 += (centroids[:, None, 1] - points[None, :, 1]) ** 2
    d2 += (centroids[:, None, 2] - points[None, :, 2]) ** 2
    inside = d2 <= radius * radius
    count = inside.sum(axis=1)
    # the inside pairs in row-major order: each centroid's in point order; the first k of each
    # row are kept (a gather by rank, ~6× faster than a stable argsort of every row)
    rows, cols = np.nonzero(inside)
    starts = np.cumsum(count) - count
    rank = np.arange(len(cols)) - starts[rows]
    first = np.argmin(d2, axis=1)
    has = count > 0
    first[has] = cols[starts[has]]
    idx = np.repeat(first[:, None], k, axis=1)
    kept = rank < k
    idx[rows[kept], rank[kept]] = cols[kept]
    return idx.astype(np.int64)


def pointnet_groups(
    points: np.ndarray, levels: Sequence[GroupingLevel]
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Centroid and neighbourhood indices of every level for one cloud.

    Args:
        points: (P, 3) the model's input cloud, in metres.
        levels: the set-abstraction levels, first to last.
    Returns:
        per level (centroid_idx (S_l,), neighbour_idx (S_l, K_l)), both int64 and indexing the
        previous level's centroids (level 0: points).
    """
    current = np.asarray(points, dtype=np.float64)
    if current.ndim != 2 or current.shape[1] != 3:
        raise ValueError(f"points must have shape (P, 3), got {current.shape}")
    out = []
    for level in levels:
        if level.num_centroids > len(current):
            raise ValueError(
                f"a level asks for {level.num_centroids} centroids of {len(current)} points"
            )
        centroid_idx = farthest_point_sampling(current, level.num_centroids).astype(np.int64)
        centroids = current[centroid_idx]
        neighbour_idx = ball_query(current, centroids, level.radius, level.num_neighbours)
        out.append((centroid_idx, neighbour_idx))
        current = centroids
    return out


def batch_pointnet_groups(
    points: np.ndarray, levels: Sequence[GroupingLevel]
) -> list[tuple[np.ndarray, np.ndarray]]:
    """`pointnet_groups` of a batch of clouds (B, P, 3): per level ((B, S_l), (B, S_l, K_l))."""
    points = np.asarray(points)
    if points.ndim != 3 or points.shape[2] != 3:
        raise ValueError(f"points must have shape (B, P, 3), got {points.shape}")
    per_cloud = [pointnet_groups(p, levels) for p in points]
    return [
        (
            np.stack([groups[level][0] for groups in per_cloud]),
            np.stack([groups[level][1] for groups in per_cloud]),
        )
        for level in range(len(levels))
    ]
