"""Grasp refinement (`gdn_core.pose_refine`): the tangent's perturbation, the central-difference
gradient against an analytic one for a smooth function of the pose, and ascent that raises a
known score within its trust region, keeps to the feasible poses and never lowers a value."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gdn_core import frames, so3
from gdn_core.gripper import GRASP_CENTRE_Z
from gdn_core.pose_refine import (
    RefineSettings,
    finite_difference_gradient,
    forward_difference_gradient,
    perturb,
    refine_poses,
    stencil_poses,
)

TARGET_CENTRE = np.array([0.02, -0.01, 0.3])
TARGET_R = so3.rotvec_to_rotmat(np.array([0.3, -0.2, 0.5]))
W_ROT = 0.01  # m² per unit of ‖R − R*‖²_F: both terms matter within a few mm and degrees


def _centre(T: np.ndarray) -> np.ndarray:
    return T[:, :3, 3] + GRASP_CENTRE_Z * T[:, :3, 2]


def score(T: np.ndarray) -> np.ndarray:
    """A smooth score of the pose, maximal (0) at the target centre and orientation."""
    dc = _centre(T) - TARGET_CENTRE
    dR = T[:, :3, :3] - TARGET_R
    return -np.einsum("ni,ni->n", dc, dc) - W_ROT * np.einsum("nij,nij->n", dR, dR)


def score_gradient(T: np.ndarray) -> np.ndarray:
    """∂score/∂ξ at ξ = 0, by hand: the centre moves by R δc, the rotation is R Exp(ω).
    −‖c + R δc − c*‖² gives −2 Rᵀ(c − c*); −w ‖R Exp(ω) − R*‖² = −w (6 − 2 tr(R*ᵀ R Exp(ω)))
    gives 2w (M₂₃ − M₃₂, M₃₁ − M₁₃, M₁₂ − M₂₁) with M = R*ᵀ R."""
    R = T[:, :3, :3]
    g_t = -2.0 * np.einsum("nji,nj->ni", R, _centre(T) - TARGET_CENTRE)
    M = TARGET_R.T @ R
    g_r = (
        2.0
        * W_ROT
        * np.stack(
            [M[:, 1, 2] - M[:, 2, 1], M[:, 2, 0] - M[:, 0, 2], M[:, 0, 1] - M[:, 1, 0]], axis=1
        )
    )
    return np.concatenate([g_t, g_r], axis=1)


def _grasps(n: int, seed: int = 0, spread: float = 0.03) -> np.ndarray:
    rng = np.random.default_rng(seed)
    R = TARGET_R @ so3.rotvec_to_rotmat(rng.normal(scale=0.3, size=(n, 3)))
    centre = TARGET_CENTRE + rng.normal(scale=spread, size=(n, 3))
    return frames.rt_to_matrix(centre - GRASP_CENTRE_Z * R[:, :, 2], R)


def test_perturb_moves_the_centre_in_the_hand_frame_and_turns_about_it():
    T = _grasps(5)
    xi = np.zeros((5, 6))
    xi[:, 1] = 0.004  # 4 mm along the closing axis
    moved = perturb(T, xi)
    np.testing.assert_allclose(moved[:, :3, :3], T[:, :3, :3])
    np.testing.assert_allclose(_centre(moved) - _centre(T), 0.004 * T[:, :3, 1], atol=1e-15)
    xi = np.zeros((5, 6))
    xi[:, 5] = math.radians(3.0)  # about the approach axis
    turned = perturb(T, xi)
    np.testing.assert_allclose(_centre(turned), _centre(T), atol=1e-15)
    angle = so3.geodesic_distance(turned[:, :3, :3], T[:, :3, :3])
    np.testing.assert_allclose(angle, math.radians(3.0), rtol=1e-9)
    assert so3.is_rotmat(turned[:, :3, :3]).all()
    np.testing.assert_allclose(turned[:, :3, 2], T[:, :3, 2], atol=1e-15)  # approach kept


def test_finite_differences_match_the_analytic_gradient():
    T = _grasps(20, seed=1)
    calls = []

    def counted(poses):
        calls.append(len(poses))
        return score(poses)

    value, grad = finite_difference_gradient(counted, T, 1e-3, math.radians(0.5))
    assert calls == [13 * 20]  # one call: the grasps and their 12 perturbed copies
    np.testing.assert_allclose(value, score(T))
    expected = score_gradient(T)
    # translation: the score is quadratic in δc, central differences are exact
    np.testing.assert_allclose(grad[:, :3], expected[:, :3], rtol=1e-6, atol=1e-9)
    # rotation: O(h²) of the curvature
    np.testing.assert_allclose(grad[:, 3:], expected[:, 3:], rtol=2e-3, atol=1e-6)
    assert stencil_poses(T, 1e-3, 0.01).shape == (20, 12, 4, 4)


def test_forward_differences_match_the_analytic_gradient_to_first_order():
    T = _grasps(20, seed=1)
    calls = []

    def counted(poses):
        calls.append(len(poses))
        return score(poses)

    h_t, h_r = 1e-4, math.radians(0.05)
    value, grad = forward_difference_gradient(counted, T, h_t, h_r)
    assert calls == [7 * 20]  # one call: the grasps and their 6 copies moved along +h e_k
    np.testing.assert_allclose(value, score(T))
    expected = score_gradient(T)
    # first order: an error of O(h) times the curvature (central differences: O(h²))
    scale = np.abs(expected).max()
    np.testing.assert_allclose(grad, expected, rtol=0, atol=0.01 * scale)
    _, central = finite_difference_gradient(score, T, h_t, h_r)
    assert np.abs(central - expected).max() < np.abs(grad - expected).max()


def test_refinement_raises_a_known_score_within_the_trust_region():
    T = _grasps(30, seed=2)
    settings = RefineSettings(steps=3)
    calls = []

    def counted(poses):
        calls.append(len(poses))
        return score(poses)

    out = refine_poses(T, counted, settings)
    assert len(calls) == 4 and out.calls == 4 and out.rows == sum(calls)
    np.testing.assert_allclose(out.initial, score(T))
    np.testing.assert_allclose(out.value, score(out.T))
    assert (out.value >= out.initial).all()
    assert out.moved.mean() > 0.9 and (out.value[out.moved] > out.initial[out.moved]).all()
    assert (out.value - out.initial).mean() > 0
    # closer to the target: the centre moves at most 3 × 5 mm, the hand turns at most 3 × 3°
    shift = np.linalg.norm(_centre(out.T) - _centre(T), axis=1)
    turn = so3.geodesic_distance(out.T[:, :3, :3], T[:, :3, :3])
    assert shift.max() <= 3 * settings.max_translation + 1e-12
    assert turn.max() <= 3 * settings.max_rotation + 1e-9
    before = np.linalg.norm(_centre(T) - TARGET_CENTRE, axis=1)
    after = np.linalg.norm(_centre(out.T) - TARGET_CENTRE, axis=1)
    assert after.mean() < before.mean()
    assert so3.is_rotmat(out.T[:, :3, :3]).all()
    np.testing.assert_array_equal(out.T[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (30, 1)))


def test_a_step_that_lowers_the_score_is_refused_and_the_radius_halves():
    # the optimum 1 mm away: a full 5 mm step overshoots and lowers the score; the halved
    # steps (2.5 mm, 1.25 mm) overshoot less and are taken once they raise it
    T = _grasps(1, seed=3)
    centre = _centre(T)[0]

    def near(poses):
        return -np.sum((_centre(poses) - (centre + np.array([0.001, 0.0, 0.0]))) ** 2, axis=1)

    out = refine_poses(T, near, RefineSettings(steps=1))
    assert not out.moved.any() and out.value[0] == out.initial[0]
    np.testing.assert_array_equal(out.T, T)
    out = refine_poses(T, near, RefineSettings(steps=4))
    assert out.moved[0] and out.value[0] > out.initial[0]


def test_infeasible_steps_are_not_taken():
    T = _grasps(20, seed=4)

    def above(poses):  # a wall: the grasp centre must stay above the target's height
        return _centre(poses)[:, 2] >= TARGET_CENTRE[2]

    out = refine_poses(T, score, RefineSettings(steps=3), above)
    assert out.moved.any() and (out.value >= out.initial).all()
    assert above(out.T[out.moved]).all()
    walled = refine_poses(T, score, RefineSettings(steps=3), lambda p: np.zeros(len(p), bool))
    assert not walled.moved.any() and walled.calls == 1
    np.testing.assert_array_equal(walled.T, T)


def test_zero_steps_and_no_grasps_call_nothing():
    def boom(poses):
        raise AssertionError("called")

    T = _grasps(3)
    out = refine_poses(T, boom, RefineSettings(steps=0))
    np.testing.assert_array_equal(out.T, T)
    assert out.calls == 0
    empty = refine_poses(np.zeros((0, 4, 4)), boom, RefineSettings(steps=2))
    assert empty.T.shape == (0, 4, 4) and empty.calls == 0


def test_bad_shapes_and_settings_raise():
    T = _grasps(2)
    with pytest.raises(ValueError, match=r"\(n, 4, 4\)"):
        refine_poses(np.eye(4), score, RefineSettings(steps=1))
    with pytest.raises(ValueError, match="xi must have shape"):
        perturb(T, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="objective must return"):
        refine_poses(T, lambda poses: np.zeros((len(poses), 1)), RefineSettings(steps=1))
    with pytest.raises(ValueError, match="feasible must return"):
        refine_poses(T, score, RefineSettings(steps=1), lambda poses: np.ones(1, bool))
    with pytest.raises(ValueError, match="steps"):
        RefineSettings(steps=-1)
    with pytest.raises(ValueError, match="max_translation"):
        RefineSettings(max_translation=0.0)
