"""Schemathesis (4.x) against openapi.yaml, over real HTTP to a uvicorn server on loopback.

Every operation is fuzzed in schemathesis' coverage phase (boundary values, every constraint
violated in turn, wrong methods) and its fuzzing phase, valid and invalid inputs both: no
answer may be a 5xx, every status must be one the spec declares, every body, Content-Type and
header must match it, and a request the spec calls invalid must get a 4xx. A random cloud is
almost never a grasp-able one, so a second run sends the fuzzed options with a real cloud, which
drives them through the whole pipeline. Deterministic (derandomized); bounded by max_examples.
"""

from __future__ import annotations

import collections
from pathlib import Path

import httpx
import numpy as np
import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

OPENAPI = Path(__file__).resolve().parents[2] / "openapi.yaml"
CHECKS = [
    not_a_server_error,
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


def _schema(mode: str) -> schemathesis.openapi.OpenApiSchema:
    # an explicit config: nothing is read from a schemathesis.toml lying around
    config = schemathesis.Config.from_dict({"generation": {"mode": mode}})
    return schemathesis.openapi.from_path(OPENAPI, config=config)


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
@settings(FUZZ_SETTINGS, max_examples=100)
def test_fuzzed_options_on_a_real_cloud(case, server, cloud):
    if isinstance(case.body, dict):
        case.body.pop("points_b64", None)
        case.body["points"] = cloud
        case.body.setdefault("num_grasps", MAX_GRASPS)  # the default, 100, is over the limit
    response = case.call_and_validate(base_url=server.url, checks=CHECKS, timeout=60)
    _record(case, response, "cloud")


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
    # the options did reach the pipeline: some real-cloud requests were answered with grasps
    assert cloud_runs and sum(n for (_, _, status), n in cloud_runs[0].items() if status == 200)
    assert httpx.get(server.url + "/healthz", timeout=5).status_code == 200
