"""The Panda gripper model: spheres against the URDF's collision meshes, FK against PyBullet."""

from __future__ import annotations

import hashlib
import json
from importlib import resources

import numpy as np
import pybullet as p
import pybullet_data
import pytest
import trimesh

from gdn_core import gripper
from gdn_core.gripper_fit import (
    choose_spheres,
    cover_matrix,
    panda_gripper_mesh,
    panda_gripper_parts,
    shrink_radii,
    sphere_candidates,
    swap_to_tighter,
)

WIDTHS = (0.0, 0.04, 0.08)
PARTS = ("hand", "left", "right")
DATA = json.loads(resources.files("gdn_core").joinpath("assets/panda_gripper.json").read_text())


def _homogeneous(pos, quat) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.reshape(p.getMatrixFromQuaternion(quat), (3, 3))
    T[:3, 3] = pos
    return T


def _apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


@pytest.mark.parametrize("width", WIDTHS)
def test_spheres_cover_the_collision_meshes(width):
    centres, radii = gripper.hand_to_sphere_centres(width), gripper.sphere_radii()
    for k, (part, mesh) in enumerate(zip(PARTS, panda_gripper_parts(width), strict=True)):
        pts, _ = trimesh.sample.sample_surface(mesh, 5000, seed=100 + k)
        inside = (np.linalg.norm(pts[:, None] - centres[None], axis=-1) <= radii).any(axis=1)
        assert inside.mean() >= 0.98, f"{part} at width {width}: {inside.mean():.4f}"


@pytest.mark.parametrize("width", WIDTHS)
def test_spheres_stay_within_5mm_of_each_mesh_bounding_box(width):
    centres, radii = gripper.hand_to_sphere_centres(width), gripper.sphere_radii()
    labels = gripper.sphere_labels()
    for part, mesh in zip(PARTS, panda_gripper_parts(width), strict=True):
        c, r = centres[labels == part], radii[labels == part, None]
        lo, hi = mesh.bounds
        excess = np.maximum(lo - (c - r), (c + r) - hi).max()
        assert excess <= 0.005, f"{part} at width {width}: {excess * 1e3:.2f} mm"


def test_sphere_fk_matches_pybullet_link_and_collision_frames():
    cid = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(
            f"{pybullet_data.getDataPath()}/franka_panda/panda.urdf",
            useFixedBase=True,
            physicsClientId=cid,
        )
        joints = {}
        for j in range(p.getNumJoints(robot, physicsClientId=cid)):
            info = p.getJointInfo(robot, j, physicsClientId=cid)
            joints[info[12].decode()] = (j, info)
        links = {name: j for name, (j, _) in joints.items()}
        rng = np.random.default_rng(0)
        labels = gripper.sphere_labels()
        finger_link_centres = np.array(DATA["finger_spheres"])[:, :3]
        for width in (0.0, 0.013, 0.04, 0.08):
            for j, info in joints.values():
                if info[2] == p.JOINT_REVOLUTE:  # a random arm pose makes the hand pose generic
                    p.resetJointState(robot, j, rng.uniform(info[8], info[9]), physicsClientId=cid)
            for link in ("panda_leftfinger", "panda_rightfinger"):
                p.resetJointState(robot, links[link], width / 2, physicsClientId=cid)
            frames, collision = {}, {}
            for name, link in links.items():
                state = p.getLinkState(
                    robot, link, computeForwardKinematics=True, physicsClientId=cid
                )
                frames[name] = _homogeneous(state[4], state[5])
                shapes = p.getCollisionShapeData(robot, link, physicsClientId=cid)
                if shapes:  # collision frames are given relative to the link's inertial frame
                    T_world_com = _homogeneous(state[0], state[1])
                    collision[name] = T_world_com @ _homogeneous(shapes[0][5], shapes[0][6])
            T_world_hand = frames["panda_hand"]
            T_hand = {n: np.linalg.inv(T_world_hand) @ T for n, T in frames.items()}
            np.testing.assert_allclose(
                T_hand["panda_leftfinger"][:3, 3], [0, width / 2, gripper.FINGER_JOINT_Z], atol=1e-6
            )
            np.testing.assert_allclose(
                T_hand["panda_rightfinger"][:3, 3],
                [0, -width / 2, gripper.FINGER_JOINT_Z],
                atol=1e-6,
            )
            np.testing.assert_allclose(
                T_hand["panda_grasptarget"][:3, 3], [0, 0, gripper.GRASP_CENTRE_Z], atol=1e-6
            )
            # the left finger's collision mesh sits in its link frame, so the JSON's finger
            # spheres are in the collision-mesh frame of both fingers
            np.testing.assert_allclose(
                collision["panda_leftfinger"], frames["panda_leftfinger"], atol=1e-6
            )
            ours = gripper.sphere_centres(T_world_hand, width)
            expected = {
                "hand": _apply(collision["panda_hand"], np.array(DATA["hand_spheres"])[:, :3]),
                "left": _apply(collision["panda_leftfinger"], finger_link_centres),
                "right": _apply(collision["panda_rightfinger"], finger_link_centres),
            }
            for part in PARTS:
                np.testing.assert_allclose(ours[labels == part], expected[part], atol=1e-6)
    finally:
        p.disconnect(cid)


def _distance_to_surface(mesh: trimesh.Trimesh, point: np.ndarray) -> float:
    closest = trimesh.triangles.closest_point(mesh.triangles, np.tile(point, (len(mesh.faces), 1)))
    return float(np.linalg.norm(closest - point, axis=1).min())


@pytest.mark.parametrize("width", (0.03, 0.08))
def test_control_points_sit_on_the_finger_pads(width):
    cp = gripper.control_points(np.eye(4), width)
    np.testing.assert_allclose(cp[0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(cp[3], [0.0, width / 2, gripper.GRASP_CENTRE_Z], atol=1e-12)
    np.testing.assert_allclose(cp[4], [0.0, -width / 2, gripper.GRASP_CENTRE_Z], atol=1e-12)
    _, left, right = panda_gripper_parts(width)
    for k, own, other in ((1, left, right), (2, right, left), (3, left, right), (4, right, left)):
        tolerance = 0.001 if k >= 3 else 0.003  # the pad slants back 2.5 mm at the finger base
        assert _distance_to_surface(own, cp[k]) < tolerance, k
        assert _distance_to_surface(other, cp[k]) > width - 0.001, k


def test_symmetric_control_points_are_the_grasp_turned_half_way_about_the_approach(random_poses):
    rng = np.random.default_rng(1)
    T, width = random_poses(rng, (6,)), rng.uniform(0.0, gripper.OPEN_WIDTH, size=6)
    turn = np.diag([-1.0, -1.0, 1.0, 1.0])  # Rz(π)
    np.testing.assert_allclose(
        gripper.control_points_symmetric(T, width), gripper.control_points(T @ turn, width),
        atol=1e-12,
    )  # fmt: skip
    assert not np.allclose(gripper.control_points_symmetric(T), gripper.control_points(T))


def test_batched_fk_equals_a_per_pose_loop(random_poses):
    rng = np.random.default_rng(2)
    T, width = random_poses(rng, (4, 3)), rng.uniform(0.0, gripper.OPEN_WIDTH, size=(4, 3))
    hand, finger = np.array(DATA["hand_spheres"])[:, :3], np.array(DATA["finger_spheres"])[:, :3]
    mirror = np.diag([-1.0, -1.0, 1.0])
    batched = gripper.sphere_centres(T, width)
    cp = gripper.control_points(T, width)
    assert batched.shape == (4, 3, len(gripper.sphere_radii()), 3) and cp.shape == (4, 3, 5, 3)
    for i in range(4):
        for j in range(3):
            R, t, q = T[i, j, :3, :3], T[i, j, :3, 3], width[i, j] / 2
            z = gripper.FINGER_JOINT_Z
            local = [*hand]
            local += [c + np.array([0.0, q, z]) for c in finger]
            local += [mirror @ c + np.array([0.0, -q, z]) for c in finger]
            naive = np.array([R @ c + t for c in local])
            np.testing.assert_allclose(batched[i, j], naive, atol=1e-12)
            tips = [[0, 0, 0], [0, q, z], [0, -q, z], [0, q, 0.105], [0, -q, 0.105]]
            np.testing.assert_allclose(cp[i, j], [R @ c + t for c in tips], atol=1e-12)
    # one pose with many widths, and many poses with one width, broadcast
    one_pose = gripper.sphere_centres(T[0, 0], width[0])
    for j in range(3):
        np.testing.assert_allclose(one_pose[j], gripper.sphere_centres(T[0, 0], width[0, j]))
    np.testing.assert_allclose(one_pose[0], batched[0, 0])
    np.testing.assert_allclose(gripper.sphere_centres(T[0], width[0, 0])[0], batched[0, 0])


def test_bad_shapes_and_widths_raise():
    with pytest.raises(ValueError, match="4, 4"):
        gripper.sphere_centres(np.eye(4)[:3], 0.04)
    with pytest.raises(ValueError, match="4, 4"):
        gripper.control_points(np.eye(3))
    with pytest.raises(ValueError, match="width"):
        gripper.hand_to_sphere_centres(0.081)
    with pytest.raises(ValueError, match="width"):
        gripper.sphere_centres(np.eye(4), np.array([0.02, -0.001]))
    with pytest.raises(ValueError, match="width"):
        gripper.control_points(np.eye(4), np.nan)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        gripper.closing_region_contains(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="width"):
        panda_gripper_parts(0.1)


def test_version_is_the_hash_of_the_json_and_constants_are_the_urdfs():
    canonical = json.dumps(DATA, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    digest = hashlib.sha256(canonical.encode()).hexdigest()[:12]
    assert f"panda_hand-{digest}" == gripper.GRIPPER_VERSION
    assert (gripper.OPEN_WIDTH, gripper.MAX_FINGER_TRAVEL) == (0.08, 0.04)
    assert (gripper.FINGER_JOINT_Z, gripper.GRASP_CENTRE_Z) == (0.0584, 0.105)
    assert len(gripper.sphere_radii()) <= 40
    counts = {part: int(np.sum(gripper.sphere_labels() == part)) for part in PARTS}
    assert counts["left"] == counts["right"] == len(DATA["finger_spheres"])


def test_open_mesh_holds_the_grasp_centre_between_the_fingers():
    mesh = panda_gripper_mesh(gripper.OPEN_WIDTH)
    hand, left, right = panda_gripper_parts(gripper.OPEN_WIDTH)
    assert len(mesh.faces) == len(hand.faces) + len(left.faces) + len(right.faces)
    centre = np.array([[0.0, 0.0, gripper.GRASP_CENTRE_Z]])
    assert not any(part.contains(centre)[0] for part in (hand, left, right))
    # the pads are 0.04 m either side of the centre along ±y, and nothing is nearer
    for sign in (1.0, -1.0):
        hits, _, _ = mesh.ray.intersects_location(centre, [[0.0, sign, 0.0]])
        assert abs(np.abs(hits[:, 1]).min() - 0.04) < 5e-4, sign
    assert left.contains([[0.0, 0.045, 0.105]])[0] and right.contains([[0.0, -0.045, 0.105]])[0]
    # the palm lies below the centre, inside the hand
    hits, _, _ = mesh.ray.intersects_location(centre, [[0.0, 0.0, -1.0]])
    assert 0.03 < gripper.GRASP_CENTRE_Z - hits[:, 2].max() < 0.045
    inside = gripper.closing_region_contains(
        np.array([[0.0, 0.0, 0.105], [0.0, 0.039, 0.1], [0.0, 0.045, 0.105], [0.0, 0.0, 0.05]])
    )
    np.testing.assert_array_equal(inside, [True, True, False, False])


def test_fit_covers_its_target_within_the_grown_box_on_a_box_mesh():
    mesh = trimesh.creation.box(extents=(0.03, 0.05, 0.02))
    points, _ = trimesh.sample.sample_surface(mesh, 600, seed=3)
    free = np.zeros(len(points), dtype=bool)
    free[:100] = True  # points the caller already covers need no sphere
    centres, radii, protrusion = sphere_candidates(mesh, 0.004, bbox_margin=0.003)
    cover = cover_matrix(centres, radii, points)
    chosen = choose_spheres(cover, 0.95, free, time_limit_s=60.0)
    swapped = swap_to_tighter(cover, chosen, protrusion, 0.95, free)
    assert protrusion[swapped].sum() <= protrusion[chosen].sum()
    shrunk = shrink_radii(centres[swapped], radii[swapped], points, free, slack=0.0)
    assert np.all(shrunk <= radii[swapped])
    inside = (np.linalg.norm(points[:, None] - centres[swapped][None], axis=-1) <= shrunk).any(1)
    assert (inside | free).mean() >= 0.95
    lo, hi = mesh.bounds
    c, r = centres[swapped], shrunk[:, None]
    assert np.all(c - r >= lo - 0.003 - 1e-12) and np.all(c + r <= hi + 0.003 + 1e-12)
    # minimal: no chosen sphere is redundant, and a greedy cover needs at least as many
    for k in range(len(chosen)):
        rest = np.delete(chosen, k)
        assert ((cover[rest].sum(axis=0).A1 > 0) | free).mean() < 0.95
    covered, greedy = free.copy(), 0
    while covered.mean() < 0.95:
        covered |= cover[np.argmax(cover @ ~covered)].toarray().ravel() > 0
        greedy += 1
    assert len(chosen) <= greedy
