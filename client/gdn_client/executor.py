"""The Panda pick executor: plan a grasp kinematically, then execute it in the `PickScene`.

A grasp is a pose `T_base_hand` (4, 4) of the `panda_hand` link in the base (= world) frame:
+z approach, fingers along ±y, grasp centre at z = GRASP_CENTRE_Z. The hand is symmetric under a
turn of π about its approach axis, so the executor also plans the turned twin: the twin whose
pre-grasp configuration is nearer home is planned first, the other if that fails
(`details["turned"]` says which one ran).

`plan_grasp` (kinematics only: the arm is set, never stepped, and the object does not move):

1. pre-grasp: the grasp backed off `pregrasp_distance` (10 cm) along -approach;
2. inverse kinematics (`solve_ik`: damped least squares on PyBullet's Jacobian, clipped to the
   URDF's joint limits, null-space pull to the previous configuration) of the pre-grasp (from
   home, home facing the target, then six fixed seeds), then of waypoints every 1 cm of the
   straight approach, each seeding the next; no solution: NO_IK;
3. collision checks at the approach's configurations, fingers open: a robot link (its base
   aside, which is bolted to the table) penetrating the table, the tray or the object by more
   than `penetration_tol` (the floating-hand test's 1 mm): ARM_COLLISION. The home → pre-grasp
   move is a straight joint-space path checked every 0.1 rad of its largest joint, or failing
   that one through the pre-grasp raised 20 cm (there is no motion planner beyond that);
4. IK of a straight lift of `lift_height` (50 cm; truncated where the arm runs out of reach, and
   NO_IK under `min_lift_height`), then of the grasp centre over the tray's centre (the grasp's
   orientation turned about the vertical with the base joint, lower if needed as long as the
   object clears the rim), each path checked against the table and the tray.

`execute_plan` then drives the arm's position motors (URDF effort limits) along the planned
joint paths, cosine time-scaled, at 240 Hz: move to pre-grasp, approach, close the fingers
(position control to 0 under the URDF's 20 N and 0.2 m/s), lift, carry over the tray, open,
and let the object settle. Outcomes:

    SUCCESS        the object ends in the tray: its centre of mass over the tray's footprint and
                   its lowest point below the rim (both from the simulation, at rest)
    NO_IK          no IK solution for some planned pose (details["stage"] says which)
    ARM_COLLISION  a planned configuration collides (details: stage, body, link, depth)
    MISSED         the fingers closed on nothing (gap < 1 mm) or touch it with one finger only
    SLIPPED        the object left the hand during the lift or the carry (its centre of mass
                   drifted > 5 cm from where it sat in the hand, or no finger touches it)
    NOT_IN_BOX     released, but it did not end in the tray

`pick` goes down a ranked list, skipping (without moving) the grasps that plan to NO_IK or
ARM_COLLISION, and executes the first feasible one. Like the paper's robot it makes one physical
attempt: that grasp's outcome is the pick's. Every execution starts from the scene's settled
state, so a scene can execute many grasps, each as if first, and a seed gives the same outcome.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from gdn_client.scene import (
    FINGER_OPEN,
    HOME_Q,
    OVERVIEW_CAMERA,
    CameraConfig,
    Observation,
    PickScene,
)
from gdn_core.frames import invert_rigid
from gdn_core.gripper import GRASP_CENTRE_Z, OPEN_WIDTH, control_points
from gdn_data.physics import ProtocolParams, pose_to_matrix
from gdn_data.views import points_to_pixels


class Outcome(StrEnum):
    """How one grasp attempt ended (see the module docstring)."""

    SUCCESS = "success"
    NO_IK = "no_ik"
    ARM_COLLISION = "arm_collision"
    MISSED = "missed"
    SLIPPED = "slipped"
    NOT_IN_BOX = "not_in_box"


# Outcomes decided by planning alone: `pick` skips these grasps without moving.
SKIPPED = (Outcome.NO_IK, Outcome.ARM_COLLISION)


@dataclass(frozen=True)
class ExecutorParams:
    """Every parameter of planning and execution (SI units, angles in radians); the grasp's own
    tolerances are the floating-hand test's (`gdn_data.physics.ProtocolParams`)."""

    pregrasp_distance: float = 0.10
    lift_height: float = 0.50
    approach_step: float = 0.01  # m between IK waypoints of the approach
    lift_step: float = 0.025  # m between IK waypoints of the lift
    min_lift_height: float = 0.25  # m, a grasp the arm cannot lift this high is NO_IK
    drop_clearance: float = 0.05  # m, least height of the held object over the tray's rim
    drop_height_step: float = 0.05  # m, how much lower to try when over the tray is too high
    joint_step: float = 0.1  # rad, the largest joint move between checked waypoints
    via_height: float = 0.2  # m above the pre-grasp, the via point of a blocked transfer
    ik_position_tol: float = 0.002
    ik_angle_tol: float = np.deg2rad(1.0)
    ik_iterations: int = 150
    ik_damping: float = 0.01
    ik_null_gain: float = 0.05
    ik_max_step: float = 0.3  # rad, the largest joint change of one IK iteration
    ik_patience: int = 20  # iterations without a 1 % smaller error that end an IK run
    penetration_tol: float = ProtocolParams.penetration_tol
    joint_speed: float = 0.8  # rad/s, mean speed of the largest joint on joint-space moves
    approach_time: float = 0.8
    lift_time: float = 1.5
    settle_arm_time: float = 0.25  # s, longest wait for the arm to reach a segment's end
    settle_arm_tol: float = 0.002  # rad, every joint this near its target ends the wait
    close_time: float = 0.3
    stall_speed: float = ProtocolParams.stall_speed  # both fingers slower twice: closed
    empty_gap: float = ProtocolParams.empty_gap  # m, a finger gap below this closed on nothing
    open_time: float = 0.3
    drop_settle_time: float = 2.0
    slip_distance: float = ProtocolParams.drop_distance
    check_every: int = 12  # steps between slip checks


@dataclass(frozen=True)
class GraspPlan:
    """Joint paths (m, 7) of a feasible grasp; T_base_hand is the pose executed (the grasp or
    its π-turned twin); lift_height (m) how far it lifts (less than asked when out of reach)."""

    T_base_hand: np.ndarray
    turned: bool
    transfer: np.ndarray
    approach: np.ndarray
    lift: np.ndarray
    carry: np.ndarray
    lift_height: float


@dataclass(frozen=True)
class PickResult:
    """The outcome of one grasp, with what led to it (JSON-ready `details`) and, when recorded,
    frames (H, W, 3) uint8 of the execution."""

    outcome: Outcome
    details: dict[str, Any]
    frames: list[np.ndarray] = field(default_factory=list)

    @property
    def success(self) -> bool:
        return self.outcome is Outcome.SUCCESS


@dataclass(frozen=True)
class Attempt:
    """One grasp of a ranked list that `pick` looked at: its index and result."""

    index: int
    result: PickResult


@dataclass(frozen=True)
class PickReport:
    """What `pick` did: every grasp it looked at, in order; `executed` is the index of the one
    it executed (None when none was feasible) and `outcome` that execution's outcome."""

    attempts: list[Attempt]
    executed: int | None
    outcome: Outcome | None

    @property
    def success(self) -> bool:
        return self.outcome is Outcome.SUCCESS


class _InfeasibleError(Exception):
    def __init__(self, outcome: Outcome, details: dict[str, Any]) -> None:
        super().__init__(outcome.value)
        self.outcome = outcome
        self.details = details


def _check_grasp(T_base_hand: np.ndarray) -> np.ndarray:
    T = np.asarray(T_base_hand, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_base_hand must have shape (4, 4), got {T.shape}")
    R = T[:3, :3]
    if not (np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0):
        raise ValueError("T_base_hand must be a rigid transform")
    return T


def _pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(position distance m, rotation angle rad) between two poses (4, 4)."""
    cos = 0.5 * (np.trace(T_a[:3, :3].T @ T_b[:3, :3]) - 1.0)
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), float(np.arccos(np.clip(cos, -1, 1)))


def _rotation_error(R_target: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(3,) rotation vector (base frame) that turns R (3, 3) onto R_target (3, 3).

    Written out rather than scipy's: IK calls it every iteration, where scipy's checks cost
    more than the rest of the iteration.
    """
    E = R_target @ R.T
    skew = np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
    angle = float(np.arccos(np.clip(0.5 * (np.trace(E) - 1.0), -1.0, 1.0)))
    if angle < 1e-6:
        return 0.5 * skew
    if angle > np.pi - 1e-6:
        # sin(angle) ~ 0: the axis a from the symmetric part, E ~ 2 a aᵀ - I, signed by skew.
        k = int(np.argmax(np.diag(E)))
        a_k = np.sqrt(0.5 * (1.0 + E[k, k]))
        axis = 0.25 * (E[:, k] + E[k, :]) / a_k
        axis[k] = a_k
        axis /= np.linalg.norm(axis)
        return angle * (axis if axis @ skew >= 0 else -axis)
    return angle / (2.0 * np.sin(angle)) * skew


def solve_ik(
    scene: PickScene, T_base_hand: np.ndarray, q_start: np.ndarray, params: ExecutorParams
) -> np.ndarray | None:
    """Joint angles (7,) within the URDF's limits that put panda_hand at T_base_hand (4, 4), or
    None when the hand stays further than ik_position_tol / ik_angle_tol from it.

    Damped least squares from q_start (7,), with a null-space pull towards q_start (so a path of
    nearby targets gets nearby configurations), each step clipped to the joint limits. Moves the
    arm (kinematically) to the answer.
    """
    import pybullet as p

    lower, upper = scene.arm_limits
    q_rest = np.asarray(q_start, dtype=float)
    q = q_rest.copy()
    damping = params.ik_damping**2 * np.eye(6)
    zeros = [0.0] * 9
    best, since_best = np.inf, 0
    for _ in range(params.ik_iterations):
        scene.set_arm(q, finger=None)
        state = p.getLinkState(
            scene.robot,
            scene.hand_link,
            computeForwardKinematics=True,
            physicsClientId=scene.client,
        )
        T_now = pose_to_matrix(state[4], state[5])
        error = np.r_[
            T_base_hand[:3, 3] - T_now[:3, 3], _rotation_error(T_base_hand[:3, :3], T_now[:3, :3])
        ]
        if np.linalg.norm(error[:3]) < 1e-4 and np.linalg.norm(error[3:]) < 1e-3:
            break
        # Stuck against a joint limit or out of reach: give up rather than iterate on.
        size = float(np.linalg.norm(error))
        best, since_best = (size, 0) if size < 0.99 * best else (best, since_best + 1)
        if since_best == params.ik_patience:
            break
        # calculateJacobian takes its point in the link's inertial frame: the link origin there.
        R_inertial = pose_to_matrix(state[2], state[3])[:3, :3]
        origin = (-R_inertial.T @ np.asarray(state[2])).tolist()
        linear, angular = p.calculateJacobian(
            scene.robot,
            scene.hand_link,
            origin,
            [*q, FINGER_OPEN, FINGER_OPEN],
            zeros,
            zeros,
            physicsClientId=scene.client,
        )
        J = np.vstack([np.asarray(linear)[:, :7], np.asarray(angular)[:, :7]])
        inverse = J.T @ np.linalg.inv(J @ J.T + damping)
        step = inverse @ error + (np.eye(7) - inverse @ J) @ (params.ik_null_gain * (q_rest - q))
        largest = np.abs(step).max()
        if largest > params.ik_max_step:
            step *= params.ik_max_step / largest
        q = np.clip(q + step, lower, upper)
    scene.set_arm(q)
    distance, angle = _pose_error(scene.T_base_hand(), T_base_hand)
    return q if distance < params.ik_position_tol and angle < params.ik_angle_tol else None


def _collision(
    scene: PickScene, q: np.ndarray, with_object: bool, params: ExecutorParams
) -> dict[str, Any] | None:
    """The deepest penetration (> tolerance) of the robot, fingers open, at q (7,) into the
    table, the tray and (if with_object) the object, or None."""
    import pybullet as p

    scene.set_arm(q)
    bodies = {"table": scene.table, "tray": scene.tray}
    if with_object:
        bodies["object"] = scene.object
    worst: dict[str, Any] | None = None
    for name, body in bodies.items():
        for point in p.getClosestPoints(scene.robot, body, 0.0, physicsClientId=scene.client):
            link, depth = point[3], -point[8]
            # The robot's base is bolted to the table.
            if (name == "table" and link == -1) or depth <= params.penetration_tol:
                continue
            if worst is None or depth > worst["depth"]:
                worst = {"body": name, "link": scene.link_names[link], "depth": depth}
    return worst


def _joint_path(q_from: np.ndarray, q_to: np.ndarray, params: ExecutorParams) -> np.ndarray:
    """(m, 7) straight joint-space waypoints from q_from to q_to, both included."""
    n = max(1, int(np.ceil(np.abs(q_to - q_from).max() / params.joint_step)))
    return q_from + np.linspace(0.0, 1.0, n + 1)[:, None] * (q_to - q_from)


def _cartesian_path(
    scene: PickScene, poses: np.ndarray, q_start: np.ndarray, params: ExecutorParams
) -> np.ndarray:
    """(m', 7) IK of the hand poses (m, 4, 4) in order, each solution seeding the next, up to
    the first pose with no solution (m' ≤ m)."""
    path = []
    q = q_start
    for T in poses:
        solved = solve_ik(scene, T, q, params)
        if solved is None:
            break
        q = solved
        path.append(q)
    return np.array(path).reshape(-1, 7)


def _line(T_from: np.ndarray, offset: np.ndarray, step: float) -> np.ndarray:
    """(m, 4, 4) poses after T_from on the way to T_from translated by offset (3,), every
    ≤ step m, the end included and T_from not."""
    n = max(1, int(np.ceil(np.linalg.norm(offset) / step)))
    poses = np.repeat(T_from[None], n, axis=0)
    poses[:, :3, 3] += np.linspace(0.0, 1.0, n + 1)[1:, None] * offset
    return poses


def _pregrasp(T: np.ndarray, params: ExecutorParams) -> np.ndarray:
    T_pre = T.copy()
    T_pre[:3, 3] -= params.pregrasp_distance * T[:3, 2]
    return T_pre


# Where IK of a pre-grasp starts after home and home facing the target: fixed configurations
# spread over the joint ranges (fractions of each range), so a plan is the same every time.
_IK_SEED_FRACTIONS = np.random.default_rng(0).uniform(0.1, 0.9, size=(6, 7))


def _ik_from_home(
    scene: PickScene, T_base_hand: np.ndarray, params: ExecutorParams
) -> np.ndarray | None:
    """IK from home, from home turned to face the target, then from _IK_SEED_FRACTIONS."""
    home = np.array(HOME_Q)
    facing = home.copy()
    facing[0] = np.arctan2(T_base_hand[1, 3], T_base_hand[0, 3])
    lower, upper = scene.arm_limits
    for q_start in (home, facing, *(lower + _IK_SEED_FRACTIONS * (upper - lower))):
        q = solve_ik(scene, T_base_hand, q_start, params)
        if q is not None:
            return q
    return None


def _over_tray(
    scene: PickScene,
    T_grasp: np.ndarray,
    T_lifted: np.ndarray,
    q_lifted: np.ndarray,
    params: ExecutorParams,
) -> np.ndarray | None:
    """Joint angles (7,) that hold the grasp centre over the tray's centre, or None.

    Tries the grasp's orientation turned about the vertical by the change of azimuth (what
    turning the base joint does), then as it is; for each, the lifted height first, then lower
    in drop_height_step steps, down to where the object (hanging below the grasp centre as far
    as it did on the table) clears the rim by drop_clearance.
    """
    low, high = scene.tray_bounds()
    centre = 0.5 * (low[:2] + high[:2])
    grasp_centre = T_grasp[:3, 3] + GRASP_CENTRE_Z * T_grasp[:3, 2]
    hang = grasp_centre[2] - float(scene.object_points_base()[:, 2].min())
    lifted = T_lifted[2, 3] + GRASP_CENTRE_Z * T_lifted[2, 2]
    floor = high[2] + params.drop_clearance + max(hang, 0.0)
    # (just the floor when the lift ended below it: then the hand goes up over the tray)
    heights = np.r_[np.arange(lifted, floor, -params.drop_height_step), floor]
    turn = np.arctan2(centre[1], centre[0]) - np.arctan2(grasp_centre[1], grasp_centre[0])
    for yaw in (turn, 0.0):
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ T_lifted[:3, :3]
        q_start = q_lifted.copy()
        q_start[0] = np.clip(q_start[0] + yaw, *scene.arm_limits[:, 0])
        for height in heights:
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = np.r_[centre, height] - GRASP_CENTRE_Z * R[:, 2]
            q = solve_ik(scene, T, q_start, params)
            if q is not None:
                return q
    return None


def _first_collision(
    scene: PickScene, path: np.ndarray, stage: str, with_object: bool, params: ExecutorParams
) -> dict[str, Any] | None:
    for q in path:
        hit = _collision(scene, q, with_object, params)
        if hit is not None:
            return {"stage": stage, **hit}
    return None


def _transfer(
    scene: PickScene, T_pre: np.ndarray, q_pre: np.ndarray, params: ExecutorParams
) -> np.ndarray:
    """(m, 7) a collision-free joint path from home to q_pre (7,): straight, or failing that
    through the pre-grasp raised by via_height (a grasp low by the table or behind the object);
    _InfeasibleError if neither is free."""
    home = np.array(HOME_Q)
    straight = _joint_path(home, q_pre, params)
    hit = _first_collision(scene, straight, "transfer", True, params)
    if hit is None:
        return straight
    T_via = T_pre.copy()
    T_via[2, 3] += params.via_height
    q_via = solve_ik(scene, T_via, q_pre, params)
    if q_via is not None:
        via = np.vstack([_joint_path(home, q_via, params), _joint_path(q_via, q_pre, params)[1:]])
        if _first_collision(scene, via, "transfer", True, params) is None:
            return via
    raise _InfeasibleError(Outcome.ARM_COLLISION, hit)


def _plan_from(
    scene: PickScene, T: np.ndarray, turned: bool, q_pre: np.ndarray, params: ExecutorParams
) -> GraspPlan:
    """The plan of grasp T (4, 4) whose pre-grasp IK is q_pre (7,); _InfeasibleError if none.

    In the order of the paper's filter: IK of the approach, collisions up to the grasp, then IK
    and collisions of the lift and the carry.
    """
    T_pre = _pregrasp(T, params)
    approach_poses = _line(T_pre, params.pregrasp_distance * T[:3, 2], params.approach_step)
    approach = _cartesian_path(scene, approach_poses, q_pre, params)
    if len(approach) < len(approach_poses):
        raise _InfeasibleError(Outcome.NO_IK, {"stage": "approach"})
    approach = np.vstack([q_pre, approach])
    hit = _first_collision(scene, approach, "approach", True, params)
    if hit is not None:
        raise _InfeasibleError(Outcome.ARM_COLLISION, hit)
    transfer = _transfer(scene, T_pre, q_pre, params)

    lift_poses = _line(T, np.array([0.0, 0.0, params.lift_height]), params.lift_step)
    lift = _cartesian_path(scene, lift_poses, approach[-1], params)
    # Out of reach higher up (a tall object grasped at its top): lift as far as the arm goes.
    lifted = len(lift) * params.lift_step
    if lifted < params.min_lift_height:
        raise _InfeasibleError(Outcome.NO_IK, {"stage": "lift", "lift_height": lifted})
    q_over = _over_tray(scene, T, lift_poses[len(lift) - 1], lift[-1], params)
    if q_over is None:
        raise _InfeasibleError(Outcome.NO_IK, {"stage": "carry"})
    lift = np.vstack([approach[-1], lift])
    carry = _joint_path(lift[-1], q_over, params)
    # The object moves with the hand from here on; the robot must still clear the rest.
    for stage, path in (("lift", lift), ("carry", carry)):
        hit = _first_collision(scene, path, stage, False, params)
        if hit is not None:
            raise _InfeasibleError(Outcome.ARM_COLLISION, hit)
    return GraspPlan(T, turned, transfer, approach, lift, carry, lifted)


def plan_grasp(
    scene: PickScene, T_base_hand: np.ndarray, params: ExecutorParams | None = None
) -> GraspPlan | PickResult:
    """The plan of a grasp T_base_hand (4, 4) in the settled scene (the scene is reset first), or
    a PickResult (NO_IK or ARM_COLLISION) saying why there is none. Moves only the arm,
    kinematically, and puts it back at home.

    Of the grasp and its π-turned twin, the one whose pre-grasp configuration is nearer home
    (L1 over the joints: less wrist travel) is planned first, the other if that one fails.
    """
    params = params if params is not None else ExecutorParams()
    T = _check_grasp(T_base_hand)
    scene.reset()  # plan against the settled scene, where every execution starts
    twins = []
    for turned in (False, True):
        pose = T @ np.diag([-1.0, -1.0, 1.0, 1.0]) if turned else T  # π about the approach
        q_pre = _ik_from_home(scene, _pregrasp(pose, params), params)
        cost = np.inf if q_pre is None else float(np.abs(q_pre - np.array(HOME_Q)).sum())
        twins.append((cost, turned, pose, q_pre))
    twins.sort(key=lambda twin: twin[0])
    failures: list[tuple[Outcome, dict[str, Any]]] = []
    for _, turned, pose, q_pre in twins:
        try:
            if q_pre is None:
                raise _InfeasibleError(Outcome.NO_IK, {"stage": "pregrasp"})
            plan = _plan_from(scene, pose, turned, q_pre, params)
        except _InfeasibleError as failure:
            failures.append((failure.outcome, {**failure.details, "turned": turned}))
        else:
            scene.set_arm(np.array(HOME_Q))
            return plan
    scene.set_arm(np.array(HOME_Q))
    # Report the failure that got further (a collision needed IK to succeed first), and the
    # other twin's.
    failures.sort(key=lambda failure: failure[0] is not Outcome.ARM_COLLISION)
    (outcome, details), (twin_outcome, twin_details) = failures
    return PickResult(outcome, {**details, "twin": {"outcome": twin_outcome.value, **twin_details}})


def _duration(path: np.ndarray, params: ExecutorParams) -> float:
    """Seconds for a joint-space move: its largest joint's travel at joint_speed, ≥ 0.5 s."""
    return max(0.5, float(np.abs(np.diff(path, axis=0)).sum(axis=0).max()) / params.joint_speed)


def _follow(
    scene: PickScene,
    path: np.ndarray,
    duration: float,
    params: ExecutorParams,
    watch: Callable[[], bool] | None = None,
) -> bool:
    """Drive the arm along the joint path (m, 7) in `duration` s, cosine time-scaled along its
    length, then wait (≤ settle_arm_time) for it to arrive. Returns False as soon as `watch`
    (called every check_every steps and at the end) does."""
    dt = scene.params.time_step
    lengths = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))]
    n = max(1, scene.params.steps(duration))
    for k in range(1, n + 1):
        phase = np.pi * k / n
        s = 0.5 * (1.0 - np.cos(phase)) * lengths[-1]
        speed = 0.5 * np.pi / (n * dt) * np.sin(phase) * lengths[-1]
        i = int(np.clip(np.searchsorted(lengths, s, side="right") - 1, 0, len(path) - 2))
        segment = max(lengths[i + 1] - lengths[i], 1e-12)
        direction = (path[i + 1] - path[i]) / segment
        scene.hold_arm(path[i] + (s - lengths[i]) * direction, velocity=speed * direction)
        scene.step()
        if watch is not None and k % params.check_every == 0 and not watch():
            return False
    scene.hold_arm(path[-1])
    for _ in range(scene.params.steps(params.settle_arm_time)):
        if np.abs(scene.arm_q() - path[-1]).max() < params.settle_arm_tol:
            break
        scene.step()
    return watch is None or watch()


def _close_fingers(scene: PickScene, q: np.ndarray, params: ExecutorParams) -> None:
    """Close both fingers (the URDF's force and speed) until they stall or close_time is up."""
    scene.hold_arm(q, finger=0.0)
    still = 0
    for k in range(scene.params.steps(params.close_time)):
        scene.step()
        if k % 4 == 3:
            speeds = np.abs(scene.finger_velocities())
            still = still + 1 if speeds.max() < params.stall_speed else 0
            if still == 2:
                break


def _touching_fingers(scene: PickScene) -> int:
    """How many fingers touch the object now."""
    import pybullet as p

    return sum(
        bool(p.getContactPoints(scene.robot, scene.object, j, -1, physicsClientId=scene.client))
        for j in scene.finger_joints
    )


def _in_tray(scene: PickScene) -> tuple[bool, dict[str, Any]]:
    """Whether the object lies in the tray: centre of mass over its footprint, lowest point
    below its rim; and the figures that decided it."""
    low, high = scene.tray_bounds()
    com = scene.object_com()
    lowest = float(scene.object_points_base()[:, 2].min())
    inside = bool(np.all(com[:2] >= low[:2]) and np.all(com[:2] <= high[:2]) and lowest < high[2])
    figures = {
        "object_com": com.tolist(),
        "object_lowest_z": lowest,
        "tray_low": low.tolist(),
        "tray_high": high.tolist(),
    }
    return inside, figures


def execute_plan(
    scene: PickScene,
    plan: GraspPlan,
    params: ExecutorParams | None = None,
    record_every: int = 0,
    camera: CameraConfig = OVERVIEW_CAMERA,
) -> PickResult:
    """Execute a plan from the scene's settled state (see the module docstring); with
    record_every > 0, render `camera` every that many steps into the result's frames."""
    params = params if params is not None else ExecutorParams()
    scene.reset()
    scene.start_recording(camera, record_every)
    start_com = scene.object_com()
    details: dict[str, Any] = {"turned": plan.turned, "lift_height": plan.lift_height}

    def result(outcome: Outcome) -> PickResult:
        details["steps"] = scene.steps_taken
        details["sim_time"] = scene.steps_taken * scene.params.time_step
        return PickResult(outcome, details, scene.stop_recording())

    _follow(scene, plan.transfer, _duration(plan.transfer, params), params)
    _follow(scene, plan.approach, params.approach_time, params)
    details["object_shift_before_close"] = float(np.linalg.norm(scene.object_com() - start_com))
    _close_fingers(scene, plan.approach[-1], params)
    details["finger_gap"] = float(scene.finger_q().sum())
    details["fingers_touching"] = _touching_fingers(scene)
    if details["finger_gap"] < params.empty_gap or details["fingers_touching"] < 2:
        return result(Outcome.MISSED)

    com_in_hand = invert_rigid(scene.T_base_hand()) @ np.append(scene.object_com(), 1.0)
    details["max_drift"] = 0.0

    def held() -> bool:
        drift = float(np.linalg.norm((scene.T_base_hand() @ com_in_hand)[:3] - scene.object_com()))
        details["max_drift"] = max(details["max_drift"], drift)
        return drift <= params.slip_distance

    if not _follow(scene, plan.lift, params.lift_time, params, held):
        details["stage"] = "lift"
        return result(Outcome.SLIPPED)
    if not _follow(scene, plan.carry, _duration(plan.carry, params), params, held):
        details["stage"] = "carry"
        return result(Outcome.SLIPPED)
    if _touching_fingers(scene) == 0:
        details["stage"] = "carry"
        return result(Outcome.SLIPPED)

    scene.hold_arm(plan.carry[-1], finger=FINGER_OPEN)
    scene.step(scene.params.steps(params.open_time))
    scene.settle(params.drop_settle_time)
    inside, figures = _in_tray(scene)
    details.update(figures)
    return result(Outcome.SUCCESS if inside else Outcome.NOT_IN_BOX)


def execute(
    scene: PickScene,
    T_base_hand: np.ndarray,
    params: ExecutorParams | None = None,
    record_every: int = 0,
    camera: CameraConfig = OVERVIEW_CAMERA,
) -> PickResult:
    """Plan and, when feasible, execute one grasp T_base_hand (4, 4) from the settled scene."""
    plan = plan_grasp(scene, T_base_hand, params)
    if isinstance(plan, PickResult):
        return plan
    return execute_plan(scene, plan, params, record_every, camera)


def pick(
    scene: PickScene,
    T_base_hand: np.ndarray,
    max_attempts: int | None = None,
    params: ExecutorParams | None = None,
) -> PickReport:
    """Go down the ranked grasps T_base_hand (k, 4, 4), best first, looking at most at
    max_attempts of them: skip those that plan to NO_IK or ARM_COLLISION, execute the first
    feasible one and stop there, whatever its outcome (one physical attempt per pick)."""
    T = np.asarray(T_base_hand, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T_base_hand must have shape (k, 4, 4), got {T.shape}")
    if max_attempts is not None and max_attempts < 1:
        raise ValueError(f"max_attempts must be ≥ 1, got {max_attempts}")
    attempts: list[Attempt] = []
    for index in range(len(T) if max_attempts is None else min(len(T), max_attempts)):
        plan = plan_grasp(scene, T[index], params)
        if isinstance(plan, PickResult):
            attempts.append(Attempt(index, plan))
            continue
        result = execute_plan(scene, plan, params)
        attempts.append(Attempt(index, result))
        return PickReport(attempts, index, result.outcome)
    return PickReport(attempts, None, None)


# ---------------------------------------------------------------------------------------------
# Pictures


def _draw_gripper(
    rgb: np.ndarray, T_camera_hand: np.ndarray, camera: CameraConfig, colour: tuple[int, ...]
) -> np.ndarray:
    """rgb (H, W, 3) with the open gripper's outline (its control points) drawn on."""
    from PIL import Image, ImageDraw

    points = control_points(T_camera_hand, OPEN_WIDTH)
    image = Image.fromarray(np.ascontiguousarray(rgb))
    if np.all(points[:, 2] > 0):
        uv = points_to_pixels(points, camera.intrinsics)
        wrist = T_camera_hand[:3, :3] @ np.array([0.0, 0.0, -0.05]) + T_camera_hand[:3, 3]
        middle = 0.5 * (uv[1] + uv[2])
        lines = [
            (points_to_pixels(wrist, camera.intrinsics), middle),
            (uv[1], uv[2]),
            (uv[1], uv[3]),
            (uv[2], uv[4]),
        ]
        draw = ImageDraw.Draw(image)
        for a, b in lines:
            draw.line([tuple(a), tuple(b)], fill=colour, width=3)
        centre = T_camera_hand[:3, :3] @ np.array([0.0, 0.0, GRASP_CENTRE_Z]) + T_camera_hand[:3, 3]
        u, v = points_to_pixels(centre, camera.intrinsics)
        draw.ellipse([u - 3, v - 3, u + 3, v + 3], outline=colour, width=2)
    return np.asarray(image)


def render_trial_png(
    scene: PickScene,
    observation: Observation,
    T_base_hand: np.ndarray,
    path: str | Path,
    view: CameraConfig = OVERVIEW_CAMERA,
) -> None:
    """Write a PNG: the observation's RGB with the grasp T_base_hand (4, 4) drawn in, next to
    the scene as it is now (after an execution: where the object ended) from `view`, the grasp
    drawn there too."""
    from PIL import Image

    T = _check_grasp(T_base_hand)
    colour = (40, 220, 60)
    left = _draw_gripper(
        observation.rgb, invert_rigid(observation.T_base_camera) @ T, scene.camera, colour
    )
    right = _draw_gripper(scene.render(view)[0], invert_rigid(view.T_base_camera) @ T, view, colour)
    height = max(left.shape[0], right.shape[0])
    canvas = np.full((height, left.shape[1] + right.shape[1], 3), 255, dtype=np.uint8)
    canvas[: left.shape[0], : left.shape[1]] = left
    canvas[: right.shape[0], left.shape[1] :] = right
    Image.fromarray(canvas).save(path)


def record_gif(frames: list[np.ndarray], path: str | Path, fps: float = 10.0) -> None:
    """Write frames (each (H, W, 3) uint8, e.g. `execute(..., record_every=24).frames`) as a
    looping GIF."""
    from PIL import Image

    if not frames:
        raise ValueError("no frames to write: execute with record_every > 0")
    images = [Image.fromarray(np.ascontiguousarray(f)) for f in frames]
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0
    )
