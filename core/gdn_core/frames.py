"""Rigid transforms and the frame conventions shared by training and the service.

Frames (a transform `T_a_b` maps points expressed in frame b into frame a):
- `base`   the robot base (world) frame; the service answers in it.
- `camera` the depth camera's optical frame (OpenCV: x right, y down, z forward).
- `model`  the frame the network sees: the camera's optical axis as z, the camera rolled
           upright about it (x level, y pointing down as far as it can: `upright_camera_rotation`),
           origin at the mean of the preprocessed (downsampled) cloud. Training and the service
           both build it with `model_frame_from_points`, so a model never sees a frame the service
           does not build; a model's metadata names it (`MODEL_FRAME`).
- `hand`   the `panda_hand` link of pybullet_data's franka_panda/panda.urdf (+z approach,
           fingers along ±y, grasp centre at z = 0.105 m).
- `obj`    an object's mesh frame (dataset only).
"""

from __future__ import annotations

import numpy as np

from gdn_core.so3 import quat_to_rotmat

# The base (world) frame's +z points up, against gravity: the model frame is levelled with it,
# and the table filter measures heights along it (`gdn_inference.filters`).
UP_BASE = np.array([0.0, 0.0, 1.0])
# The frame `model_frame_from_points` builds. A model's metadata records the frame it was trained
# in, and the service refuses a model trained in another (`gdn_inference.model`).
MODEL_FRAME = (
    "upright-camera/1: z the camera's optical axis, x level (⊥ base +z), y = z × x; origin at the "
    "mean of the preprocessed camera-frame cloud; grasps are T_model_hand of panda_hand"
)
# Below this |z × up| (the optical axis within ~0.06° of vertical) no roll is upright.
_VERTICAL_TOLERANCE = 1e-3


def _check_transform(T: np.ndarray, name: str) -> None:
    if T.ndim < 2 or T.shape[-2:] != (4, 4):
        raise ValueError(f"{name} must have shape (..., 4, 4), got {T.shape}")


def invert_rigid(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms, using Rᵀ instead of a general matrix inverse.

    Args:
        T: (..., 4, 4).
    Returns:
        (..., 4, 4).
    """
    T = np.asarray(T)
    _check_transform(T, "T")
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def rt_to_matrix(t: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rigid transforms from translations and rotation matrices.

    Args:
        t: (..., 3) in metres.
        R: (..., 3, 3), the same batch shape.
    Returns:
        (..., 4, 4).
    """
    t, R = np.asarray(t, dtype=np.float64), np.asarray(R, dtype=np.float64)
    if t.shape[-1:] != (3,) or R.shape[-2:] != (3, 3) or t.shape[:-1] != R.shape[:-2]:
        raise ValueError(f"t must be (..., 3) and R (..., 3, 3) alike, got {t.shape}, {R.shape}")
    T = np.zeros((*t.shape[:-1], 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def position_quaternion_to_matrix(position: np.ndarray, quaternion: np.ndarray) -> np.ndarray:
    """Rigid transforms from positions and [x, y, z, w] quaternions (PyBullet's pose form).

    Args:
        position: (..., 3) in metres.
        quaternion: (..., 4), normalised here.
    Returns:
        (..., 4, 4).
    """
    return rt_to_matrix(position, quat_to_rotmat(np.asarray(quaternion, dtype=np.float64)))


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Points from frame b to frame a.

    Args:
        T_a_b: (4, 4).
        points_b: (n, 3).
    Returns:
        (n, 3) points in frame a.
    """
    T_a_b = np.asarray(T_a_b)
    points_b = np.asarray(points_b)
    if T_a_b.shape != (4, 4):
        raise ValueError(f"T_a_b must have shape (4, 4), got {T_a_b.shape}")
    if points_b.ndim != 2 or points_b.shape[1] != 3:
        raise ValueError(f"points_b must have shape (n, 3), got {points_b.shape}")
    return points_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def roll_about_optical_axis(angle: float) -> np.ndarray:
    """T_frame_rolled (4, 4): a rotation by `angle` (radians) about z, the optical axis of the
    camera frame and of the model frame. A camera rolled by `angle` sees the points p_camera as
    T_camera_rolled⁻¹ · p_camera."""
    c, s = np.cos(angle), np.sin(angle)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def level_axes(z_base: np.ndarray, up_base: np.ndarray = UP_BASE) -> np.ndarray:
    """R_base_frame (3, 3) of the roll-free frame whose z axis is `z_base`: x = z × up (level),
    y = z × x (pointing down as far as it can), as a camera on a tripod (`gdn_sim.views`).

    Args:
        z_base: (3,) the z axis in the base frame.
        up_base: (3,) unit up direction (default `UP_BASE`).
    Raises:
        ValueError: for a z axis within ~0.06° of up or down, where no roll is level.
    """
    z = np.asarray(z_base, dtype=np.float64)
    if z.shape != (3,) or not np.linalg.norm(z) > 0.0:
        raise ValueError(f"z_base must be a non-zero vector of shape (3,), got {z.shape}")
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up_base, dtype=np.float64))
    if np.linalg.norm(x) < _VERTICAL_TOLERANCE:
        raise ValueError("the z axis is parallel to up: no roll of it is level")
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def upright_camera_rotation(T_base_camera: np.ndarray) -> np.ndarray:
    """R_camera_upright (3, 3): the camera rolled about its optical axis until it is upright.

    The dataset's cameras are upright (`gdn_sim.views`), so a model trained on their views sees
    the same frame from a camera at any roll: a wrist camera, or one mounted on its side. A camera
    looking straight up or down has no upright roll and keeps its own (identity).

    Args:
        T_base_camera: (4, 4) the camera's pose in the base frame (+z up, `UP_BASE`).
    """
    T_base_camera = np.asarray(T_base_camera, dtype=np.float64)
    _check_transform(T_base_camera, "T_base_camera")
    R_base_camera = T_base_camera[:3, :3]
    if np.linalg.norm(np.cross(R_base_camera[:, 2], UP_BASE)) < _VERTICAL_TOLERANCE:
        return np.eye(3)
    return R_base_camera.T @ level_axes(R_base_camera[:, 2])


def model_frame_from_points(points_camera: np.ndarray, T_base_camera: np.ndarray) -> np.ndarray:
    """T_camera_model: the camera rolled upright (`upright_camera_rotation`), origin at the mean of
    the given points (`MODEL_FRAME`).

    Args:
        points_camera: (n, 3) the preprocessed cloud in the camera frame.
        T_base_camera: (4, 4) the camera's pose in the base (world) frame, +z up.
    Returns:
        (4, 4).
    """
    points_camera = np.asarray(points_camera)
    if points_camera.ndim != 2 or points_camera.shape[1] != 3 or len(points_camera) == 0:
        raise ValueError(f"points_camera must have shape (n ≥ 1, 3), got {points_camera.shape}")
    T = np.eye(4)
    T[:3, :3] = upright_camera_rotation(T_base_camera)
    T[:3, 3] = points_camera.mean(axis=0)
    return T


def points_camera_to_model(
    points_camera: np.ndarray, T_base_camera: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The preprocessed cloud in the model frame, the frame every model sees.

    Args:
        points_camera: (n, 3) the preprocessed cloud in the camera frame.
        T_base_camera: (4, 4) the camera's pose in the base (world) frame, +z up.
    Returns:
        points_model (n, 3) and T_camera_model (4, 4) (`model_frame_from_points`).
    """
    T_camera_model = model_frame_from_points(points_camera, T_base_camera)
    return transform_points(invert_rigid(T_camera_model), points_camera), T_camera_model


def rigidity_error(T: np.ndarray) -> tuple[float, float]:
    """How far a 4×4 is from a rigid transform: (max |RᵀR − I|, |det R − 1|), bottom row aside."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T must have shape (4, 4), got {T.shape}")
    R = T[:3, :3]
    return float(np.abs(R.T @ R - np.eye(3)).max()), float(abs(np.linalg.det(R) - 1.0))
