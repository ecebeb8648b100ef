"""Physics success test for Panda grasps in PyBullet (DIRECT), after ACRONYM's protocol.

A floating Panda hand (``panda_hand`` and its two prismatic fingers, cut from pybullet_data's
``franka_panda/panda.urdf``) is placed at the grasp pose around a free object. It closes its
fingers under a force limit with gravity off, then, with gravity on, retreats and is shaken.
The grasp succeeds if the object still touches both fingers at the end.

Gravity pulls along the hand's approach axis (+z of ``panda_hand``, out of the hand past the
finger tips) and the retreat goes along -z. So a label belongs to the hand-object configuration
alone and not to the object's orientation in the world, which the dataset randomises anyway.

Protocol parameters (the defaults of :class:`ProtocolParams`)::

    quantity                  value
    ------------------------  ---------------------------------------------------------------
    time step                 1/240 s, 30 solver iterations, deterministic overlapping pairs
    object mass               500 kg/m³ × mesh volume, clamped to [0.05, 1.0] kg
    object inertia            the mesh's own at that mass (principal axes)
    object collision shape    convex parts (see convex_parts): exact for unions of convex
                              pieces, V-HACD (10⁶ voxels) otherwise
    friction                  object lateral 0.5 (Bullet multiplies it by the finger's 1.0);
                              finger contact as in the URDF: stiffness 3e4 N/m, damping 1e3,
                              spinning friction 0.1, friction anchor
    hand                      floating, carried by a fixed constraint of at most 500 N (it
                              lags its targets by up to ~6 mm and ~3° while shaking 1 kg)
    initial collision         COLLISION if the open hand penetrates the object by > 1 mm
    closing                   gravity off; each finger position-controlled to 0 at ≤ 0.2 m/s
                              under 20 N (the URDF's velocity and effort limits); ends when
                              both fingers move slower than 5 mm/s, at most after 0.2 s
    empty grasp               EMPTY if the finger gap is < 1 mm or a finger touches nothing
    lift                      gravity 9.81 m/s² on (along +approach); retreat 5 cm along
                              -approach in 0.15 s, cosine profile (peak 10.9 m/s²)
    linear shake              ±1 cm along the approach axis and ±1 cm along a seeded random
                              direction in the palm plane (x-y of the hand)
    rotational shake          ±10° about the finger axis and ±10° about the approach axis,
                              about the grasp centre (hand z = 0.105 m)
    shake timing              4 Hz, seeded phases, one period (0.25 s) under a Hann envelope
                              (peak 22.9 m/s² and 181 rad/s²), then a 0.04 s hold
    dropped                   DROPPED if the object's centre of mass drifts > 5 cm from where
                              it sat in the hand (checked every 12 steps, ends the run early)
    success                   SUCCESS if the object touches both fingers after the hold

The seed draws only the palm-plane shake direction and the four shake phases. With the same
inputs and seed a label is bit-for-bit the same, whatever the order of grasps or the process.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

import numpy as np

from gdn_core import gripper
from gdn_core.frames import position_quaternion_to_matrix

if TYPE_CHECKING:
    import trimesh

_HAND_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger")
_FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
# The hand waits here between grasps, far from the object, so no contact carries over.
_PARK_POSITION = (0.0, 0.0, 10.0)
# Finger states are read this often while closing, to stop once both fingers stall.
_CLOSE_CHECK_EVERY = 4
# Checking for a fallen object every step would cost more than the steps it saves.
_DROP_CHECK_EVERY = 12


class Outcome(IntEnum):
    """Result of one simulated grasp."""

    SUCCESS = 0
    COLLISION = 1  # the open hand already penetrates the object
    EMPTY = 2  # the fingers closed on nothing, or squeezed the object out
    DROPPED = 3  # the object left the fingers during the lift or the shake


@dataclass(frozen=True)
class ProtocolParams:
    """Every parameter of the physics test (SI units, angles in radians); see the module table."""

    time_step: float = 1.0 / 240.0
    # 20 iterations let a held wedge creep out of a 30° grip that 30 and more hold.
    solver_iterations: int = 30
    gravity: float = 9.81
    density: float = 500.0  # kg/m³, times the mesh volume
    mass_min: float = 0.05
    mass_max: float = 1.0
    # Object lateral friction (Bullet multiplies it by the finger's 1.0). 0.5, not ACRONYM's 1.0:
    # with 1.0, 97–100 % of collision-free antipodal candidates held, a label with no signal.
    friction: float = 0.5
    hold_force: float = 500.0  # N, the most the hand's fixed constraint applies
    penetration_tol: float = 0.001  # m, deeper initial penetration is a COLLISION
    finger_force: float = 20.0  # N per finger
    finger_speed: float = 0.2  # m/s per finger
    close_time: float = 0.2  # s, the longest closing (fingers close 4 cm at 0.2 m/s)
    stall_speed: float = 0.005  # m/s, both fingers slower than this twice in a row: closed
    empty_gap: float = 0.001  # m, a finger gap below this is EMPTY
    lift_height: float = 0.05
    lift_time: float = 0.15
    shake_linear: float = 0.01  # m, amplitude of each linear component
    shake_angular: float = math.radians(10.0)  # amplitude of each rotational component
    shake_frequency: float = 4.0  # Hz
    # One period at 4 Hz: longer shakes changed < 1 % of labels and cost a third more steps.
    shake_time: float = 0.25
    hold_time: float = 0.04
    drop_distance: float = 0.05  # m, drift of the object in the hand that ends a run early

    def steps(self, duration: float) -> int:
        """Number of simulation steps that cover ``duration`` seconds."""
        return round(duration / self.time_step)


def _panda_urdf_path() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"


def hand_urdf_text() -> str:
    """URDF of the floating Panda hand, cut from pybullet_data's ``panda.urdf``.

    Keeps the hand and finger links (inertials, contact parameters, collision meshes by absolute
    path) and the two prismatic finger joints as they are there; drops the visuals, which DIRECT
    mode never renders.
    """
    urdf_path = _panda_urdf_path()
    source = ET.parse(urdf_path).getroot()
    robot = ET.Element("robot", name="panda_hand_floating")
    for link in source.findall("link"):
        if link.get("name") not in _HAND_LINKS:
            continue
        for visual in link.findall("visual"):
            link.remove(visual)
        for mesh in link.iter("mesh"):
            relative = mesh.get("filename", "").removeprefix("package://")
            mesh.set("filename", str(urdf_path.parent / relative))
        robot.append(link)
    for joint in source.findall("joint"):
        if joint.get("name") in _FINGER_JOINTS:
            robot.append(joint)
    if len(robot) != len(_HAND_LINKS) + len(_FINGER_JOINTS):
        raise ValueError(f"{urdf_path} lacks some of {_HAND_LINKS} / {_FINGER_JOINTS}")
    return ET.tostring(robot, encoding="unicode")


def object_mass(mesh: trimesh.Trimesh, params: ProtocolParams) -> float:
    """Mass (kg) of ``mesh`` at the protocol's density, clamped to its mass range.

    A mesh that does not enclose a volume is weighed by its convex hull.
    """
    volume = abs(float(mesh.volume)) if mesh.is_volume else float(mesh.convex_hull.volume)
    return float(np.clip(params.density * volume, params.mass_min, params.mass_max))


def object_inertial(mesh: trimesh.Trimesh, mass: float) -> tuple[np.ndarray, np.ndarray]:
    """The object's inertial frame T_object_com (4, 4) — centre of mass, principal axes (a
    right-handed frame) — and its principal moments (3,) at ``mass``.

    Taken from the mesh (its convex hull if it encloses no volume): Bullet would take a
    compound's inertia from its bounding box.
    """
    solid = mesh if mesh.is_volume else mesh.convex_hull
    inertia = np.asarray(solid.moment_inertia) * (mass / float(solid.mass))
    principal, axes = np.linalg.eigh(inertia)
    if np.linalg.det(axes) < 0:
        axes[:, 0] *= -1.0
    T_object_com = np.eye(4)
    T_object_com[:3, :3] = axes
    T_object_com[:3, 3] = solid.center_mass
    return T_object_com, principal


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence C-level stdout, where V-HACD prints its progress."""
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(devnull)
        os.close(saved)


def _vhacd(mesh: trimesh.Trimesh, cache_dir: Path | None, resolution: int) -> list[trimesh.Trimesh]:
    """PyBullet's V-HACD decomposition of ``mesh`` into convex hulls, cached by the mesh's hash."""
    import pybullet as p
    import trimesh

    digest = hashlib.sha1(
        np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes()
        + np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes()
        + str(resolution).encode()
    ).hexdigest()
    with tempfile.TemporaryDirectory() as scratch:
        out_dir = Path(cache_dir) if cache_dir is not None else Path(scratch)
        out_dir.mkdir(parents=True, exist_ok=True)
        out_path = out_dir / f"vhacd_{digest}.obj"
        if not out_path.exists():
            in_path = Path(scratch) / "in.obj"
            mesh.export(in_path)
            tmp_out = out_dir / f"vhacd_{digest}.{os.getpid()}.tmp.obj"
            client = p.connect(p.DIRECT)
            try:
                with _quiet_stdout():
                    p.vhacd(
                        str(in_path),
                        str(tmp_out),
                        str(Path(scratch) / "vhacd.log"),
                        resolution=resolution,
                        physicsClientId=client,
                    )
            finally:
                p.disconnect(client)
            tmp_out.replace(out_path)  # atomic, for workers sharing a cache
        # Unmerged vertices keep touching hulls apart, so each component is one hull.
        decomposed = trimesh.load(out_path, force="mesh", process=False)
    return [part.convex_hull for part in decomposed.split(only_watertight=False)]


def convex_parts(
    mesh: trimesh.Trimesh, cache_dir: Path | None = None, resolution: int = 1_000_000
) -> list[trimesh.Trimesh]:
    """Convex pieces whose union is the collision shape of ``mesh``.

    A dynamic PyBullet body collides as the convex hull of each mesh it is given, so a cup given
    whole would have its opening filled. Each connected component of ``mesh`` that is convex (a
    primitive, a convex blob of pybullet_data's ``random_urdfs`` objects) is kept as it is; each
    other one goes through PyBullet's V-HACD at ``resolution`` voxels (PyBullet's default),
    which thickens thin walls: on a cup with 3 mm walls the hulls stick out of the surface by
    1.1 mm (95th percentile) after ~18 s of one core, at 10⁵ voxels by 3.8 mm after ~1.3 s.
    V-HACD results are cached in ``cache_dir`` (when given) under the component's hash.
    """
    parts: list[trimesh.Trimesh] = []
    for component in mesh.split(only_watertight=False):
        if component.is_convex:
            parts.append(component)
        else:
            parts.extend(_vhacd(component, cache_dir, resolution))
    return parts


def parts_to_obj(parts: Sequence[trimesh.Trimesh]) -> str:
    """Wavefront OBJ text with one named object per part."""
    lines: list[str] = []
    offset = 1  # OBJ indexes all vertices of the file from 1
    for i, part in enumerate(parts):
        lines.append(f"o part_{i}")
        lines.extend(f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in np.asarray(part.vertices))
        lines.extend(f"f {a} {b} {c}" for a, b, c in np.asarray(part.faces) + offset)
        offset += len(part.vertices)
    return "\n".join(lines) + "\n"


def matrices_to_quaternions(R: np.ndarray) -> list[list[float]]:
    """Rotation matrices (K, 3, 3) to K PyBullet (x, y, z, w) quaternions."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat().tolist()


def _check_pose(T_obj_hand: np.ndarray) -> np.ndarray:
    """``T_obj_hand`` as a float (4, 4) rigid transform, or ValueError."""
    T = np.asarray(T_obj_hand, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"a grasp pose must have shape (4, 4), got {T.shape}")
    R = T[:3, :3]
    if not (
        np.allclose(R.T @ R, np.eye(3), atol=1e-6)
        and np.linalg.det(R) > 0
        and np.allclose(T[3], [0, 0, 0, 1])
    ):
        raise ValueError("a grasp pose must be a rigid transform (rotation, translation, 0001)")
    return T


def lift_shake_trajectory(
    T_obj_hand: np.ndarray, params: ProtocolParams, rng: np.random.Generator
) -> np.ndarray:
    """Hand target poses (K, 4, 4), one per step, after the fingers closed at ``T_obj_hand``.

    A cosine-profiled retreat along -approach, then, under a Hann envelope (the hand starts and
    ends at rest), linear shakes along the approach axis and a random palm-plane direction and
    rotational shakes about the finger and approach axes through the grasp centre, then a hold.
    """
    from scipy.spatial.transform import Rotation

    T = _check_pose(T_obj_hand)
    pp = params
    R = T[:3, :3]
    approach = R[:, 2]
    n_lift, n_shake, n_hold = (pp.steps(d) for d in (pp.lift_time, pp.shake_time, pp.hold_time))

    s = 0.5 * (1.0 - np.cos(np.pi * np.arange(1, n_lift + 1) / n_lift))
    lift = np.repeat(T[None], n_lift, axis=0)
    lift[:, :3, 3] = T[:3, 3] - s[:, None] * pp.lift_height * approach
    lifted = lift[-1]

    angle = rng.uniform(0.0, 2.0 * np.pi)
    lateral = R[:, 0] * np.cos(angle) + R[:, 1] * np.sin(angle)
    phases = rng.uniform(0.0, 2.0 * np.pi, size=4)
    t = np.arange(1, n_shake + 1) * pp.time_step
    envelope = np.sin(np.pi * t / pp.shake_time) ** 2
    waves = envelope[:, None] * np.sin(2.0 * np.pi * pp.shake_frequency * t[:, None] + phases)
    linear = pp.shake_linear * (waves[:, :1] * approach + waves[:, 1:2] * lateral)
    rotvec = pp.shake_angular * (waves[:, 2:3] * R[:, 1] + waves[:, 3:4] * approach)
    dR = Rotation.from_rotvec(rotvec).as_matrix()  # world-frame turns about the grasp centre
    centre = lifted[:3, 3] + gripper.GRASP_CENTRE_Z * approach
    shake = np.repeat(lifted[None], n_shake, axis=0)
    shake[:, :3, :3] = dR @ R
    shake[:, :3, 3] = centre + linear - dR @ (gripper.GRASP_CENTRE_Z * approach)

    hold = np.repeat(lifted[None], n_hold, axis=0)
    return np.concatenate([lift, shake, hold])


class GraspPhysics:
    """One PyBullet DIRECT client that labels grasps on one object at a time.

    Open it as a context manager, one per process (each holds its own client)::

        with GraspPhysics() as sim:
            sim.load_object(mesh)
            labels = sim.evaluate(T_obj_hand, seed=0)
    """

    def __init__(self, params: ProtocolParams | None = None) -> None:
        self.params = params if params is not None else ProtocolParams()
        self._client: int | None = None
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        self._hand = -1
        self._fingers = (-1, -1)
        self._hold = -1
        self._T_hand_com = np.eye(4)
        self._object = -1
        self._T_object_com = np.eye(4)
        self._n_loaded = 0
        self._clean_state = -1

    def __enter__(self) -> GraspPhysics:
        import pybullet as p

        self._tmp = tempfile.TemporaryDirectory(prefix="gdn_physics_")
        (Path(self._tmp.name) / "panda_hand.urdf").write_text(hand_urdf_text())
        self._client = p.connect(p.DIRECT)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        import pybullet as p

        if self._client is not None:
            p.disconnect(self._client)
            self._client = None
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
        self._object = -1

    @property
    def client(self) -> int:
        """The PyBullet client id."""
        if self._client is None:
            raise RuntimeError("GraspPhysics is not open: use it as a context manager")
        return self._client

    def _reset_world(self) -> None:
        """An empty world holding only the hand, with its fixed constraint."""
        import pybullet as p

        cid = self.client
        pp = self.params
        assert self._tmp is not None
        # A fresh world per object: PyBullet cannot free a collision shape once a body used it.
        p.resetSimulation(physicsClientId=cid)
        p.setPhysicsEngineParameter(
            fixedTimeStep=pp.time_step,
            numSolverIterations=pp.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=cid,
        )
        urdf = Path(self._tmp.name) / "panda_hand.urdf"
        self._hand = p.loadURDF(str(urdf), basePosition=_PARK_POSITION, physicsClientId=cid)
        names = {
            p.getJointInfo(self._hand, j, physicsClientId=cid)[1].decode(): j
            for j in range(p.getNumJoints(self._hand, physicsClientId=cid))
        }
        self._fingers = (names[_FINGER_JOINTS[0]], names[_FINGER_JOINTS[1]])
        # PyBullet poses a base by its inertial frame, not by its link frame.
        com_position, com_orientation = p.getDynamicsInfo(self._hand, -1, physicsClientId=cid)[3:5]
        self._T_hand_com = position_quaternion_to_matrix(com_position, com_orientation)
        self._hold = p.createConstraint(
            parentBodyUniqueId=self._hand,
            parentLinkIndex=-1,
            childBodyUniqueId=-1,
            childLinkIndex=-1,
            jointType=p.JOINT_FIXED,
            jointAxis=[0, 0, 0],
            parentFramePosition=[0, 0, 0],
            childFramePosition=[0, 0, 0],
            physicsClientId=cid,
        )

    def load_object(
        self,
        mesh: trimesh.Trimesh,
        parts: Sequence[trimesh.Trimesh] | None = None,
        mass: float | None = None,
        friction: float | None = None,
    ) -> None:
        """Make ``mesh`` the object, its frame the world frame, at rest.

        ``parts``: convex pieces forming its collision shape (default :func:`convex_parts`).
        ``mass`` defaults to :func:`object_mass`, ``friction`` to the protocol's.
        """
        import pybullet as p

        cid = self.client
        pp = self.params
        assert self._tmp is not None
        if parts is None:
            parts = convex_parts(mesh)
        if not parts:
            raise ValueError("an object needs at least one convex part")
        mass = object_mass(mesh, pp) if mass is None else float(mass)
        friction = pp.friction if friction is None else float(friction)
        self._object = -1
        self._reset_world()
        # One OBJ with an object per part: PyBullet makes a compound of their convex hulls.
        obj_path = Path(self._tmp.name) / f"object_{self._n_loaded}.obj"
        self._n_loaded += 1
        obj_path.write_text(parts_to_obj(parts))
        shape = p.createCollisionShape(p.GEOM_MESH, fileName=str(obj_path), physicsClientId=cid)
        obj_path.unlink()  # read once; a new name per object keeps PyBullet's mesh cache honest
        self._T_object_com, principal = object_inertial(mesh, mass)
        axes = self._T_object_com[:3, :3]
        self._object = p.createMultiBody(
            baseMass=mass,
            baseCollisionShapeIndex=shape,
            baseInertialFramePosition=self._T_object_com[:3, 3].tolist(),
            baseInertialFrameOrientation=matrices_to_quaternions(axes[None])[0],
            physicsClientId=cid,
        )
        p.changeDynamics(
            self._object,
            -1,
            lateralFriction=friction,
            localInertiaDiagonal=np.maximum(principal, 1e-9).tolist(),
            linearDamping=0.0,
            angularDamping=0.0,
            physicsClientId=cid,
        )
        self._park_hand()
        self._clean_state = p.saveState(physicsClientId=cid)

    def _park_hand(self) -> None:
        """Hand far away, open and at rest, gravity off: the state every grasp starts from."""
        import pybullet as p

        cid = self.client
        park = np.eye(4)
        park[:3, 3] = _PARK_POSITION
        T_com = park @ self._T_hand_com
        quaternion = matrices_to_quaternions(T_com[None, :3, :3])[0]
        p.resetBasePositionAndOrientation(
            self._hand, T_com[:3, 3].tolist(), quaternion, physicsClientId=cid
        )
        p.resetBaseVelocity(self._hand, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        for j in self._fingers:
            p.resetJointState(self._hand, j, gripper.MAX_FINGER_TRAVEL, 0.0, physicsClientId=cid)
        self._hold_at(T_com[:3, 3], quaternion)
        p.setGravity(0, 0, 0, physicsClientId=cid)
        p.performCollisionDetection(physicsClientId=cid)

    def _hold_at(self, position: Sequence[float], quaternion: Sequence[float]) -> None:
        """Move the hand's constraint target (its inertial frame) to this pose."""
        import pybullet as p

        p.changeConstraint(
            self._hold,
            jointChildPivot=list(position),
            jointChildFrameOrientation=list(quaternion),
            maxForce=self.params.hold_force,
            physicsClientId=self.client,
        )

    def _object_com(self) -> np.ndarray:
        import pybullet as p

        position = p.getBasePositionAndOrientation(self._object, physicsClientId=self.client)[0]
        return np.asarray(position)

    def object_pose(self) -> np.ndarray:
        """Current pose (4, 4) of the object frame in the world (identity before a grasp)."""
        import pybullet as p

        if self._object < 0:
            raise RuntimeError("load_object() first")
        com = p.getBasePositionAndOrientation(self._object, physicsClientId=self.client)
        return position_quaternion_to_matrix(*com) @ np.linalg.inv(self._T_object_com)

    def _touches_both_fingers(self) -> bool:
        import pybullet as p

        cid = self.client
        return all(
            p.getContactPoints(self._hand, self._object, link, -1, physicsClientId=cid)
            for link in self._fingers
        )

    def _close_fingers(self) -> bool:
        """Close until both fingers stall or time is up; True if both grip the object."""
        import pybullet as p

        cid = self.client
        pp = self.params
        for j in self._fingers:
            p.setJointMotorControl2(
                self._hand,
                j,
                p.POSITION_CONTROL,
                targetPosition=0.0,
                force=pp.finger_force,
                maxVelocity=pp.finger_speed,
                physicsClientId=cid,
            )
        gap = 2.0 * gripper.MAX_FINGER_TRAVEL
        still_checks = 0
        for k in range(pp.steps(pp.close_time)):
            p.stepSimulation(physicsClientId=cid)
            if k % _CLOSE_CHECK_EVERY != _CLOSE_CHECK_EVERY - 1:
                continue
            (q_left, v_left, *_), (q_right, v_right, *_) = p.getJointStates(
                self._hand, self._fingers, physicsClientId=cid
            )
            gap = q_left + q_right
            if gap < pp.empty_gap:
                return False
            still_checks = (
                still_checks + 1 if max(abs(v_left), abs(v_right)) < pp.stall_speed else 0
            )
            if still_checks == 2:
                break
        return gap >= pp.empty_gap and self._touches_both_fingers()

    def evaluate_one(self, T_obj_hand: np.ndarray, seed: int | Sequence[int]) -> Outcome:
        """Simulate one grasp and say how it ended.

        ``T_obj_hand`` (4, 4) maps hand-frame points to the object frame; ``seed`` (anything
        ``np.random.default_rng`` takes) draws the shake.
        """
        import pybullet as p

        if self._object < 0:
            raise RuntimeError("load_object() first")
        T = _check_pose(T_obj_hand)
        cid = self.client
        pp = self.params
        # restoreState restores the bodies but not gravity, motors, constraints or contact
        # caches; detecting collisions with the hand parked drops the last grasp's contacts.
        p.restoreState(self._clean_state, physicsClientId=cid)
        p.performCollisionDetection(physicsClientId=cid)
        p.setGravity(0, 0, 0, physicsClientId=cid)
        T_com = T @ self._T_hand_com
        quaternion = matrices_to_quaternions(T_com[None, :3, :3])[0]
        p.resetBasePositionAndOrientation(
            self._hand, T_com[:3, 3].tolist(), quaternion, physicsClientId=cid
        )
        self._hold_at(T_com[:3, 3], quaternion)
        p.performCollisionDetection(physicsClientId=cid)
        closest = p.getClosestPoints(self._hand, self._object, 0.0, physicsClientId=cid)
        if any(point[8] < -pp.penetration_tol for point in closest):
            return Outcome.COLLISION
        if not self._close_fingers():
            return Outcome.EMPTY

        targets = lift_shake_trajectory(T, pp, np.random.default_rng(seed)) @ self._T_hand_com
        quaternions = matrices_to_quaternions(targets[:, :3, :3])
        p.setGravity(*(pp.gravity * T[:3, 2]).tolist(), physicsClientId=cid)
        # Where the grasped object's centre of mass sits in the hand's inertial frame.
        com_in_hand = np.linalg.inv(T_com) @ np.append(self._object_com(), 1.0)
        for k in range(len(targets)):
            self._hold_at(targets[k, :3, 3], quaternions[k])
            p.stepSimulation(physicsClientId=cid)
            if k % _DROP_CHECK_EVERY == _DROP_CHECK_EVERY - 1:
                drift = np.linalg.norm(self._object_com() - (targets[k] @ com_in_hand)[:3])
                if drift > pp.drop_distance:
                    return Outcome.DROPPED
        return Outcome.SUCCESS if self._touches_both_fingers() else Outcome.DROPPED

    def evaluate_outcomes(
        self, T_obj_hand: np.ndarray, seed: int, first_index: int = 0
    ) -> np.ndarray:
        """Outcomes (N,) int8 (:class:`Outcome` values) of the grasps ``T_obj_hand`` (N, 4, 4).

        Grasp ``i`` draws its shake from the seed ``(seed, first_index + i)``: a batch split
        across workers, each passing its slice's ``first_index``, gets the labels of one call.
        """
        T = np.asarray(T_obj_hand, dtype=np.float64)
        if T.ndim != 3 or T.shape[1:] != (4, 4):
            raise ValueError(f"grasp poses must have shape (N, 4, 4), got {T.shape}")
        outcomes = [self.evaluate_one(T[i], (seed, first_index + i)) for i in range(len(T))]
        return np.array(outcomes, dtype=np.int8)

    def evaluate(self, T_obj_hand: np.ndarray, seed: int, first_index: int = 0) -> np.ndarray:
        """Success labels (N,) bool of the grasps ``T_obj_hand`` (N, 4, 4), as evaluate_outcomes."""
        return self.evaluate_outcomes(T_obj_hand, seed, first_index) == Outcome.SUCCESS


def label_grasps(
    mesh: trimesh.Trimesh,
    T_obj_hand: np.ndarray,
    seed: int,
    parts: Sequence[trimesh.Trimesh] | None = None,
    params: ProtocolParams | None = None,
    first_index: int = 0,
) -> np.ndarray:
    """Outcomes (N,) int8 of grasps ``T_obj_hand`` (N, 4, 4) on ``mesh``, in a client of its own.

    Takes and returns only picklable values, for a multiprocessing pool's workers.
    """
    with GraspPhysics(params) as sim:
        sim.load_object(mesh, parts)
        return sim.evaluate_outcomes(T_obj_hand, seed, first_index)
