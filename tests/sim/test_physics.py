"""The PyBullet grasp success test: known outcomes on simple solids, determinism, robustness."""

from __future__ import annotations

import multiprocessing
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from gdn_core.gripper import GRASP_CENTRE_Z
from gdn_sim.physics import (
    GraspPhysics,
    Outcome,
    ProtocolParams,
    convex_parts,
    hand_urdf_text,
    label_grasps,
    lift_shake_trajectory,
    object_mass,
)

pytestmark = pytest.mark.slow  # PyBullet grasp trials

BOX = trimesh.creation.box([0.04, 0.04, 0.10])  # 4 cm × 4 cm × 10 cm, centred
UP = np.array([0.0, 0.0, 1.0])


def grasp(centre, approach, finger_axis) -> np.ndarray:
    """T_obj_hand (4, 4) with the grasp centre at ``centre``, hand +z along ``approach`` and the
    fingers along ±``finger_axis`` (made orthogonal to the approach)."""
    z = np.asarray(approach, dtype=float)
    z = z / np.linalg.norm(z)
    y = np.asarray(finger_axis, dtype=float)
    y = y - y.dot(z) * z
    y = y / np.linalg.norm(y)
    T = np.eye(4)
    T[:3, :3] = np.stack([np.cross(y, z), y, z], axis=1)
    T[:3, 3] = np.asarray(centre, dtype=float) - GRASP_CENTRE_Z * z
    return T


# Top-down across the box's 4 cm side, the centre 3 cm below the top face.
GOOD_BOX_GRASP = grasp([0.0, 0.0, 0.02], -UP, [1.0, 0.0, 0.0])


def perturbed_box_grasps(n: int, rng: np.random.Generator) -> np.ndarray:
    """Grasps (n, 4, 4) scattered around GOOD_BOX_GRASP: ±1.5 cm sideways, ±4 cm in height,
    ±17° of yaw, ~15° of tilt, a mix of successes and failures."""
    out = []
    for _ in range(n):
        centre = np.array([0.0, 0.0, 0.02]) + rng.uniform(-1, 1, 3) * [0.015, 0.015, 0.04]
        yaw = rng.uniform(-0.3, 0.3)
        T = grasp(centre, -UP, [np.cos(yaw), np.sin(yaw), 0.0])
        tilt = Rotation.from_rotvec(rng.normal(size=3) * np.deg2rad(15.0)).as_matrix()
        T[:3, :3] = tilt @ T[:3, :3]
        T[:3, 3] = centre - GRASP_CENTRE_Z * T[:3, 2]
        out.append(T)
    return np.stack(out)


def cup_mesh(r_out=0.04, r_in=0.037, height=0.10, bottom=0.005) -> trimesh.Trimesh:
    """A thin-walled cup: a closed (r, z) profile with outer and inner walls, revolved."""
    profile = [[0, 0], [r_out, 0], [r_out, height], [r_in, height], [r_in, bottom], [0, bottom]]
    return trimesh.creation.revolve(np.array(profile), sections=48)


def cup_exact_parts(r_out=0.04, r_in=0.037, height=0.10, bottom=0.005, sectors=24):
    """The same cup as convex pieces: a bottom disc and a ring of wall segments."""
    disc = trimesh.creation.cylinder(r_out, bottom, sections=48)
    parts = [disc.apply_translation([0, 0, bottom / 2])]
    for k in range(sectors):
        corners = []
        for a in (2 * np.pi * k / sectors, 2 * np.pi * (k + 1) / sectors):
            # The outer radius grows so that the flat segment still covers the round wall.
            for r in (r_in, r_out / np.cos(np.pi / sectors)):
                corners += [[r * np.cos(a), r * np.sin(a), z] for z in (bottom, height)]
        parts.append(trimesh.convex.convex_hull(np.array(corners)))
    return parts


def wedge(half_angle_deg: float, base: float = 0.06, depth: float = 0.04) -> trimesh.Trimesh:
    """A prism whose faces meet at 2 × half_angle, placed so that the line y = z = 0, where the
    fingers close along x, crosses it at a width of 4 cm."""
    h = base / (2 * np.tan(np.deg2rad(half_angle_deg)))
    triangle = np.array([[-base / 2, 0], [base / 2, 0], [0, h]])
    mesh = trimesh.creation.extrude_triangulation(triangle, np.array([[0, 1, 2]]), depth)
    return mesh.apply_translation([0, -h / 3, -depth / 2])


@pytest.fixture(scope="module")
def sim():
    with GraspPhysics() as s:
        yield s


def test_hand_urdf_is_the_panda_hand_of_pybullet_data():
    robot = ET.fromstring(hand_urdf_text())
    assert {link.get("name") for link in robot.findall("link")} == {
        "panda_hand",
        "panda_leftfinger",
        "panda_rightfinger",
    }
    assert robot.find(".//visual") is None
    for mesh in robot.iter("mesh"):
        path = Path(mesh.get("filename"))
        assert path.is_absolute() and path.is_file() and path.parent.name == "collision"
    joints = {j.get("name"): j for j in robot.findall("joint")}
    assert set(joints) == {"panda_finger_joint1", "panda_finger_joint2"}
    for name, axis in (("panda_finger_joint1", "0 1 0"), ("panda_finger_joint2", "0 -1 0")):
        joint = joints[name]
        assert joint.get("type") == "prismatic"
        assert joint.find("parent").get("link") == "panda_hand"
        origin = [float(v) for v in joint.find("origin").get("xyz").split()]
        assert np.allclose(origin, [0, 0, 0.0584])
        assert joint.find("axis").get("xyz") == axis
        limit = joint.find("limit")
        assert float(limit.get("lower")) == 0.0 and float(limit.get("upper")) == 0.04
        assert float(limit.get("effort")) == 20.0
    finger = robot.find("link[@name='panda_leftfinger']")
    assert float(finger.find("contact/lateral_friction").get("value")) == 1.0


def test_centred_top_down_box_grasp_succeeds_and_carries_the_box(sim):
    sim.load_object(BOX)
    assert np.allclose(sim.object_pose(), np.eye(4))
    assert sim.evaluate_one(GOOD_BOX_GRASP, seed=0) == Outcome.SUCCESS
    # The box left its rest pose with the hand: lifted by ~lift_height against the approach.
    moved = sim.object_pose()[:3, 3]
    assert moved[2] == pytest.approx(sim.params.lift_height, abs=0.01)
    assert np.linalg.norm(moved[:2]) < 0.01


def test_fingers_closing_on_air_beside_the_box_are_empty(sim):
    sim.load_object(BOX)
    # 8 cm beside the box, perpendicular to the finger axis: nothing between the fingers.
    beside = grasp([0.0, 0.08, 0.02], -UP, [1.0, 0.0, 0.0])
    assert sim.evaluate_one(beside, seed=0) == Outcome.EMPTY


def test_grasp_across_the_box_long_side_collides(sim):
    sim.load_object(BOX)
    across_10cm = grasp([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], UP)
    assert sim.evaluate_one(across_10cm, seed=0) == Outcome.COLLISION


def test_sphere_too_large_to_grasp_fails(sim):
    sim.load_object(trimesh.creation.icosphere(subdivisions=3, radius=0.06))
    centred = [
        grasp([0, 0, 0], -UP, [1, 0, 0]),
        grasp([0, 0, 0], [1, 0, 0], [0, 1, 0]),
        grasp([0, 0, 0], [1, 1, 1], [1, -1, 0]),
    ]
    assert all(sim.evaluate_one(T, seed=0) == Outcome.COLLISION for T in centred)
    # Near the top the cap is narrow enough, but its slope (56° from the finger faces, past the
    # 45° friction cone of μ = 1) squeezes the sphere out.
    assert sim.evaluate_one(grasp([0, 0, 0.055], -UP, [1, 0, 0]), seed=0) == Outcome.EMPTY


def test_cylinder_grasps_across_its_diameter_succeed(sim):
    sim.load_object(trimesh.creation.cylinder(radius=0.03, height=0.10, sections=48))
    assert sim.evaluate_one(grasp([0, 0, 0], [-1, 0, 0], [0, 1, 0]), seed=0) == Outcome.SUCCESS
    assert sim.evaluate_one(grasp([0, 0, 0.03], -UP, [0, 1, 0]), seed=0) == Outcome.SUCCESS


def test_friction_decides_whether_a_heavy_box_is_held(sim):
    # 2 fingers × 20 N × μ must carry 1 kg × 9.81 m/s² plus the shake.
    sim.load_object(BOX, mass=1.0, friction=1.0)
    assert sim.evaluate_one(GOOD_BOX_GRASP, seed=0) == Outcome.SUCCESS
    sim.load_object(BOX, mass=1.0, friction=0.1)
    assert sim.evaluate_one(GOOD_BOX_GRASP, seed=0) == Outcome.DROPPED


def test_a_wedge_is_squeezed_out_only_beyond_the_friction_cone(sim):
    # Faces at 30° to the finger faces: inside the cone of μ = 1 (45°), outside μ = 0.3 (17°).
    closing_along_x = grasp([0, 0, 0.008], -UP, [1, 0, 0])
    sim.load_object(wedge(30.0), friction=1.0)
    assert sim.evaluate_one(closing_along_x, seed=0) == Outcome.SUCCESS
    sim.load_object(wedge(30.0), friction=0.3)
    assert sim.evaluate_one(closing_along_x, seed=0) == Outcome.EMPTY


def test_cup_rim_grasp_needs_the_cavity_kept_open(sim):
    # One finger inside the cup, one outside, closing on the 3 mm wall near the rim.
    rim = grasp([0.0385, 0, 0.09], -UP, [1, 0, 0])
    cup = cup_mesh()
    sim.load_object(cup, parts=cup_exact_parts())
    assert sim.evaluate_one(rim, seed=0) == Outcome.SUCCESS
    sim.load_object(cup, parts=[cup.convex_hull])  # what a whole-mesh body would collide as
    assert sim.evaluate_one(rim, seed=0) == Outcome.COLLISION


def cup_rim_grasps(n: int, rng: np.random.Generator) -> np.ndarray:
    """Grasps (n, 4, 4) on the cup's wall near the rim, fingers radial, tilted by ~10°."""
    out = []
    for _ in range(n):
        phi = rng.uniform(0, 2 * np.pi)
        radial = np.array([np.cos(phi), np.sin(phi), 0.0])
        centre = 0.0385 * radial + [0.0, 0.0, rng.uniform(0.06, 0.095)]
        T = grasp(centre, -UP, radial)
        tilt = Rotation.from_rotvec(rng.normal(size=3) * np.deg2rad(10.0)).as_matrix()
        T[:3, :3] = tilt @ T[:3, :3]
        T[:3, 3] = centre - GRASP_CENTRE_Z * T[:3, 2]
        out.append(T)
    return np.stack(out)


def test_labels_are_deterministic_whatever_the_order_or_split(sim):
    # A compound object: contact caches of its parts outlive a grasp unless they are dropped.
    cup, parts = cup_mesh(), cup_exact_parts()
    T = cup_rim_grasps(12, np.random.default_rng(0))
    sim.load_object(cup, parts)
    first = sim.evaluate_outcomes(T, seed=5)
    assert np.array_equal(sim.evaluate_outcomes(T, seed=5), first)
    split = np.concatenate(
        [sim.evaluate_outcomes(T[:7], seed=5), sim.evaluate_outcomes(T[7:], seed=5, first_index=7)]
    )
    assert np.array_equal(split, first)
    # Bit-identical end states, grasp by grasp, in reverse order and after reloading the object.
    forward = []
    for i in range(len(T)):
        sim.evaluate_one(T[i], seed=(5, i))
        forward.append(sim.object_pose())
    sim.load_object(cup, parts)
    for i in reversed(range(len(T))):
        assert sim.evaluate_one(T[i], seed=(5, i)) == first[i]
        assert np.array_equal(sim.object_pose(), forward[i])


def test_labels_agree_across_seeds_on_perturbed_grasps(sim):
    T = perturbed_box_grasps(50, np.random.default_rng(0))
    sim.load_object(BOX)
    a = sim.evaluate(T, seed=0)
    b = sim.evaluate(T, seed=1)
    # A mix of outcomes, so that agreement is not trivial.
    assert 10 <= a.sum() <= 40
    assert np.mean(a == b) >= 0.95


def test_worker_processes_give_the_labels_of_one_process(sim):
    T = perturbed_box_grasps(8, np.random.default_rng(2))
    sim.load_object(BOX)
    expected = sim.evaluate_outcomes(T, seed=3)
    # spawn: a forked child would inherit the parent's PyBullet client state.
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        halves = pool.starmap(label_grasps, [(BOX, T[:4], 3), (BOX, T[4:], 3, None, None, 4)])
    assert np.array_equal(np.concatenate(halves), expected)


def test_trajectory_lifts_then_shakes_within_its_amplitudes():
    pp = ProtocolParams()
    T = GOOD_BOX_GRASP
    traj = lift_shake_trajectory(T, pp, np.random.default_rng(0))
    n_lift, n_shake = pp.steps(pp.lift_time), pp.steps(pp.shake_time)
    assert traj.shape == (n_lift + n_shake + pp.steps(pp.hold_time), 4, 4)
    R = traj[:, :3, :3]
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-9)
    lifted = T.copy()
    lifted[:3, 3] -= pp.lift_height * T[:3, 2]
    assert np.allclose(traj[n_lift - 1], lifted)
    assert np.allclose(traj[-1], lifted)
    # The lift only retreats along -approach, monotonically, never rotating.
    retreat = (T[:3, 3] - traj[:n_lift, :3, 3]) @ T[:3, 2]
    assert np.all(np.diff(retreat) > 0) and np.allclose(R[:n_lift], T[:3, :3])
    # The shake moves the grasp centre at most by both linear amplitudes together, turns the
    # hand at most by both angular ones, and starts and ends at rest (the Hann envelope).
    shake = traj[n_lift : n_lift + n_shake]
    centre = shake[:, :3, 3] + GRASP_CENTRE_Z * shake[:, :3, 2]
    lifted_centre = lifted[:3, 3] + GRASP_CENTRE_Z * T[:3, 2]
    offsets = np.linalg.norm(centre - lifted_centre, axis=1)
    assert offsets.max() <= np.sqrt(2) * pp.shake_linear + 1e-12
    assert offsets.max() > 0.5 * pp.shake_linear
    angles = Rotation.from_matrix(shake[:, :3, :3] @ T[:3, :3].T).magnitude()
    assert angles.max() <= np.sqrt(2) * pp.shake_angular + 1e-12
    assert offsets[0] < 1e-4 and offsets[-1] < 1e-4
    other = lift_shake_trajectory(T, pp, np.random.default_rng(1))
    assert np.allclose(other[:n_lift], traj[:n_lift]) and not np.allclose(other, traj)


def test_object_mass_is_density_times_volume_clamped():
    pp = ProtocolParams()
    assert object_mass(BOX, pp) == pytest.approx(500.0 * 0.04 * 0.04 * 0.10)
    assert object_mass(trimesh.creation.box([0.01] * 3), pp) == pp.mass_min
    assert object_mass(trimesh.creation.box([0.2] * 3), pp) == pp.mass_max


def test_convex_parts_keeps_convex_pieces_and_decomposes_the_rest(tmp_path):
    two_boxes = trimesh.util.concatenate(
        [BOX, trimesh.creation.box([0.02] * 3).apply_translation([0.1, 0, 0])]
    )
    parts = convex_parts(two_boxes)
    assert sorted(p.volume for p in parts) == pytest.approx([0.02**3, 0.04 * 0.04 * 0.10])

    cup = cup_mesh(r_in=0.034)  # 6 mm walls: coarse voxels keep up with them
    parts = convex_parts(cup, cache_dir=tmp_path, resolution=100_000)
    assert len(parts) > 4 and all(p.is_convex for p in parts)

    def inside_any(points):
        return np.any([p.contains(points) for p in parts], axis=0)

    # The wall is solid, the cavity stays open.
    assert inside_any(np.array([[0.037, 0, 0.05], [0, -0.037, 0.05]])).all()
    assert not inside_any(np.array([[0, 0, 0.05], [0.02, 0, 0.08]])).any()
    cached = list(tmp_path.glob("vhacd_*.obj"))
    assert len(cached) == 1
    again = convex_parts(cup, cache_dir=tmp_path, resolution=100_000)
    assert [p.volume for p in again] == pytest.approx([p.volume for p in parts])


def test_bad_poses_are_rejected(sim):
    sim.load_object(BOX)
    with pytest.raises(ValueError, match="shape"):
        sim.evaluate_one(np.eye(3), seed=0)
    with pytest.raises(ValueError, match="rigid"):
        sim.evaluate_one(np.diag([1.0, 1.0, -1.0, 1.0]), seed=0)
    with pytest.raises(ValueError, match=r"\(N, 4, 4\)"):
        sim.evaluate_outcomes(np.eye(4), seed=0)
