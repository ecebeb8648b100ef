"""Grasp refinement: a few steps of ascent on a score of the pose, its gradient from central
finite differences (the learned evaluator, an ONNX graph, has none; `gdn_inference.select` ascends
its log P(success)).

The tangent at a grasp T = (R, t) is ξ = (δc, ω) ∈ R⁶, both in the hand frame (a right
perturbation) and about the grasp centre c = t + GRASP_CENTRE_Z · R e_z, so that moving and turning
are separate: the centre moves by R δc and the orientation turns by Exp(ω),

    R' = R Exp(ω),   c' = c + R δc,   t' = c' − GRASP_CENTRE_Z · R' e_z.

One step, for each grasp:
1. the gradient g = ∂f/∂ξ at ξ = 0 by central differences, (f(ξ = +h e_k) − f(−h e_k)) / 2h
   with h = fd_translation for k < 3 and fd_rotation after: the grasps and their 12 perturbed
   copies (and, on the first step, the grasps themselves) in ONE call of the objective;
2. a trust-region step, steepest ascent in the metric that scales translation by max_translation
   and rotation by max_rotation: ξ = r S² g / |S g|, S = diag(max_t I₃, max_r I₃), so the centre
   moves at most r · max_translation and the hand turns at most r · max_rotation (r ∈ (0, 1],
   starting at 1);
3. the step is accepted only when the moved pose passes `feasible` (the service's exact filters)
   and raises f; otherwise the grasp keeps its pose and r halves for its next try.
The moved poses are scored (with their own stencils, for the next step's gradient) in the next
step's call; the last step's candidates in a call of their own. `steps` steps: steps + 1 calls,
(13 · steps + 1) · n rows at most.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gdn_core import so3
from gdn_core.gripper import GRASP_CENTRE_Z

TANGENT_DIM = 6
STENCIL_SIZE = 2 * TANGENT_DIM  # ± each tangent axis

Objective = Callable[[np.ndarray], np.ndarray]  # (m, 4, 4) poses → (m,) values, higher better
Feasible = Callable[[np.ndarray], np.ndarray]  # (m, 4, 4) poses → (m,) bool


@dataclass(frozen=True)
class RefineSettings:
    """`steps` ascent steps; per step at most `max_translation` (m) of the grasp centre and
    `max_rotation` (rad) about it; central differences of `fd_translation` (m) and
    `fd_rotation` (rad)."""

    steps: int = 0
    max_translation: float = 0.005
    max_rotation: float = math.radians(3.0)
    fd_translation: float = 0.001
    fd_rotation: float = math.radians(0.5)

    def __post_init__(self) -> None:
        if self.steps < 0:
            raise ValueError(f"steps must be ≥ 0, got {self.steps}")
        for name in ("max_translation", "max_rotation", "fd_translation", "fd_rotation"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value}")


@dataclass(frozen=True)
class Refinement:
    """What `refine_poses` did.

    T: (n, 4, 4) the refined poses (the input's where no step was accepted).
    value: (n,) the objective at T. initial: (n,) the objective at the input poses.
    accepted: (n,) int, the steps each grasp took. calls, rows: the objective's calls and the
    poses they evaluated in all.
    """

    T: np.ndarray
    value: np.ndarray
    initial: np.ndarray
    accepted: np.ndarray
    calls: int
    rows: int

    @property
    def moved(self) -> np.ndarray:
        """(n,) bool: grasps that took at least one step."""
        return self.accepted > 0


def _check_poses(T: np.ndarray, name: str = "T_frame_hand") -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"{name} must have shape (n, 4, 4), got {T.shape}")
    return T


def perturb(T_frame_hand: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """Grasps (n, 4, 4) moved by tangent vectors xi (n, 6) = (δc, ω) in the hand frame, about
    the grasp centre (the module's doc) → (n, 4, 4)."""
    T = _check_poses(T_frame_hand)
    xi = np.asarray(xi, dtype=np.float64)
    if xi.shape != (len(T), TANGENT_DIM):
        raise ValueError(f"xi must have shape ({len(T)}, {TANGENT_DIM}), got {xi.shape}")
    R = T[:, :3, :3]
    centre = T[:, :3, 3] + GRASP_CENTRE_Z * R[:, :, 2]
    R_new = R @ so3.rotvec_to_rotmat(xi[:, 3:])
    out = T.copy()
    out[:, :3, :3] = R_new
    out[:, :3, 3] = centre + np.einsum("nij,nj->ni", R, xi[:, :3]) - GRASP_CENTRE_Z * R_new[:, :, 2]
    return out


def stencil(fd_translation: float, fd_rotation: float) -> np.ndarray:
    """(12, 6) the central-difference offsets: +h e_k then −h e_k for k = 0 … 5."""
    h = np.r_[np.full(3, fd_translation), np.full(3, fd_rotation)]
    plus = np.diag(h)
    return np.concatenate([plus, -plus])


def stencil_poses(T_frame_hand: np.ndarray, fd_translation: float, fd_rotation: float):
    """(n, 12, 4, 4) each grasp (n, 4, 4) moved by each offset of `stencil`."""
    T = _check_poses(T_frame_hand)
    offsets = stencil(fd_translation, fd_rotation)
    n = len(T)
    moved = perturb(np.repeat(T, STENCIL_SIZE, axis=0), np.tile(offsets, (n, 1)))
    return moved.reshape(n, STENCIL_SIZE, 4, 4)


def gradient_from_stencil(values: np.ndarray, fd_translation: float, fd_rotation: float):
    """(n, 6) central differences from the objective's values (n, 12) at `stencil_poses`."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2 or values.shape[1] != STENCIL_SIZE:
        raise ValueError(f"values must have shape (n, {STENCIL_SIZE}), got {values.shape}")
    h = np.r_[np.full(3, fd_translation), np.full(3, fd_rotation)]
    return (values[:, :TANGENT_DIM] - values[:, TANGENT_DIM:]) / (2.0 * h)


def _evaluate(objective: Objective, T: np.ndarray) -> np.ndarray:
    values = np.asarray(objective(T), dtype=np.float64)
    if values.shape != (len(T),):
        raise ValueError(f"the objective must return shape ({len(T)},), got {values.shape}")
    return values


def finite_difference_gradient(
    objective: Objective, T_frame_hand: np.ndarray, fd_translation: float, fd_rotation: float
) -> tuple[np.ndarray, np.ndarray]:
    """(f (n,), ∂f/∂ξ (n, 6)) at grasps (n, 4, 4): one call of the objective on the grasps and
    their 12 · n perturbed copies (13 · n poses)."""
    T = _check_poses(T_frame_hand)
    n = len(T)
    moved = stencil_poses(T, fd_translation, fd_rotation).reshape(-1, 4, 4)
    values = _evaluate(objective, np.concatenate([T, moved]))
    grad = gradient_from_stencil(values[n:].reshape(n, STENCIL_SIZE), fd_translation, fd_rotation)
    return values[:n], grad


def forward_difference_gradient(
    objective: Objective, T_frame_hand: np.ndarray, fd_translation: float, fd_rotation: float
) -> tuple[np.ndarray, np.ndarray]:
    """(f (n,), ∂f/∂ξ (n, 6)) at grasps (n, 4, 4) by forward differences, (f(+h e_k) − f) / h:
    one call on the grasps and their 6 · n copies moved along +h e_k (7 · n poses, about half
    of the central differences' cost, first-order accurate in h instead of second)."""
    T = _check_poses(T_frame_hand)
    n = len(T)
    offsets = stencil(fd_translation, fd_rotation)[:TANGENT_DIM]
    moved = perturb(np.repeat(T, TANGENT_DIM, axis=0), np.tile(offsets, (n, 1)))
    values = _evaluate(objective, np.concatenate([T, moved]))
    h = np.diag(offsets)
    grad = (values[n:].reshape(n, TANGENT_DIM) - values[:n, None]) / h
    return values[:n], grad


def ascent_step(grad: np.ndarray, radius: np.ndarray, settings: RefineSettings) -> np.ndarray:
    """(n, 6) the trust region's steepest-ascent steps r S² g / |S g| for gradients (n, 6) and
    radii (n,); zero where the gradient is."""
    grad = np.asarray(grad, dtype=np.float64)
    scale = np.r_[np.full(3, settings.max_translation), np.full(3, settings.max_rotation)]
    scaled = grad * scale
    norm = np.linalg.norm(scaled, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        step = np.where(norm > 0, np.asarray(radius)[:, None] * scaled * scale / norm, 0.0)
    return step


def refine_poses(
    T_frame_hand: np.ndarray,
    objective: Objective,
    settings: RefineSettings,
    feasible: Feasible | None = None,
) -> Refinement:
    """`settings.steps` steps of trust-region ascent on `objective` (the module's doc).

    Args:
        T_frame_hand: (n, 4, 4) grasps, any frame the objective and `feasible` take.
        objective: (m, 4, 4) poses → (m,) values, higher is better (called steps + 1 times).
        feasible: (m, 4, 4) poses → (m,) bool: where a step may land (default anywhere).
    Returns:
        the `Refinement`; a grasp's value never decreases.
    """
    T = _check_poses(T_frame_hand)
    n = len(T)
    if settings.steps == 0 or n == 0:
        zeros = np.zeros(n)
        return Refinement(T.copy(), zeros, zeros, np.zeros(n, int), 0, 0)
    h_t, h_r = settings.fd_translation, settings.fd_rotation
    value, grad = finite_difference_gradient(objective, T, h_t, h_r)
    calls, rows = 1, 13 * n
    initial, best = value.copy(), T.copy()
    radius = np.ones(n)
    accepted = np.zeros(n, dtype=int)
    for step in range(settings.steps):
        xi = ascent_step(grad, radius, settings)
        trying = np.flatnonzero(np.any(xi != 0.0, axis=1))
        candidates = perturb(best[trying], xi[trying])
        if feasible is not None and len(trying):
            ok = np.asarray(feasible(candidates), dtype=bool)
            if ok.shape != (len(trying),):
                raise ValueError(f"feasible must return shape ({len(trying)},), got {ok.shape}")
            radius[trying[~ok]] *= 0.5
            trying, candidates = trying[ok], candidates[ok]
        if not len(trying):
            continue
        last = step == settings.steps - 1
        if last:
            values, grads = _evaluate(objective, candidates), None
            rows += len(trying)
        else:
            values, grads = finite_difference_gradient(objective, candidates, h_t, h_r)
            rows += 13 * len(trying)
        calls += 1
        better = values > value[trying]
        up = trying[better]
        best[up], value[up] = candidates[better], values[better]
        accepted[up] += 1
        if grads is not None:
            grad[up] = grads[better]
        radius[trying[~better]] *= 0.5
    return Refinement(best, value, initial, accepted, calls, rows)
