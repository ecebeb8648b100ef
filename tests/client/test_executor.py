"""The PyBullet pick executor: the scene, the camera, planning and end-to-end picks.

Real PyBullet, seeded. Two scenes are built once per module: an upright bottle (the grasp tests;
every execution starts from the settled scene, so they can share it) and a mug in a random
stable pose (resting and observation tests).
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.spatial.transform import Rotation

from gdn_client.executor import (
    ExecutorParams,
    GraspPlan,
    Outcome,
    _in_tray,
    _rotation_error,
    execute,
    pick,
    plan_grasp,
    record_gif,
    render_trial_png,
    solve_ik,
)
from gdn_client.scene import HOME_Q, TABLE_TOP_Z, CameraConfig, PickScene
from gdn_core.frames import invert_rigid, transform_points
from gdn_core.gripper import GRASP_CENTRE_Z
from gdn_data.objects import ObjectSpec
from gdn_data.physics import ProtocolParams
from gdn_data.views import points_to_pixels

BOTTLE = ObjectSpec("bottle_000", "bottle", seed=0)
MUG = ObjectSpec("mug_001", "mug", seed=1)
SMALL_CAMERA = CameraConfig(width=320, height=240)


def top_down(centre: np.ndarray, yaw: float) -> np.ndarray:
    """T_base_hand (4, 4) approaching straight down, grasp centre at centre (3,), the fingers
    along (cos yaw, sin yaw, 0)."""
    z = np.array([0.0, 0.0, -1.0])
    y = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    T = np.eye(4)
    T[:3, :3] = np.stack([np.cross(y, z), y, z], axis=1)
    T[:3, 3] = np.asarray(centre) - GRASP_CENTRE_Z * z
    return T


@pytest.fixture(scope="module")
def bottle_scene():
    with PickScene(BOTTLE, seed=0, camera=SMALL_CAMERA, upright=True) as scene:
        yield scene


@pytest.fixture(scope="module")
def mug_scene():
    with PickScene(MUG, seed=3, camera=SMALL_CAMERA) as scene:
        yield scene


def neck_grasp(scene: PickScene) -> np.ndarray:
    """A top-down grasp 2.5 cm below the top of the upright bottle, around its neck."""
    scene.reset()  # where the bottle stood, whatever an earlier test did with it
    centre = scene.T_base_object()[:3, 3].copy()  # the bottle's axis: its box centre
    centre[2] = scene.object_points_base()[:, 2].max() - 0.025
    return top_down(centre, 0.3)


@pytest.mark.parametrize("name", ["bottle_scene", "mug_scene"])
def test_object_rests_on_the_table_within_reach(request, name):
    import pybullet as p

    scene = request.getfixturevalue(name)
    lowest = scene.object_points_base()[:, 2].min()
    # Bullet's contact margin keeps resting convex shapes ~1 mm above the surface.
    assert TABLE_TOP_Z - 0.001 < lowest < TABLE_TOP_Z + 0.003
    linear, angular = p.getBaseVelocity(scene.object, physicsClientId=scene.client)
    assert np.linalg.norm(linear) < 0.005 and np.linalg.norm(angular) < 0.05
    x, y = scene.T_base_object()[:2, 3]
    assert 0.5 <= x <= 0.6 and -0.1 <= y <= 0.1
    # Upright keeps the bottle's +z up; the mug's drop draws a face and a tilt, then settles.
    if name == "bottle_scene":
        assert scene.T_base_object()[2, 2] > 0.999


def test_scene_is_deterministic_and_seed_dependent(mug_scene):
    with PickScene(MUG, seed=3, camera=SMALL_CAMERA) as again:
        np.testing.assert_array_equal(again.T_base_object(), mug_scene.T_base_object())
    with PickScene(MUG, seed=4, camera=SMALL_CAMERA) as other:
        assert np.abs(other.T_base_object() - mug_scene.T_base_object()).max() > 0.01


def test_observe_gives_object_surface_points_only(mug_scene):
    obs = mug_scene.observe()
    assert obs.rgb.shape == (240, 320, 3) and obs.depth.shape == (240, 320)
    # The table fills much of the image but contributes no point.
    assert (obs.segmentation == mug_scene.table).sum() > 10 * len(obs.points_camera) > 1000
    assert np.all(obs.points_camera[:, 2] > 0.3)  # OpenCV: z forward, the object ~0.65 m away
    points = transform_points(obs.T_base_camera, obs.points_camera)
    mesh = mug_scene.object_mesh.copy()
    mesh.apply_transform(mug_scene.T_base_object())
    distance = np.abs(trimesh.proximity.signed_distance(mesh, points))
    assert np.median(distance) < 0.0015 and distance.max() < 0.004
    # OpenCV frame: the target is imaged at the principal point, world up is image up (-v).
    camera = mug_scene.camera
    T_camera_base = invert_rigid(obs.T_base_camera)
    looked_at = np.array([camera.target, camera.target]) + np.array([[0, 0, 0], [0, 0, 0.05]])
    target, above = transform_points(T_camera_base, looked_at)
    np.testing.assert_allclose(points_to_pixels(target, obs.intrinsics), [159.5, 119.5], atol=1e-6)
    assert points_to_pixels(above, obs.intrinsics)[1] < 119.5 - 10


def test_rotation_error_matches_scipy():
    rng = np.random.default_rng(0)
    for angle in (0.0, 1e-7, 0.3, 2.0, np.pi - 1e-4, np.pi - 1e-7, np.pi):
        for _ in range(10):
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            R = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
            target = Rotation.from_rotvec(angle * axis).as_matrix() @ R
            turn = Rotation.from_rotvec(_rotation_error(target, R)).as_matrix()
            np.testing.assert_allclose(turn @ R, target, atol=1e-5)


def test_solve_ik_reaches_within_limits(bottle_scene):
    params = ExecutorParams()
    target = top_down(np.array([0.45, 0.15, 0.1]), 1.0)
    q = solve_ik(bottle_scene, target, np.array(HOME_Q), params)
    assert q is not None
    lower, upper = bottle_scene.arm_limits
    assert np.all(q >= lower) and np.all(q <= upper)
    bottle_scene.set_arm(q)
    reached = bottle_scene.T_base_hand()
    assert np.linalg.norm(reached[:3, 3] - target[:3, 3]) < params.ik_position_tol
    assert np.abs(reached[:3, :3] - target[:3, :3]).max() < 0.02
    bottle_scene.set_arm(np.array(HOME_Q))


def test_top_down_grasp_puts_the_bottle_in_the_tray(bottle_scene, tmp_path):
    T = neck_grasp(bottle_scene)
    start = bottle_scene.object_com()
    plan = plan_grasp(bottle_scene, T)
    assert isinstance(plan, GraspPlan)
    # grasped 21 cm up, the hand cannot go the full 50 cm higher: the lift stops near its reach
    assert 0.4 <= plan.lift_height < 0.5
    # the planned approach ends at the grasp (or its turned twin, the same for this hand)
    bottle_scene.set_arm(plan.approach[-1])
    np.testing.assert_allclose(bottle_scene.T_base_hand()[:3, 3], T[:3, 3], atol=0.002)
    bottle_scene.set_arm(np.array(HOME_Q))

    observation = bottle_scene.observe()
    result = execute(bottle_scene, T, record_every=96)
    assert result.outcome is Outcome.SUCCESS, result.details
    # The outcome follows from where the object ended, which the test checks itself.
    low, high = bottle_scene.tray_bounds()
    end = bottle_scene.object_com()
    assert np.all(end[:2] > low[:2]) and np.all(end[:2] < high[:2]) and end[2] < high[2]
    assert np.linalg.norm(end - start) > 0.3
    assert 0.0 < result.details["finger_gap"] < 0.04  # closed on the ~3 cm neck
    assert result.details["sim_time"] < 10.0

    # the same grasp again: an execution starts from the settled scene and is deterministic
    again = execute(bottle_scene, T)
    assert again.outcome is Outcome.SUCCESS
    assert again.details["object_com"] == result.details["object_com"]

    png, gif = tmp_path / "trial.png", tmp_path / "trial.gif"
    render_trial_png(bottle_scene, observation, T, png)
    with Image.open(png) as image:
        assert image.size == (320 + 480, 360)
    record_gif(result.frames, gif)
    with Image.open(gif) as image:
        assert image.n_frames == len(result.frames) > 5


def test_a_grasp_beside_the_object_misses(bottle_scene):
    T = neck_grasp(bottle_scene)
    T[1, 3] += 0.30
    T[2, 3] = TABLE_TOP_Z + 0.03 + GRASP_CENTRE_Z  # grasp centre 3 cm over the empty table
    start = bottle_scene.object_com()  # settled: neck_grasp reset the scene
    result = execute(bottle_scene, T)
    assert result.outcome is Outcome.MISSED
    assert result.details["finger_gap"] < ProtocolParams().empty_gap
    assert np.linalg.norm(bottle_scene.object_com() - start) < 1e-3  # untouched


def test_an_unreachable_grasp_has_no_ik(bottle_scene):
    T = neck_grasp(bottle_scene)
    T[0, 3] += 2.0
    result = execute(bottle_scene, T)
    assert result.outcome is Outcome.NO_IK and result.details["stage"] == "pregrasp"


def test_a_grasp_below_the_table_top_collides_with_it(bottle_scene):
    centre = bottle_scene.T_base_object()[:3, 3] + [0.0, 0.25, 0.0]
    centre[2] = TABLE_TOP_Z - 0.02
    result = execute(bottle_scene, top_down(centre, 0.3))
    assert result.outcome is Outcome.ARM_COLLISION
    # the first approach waypoint that goes in: the finger tips, a few mm deep
    assert result.details["body"] == "table" and result.details["stage"] == "approach"
    assert result.details["link"] in ("panda_leftfinger", "panda_rightfinger")
    assert result.details["depth"] > ProtocolParams().penetration_tol


def test_pick_skips_infeasible_grasps_and_executes_the_first_feasible(bottle_scene):
    good = neck_grasp(bottle_scene)
    far = good.copy()
    far[0, 3] += 2.0
    below = good.copy()
    below[2, 3] = TABLE_TOP_Z - 0.02 + GRASP_CENTRE_Z
    beside = good.copy()
    beside[1, 3] += 0.30
    beside[2, 3] = TABLE_TOP_Z + 0.03 + GRASP_CENTRE_Z
    report = pick(bottle_scene, np.stack([far, below, beside, good]))
    outcomes = [a.result.outcome for a in report.attempts]
    # one physical attempt: the missed grasp ends the pick, the good one after it is not tried
    assert outcomes == [Outcome.NO_IK, Outcome.ARM_COLLISION, Outcome.MISSED]
    assert report.executed == 2 and report.outcome is Outcome.MISSED and not report.success

    limited = pick(bottle_scene, np.stack([far, below, good]), max_attempts=2)
    assert limited.executed is None and limited.outcome is None and len(limited.attempts) == 2
    with pytest.raises(ValueError, match="k, 4, 4"):
        pick(bottle_scene, good)


def test_a_slippery_bottle_slips_out_during_the_lift():
    # Friction 0.05: two fingers squeezing 20 N hold 2 N, less than the ~4.5 N bottle.
    slippery = ProtocolParams(friction=0.05)
    with PickScene(BOTTLE, 0, SMALL_CAMERA, upright=True, params=slippery) as scene:
        result = execute(scene, neck_grasp(scene))
    assert result.outcome is Outcome.SLIPPED
    assert result.details["stage"] == "lift" and result.details["max_drift"] > 0.05


def test_in_tray_follows_the_object_position(bottle_scene):
    bottle_scene.reset()
    assert not _in_tray(bottle_scene)[0]
    low, high = bottle_scene.tray_bounds()
    lying = np.eye(4)
    lying[:3, :3] = Rotation.from_euler("x", 90, degrees=True).as_matrix()
    lying[:3, 3] = [0.5 * (low[0] + high[0]), 0.5 * (low[1] + high[1]), high[2]]
    bottle_scene.set_object_pose(lying)
    bottle_scene.settle(2.0)
    assert _in_tray(bottle_scene)[0]
    lying[0, 3] = high[0] + 0.1  # on the table beside the tray
    lying[2, 3] = TABLE_TOP_Z + 0.05
    bottle_scene.set_object_pose(lying)
    bottle_scene.settle(2.0)
    assert not _in_tray(bottle_scene)[0]
    bottle_scene.reset()
