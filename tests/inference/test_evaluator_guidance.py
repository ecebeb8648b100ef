"""The learned evaluator's guidance inside the sampler (`EvaluatorGuidance`, issue 32's lever 3)
on the shipped model and the committed mug view: one step climbs the evaluator's log P(success)
(a sign or frame error would lower it), it moves doubtful grasps more than trusted ones, it runs
only where asked, and a model without an evaluator refuses it naming the field."""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from gdn_core import pose_refine
from gdn_core.logistic import sigmoid
from gdn_core.model_metadata import EVALUATOR_FILE
from gdn_inference.model import GraspModel
from gdn_inference.sampling import (
    EvaluatorGuidance,
    GuidanceSettings,
    ModelView,
    SamplerSettings,
    _TimedGuide,
    sample_grasps,
)
from gdn_inference.select import Observation, SelectionSettings, frame_view
from gdn_service.settings import DEFAULT_MODEL_DIR

GOLDEN = Path(__file__).resolve().parents[1] / "fixtures" / "golden_pipeline.npz"
SERVICE = SamplerSettings("ddim", eta=1.0, temperature=0.5, guidance=GuidanceSettings(2, 3))


@pytest.fixture(scope="module")
def model() -> GraspModel:
    return GraspModel(DEFAULT_MODEL_DIR)


@pytest.fixture(scope="module")
def view(model) -> ModelView:
    """The mug as the service frames it, its table (the cloud's lowest point) included."""
    with np.load(GOLDEN) as z:
        observation = Observation(z["points_camera"].astype(np.float64), z["T_base_camera"])
    framed = frame_view(model, observation, SelectionSettings(48, SERVICE))
    assert framed.plane_model is not None
    return ModelView.encode(model, framed.points_model, framed.plane_model)


@pytest.fixture(scope="module")
def grasps(model, view) -> np.ndarray:
    """(48, 4, 4) the service's samples of the view, the starting poses of the steps below."""
    samples = sample_grasps(model, view, 48, SERVICE, np.random.default_rng(0))
    return samples.T_model_hand


def _log_p(model, view, T):
    e = model.evaluator
    return np.log(sigmoid(e.a * e.logits(T, view.points, view.z_p, view.table) + e.b))


def test_one_step_climbs_the_evaluators_log_probability(model, view, grasps):
    small = EvaluatorGuidance(max_translation=0.001, max_rotation=math.radians(1.0))
    guide = _TimedGuide(model, view, GuidanceSettings(0, 0, evaluator=small))
    moved = guide._up_the_evaluator(grasps, small)
    before, after = _log_p(model, view, grasps), _log_p(model, view, moved)
    # a first-order step up a rough function: most grasps and the mean climb
    assert after.mean() > before.mean()
    assert (after > before).mean() >= 0.7
    # within the trust region: the grasp centre moves at most max_translation
    centre = lambda T: T[:, :3, 3] + 0.105 * T[:, :3, 2]  # noqa: E731
    assert np.linalg.norm(centre(moved) - centre(grasps), axis=1).max() <= 0.001 + 1e-9


def test_doubtful_grasps_move_further_than_trusted_ones(model, view, grasps):
    e = EvaluatorGuidance()
    moved = _TimedGuide(model, view, GuidanceSettings(0, 0, evaluator=e))._up_the_evaluator(
        grasps, e
    )
    p = np.exp(_log_p(model, view, grasps))
    # the step's size in the trust region's metric is (1 − P) for every grasp with a gradient
    _, grad = e.gradient(
        lambda T: model.evaluator.logits(T, view.points, view.z_p, view.table), grasps
    )
    xi = pose_refine.ascent_step(grad, np.ones(len(grasps)), e.trust_region())
    np.testing.assert_allclose(
        moved, pose_refine.perturb(grasps, xi * (1.0 - p)[:, None]), atol=1e-9
    )


@pytest.mark.parametrize("calls, k, expected", [(1, 3, 1), (3, 3, 3), (5, 3, 5), (20, 3, 13)])
def test_it_guides_the_loops_last_calls(model, view, monkeypatch, calls, k, expected):
    """One evaluator call per guided step, at the loop's last `calls` of its 10 + K calls."""
    seen = []
    logits = model.evaluator.logits

    def counted(T, *args):
        seen.append(len(T))
        return logits(T, *args)

    monkeypatch.setattr(model.evaluator, "logits", counted)
    guidance = GuidanceSettings(2, k, evaluator=EvaluatorGuidance(calls=calls))
    settings = dataclasses.replace(SERVICE, guidance=guidance)
    guided = sample_grasps(model, view, 16, settings, np.random.default_rng(1))
    assert seen == [7 * 16] * expected  # forward differences: 6 copies of each grasp
    monkeypatch.undo()
    plain = sample_grasps(
        model,
        view,
        16,
        dataclasses.replace(SERVICE, guidance=GuidanceSettings(2, k)),
        np.random.default_rng(1),
    )
    assert not np.allclose(plain.T_model_hand, guided.T_model_hand)
    assert guided.guidance_s > plain.guidance_s


def test_forward_differences_take_half_the_rows_and_climb_too(model, view, grasps):
    e = EvaluatorGuidance(
        differences="forward", max_translation=0.001, max_rotation=math.radians(1.0)
    )
    rows = []

    def logits(T):
        rows.append(len(T))
        return model.evaluator.logits(T, view.points, view.z_p, view.table)

    _, forward = e.gradient(logits, grasps)
    _, central = dataclasses.replace(e, differences="central").gradient(logits, grasps)
    assert rows == [7 * len(grasps), 13 * len(grasps)]
    # the same direction, to first order in h: most gradients point the same way
    cosine = np.sum(forward * central, 1) / (
        np.linalg.norm(forward, axis=1) * np.linalg.norm(central, axis=1)
    )
    assert np.median(cosine) > 0.8
    moved = _TimedGuide(model, view, GuidanceSettings(0, 0, evaluator=e))._up_the_evaluator(
        grasps, e
    )
    assert _log_p(model, view, moved).mean() > _log_p(model, view, grasps).mean()


def test_a_model_without_an_evaluator_refuses_it(tmp_path):
    folder = tmp_path / "no-evaluator"
    shutil.copytree(DEFAULT_MODEL_DIR, folder, ignore=shutil.ignore_patterns(EVALUATOR_FILE))
    bare = GraspModel(folder)
    points = np.random.default_rng(0).normal(scale=0.03, size=(bare.num_points, 3))
    view = ModelView.encode(bare, points[: bare.num_points - bare.table_points])
    settings = dataclasses.replace(
        SERVICE, guidance=dataclasses.replace(SERVICE.guidance, evaluator=EvaluatorGuidance())
    )
    with pytest.raises(ValueError, match=r"guidance\.evaluator_steps"):
        sample_grasps(bare, view, 4, settings, np.random.default_rng(0))


@pytest.mark.parametrize(
    "bad",
    [{"calls": 0}, {"max_translation": 0.0}, {"fd_rotation": float("nan")}, {"differences": "x"}],
)
def test_bad_settings_are_refused(bad):
    with pytest.raises(ValueError):
        EvaluatorGuidance(**bad)
