"""Table-top scenes of one object: resting poses, near-table candidates, table-aware labels and
views from a robot's cameras.

Per object (its own seed, as `generate.process_object`):
1. rests: `rests_per_object` of the mesh's stable poses on a plane (trimesh's quasi-static
   analysis of its convex hull), drawn by their probabilities, each turned by a random yaw.
   The world frame of a rest is the table's: top face z = 0, +z up, the object's bounding-box
   centre above the origin. Rest 0 is the floating object of the default dataset (world = object
   frame, no table), so one dataset trains requests with and without a table.
2. candidates: the antipodal sampler's (`candidates.sample_antipodal_candidates`, side grasps of
   standing objects among them) and, per rest, near-table grasps that flat objects need: the
   approach within `max_tilt_deg` of straight down, the fingers across a random heading, the
   finger pads' lowest point `pad_height` above the table; both kinds kept only where the open
   gripper clears the object (the same penetration test).
3. labels: the floating-hand physics test of every candidate (`gdn_sim.physics`, once: it does
   not depend on the rest), and per rest that label AND the open gripper's collision hulls clear
   the table (exact: `gdn_core.table.labels_on_tables`, `clears_plane` at margin 0): a grasp
   whose open gripper touches the table is a failure.
4. views: per rest, cameras 0.4–1.0 m from the object, 20–75° above the table, any azimuth and any
   roll about the optical axis; one depth image of object and table (Embree), split by which
   surface each ray hit (the segmentation mask): the object's points are preprocessed as today's,
   the table's kept apart (`table_points` of them). The floating rest's views are the default
   dataset's cameras.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from gdn_core import frames, gripper
from gdn_core.camera import Intrinsics, look_at
from gdn_core.pointcloud import preprocess_points
from gdn_core.table import labels_on_tables
from gdn_data.candidates import (
    CandidateParams,
    GripperPenetrationTest,
    contact_pairs,
    object_parts,
    sample_antipodal_candidates,
)
from gdn_data.config import DatasetConfig, TableSceneParams
from gdn_sim import physics, views

# A table quad this wide (m) fills every view's background around the object.
_TABLE_SIZE = 3.0
_TABLE_THICKNESS = 0.02


def sample_rests(
    mesh: trimesh.Trimesh, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(T_world_obj (n, 4, 4), probability (n,)): stable poses on the plane z = 0 drawn without
    replacement by probability (fewer when the mesh has fewer), each with a random yaw, the
    bounding-box centre over the origin."""
    transforms, probability = mesh.compute_stable_poses(n_samples=1, threshold=0.0)
    probability = np.asarray(probability, dtype=np.float64)
    if len(transforms) == 0:  # a degenerate hull: lying as built
        transforms, probability = np.eye(4)[None], np.ones(1)
    p = probability / probability.sum()
    chosen = rng.choice(len(transforms), size=min(n, len(transforms)), replace=False, p=p)
    out = []
    for k in chosen:
        angle = rng.uniform(0.0, 2.0 * np.pi)
        yaw = np.eye(4)
        yaw[:2, :2] = [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
        T = yaw @ transforms[k]
        placed = trimesh.transform_points(mesh.vertices, T)
        lo, hi = placed.min(axis=0), placed.max(axis=0)
        T[:3, 3] -= [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2]]
        out.append(T)
    return np.stack(out), probability[chosen]


def near_table_grasps(
    mesh_world: trimesh.Trimesh,
    params: TableSceneParams,
    candidates: CandidateParams,
    rng: np.random.Generator,
) -> np.ndarray:
    """(k ≤ near_table_candidates, 4, 4) T_world_hand closing from above, level, on antipodal
    contact pairs low on the object (their midpoint under 5 cm, the line between them within
    20° of level), the approach within max_tilt_deg of straight down (tilted about the fingers'
    axis), raised so that the hulls' lowest vertex sits pad_height above the table z = 0."""
    n = params.near_table_candidates
    parts = object_parts(mesh_world)
    # side faces of a flat object are a small share of its area: sample many surface points
    p1, p2 = contact_pairs(mesh_world, parts, 200 * n, candidates, rng)
    axis = (p2 - p1) / np.linalg.norm(p2 - p1, axis=1, keepdims=True)
    centre = 0.5 * (p1 + p2)
    low = (np.abs(axis[:, 2]) < np.sin(np.radians(20.0))) & (centre[:, 2] < 0.05)
    pick = rng.permutation(np.flatnonzero(low))[:n]
    y = axis[pick] * [1.0, 1.0, 0.0]
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    x0 = np.cross(y, -frames.UP_BASE)  # the hand's x with the approach straight down
    tilt = np.radians(rng.uniform(-params.max_tilt_deg, params.max_tilt_deg, size=len(pick)))
    z = -np.cos(tilt)[:, None] * frames.UP_BASE + np.sin(tilt)[:, None] * x0
    T = np.tile(np.eye(4), (len(pick), 1, 1))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2] = np.cross(y, z), y, z
    T[:, :3, 3] = centre[pick] - gripper.GRASP_CENTRE_Z * z
    lowest = gripper.hull_vertices(T, gripper.OPEN_WIDTH)[..., 2].min(axis=1)
    T[:, 2, 3] += rng.uniform(*params.pad_height, size=len(pick)) - lowest
    return T


def table_mesh() -> trimesh.Trimesh:
    """The table top as a thin box, top face z = 0."""
    box = trimesh.creation.box([_TABLE_SIZE, _TABLE_SIZE, _TABLE_THICKNESS])
    box.apply_translation([0.0, 0.0, -0.5 * _TABLE_THICKNESS])
    return box


def table_camera_poses(
    centre: np.ndarray, params: TableSceneParams, image_size: int, rng: np.random.Generator
) -> list[tuple[np.ndarray, Intrinsics]]:
    """views_per_rest (T_world_camera, K) looking at `centre` (3,) from above the table, any
    azimuth, rolled by a uniform angle about the optical axis."""
    out = []
    for _ in range(params.views_per_rest):
        r = rng.uniform(*params.distance)
        el = np.radians(rng.uniform(*params.elevation_deg))
        az = rng.uniform(0.0, 2.0 * np.pi)
        target = centre + rng.uniform(-params.look_at_jitter, params.look_at_jitter, size=3)
        eye = centre + r * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        T = look_at(eye, target) @ frames.roll_about_optical_axis(rng.uniform(0.0, 2.0 * np.pi))
        K = Intrinsics.from_fov(rng.uniform(*params.fov_deg), image_size, image_size)
        out.append((T, K))
    return out


def render_on_table(
    mesh_world: trimesh.Trimesh,
    table: trimesh.Trimesh,
    T_world_camera: np.ndarray,
    K: Intrinsics,
) -> tuple[np.ndarray, np.ndarray]:
    """(object points (n, 3), table points (m, 3)), camera frame, from one depth image of both:
    each pixel belongs to the surface its ray hit first (the segmentation mask)."""
    scene = trimesh.util.concatenate([mesh_world, table])
    view = views.render_view(scene, T_world_camera, K)
    on_object = (view.face_index >= 0) & (view.face_index < len(mesh_world.faces))
    on_table = view.face_index >= len(mesh_world.faces)
    return view.points_camera[on_object], view.points_camera[on_table]


@dataclass
class TableSceneData:
    """One object's table scenes, as stored in its shard (rest 0: floating)."""

    grasps: np.ndarray  # (M, 4, 4) T_obj_hand: antipodal and near-table candidates
    labels: np.ndarray  # (M,) floating-hand labels
    rest_T_world_obj: np.ndarray  # (R + 1, 4, 4)
    rest_labels: np.ndarray  # (R + 1, M) labels with that rest's table present
    rest_probability: np.ndarray  # (R + 1,) stable-pose probability (rest 0: nan)
    view_rest: np.ndarray  # (V,)
    view_points: np.ndarray  # (V, P, 3) preprocessed object points, camera frame
    view_table_points: np.ndarray  # (V, Q, 3) table points, camera frame (zeros: floating)
    view_T_world_camera: np.ndarray  # (V, 4, 4) in the view's rest's world frame
    view_intrinsics: np.ndarray  # (V, 6)
    view_raw_counts: np.ndarray  # (V,) object points before preprocessing


def build_table_scenes(
    mesh: trimesh.Trimesh,
    parts: list[trimesh.Trimesh],
    params: TableSceneParams,
    config: DatasetConfig,
    rng: np.random.Generator,
) -> TableSceneData:
    """Steps 1–4 of the module docstring for one object (its candidates, protocol, image size
    and point count from `config`)."""
    # 1. rests
    T_world_obj, probability = sample_rests(mesh, params.rests_per_object, rng)
    # 2. candidates: antipodal, then near-table per rest (in the object frame)
    grasps = [sample_antipodal_candidates(mesh, rng, config.candidates)]
    test = GripperPenetrationTest(mesh, config.candidates, rng)
    for T in T_world_obj:
        mesh_world = mesh.copy().apply_transform(T)
        T_world_hand = near_table_grasps(mesh_world, params, config.candidates, rng)
        T_obj_hand = frames.invert_rigid(T) @ T_world_hand
        if len(T_obj_hand):
            grasps.append(T_obj_hand[~test(T_obj_hand, clearance=config.candidates.clearance)])
    grasps = np.concatenate(grasps)
    # 3. labels: floating once, then with each rest's table
    with physics.GraspPhysics(config.protocol) as sim:
        sim.load_object(mesh, parts=parts)
        labels = sim.evaluate(grasps, seed=int(rng.integers(2**31)))
    rest_labels = labels_on_tables(grasps, labels, T_world_obj)
    # 4. views: floating (rest 0), then each rest's on the table
    points, table_points, T_wc, intrinsics, raw, view_rest = [], [], [], [], [], []
    empty_table = np.zeros((params.table_points, 3), dtype=np.float32)
    floating = views.sample_camera_poses(
        params.floating_views, rng, width=config.image_size, height=config.image_size
    )
    for T, K in floating:
        obj = views.render_view(mesh, T, K).points_camera
        points.append(preprocess_points(obj, config.num_points))
        table_points.append(empty_table)
        T_wc.append(T)
        intrinsics.append(K.as_array())
        raw.append(len(obj))
        view_rest.append(0)
    top = table_mesh()
    for r, T_rest in enumerate(T_world_obj, 1):
        mesh_world = mesh.copy().apply_transform(T_rest)
        centre = 0.5 * (mesh_world.bounds[0] + mesh_world.bounds[1])
        for T, K in table_camera_poses(centre, params, config.image_size, rng):
            obj, tab = render_on_table(mesh_world, top, T, K)
            if len(obj) < 16:  # the object out of sight: no view
                continue
            points.append(preprocess_points(obj, config.num_points))
            table_points.append(
                preprocess_points(tab, params.table_points) if len(tab) else empty_table
            )
            T_wc.append(T)
            intrinsics.append(K.as_array())
            raw.append(len(obj))
            view_rest.append(r)
    return TableSceneData(
        grasps=grasps,
        labels=labels,
        rest_T_world_obj=np.concatenate([np.eye(4)[None], T_world_obj]),
        rest_labels=rest_labels,
        rest_probability=np.r_[np.nan, probability],
        view_rest=np.asarray(view_rest),
        view_points=np.stack(points).astype(np.float32),
        view_table_points=np.stack(table_points).astype(np.float32),
        view_T_world_camera=np.stack(T_wc),
        view_intrinsics=np.stack(intrinsics),
        view_raw_counts=np.asarray(raw),
    )
