"""The learned evaluator in the service: the default ranking when the model folder holds one,
its scores probabilities, `ranking` and `min_score` in the request, reported by /v1/model, and a
422 naming `ranking` when a model without one is asked for it."""

from __future__ import annotations

from pathlib import Path

import httpx
import numpy as np
import pytest

from gdn_service.pipeline import GraspPipeline
from gdn_service.schemas import GraspRequest
from gdn_service.settings import ServiceSettings
from gdn_service.validate import InputError

GOLDEN = Path(__file__).resolve().parents[1] / "fixtures" / "golden_pipeline.npz"


@pytest.fixture(scope="module")
def view():
    with np.load(GOLDEN) as z:
        return z["points_camera"].astype(np.float64), z["T_base_camera"]


def _request(view, **options) -> dict:
    points, T = view
    return dict(points=points.tolist(), camera_pose=T.tolist(), num_grasps=40, seed=3, **options)


def test_a_model_without_an_evaluator_ranks_by_the_heuristic(model_without_evaluator, view):
    pipeline = GraspPipeline(ServiceSettings(model_dir=model_without_evaluator))
    answer = pipeline.run(GraspRequest(**_request(view)))
    assert answer.ranking == "heuristic" and answer.counts.rejected_score == 0
    assert pipeline.served_metadata()["evaluator"] is None
    with pytest.raises(InputError) as bad:
        pipeline.run(GraspRequest(**_request(view, ranking="evaluator")))
    assert bad.value.field == "ranking" and "no learned evaluator" in bad.value.reason
    # nor can it guide the sampler; asking for no steps is fine
    with pytest.raises(InputError) as bad:
        pipeline.run(GraspRequest(**_request(view, guidance={"evaluator_steps": 2})))
    assert bad.value.field == "guidance.evaluator_steps" and "no" in bad.value.reason
    none = pipeline.run(GraspRequest(**_request(view, guidance={"evaluator_steps": 0})))
    assert [g.pose for g in none.grasps] == [g.pose for g in answer.grasps]


def test_the_evaluator_guides_a_default_request_and_steps_0_turn_it_off(view):
    """The shipped model's default request takes the evaluator's guidance step (its grasps
    differ from those with evaluator_steps 0, the same seed), timed in guidance."""
    pipeline = GraspPipeline(ServiceSettings())
    guided = pipeline.run(GraspRequest(**_request(view)))
    plain = pipeline.run(GraspRequest(**_request(view, guidance={"evaluator_steps": 0})))
    assert [g.pose for g in guided.grasps] != [g.pose for g in plain.grasps]
    assert guided.timings_ms.guidance > plain.timings_ms.guidance
    explicit = pipeline.run(GraspRequest(**_request(view, guidance={"evaluator_steps": 1})))
    assert [g.pose for g in explicit.grasps] == [g.pose for g in guided.grasps]


@pytest.mark.parametrize("min_score", [-0.1, 1.5])
def test_min_score_out_of_range_is_refused(min_score, view):
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="min_score"):
        GraspRequest(**_request(view, min_score=min_score))


@pytest.mark.slow
def test_the_evaluator_ranks_over_http(tiny_evaluator, ready_server, view):
    with ready_server(tiny_evaluator["model"]) as srv:
        model = httpx.get(srv.url + "/v1/model", timeout=10).json()
        record = model["metadata"]["evaluator"]
        assert record["design"] == "both" and set(record["calibration"]) >= {"a", "b"}
        answer = httpx.post(srv.url + "/v1/grasps", json=_request(view), timeout=60).json()
        assert answer["ranking"] == "evaluator"
        scores = [g["score"] for g in answer["grasps"]]
        assert scores == sorted(scores, reverse=True) and all(0 <= s <= 1 for s in scores)
        cut = scores[len(scores) // 2]
        strict = httpx.post(
            srv.url + "/v1/grasps", json=_request(view, min_score=cut, top_k=40), timeout=60
        ).json()
        assert all(g["score"] >= cut for g in strict["grasps"])
        assert strict["counts"]["rejected_score"] > 0
        heuristic = httpx.post(
            srv.url + "/v1/grasps", json=_request(view, ranking="heuristic"), timeout=60
        ).json()
        assert heuristic["ranking"] == "heuristic"
        assert [g["pose"] for g in heuristic["grasps"]] != [g["pose"] for g in answer["grasps"]]
