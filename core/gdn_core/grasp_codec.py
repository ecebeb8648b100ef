"""How a grasp pose is laid out as a network vector: written once, for training and the service.

Poses are `T_model_hand` (`gdn_core.frames.model_frame_from_points`: the camera rolled upright,
origin at the cloud's mean). Translations (and the cloud's points) are divided by the model's
`translation_scale` (its metadata) so they fall in [−1, 1].

Layouts, by the model's `rotation` metadata:
- "rotmat" (GDN): input [R flattened row-major (9), t / scale (3)] (N, 12); the diffusion state
  itself is (t / scale, R) and the network predicts ε = [ε_t, ε_R] (N, 6);
- "sixd" (GDN-Euclidean, CVAE): [t / scale (3), 6D rotation (6)] (N, 9), Zhou et al.'s columns.
"""

from __future__ import annotations

import numpy as np

from gdn_core.so3 import rotmat_to_sixd, sixd_to_rotmat

ROTATIONS = ("rotmat", "sixd")


def pose_to_rotmat_input(t_normalised: np.ndarray, R: np.ndarray) -> np.ndarray:
    """GDN's input: (N, 3), (N, 3, 3) → (N, 12) = [R flat, t]."""
    if t_normalised.ndim != 2 or t_normalised.shape[1] != 3 or R.shape != (len(t_normalised), 3, 3):
        raise ValueError(f"expected t (N, 3) and R (N, 3, 3), got {t_normalised.shape}, {R.shape}")
    return np.concatenate([R.reshape(len(R), 9), t_normalised], axis=1)


def pose_to_sixd_vector(t_normalised: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The baselines' vector: (N, 3), (N, 3, 3) → (N, 9) = [t, 6D]."""
    if t_normalised.ndim != 2 or t_normalised.shape[1] != 3 or R.shape != (len(t_normalised), 3, 3):
        raise ValueError(f"expected t (N, 3) and R (N, 3, 3), got {t_normalised.shape}, {R.shape}")
    return np.concatenate([t_normalised, rotmat_to_sixd(R)], axis=1)


def sixd_vector_to_pose(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 9) = [t, 6D] → t (N, 3), R (N, 3, 3) by Gram–Schmidt."""
    if x.ndim != 2 or x.shape[1] != 9:
        raise ValueError(f"x must have shape (N, 9), got {x.shape}")
    return x[:, :3], sixd_to_rotmat(x[:, 3:])
