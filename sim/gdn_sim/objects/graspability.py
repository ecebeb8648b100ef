"""Graspability: whether some part of an object fits between the Panda's fingers with antipodal
contacts."""

from __future__ import annotations

import numpy as np
import trimesh

GRASP_WIDTH_LIMIT = 0.075


def antipodal_widths(
    mesh: trimesh.Trimesh,
    n_points: int = 1000,
    friction_angle_deg: float = 20.0,
    seed: int = 0,
) -> np.ndarray:
    """Widths (m,) of antipodal pairs found from `n_points` random surface points.

    From each sampled point p a ray goes inwards along -normal; the pair's other contact q is where
    the ray leaves the solid (entries and exits are counted, so overlapping parts of a concatenated
    mesh are one solid). The pair counts as antipodal when q's outward normal is within
    `friction_angle_deg` of the ray direction (p's normal is along the ray by construction).
    """
    points, face = trimesh.sample.sample_surface(mesh, n_points, seed=seed)
    direction = -mesh.face_normals[face]
    # start just inside so the ray does not report the face it starts on
    start = 1e-6
    origins = points + start * direction
    hit_tri, hit_ray, hit_loc = mesh.ray.intersects_id(
        origins, direction, multiple_hits=True, return_locations=True
    )
    dist = np.einsum("ij,ij->i", hit_loc - origins[hit_ray], direction[hit_ray])
    keep = dist > 1e-7
    hit_tri, hit_ray, dist = hit_tri[keep], hit_ray[keep], dist[keep]
    order = np.lexsort((dist, hit_ray))
    hit_tri, hit_ray, dist = hit_tri[order], hit_ray[order], dist[order]
    cos = np.einsum("ij,ij->i", mesh.face_normals[hit_tri], direction[hit_ray])
    step = np.where(cos < 0.0, 1, -1)
    first = np.r_[True, hit_ray[1:] != hit_ray[:-1]]
    total = np.cumsum(step)
    group_start = np.maximum.accumulate(np.where(first, np.arange(len(step)), 0))
    depth = 1 + total - total[group_start] + step[group_start]
    exits = np.nonzero(depth == 0)[0]
    _, first_exit = np.unique(hit_ray[exits], return_index=True)
    exits = exits[first_exit]
    ok = cos[exits] >= np.cos(np.deg2rad(friction_angle_deg))
    return dist[exits[ok]] + start


def graspable_width_ok(
    mesh: trimesh.Trimesh,
    max_width: float = GRASP_WIDTH_LIMIT,
    min_fraction: float = 0.01,
    n_points: int = 1000,
    seed: int = 0,
) -> bool:
    """True when at least `min_fraction` of surface points start an antipodal pair (see
    `antipodal_widths`) narrower than `max_width`: some part of the object fits between the
    Panda's fingers (8 cm opening, 7.5 cm leaves clearance) with contacts it can hold."""
    widths = antipodal_widths(mesh, n_points=n_points, seed=seed)
    return bool(np.count_nonzero(widths < max_width) >= min_fraction * n_points)
