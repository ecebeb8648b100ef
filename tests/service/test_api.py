"""API v1 over real HTTP: a uvicorn server on loopback serving the shipped model (models/
gdn-default) with a committed view; only the baseline kinds need the session's tiny exports."""

from __future__ import annotations

import base64
import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np
import pytest

from gdn_core.frames import invert_rigid, transform_points
from gdn_core.so3 import rotvec_to_rotmat


@pytest.fixture(scope="module")
def view(mug_view):
    """A stored view: camera-frame points (2710, 3) and its T_base_camera."""
    return mug_view


@pytest.fixture(scope="module")
def server(shipped_model, start_server):
    # warm-up long enough that the first /readyz polls see 503
    srv = start_server(shipped_model, GDN_WARMUP_RUNS="15", GDN_MAX_BODY_BYTES="2000000")
    try:
        srv.wait_listening()
        srv.readiness = srv.wait_ready()
        yield srv
    finally:
        srv.stop()


def _post(server, body: dict, timeout: float = 60.0) -> httpx.Response:
    return httpx.post(server.url + "/v1/grasps", json=body, timeout=timeout)


def _is_rigid(T: np.ndarray) -> bool:
    R = T[:3, :3]
    return np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.isclose(np.linalg.det(R), 1.0)


def test_readiness_goes_from_503_to_200(server):
    assert server.readiness[0] == 503 and server.readiness[-1] == 200


def test_grasps_are_rigid_sorted_and_counted(server, view):
    points, T = view
    r = _post(
        server,
        {
            "points": points.tolist(),
            "camera_pose": T.tolist(),
            "num_grasps": 40,
            "top_k": 40,
            "seed": 3,
        },
    )
    assert r.status_code == 200, r.text
    body = r.json()
    c = body["counts"]
    assert c["sampled"] == 40
    assert c["sampled"] - c["rejected_table"] - c["rejected_collision"] >= c["returned"]
    assert c["returned"] == len(body["grasps"])
    assert c["cloud_points"] == len(points) and c["removed_detached_points"] == 0
    scores = [g["score"] for g in body["grasps"]]
    assert scores == sorted(scores, reverse=True)
    assert [g["rank"] for g in body["grasps"]] == list(range(1, len(scores) + 1))
    for g in body["grasps"]:
        pose = np.array(g["pose"])
        assert _is_rigid(pose) and np.allclose(pose[:3, 3], g["position"])
        assert 0.0 <= g["score"] <= 1.0
    assert set(body["timings_ms"]) == {
        "clean",
        "preprocess",
        "encode",
        "denoise",
        "guidance",
        "filter",
        "refine",
        "total",
    }


def test_moving_the_camera_on_a_level_plane_moves_every_grasp_rigidly(server, view):
    # a turn about the base's +z and a shift keep "up": the same model frame, moved
    points, T = view
    M = np.eye(4)
    M[:3, :3] = rotvec_to_rotmat(np.array([0.0, 0.0, 0.7]))
    M[:3, 3] = [0.3, -0.2, 0.5]
    common = {
        "points": points.tolist(),
        "num_grasps": 30,
        "top_k": 30,
        "seed": 11,
        "table": {"filter": False},
    }
    a = _post(server, {**common, "camera_pose": T.tolist()}).json()["grasps"]
    b = _post(server, {**common, "camera_pose": (M @ T).tolist()}).json()["grasps"]
    assert len(a) == len(b) > 0
    for ga, gb in zip(a, b, strict=True):
        assert np.allclose(M @ np.array(ga["pose"]), np.array(gb["pose"]), atol=1e-6)


def test_a_camera_rolled_about_its_optical_axis_gets_the_same_grasps(server, view):
    # the model frame is the camera rolled upright: a camera turned on its side (its cloud
    # turned with it) sees the grasps an upright one sees
    points, T = view
    common = {"num_grasps": 30, "top_k": 30, "seed": 11, "table": {"filter": False}}
    a = _post(server, {**common, "points": points.tolist(), "camera_pose": T.tolist()})
    for angle in (np.pi / 2, np.pi, -0.4):
        T_camera_rolled = np.eye(4)
        T_camera_rolled[:3, :3] = rotvec_to_rotmat(np.array([0.0, 0.0, angle]))
        rolled = transform_points(invert_rigid(T_camera_rolled), points)
        b = _post(
            server,
            {**common, "points": rolled.tolist(), "camera_pose": (T @ T_camera_rolled).tolist()},
        )
        poses_a = [g["pose"] for g in a.json()["grasps"]]
        poses_b = [g["pose"] for g in b.json()["grasps"]]
        assert len(poses_a) == len(poses_b) > 0
        np.testing.assert_allclose(poses_b, poses_a, atol=1e-5)


def test_same_seed_same_grasps_and_b64_equals_json(server, view):
    points, T = view
    p32 = points.astype("<f4")
    common = {"camera_pose": T.tolist(), "num_grasps": 20, "seed": 5}
    a = _post(server, {**common, "points": p32.astype(np.float64).tolist()}).json()
    b = _post(server, {**common, "points_b64": base64.b64encode(p32.tobytes()).decode()}).json()
    assert a["grasps"] == b["grasps"]


def test_the_json_is_what_fastapi_would_write_for_the_pipelines_answer(server, view, shipped_model):
    """The route writes the response with pydantic's serialiser, not FastAPI's encoder: the same
    JSON as FastAPI's own path (validate against response_model, jsonable_encoder) gives for the
    same request run in process (but for its timings), as application/json."""
    from fastapi.encoders import jsonable_encoder

    from gdn_service.pipeline import GraspPipeline
    from gdn_service.schemas import GraspRequest, GraspResponse
    from gdn_service.settings import ServiceSettings

    points, T = view
    body = {"points": points.tolist(), "camera_pose": T.tolist(), "num_grasps": 30, "seed": 4}
    body["top_k"] = 30
    answer = _post(server, body)
    assert answer.status_code == 200
    assert answer.headers["content-type"] == "application/json"
    local = GraspPipeline(ServiceSettings(model_dir=shipped_model)).run(GraspRequest(**body))
    expected = json.loads(json.dumps(jsonable_encoder(GraspResponse.model_validate(local))))
    got = answer.json()
    assert got.pop("timings_ms").keys() == expected.pop("timings_ms").keys()
    assert got == expected and len(got["grasps"]) > 10


BAD = [
    ({"points": [[0.0, 0.0, float("nan")]] * 100}, "points", "NaN"),
    ({"points": [[0.1, 0.2, 0.3]] * 100}, "points", "identical"),
    ({"points": [[0.01 * k, 0.0, 0.5] for k in range(100)]}, "points", "collinear"),
    ({"points": [[0.0, 0.0, 0.5], [0.1, 0.0, 0.5]]}, "points", "fewer than"),
    ({"points": [[0.0, 0.0]] * 100}, "points", "[x, y, z]"),
    ({"points_b64": "not base64!"}, "points_b64", "base64"),
    ({"points_b64": base64.b64encode(b"\0" * 13).decode()}, "points_b64", "12 B"),
    ({}, "points", "exactly one"),
    (
        {"camera_pose": [[1, 0, 0, 0], [0, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
        "camera_pose",
        "orthonormal",
    ),
    ({"camera_pose": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, "camera_pose", "4 × 4"),
    ({"num_grasps": 10, "top_k": 11}, "top_k", "exceeds"),
    ({"num_grasps": 5000}, "num_grasps", "maximum"),
    ({"sampler": {"method": "euler"}}, "sampler.method", "ddim"),
    ({"sampler": {"method": "ddpm", "steps": 7}}, "sampler.steps", "DDPM"),
    ({"guidance": {"max_rotation_deg": -1}}, "guidance.max_rotation_deg", "greater"),
    ({"extra_field": 1}, "extra_field", "Extra"),
]


@pytest.mark.parametrize(("patch", "field", "words"), BAD)
def test_bad_input_is_a_4xx_naming_the_field(server, view, patch, field, words):
    body = {"points": view[0].tolist(), **patch}
    if "points_b64" in patch or patch == {}:
        body.pop("points")
    r = httpx.post(
        server.url + "/v1/grasps",
        content=json.dumps(body),
        headers={"content-type": "application/json"},
        timeout=30,
    )
    assert r.status_code == 422, r.text
    details = r.json()["details"]
    assert any(d["field"] == field and words in d["reason"] for d in details), details


def test_malformed_json_and_oversized_bodies(server):
    r = httpx.post(
        server.url + "/v1/grasps",
        content=b"{not json",
        headers={"content-type": "application/json"},
        timeout=10,
    )
    assert r.status_code == 422 and r.json()["error"] == "invalid_request"
    big = b'{"points": [' + b"[0.1, 0.2, 0.3]," * 200_000 + b"[0, 0, 0]]}"
    r = httpx.post(
        server.url + "/v1/grasps",
        content=big,
        headers={"content-type": "application/json"},
        timeout=30,
    )
    assert r.status_code == 413 and r.json()["error"] == "too_large"


def test_everything_filtered_is_200_with_counts(server, view):
    points = view[0]
    # a table 10 m above everything: every grasp reaches it (the cleaning told to keep the
    # cloud, which lies under that table)
    body = {"points": points.tolist(), "num_grasps": 10, "seed": 1, "table": {"height": 10.0}}
    r = _post(server, {**body, "cleaning": {"table": False}})
    assert r.status_code == 200
    assert r.json()["grasps"] == [] and r.json()["counts"]["rejected_table"] == 10
    # with the cleaning on, the whole cloud is that table's: a 422 naming the option
    r = _post(server, body)
    assert r.status_code == 422
    assert r.json()["details"][0]["field"] == "cleaning.table_band"


def test_model_and_metrics_endpoints(server):
    model = httpx.get(server.url + "/v1/model").json()
    assert model["metadata"]["model_kind"] == "gdn" and len(model["model"]["sha256"]) == 64
    assert model["limits"]["max_points"] == 200_000
    # the sessions' execution providers: the setting, and what onnxruntime runs each on
    assert model["limits"]["providers"] == "cpu"
    assert model["limits"]["providers_in_use"]["generator"] == ["CPUExecutionProvider"]
    # the generator's precision: auto, which on a CPU is the shipped folder's int8 twin
    assert model["limits"]["denoiser_precision"] == "auto"
    assert model["limits"]["denoiser_precision_in_use"] == "int8"
    text = httpx.get(server.url + "/metrics").text
    assert 'gdn_requests_total{route="/v1/grasps",status="200"}' in text
    assert "gdn_stage_seconds_bucket" in text and "gdn_in_flight" in text


def test_saturation_answers_503_with_retry_after(shipped_model, view, ready_server):
    with ready_server(shipped_model, GDN_MAX_CONCURRENCY="1") as srv:
        body = {
            "points": view[0].tolist(),
            "num_grasps": 200,
            "sampler": {"method": "ddpm"},
            "seed": 0,
        }
        with ThreadPoolExecutor(6) as pool:
            responses = list(pool.map(lambda _: _post(srv, body), range(6)))
        codes = sorted(r.status_code for r in responses)
        assert 200 in codes and 503 in codes, codes
        busy = next(r for r in responses if r.status_code == 503)
        assert busy.headers["Retry-After"] == "1" and busy.json()["error"] == "busy"


def test_the_response_names_the_sampler_that_ran(server, view):
    """A request that leaves eta and temperature out gets the service's defaults (DDIM(10),
    η = 1, α = 0.5; DDPM: α = 0.75), and the response says so."""
    body = {"points": view[0].tolist(), "num_grasps": 8, "top_k": 2, "seed": 0}
    used = [
        _post(server, {**body, "sampler": sampler}).json()["sampler"]
        for sampler in ({}, {"eta": 0.0, "temperature": 0.3}, {"method": "ddpm"})
    ]
    assert used[0] == {"method": "ddim", "steps": 10, "eta": 1.0, "temperature": 0.5}
    assert used[1] == {"method": "ddim", "steps": 10, "eta": 0.0, "temperature": 0.3}
    assert used[2]["method"] == "ddpm" and used[2]["eta"] is None
    assert used[2]["temperature"] == 0.75 and used[2]["steps"] > 10
    # the defaults are what they say: the same grasps as asking for them
    explicit = _post(server, {**body, "sampler": {"eta": 1.0, "temperature": 0.5}}).json()
    assert explicit["grasps"] == _post(server, body).json()["grasps"]


@pytest.mark.slow  # the baseline kinds exist only as the session's tiny exports (training)
@pytest.mark.parametrize("kind", ["cvae", "euclidean"])
def test_a_baseline_model_is_served_without_guidance(exported_models, view, ready_server, kind):
    with ready_server(exported_models[kind]) as srv:  # the warm-up request must suit the model
        body = {"points": view[0].tolist(), "num_grasps": 16, "top_k": 4, "seed": 0}
        r = _post(srv, body)  # the defaults ask for guidance, which needs GDN
        assert r.status_code == 422, r.text
        assert r.json()["details"][0]["field"] == "guidance.enabled"
        assert kind in r.json()["details"][0]["reason"]
        r = _post(srv, {**body, "guidance": {"enabled": False}, "table": {"filter": False}})
        assert r.status_code == 200, r.text
        assert r.json()["counts"]["sampled"] == 16
        if kind == "euclidean":  # samples DDIM deterministically only: η defaults to 0
            assert r.json()["sampler"]["eta"] == 0.0
        else:
            assert r.json()["sampler"]["steps"] == 0


def _in_flight(server) -> float:
    text = httpx.get(server.url + "/metrics", timeout=10).text
    return next(
        float(line.split()[-1]) for line in text.splitlines() if line.startswith("gdn_in_flight ")
    )


def test_gdn_serve_one_worker_finishes_in_flight_work_and_exits_0_on_sigterm(
    shipped_model, view, tmp_path
):
    from gdn_service.local import LocalServer

    srv = LocalServer(shipped_model, serve_cli=True, log=tmp_path / "serve.log")
    try:
        srv.wait_listening()
        srv.wait_ready()
        body = {"points": view[0].tolist(), "num_grasps": 200, "sampler": {"method": "ddpm"}}
        with ThreadPoolExecutor(1) as pool:
            in_flight = pool.submit(_post, srv, body)
            # SIGTERM once the server has admitted the request, however long that takes on a
            # loaded machine (a fixed sleep could signal before it arrived: then nothing drains)
            deadline = time.monotonic() + 60.0  # a hang guard, not a speed bound
            while _in_flight(srv) < 1.0:
                assert time.monotonic() < deadline and not in_flight.done(), "never in flight"
                time.sleep(0.01)
            srv.proc.terminate()
            assert in_flight.result().status_code == 200
        assert srv.proc.wait(timeout=30) == 0  # not 143: a drained shutdown is a clean exit
    finally:
        if srv.proc.poll() is None:
            srv.proc.kill()


def test_the_service_never_imports_torch(shipped_model, view):
    code = (
        "import sys, json\n"
        "from fastapi.testclient import TestClient\n"
        "from gdn_service.main import create_app\n"
        "from gdn_service.settings import ServiceSettings\n"
        f"app = create_app(ServiceSettings(model_dir={str(shipped_model)!r}))\n"
        "import time\n"
        "with TestClient(app) as c:\n"
        "    while c.get('/readyz').status_code != 200: time.sleep(0.05)\n"
        f"    r = c.post('/v1/grasps', json={{'points': {view[0][:200].tolist()!r}, 'seed': 0}})\n"
        "    assert r.status_code == 200, r.text\n"
        "heavy = [m for m in ('torch', 'pybullet', 'trimesh') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr[-2000:]


def test_openapi_yaml_matches_the_app():
    from gdn_service.cli import OPENAPI_PATH, openapi_text

    assert OPENAPI_PATH.read_text() == openapi_text(), "openapi.yaml drifted: run `gdn openapi`"
