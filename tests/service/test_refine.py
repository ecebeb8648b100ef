"""`refine_steps` over real HTTP and gRPC (`gdn serve` on the shipped model, the committed mug
view): refined grasps still pass the table and collision filters, and for the same seed every
returned score is at least the unrefined one of the same rank (a step is taken only when it
raises the evaluator's score, and the same samples are ranked); counts.refined and
timings_ms.refine report it; out-of-range values, the heuristic's ranking and a model without an
evaluator are 422s naming refine_steps; the default (0) is the golden fixture's (test_golden)."""

from __future__ import annotations

import math

import grpc
import httpx
import numpy as np
import pytest

from gdn_core import frames
from gdn_core.table import TABLE_MARGIN, TablePlane
from gdn_inference import filters
from gdn_inference.model import GraspModel
from gdn_service import grpc_convert
from gdn_service.local import LocalServer
from gdn_service.pipeline import GraspPipeline
from gdn_service.schemas import GraspRequest
from gdn_service.settings import ServiceSettings
from gdn_service.validate import InputError

MAX_STEPS = 3  # the server's GDN_MAX_REFINE_STEPS


@pytest.fixture(scope="module")
def server(shipped_model, tmp_path_factory):
    log = tmp_path_factory.mktemp("refine") / "serve.log"
    env = {"GDN_MAX_REFINE_STEPS": str(MAX_STEPS)}
    srv = LocalServer(shipped_model, env=env, serve_cli=True, grpc=True, log=log)
    try:
        srv.wait_listening()
        srv.wait_ready()
        srv.channel = grpc.insecure_channel(srv.grpc_target)
        from gdn_service.proto.gdn.v1 import grasp_service_pb2_grpc as pb_grpc

        srv.stub = pb_grpc.GraspServiceStub(srv.channel)
        yield srv
    finally:
        srv.stop()


def _body(view, **options) -> dict:
    points, T = view
    body = dict(points=points.tolist(), camera_pose=T.tolist(), num_grasps=60, top_k=20, seed=4)
    return {**body, **options}


def _post(server, body: dict) -> httpx.Response:
    return httpx.post(server.url + "/v1/grasps", json=body, timeout=120)


def test_refined_grasps_pass_the_filters_and_score_no_lower(server, shipped_model, mug_view):
    plain = _post(server, _body(mug_view))
    refined = _post(server, _body(mug_view, refine_steps=2))
    assert plain.status_code == 200 and refined.status_code == 200, refined.text
    plain, refined = plain.json(), refined.json()
    assert plain["counts"]["refined"] == 0 and plain["timings_ms"]["refine"] == 0.0
    assert refined["counts"]["refined"] > 0 and refined["timings_ms"]["refine"] > 0.0
    # the same samples, the same filters before refinement
    for key in ("sampled", "rejected_table", "rejected_collision", "returned"):
        assert refined["counts"][key] == plain["counts"][key], key
    before = np.array([g["score"] for g in plain["grasps"]])
    after = np.array([g["score"] for g in refined["grasps"]])
    assert (np.diff(after) <= 0).all() and (after <= 1.0).all()
    assert (after >= before).all() and after.mean() > before.mean()
    poses = np.array([g["pose"] for g in refined["grasps"]])
    assert not np.array_equal(poses, np.array([g["pose"] for g in plain["grasps"]]))
    # the service's exact filters on the refined poses: the table (the lowest point of the cloud,
    # as the request leaves it to the service) and the collision filter on its preprocessed cloud
    points_camera, T_base_camera = mug_view
    points_base = frames.transform_points(T_base_camera, points_camera)
    plane = TablePlane.horizontal(filters.estimate_table_height(points_base))
    assert filters.above_table(poses, plane, TABLE_MARGIN).all()
    cloud = GraspModel(shipped_model).preprocess(points_camera)
    assert filters.clear_of_cloud(poses, frames.transform_points(T_base_camera, cloud)).all()
    R = poses[:, :3, :3]
    np.testing.assert_allclose(
        R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9
    )


def test_refinement_over_grpc_is_rests(server, mug_view):
    request = GraspRequest(**_body(mug_view, refine_steps=1, top_k=8))
    assert grpc_convert.request_message(request).refine_steps == 1
    rest = _post(server, request.model_dump(mode="json", exclude_none=True))
    assert rest.status_code == 200, rest.text
    answer = server.stub.GenerateGrasps(grpc_convert.request_message(request), timeout=120)
    assert answer.counts.refined > 0 and answer.timings_ms.refine > 0
    over_grpc = grpc_convert.response_model(answer).model_dump(exclude={"timings_ms"})
    over_rest = rest.json()
    del over_rest["timings_ms"]
    assert over_grpc == over_rest


@pytest.mark.parametrize(
    "options, words",
    [
        ({"refine_steps": -1}, "greater than or equal to 0"),
        ({"refine_steps": 2.5}, "integer"),
        ({"refine_steps": MAX_STEPS + 1}, f"exceeds the maximum {MAX_STEPS}"),
        ({"refine_steps": 1, "ranking": "heuristic"}, "rank by the evaluator"),
    ],
)
def test_bad_refine_steps_are_422s_naming_the_field(server, mug_view, options, words):
    r = _post(server, _body(mug_view, **options))
    assert r.status_code == 422, r.text
    (detail,) = r.json()["details"]
    assert detail["field"] == "refine_steps" and words in detail["reason"], detail


def test_too_many_steps_over_grpc_is_invalid_argument(server, mug_view):
    request = GraspRequest(**_body(mug_view, refine_steps=MAX_STEPS + 1))
    with pytest.raises(grpc.RpcError) as info:
        server.stub.GenerateGrasps(grpc_convert.request_message(request), timeout=60)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert info.value.details().startswith(f"refine_steps: {MAX_STEPS + 1} exceeds the maximum")


def test_the_limit_is_reported_by_v1_model(server):
    limits = httpx.get(server.url + "/v1/model", timeout=10).json()["limits"]
    assert limits["max_refine_steps"] == MAX_STEPS


def test_a_model_without_an_evaluator_refuses_refinement(model_without_evaluator, mug_view):
    pipeline = GraspPipeline(ServiceSettings(model_dir=model_without_evaluator))
    with pytest.raises(InputError) as bad:
        pipeline.run(GraspRequest(**_body(mug_view, refine_steps=1)))
    assert bad.value.field == "refine_steps" and "no learned evaluator" in bad.value.reason


def test_refined_grasps_keep_the_approach_constraint(mug_view):
    pipeline = GraspPipeline(ServiceSettings())
    cone = {"direction": [0.0, 0.0, -1.0], "max_angle_deg": 60.0}
    plain = pipeline.run(GraspRequest(**_body(mug_view, approach_constraint=cone)))
    refined = pipeline.run(
        GraspRequest(**_body(mug_view, approach_constraint=cone, refine_steps=2))
    )
    assert refined.counts.refined > 0
    assert refined.counts.rejected_approach <= plain.counts.rejected_approach
    approach = np.array([g.approach for g in refined.grasps])
    assert (approach @ [0.0, 0.0, -1.0] >= math.cos(math.radians(60.0)) - 1e-12).all()
    assert len(refined.grasps) >= len(plain.grasps)
