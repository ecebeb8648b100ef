"""Schemathesis (4.x) against openapi.yaml, over real HTTP to a uvicorn server on loopback.

Every operation is fuzzed in schemathesis' coverage phase (boundary values, every constraint
violated in turn, wrong methods) and its fuzzing phase, valid and invalid inputs both: no
answer may be a 5xx, every status must be one the spec declares, every body, Content-Type and
header must match it, and a request the spec calls invalid must get a 4xx. A random cloud is
almost never a grasp-able one, so a second run sends the fuzzed options with a real cloud, which
drives them through the whole pipeline; there a request the spec calls valid must be accepted
(positive_data_acceptance), once the rules a JSON Schema cannot state are met (`_meet_the_rules
_no_schema_states`). Deterministic (derandomized); bounded by max_examples.

The schema fuzzed is the app's own with the fuzz server's settings: openapi.yaml's but for the
limit the server overrides (max_grasps), which a test checks against the served /openapi.json.
"""

from __future__ import annotations

import base64
import collections
import copy
from pathlib import Path

import httpx
import numpy as np
import pytest
import schemathesis
import yaml
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    positive_data_acceptance,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

OPENAPI = Path(__file__).resolve().parents[2] / "openapi.yaml"


@schemathesis.check
def not_a_server_error_but_the_clients_deadline(ctx, response, case) -> bool | None:
    """not_a_server_error, except the 504 `deadline_exceeded` of a request whose own
    X-Request-Timeout (any positive number is schema-valid, 5e-324 s too) passed before its work
    ended: the client's choice, answered as documented."""
    sent = {name.lower() for name in (case.headers or {})}
    if response.status_code == 504 and "x-request-timeout" in sent:
        assert response.json()["error"] == "deadline_exceeded", response.text
        return None
    return not_a_server_error(ctx, response, case)


CHECKS = [
    not_a_server_error_but_the_clients_deadline,
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
]
# the pipeline run is bounded by the server's limit (GDN_MAX_GRASPS): anything above is a 422
MAX_GRASPS = 16
FUZZ_SETTINGS = settings(
    derandomize=True,
    deadline=None,
    database=None,
    # an operation without parameters has few distinct cases; that is not an error
    suppress_health_check=list(HealthCheck),
)

pytestmark = pytest.mark.slow  # schemathesis against a served tiny export


def _fuzzed_openapi() -> dict:
    """The app's schema with the fuzz server's limits (GDN_MAX_GRASPS), as it serves it."""
    from gdn_service.main import create_app
    from gdn_service.settings import ServiceSettings

    return create_app(ServiceSettings(max_grasps=MAX_GRASPS)).openapi()


FUZZED_OPENAPI = _fuzzed_openapi()


def _schema(mode: str) -> schemathesis.openapi.OpenApiSchema:
    # an explicit config: nothing is read from a schemathesis.toml lying around
    config = schemathesis.Config.from_dict({"generation": {"mode": mode}})
    return schemathesis.openapi.from_dict(copy.deepcopy(FUZZED_OPENAPI), config=config)


every_input = _schema("all")
valid_input = _schema("positive").include(path="/v1/grasps")

# (phase, mode, status) → cases, per "METHOD path"; checked and reported by the last test
CASES: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)


@pytest.fixture(scope="module")
def server(exported_models, ready_server):
    with ready_server(exported_models["gdn"], GDN_MAX_GRASPS=str(MAX_GRASPS)) as srv:
        yield srv


@pytest.fixture(scope="module")
def cloud() -> list[list[float]]:
    """A curved 6 cm patch 0.6 m in front of the camera (512 points), as the warm-up's."""
    rng = np.random.default_rng(0)
    face = rng.uniform(-0.03, 0.03, (512, 2))
    return np.column_stack([face, 0.6 + 2.0 * face[:, 0] ** 2]).tolist()


@pytest.fixture(scope="module")
def served_model(server) -> dict:
    return httpx.get(server.url + "/v1/model", timeout=10).json()


def _b64(points: np.ndarray) -> str:
    return base64.b64encode(np.asarray(points, dtype="<f4").tobytes()).decode()


# 64 points of a level table 5 cm below the cloud's nearest points (camera frame = base frame's
# axes: the test's camera_pose rotation is the identity)
TABLE = np.column_stack([np.mgrid[-0.2:0.2:8j, -0.2:0.2:8j].reshape(2, -1).T, np.full(64, 0.55)])


def _meet_the_rules_no_schema_states(body: dict, cloud: list, model: dict) -> None:
    """Replace what a schema-valid body may get wrong only where openapi.yaml cannot say it
    (each rule is stated in the field's description and checked by gdn_service.validate)."""
    # the cloud: a real one instead (a random one is valid but never grasp-able; a random
    # points_b64's floats or depth image's bytes are NaN, far or no image: values inside base64)
    body.pop("points_b64", None)
    body.pop("depth", None)
    body["points"] = cloud
    if body.get("scene_points_b64") is not None:  # its float32 values: inside base64 too
        body["scene_points_b64"] = _b64(np.asarray(cloud) + np.array([0.0, 0.0, 0.1]))
    # camera_pose: the rotation must be rigid (the schema states the last row and the
    # translation's bounds): the identity, with the generated translation
    if body.get("camera_pose") is not None:
        pose = np.eye(4)
        pose[:3, 3] = [row[3] for row in body["camera_pose"][:3]]
        body["camera_pose"] = pose.tolist()
    # top_k ≤ num_grasps and min_grasps ≤ top_k, across fields; the default num_grasps (100)
    # is over this server's max_grasps
    body.setdefault("num_grasps", MAX_GRASPS)
    body["top_k"] = min(body.get("top_k", 10), body["num_grasps"])
    body["min_grasps"] = min(body.get("min_grasps", 0), body["top_k"])
    # the served model's sampler: DDIM steps ≤ its N, DDPM exactly N
    n = model["metadata"]["diffusion"]["num_steps"]
    sampler = body.get("sampler") or {}
    if sampler.get("steps") is not None:
        ddpm = sampler.get("method") == "ddpm"
        sampler["steps"] = n if ddpm else min(sampler["steps"], n)
    if body.get("ranking") == "evaluator" and model["metadata"].get("evaluator") is None:
        body["ranking"] = "heuristic"
    # refinement climbs the evaluator's score: it needs the evaluator and its ranking
    if model["metadata"].get("evaluator") is None or body.get("ranking") == "heuristic":
        body.pop("refine_steps", None)
    # so does the evaluator's guidance (any ranking)
    if model["metadata"].get("evaluator") is None and body.get("guidance"):
        body["guidance"].pop("evaluator_steps", None)
    # the table: a plane's normal must be a unit vector within 30° of +z; an estimate needs
    # points on a plane (geometry)
    table = body.get("table") or {}
    if table.get("plane") is not None:
        table["plane"]["normal"] = [0.0, 0.0, 1.0]
    if table.get("estimate"):
        if table.get("points_b64") is not None:
            table["points_b64"] = _b64(TABLE)
        else:
            table["points"] = TABLE.tolist()
    # the cleaning drops the cloud's points on or just above a known table: a table above the
    # cloud would take all of them (a 422 naming cleaning.table_band), so it goes below it
    shift = np.asarray(body.get("camera_pose") or np.eye(4))[:3, 3]  # the rotation: identity
    band = (body.get("cleaning") or {}).get("table_band", 0.003)
    lowest = float(np.min(np.asarray(cloud)[:, 2]) + shift[2]) - band  # below the band too
    if table.get("height") is not None:
        table["height"] = min(table["height"], lowest - 0.01)
    if table.get("plane") is not None:
        table["plane"]["offset"] = min(table["plane"]["offset"], lowest - 0.01)
    # a target must lie on the view's object (geometry): the cloud's middle, over a known table
    if body.get("target") is not None:
        middle = np.asarray(cloud).mean(axis=0) + shift
        body["target"] = {"point": middle.tolist(), "reach": 0.05}
        body["table"] = {**table, "height": lowest - 0.01}
        for name in ("plane", "estimate", "points", "points_b64"):
            body["table"].pop(name, None)
        body.pop("scene_points", None)
        body.pop("scene_points_b64", None)
    # the approach constraint's direction must not be the zero vector
    constraint = body.get("approach_constraint")
    if constraint is not None and not np.linalg.norm(constraint["direction"]) > 1e-9:
        constraint["direction"] = [0.0, 0.0, -1.0]
    # the workspace's max ≥ min on each axis
    box = body.get("workspace")
    if box is not None:
        low, high = np.minimum(box["min"], box["max"]), np.maximum(box["min"], box["max"])
        box["min"], box["max"] = low.tolist(), high.tolist()


def _record(case, response, label: str) -> None:
    meta = case.meta
    key = (meta.phase.name.value, meta.generation.mode.value, response.status_code)
    CASES[f"{label} {case.method} {case.path}"][key] += 1


@every_input.parametrize()
@settings(FUZZ_SETTINGS, max_examples=200)
def test_every_operation_conforms_to_the_spec(case, server):
    response = case.call_and_validate(
        base_url=server.url, checks=[*CHECKS, negative_data_rejection], timeout=60
    )
    _record(case, response, "any")


@valid_input.parametrize()
@settings(FUZZ_SETTINGS, max_examples=50)  # each case runs the pipeline
def test_fuzzed_options_on_a_real_cloud(case, server, cloud, served_model):
    if isinstance(case.body, dict):
        _meet_the_rules_no_schema_states(case.body, cloud, served_model)
    for name in list(case.headers or {}):
        # a timeout shorter than the work is answered 504 (the client's choice: the first run
        # and test_admission hold it); here the options must reach the pipeline's end
        if name.lower() == "x-request-timeout":
            case.headers[name] = "60"
    response = case.call_and_validate(
        base_url=server.url, checks=[*CHECKS, positive_data_acceptance], timeout=60
    )
    _record(case, response, "cloud")


def test_the_fuzzed_schema_is_openapi_yaml_with_the_servers_limits(server):
    served = httpx.get(server.url + "/openapi.json", timeout=10).json()
    assert served == FUZZED_OPENAPI
    committed = yaml.safe_load(OPENAPI.read_text())
    request = committed["components"]["schemas"]["GraspRequest"]["properties"]
    for name in ("num_grasps", "top_k", "min_grasps"):
        assert request[name]["maximum"] == 1000  # the default max_grasps
        request[name]["maximum"] = MAX_GRASPS
    assert committed == FUZZED_OPENAPI


def test_every_operation_was_fuzzed_and_the_server_lives(server):
    if not CASES:
        pytest.skip("runs after the fuzz tests of this module")
    total = sum(sum(c.values()) for c in CASES.values())
    print(f"\nschemathesis: {total} cases")
    for operation, counts in sorted(CASES.items()):
        print(f"  {operation}: {sum(counts.values())} {dict(sorted(counts.items()))}")
    paths = {op.split()[-1] for op in CASES}
    assert paths == {"/v1/grasps", "/v1/model", "/healthz", "/readyz", "/metrics"}
    cloud_runs = [c for op, c in CASES.items() if op.startswith("cloud POST")]
    # the options did reach the pipeline: most valid real-cloud requests were answered (200)
    assert cloud_runs
    positive = {k: n for k, n in cloud_runs[0].items() if k[1] == "positive"}
    answered = sum(n for (_, _, status), n in positive.items() if status == 200)
    print(f"  positive real-cloud cases answered 200: {answered} of {sum(positive.values())}")
    assert answered >= 0.5 * sum(positive.values())
    assert httpx.get(server.url + "/healthz", timeout=5).status_code == 200
