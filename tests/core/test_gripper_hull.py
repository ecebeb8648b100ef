"""The Panda hand's collision hulls: against PyBullet's contacts, the meshes and the spheres."""

from __future__ import annotations

import hashlib
import json
from importlib import resources

import numpy as np
import pybullet as p
import pybullet_data
import pytest

from gdn_core import gripper
from gdn_core.gripper_fit import panda_gripper_parts, panda_hull

WIDTHS = (0.0, 0.04, 0.08)
PARTS = ("hand", "left", "right")
HULL = json.loads(resources.files("gdn_core").joinpath("assets/panda_hull.json").read_text())
BULLET_MARGIN = 0.001  # m, gUrdfDefaultCollisionMargin: PyBullet grows each URDF mesh hull by it


def test_lowest_hull_vertex_is_pybullets_lowest_contact_less_its_margin():
    """Random arm configurations and openings above a plane: per link, PyBullet's distance to the
    plane is the lowest hull vertex's height minus Bullet's 1 mm margin (GJK to ~20 µm here)."""
    rng = np.random.default_rng(0)
    cid = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(
            f"{pybullet_data.getDataPath()}/franka_panda/panda.urdf",
            useFixedBase=True,
            physicsClientId=cid,
        )
        joint, link = {}, {}
        for j in range(p.getNumJoints(robot, physicsClientId=cid)):
            info = p.getJointInfo(robot, j, physicsClientId=cid)
            joint[info[1].decode()], link[info[12].decode()] = j, j
        names = ("panda_hand", "panda_leftfinger", "panda_rightfinger")
        links = {part: link[name] for part, name in zip(PARTS, names, strict=True)}
        plane = p.createMultiBody(
            0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid), physicsClientId=cid
        )
        labels = gripper.hull_labels()
        for _ in range(30):
            width = rng.uniform(0.0, gripper.OPEN_WIDTH)
            for k in range(1, 8):
                p.resetJointState(
                    robot, joint[f"panda_joint{k}"], rng.uniform(-2.5, 2.5), physicsClientId=cid
                )
            for name in ("panda_finger_joint1", "panda_finger_joint2"):
                p.resetJointState(robot, joint[name], 0.5 * width, physicsClientId=cid)
            state = p.getLinkState(
                robot, links["hand"], computeForwardKinematics=True, physicsClientId=cid
            )
            T = np.eye(4)
            T[:3, :3] = np.reshape(p.getMatrixFromQuaternion(state[5]), (3, 3))
            T[:3, 3] = state[4]
            # lift the robot so that the gripper's lowest vertex sits 2 cm above the plane
            lift = 0.02 - gripper.hull_vertices(T, width)[:, 2].min()
            pos, orn = p.getBasePositionAndOrientation(robot, physicsClientId=cid)
            p.resetBasePositionAndOrientation(
                robot, np.add(pos, [0, 0, lift]), orn, physicsClientId=cid
            )
            T[2, 3] += lift
            vertices = gripper.hull_vertices(T, width)
            for part, index in links.items():
                closest = p.getClosestPoints(
                    robot, plane, 0.5, linkIndexA=index, physicsClientId=cid
                )
                bullet = min(point[8] for point in closest)
                ours = vertices[labels == part, 2].min() - BULLET_MARGIN
                assert ours == pytest.approx(bullet, abs=1e-4), (part, width)
            p.resetBasePositionAndOrientation(robot, pos, orn, physicsClientId=cid)
    finally:
        p.disconnect(cid)


@pytest.mark.parametrize("width", WIDTHS)
def test_hull_vertices_are_the_posed_meshes_extreme_points(width):
    """Along any direction each part reaches exactly as far as its collision mesh (posed by
    gdn_core.gripper_fit's own URDF kinematics), and every hull vertex is a mesh vertex."""
    rng = np.random.default_rng(1)
    directions = rng.normal(size=(2000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    vertices, labels = gripper.hand_to_hull_vertices(width), gripper.hull_labels()
    for part, mesh in zip(PARTS, panda_gripper_parts(width), strict=True):
        ours = vertices[labels == part]
        np.testing.assert_allclose(
            (ours @ directions.T).max(axis=0),
            (mesh.vertices @ directions.T).max(axis=0),
            atol=1e-8,
        )
        nearest = np.linalg.norm(ours[:, None] - mesh.vertices[None], axis=-1).min(axis=1)
        assert nearest.max() <= 1e-8, part


def test_hull_lies_within_2mm_of_the_spheres():
    """A cross-check of the two definitions: the spheres cover 99.3 % of the surface, so only
    corners stick out of them (hand: 13 of 102 vertices, at most 1.91 mm, by the finger slots;
    fingers: 3 of 18, at most 0.21 mm); and in no direction do the spheres fall short of the hull
    by more than 2 mm (1.83 mm closed, 0.44 mm open)."""
    rng = np.random.default_rng(2)
    directions = rng.normal(size=(20000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    labels = gripper.hull_labels()
    for width in WIDTHS:
        vertices = gripper.hand_to_hull_vertices(width)
        centres, radii = gripper.hand_to_sphere_centres(width), gripper.sphere_radii()
        outside = (np.linalg.norm(vertices[:, None] - centres[None], axis=-1) - radii).min(axis=1)
        assert outside[labels == "hand"].max() <= 0.002
        assert outside[labels != "hand"].max() <= 0.00025
        assert (outside > 0.0).mean() <= 0.15  # corners only: most vertices lie inside a sphere
        reach = (centres @ directions.T + radii[:, None]).max(axis=0)
        assert ((vertices @ directions.T).max(axis=0) - reach).max() <= 0.002


def test_hull_and_spheres_tops_along_the_approach():
    """The finger tips: the hull reaches z = 0.11225 m (finger.obj), the spheres 4.9 mm beyond."""
    for width in WIDTHS:
        top = gripper.hand_to_hull_vertices(width)[:, 2].max()
        spheres = (gripper.hand_to_sphere_centres(width)[:, 2] + gripper.sphere_radii()).max()
        assert top == pytest.approx(0.112249, abs=1e-6)
        assert spheres - top == pytest.approx(0.0049, abs=1e-4)


def test_batched_hull_vertices_equal_a_per_pose_loop(random_poses):
    rng = np.random.default_rng(3)
    T = random_poses(rng, (4, 3))
    widths = rng.uniform(0.0, gripper.OPEN_WIDTH, size=(4, 3))
    batched = gripper.hull_vertices(T, widths)
    assert batched.shape == (4, 3, 102 + 2 * 18, 3)
    for i in np.ndindex(4, 3):
        local = gripper.hand_to_hull_vertices(float(widths[i]))
        np.testing.assert_allclose(batched[i], local @ T[i][:3, :3].T + T[i][:3, 3], atol=1e-12)
    # a scalar width broadcasts over the batch; a (3,) width over the last batch axis
    np.testing.assert_allclose(
        gripper.hull_vertices(T, 0.03), gripper.hull_vertices(T, np.full((4, 3), 0.03))
    )
    row = gripper.hull_vertices(T, widths[0])
    for i, j in np.ndindex(4, 3):
        np.testing.assert_allclose(row[i, j], gripper.hull_vertices(T[i, j], widths[0, j]))


def test_fingers_move_along_their_axes_and_mirror_each_other():
    labels = gripper.hull_labels()
    closed, opened = gripper.hand_to_hull_vertices(0.0), gripper.hand_to_hull_vertices(0.08)
    shift = opened - closed
    np.testing.assert_allclose(shift[labels == "hand"], 0.0)
    np.testing.assert_allclose(shift[labels == "left"], [[0.0, 0.04, 0.0]] * 18, atol=1e-12)
    np.testing.assert_allclose(shift[labels == "right"], [[0.0, -0.04, 0.0]] * 18, atol=1e-12)
    # the right finger is the left one turned by π about the approach axis
    left, right = closed[labels == "left"], closed[labels == "right"]
    np.testing.assert_allclose(right, left * [-1.0, -1.0, 1.0], atol=1e-9)


def test_bad_shapes_and_widths_raise():
    with pytest.raises(ValueError, match="T_frame_hand"):
        gripper.hull_vertices(np.eye(3), 0.04)
    with pytest.raises(ValueError, match="T_frame_hand"):
        gripper.hull_vertices(np.zeros(4), 0.04)
    with pytest.raises(ValueError, match="width"):
        gripper.hand_to_hull_vertices(0.081)
    with pytest.raises(ValueError, match="width"):
        gripper.hull_vertices(np.eye(4), np.nan)
    with pytest.raises(ValueError, match="broadcast"):
        gripper.hull_vertices(np.broadcast_to(np.eye(4), (3, 4, 4)), np.full(2, 0.04))


def test_the_asset_is_current_and_its_version_is_its_hash():
    """The baked JSON is what `gdn gripper fit` writes today (a stale asset or a changed
    pybullet_data mesh fails here), and HULL_VERSION is the hash of its canonical form."""
    assert json.loads(json.dumps(panda_hull())) == HULL
    canonical = json.dumps(HULL, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    digest = hashlib.sha256(canonical.encode()).hexdigest()[:12]
    assert f"panda_hull-{digest}" == gripper.HULL_VERSION
    assert gripper.hull_labels().tolist() == ["hand"] * 102 + ["left"] * 18 + ["right"] * 18
