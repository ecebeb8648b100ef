"""Hostile inputs over real HTTP: each is answered at once with its exact 4xx and an
ErrorResponse that names the field and the reason (never a 5xx, never a hang, never a silent
repair), and the server answers /healthz afterwards."""

from __future__ import annotations

import base64
import json
import time

import httpx
import numpy as np
import pytest

JSON = "application/json"


@pytest.fixture(scope="module")
def server(shipped_model, ready_server):
    with ready_server(shipped_model) as srv:  # the default limits: 32 MB, 200 000 points
        yield srv


@pytest.fixture(autouse=True)
def still_alive(server):
    yield
    assert httpx.get(server.url + "/healthz", timeout=5).status_code == 200


def _cloud(n: int = 512) -> np.ndarray:
    """A curved 6 cm patch 0.6 m in front of the camera, (n, 3)."""
    rng = np.random.default_rng(0)
    face = rng.uniform(-0.03, 0.03, (n, 2))
    return np.column_stack([face, 0.6 + 2.0 * face[:, 0] ** 2])


CLOUD = _cloud()
POINTS = json.dumps(CLOUD.tolist())
B64 = base64.b64encode(CLOUD.astype("<f4").tobytes()).decode()


def _send(server, content: str | bytes, content_type: str | None = JSON, timeout: float = 60):
    headers = {} if content_type is None else {"content-type": content_type}
    return httpx.post(server.url + "/v1/grasps", content=content, headers=headers, timeout=timeout)


def _assert_error(response: httpx.Response, status: int, field: str, *words: str) -> None:
    assert response.status_code == status, response.text[:500]
    body = response.json()
    assert set(body) == {"error", "details"}, body
    assert any(
        d["field"] == field and all(w in d["reason"] for w in words) for d in body["details"]
    ), body


def _points_with(value: str, row: int = 0, column: int = 2) -> str:
    """The cloud as JSON with one coordinate written as the raw token `value`."""
    rows = [[repr(float(x)) for x in p] for p in CLOUD]
    rows[row][column] = value
    return "[" + ",".join("[" + ",".join(r) + "]" for r in rows) + "]"


def _pose(R: list[list[float]], t: tuple[str, str, str] = ("0", "0", "0")) -> str:
    rows = [[*map(str, R[i]), t[i]] for i in range(3)] + [["0", "0", "0", "1"]]
    return json.dumps(rows).replace('"', "")


IDENTITY = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
REFLECTION = [[1, 0, 0], [0, 1, 0], [0, 0, -1]]  # orthonormal, det = −1
ROTATION = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]


def test_a_well_formed_request_is_served(server):
    """The control: the hostile cases below differ from this one in one respect each."""
    r = _send(server, f'{{"points": {POINTS}, "num_grasps": 8, "top_k": 4, "seed": 0}}')
    assert r.status_code == 200, r.text[:500]
    assert r.json()["counts"]["sampled"] == 8
    r = _send(
        server,
        f'{{"points_b64": "{B64}", "camera_pose": {_pose(ROTATION, ("0.1", "0", "1"))}}}',
        "application/json; charset=utf-8",
    )
    assert r.status_code == 200, r.text[:500]


FIELD_CASES = {
    # coordinates: huge, infinite, NaN, beyond float32, as JSON tokens or float32 bytes
    "coordinate 1e38": (f'{{"points": {_points_with("1e38")}}}', "points", "beyond ±100 m"),
    "every coordinate 1e38": (
        json.dumps({"points": (CLOUD * 1e38).tolist()}),
        "points",
        "512 points",
        "beyond",
    ),
    "coordinate over float32 (3.5e38)": (
        f'{{"points": {_points_with("3.5e38")}}}',
        "points",
        "beyond",
    ),
    "coordinate over float64 (1e999 = inf)": (
        f'{{"points": {_points_with("1e999")}}}',
        "points",
        "NaN or infinite",
    ),
    "NaN token": (f'{{"points": {_points_with("NaN", 7)}}}', "points", "NaN", "first: 7"),
    "Infinity token": (f'{{"points": {_points_with("Infinity")}}}', "points", "infinite"),
    "-Infinity token": (f'{{"points": {_points_with("-Infinity")}}}', "points", "infinite"),
    "a metre cloud sent in millimetres": (
        json.dumps({"points": (CLOUD * 1000).tolist()}),
        "points",
        "units are metres",
    ),
    "float32 inf in points_b64": (
        json.dumps(
            {
                "points_b64": base64.b64encode(
                    np.vstack([CLOUD, [[np.inf, 0, 0]]]).astype("<f4").tobytes()
                ).decode()
            }
        ),
        "points_b64",
        "NaN or infinite",
    ),
    # base64: truncated, padded, not a whole number of xyz triples, other alphabets
    "b64 truncated by a character": (
        f'{{"points_b64": "{B64[:-1]}"}}',
        "points_b64",
        "not a multiple of 4",
    ),
    "b64 truncated by a quad (4 bytes short)": (
        f'{{"points_b64": "{base64.b64encode(CLOUD.astype("<f4").tobytes()[:-4]).decode()}"}}',
        "points_b64",
        "12 B",
    ),
    "b64 padded past its end": (
        f'{{"points_b64": "{B64}=="}}',
        "points_b64",
        "not a multiple of 4",
    ),
    "b64 padded to a multiple of 4": (
        f'{{"points_b64": "{B64}===="}}',
        "points_b64",
        "up to two '='",
    ),
    "b64 with bits past its last byte": (
        f'{{"points_b64": "{B64[:-4]}AB=="}}',
        "points_b64",
        "not canonical",
    ),
    "b64 of 13 bytes": (
        json.dumps({"points_b64": base64.b64encode(bytes(13)).decode()}),
        "points_b64",
        "13 bytes",
        "12 B",
    ),
    "b64 with a line break": (
        f'{{"points_b64": "{B64[:76]}\\n{B64[76:]}"}}',
        "points_b64",
        "no whitespace or line breaks",
    ),
    "b64 url-safe alphabet": (
        json.dumps({"points_b64": B64.replace("+", "-").replace("/", "_")}),
        "points_b64",
        "not valid base64",
    ),
    "b64 with non-ASCII": (
        json.dumps({"points_b64": "é" + B64[1:]}),
        "points_b64",
        "not valid base64",
    ),
    "both points and points_b64": (
        f'{{"points": {POINTS}, "points_b64": "{B64}"}}',
        "points",
        "exactly one",
    ),
    # camera_pose: a reflection, NaN, wrong shapes, far away
    "pose with a reflection (det −1)": (
        f'{{"points": {POINTS}, "camera_pose": {_pose(REFLECTION)}}}',
        "camera_pose",
        "reflection",
    ),
    "pose with NaN": (
        f'{{"points": {POINTS}, "camera_pose": {_pose(IDENTITY, ("NaN", "0", "0"))}}}',
        "camera_pose",
        "NaN",
    ),
    "pose 3 × 3": (
        json.dumps({"points": CLOUD.tolist(), "camera_pose": IDENTITY}),
        "camera_pose",
        "4 × 4",
    ),
    "pose with a short row": (
        json.dumps(
            {"points": CLOUD.tolist(), "camera_pose": [[1, 0, 0, 0], [0, 1, 0], [0, 0, 1, 0]]}
        ),
        "camera_pose",
        "4 × 4",
        "[4, 3, 4]",
    ),
    "pose with a projective bottom row": (
        json.dumps({"points": CLOUD.tolist(), "camera_pose": np.diag([1.0, 1, 1, 2]).tolist()}),
        "camera_pose",
        "bottom row",
    ),
    "pose 1e38 m away": (
        f'{{"points": {POINTS}, "camera_pose": {_pose(IDENTITY, ("1e38", "0", "0"))}}}',
        "camera_pose",
        "translation",
        "beyond",
    ),
    # options: counts, non-finite numbers, coerced types, unicode
    "huge num_grasps": (
        json.dumps({"points": CLOUD.tolist(), "num_grasps": 10**30}),
        "num_grasps",
        "maximum 1000",
    ),
    "num_grasps 0": (
        json.dumps({"points": CLOUD.tolist(), "num_grasps": 0}),
        "num_grasps",
        "greater than or equal to 1",
    ),
    "top_k 0": (json.dumps({"points": CLOUD.tolist(), "top_k": 0}), "top_k", "greater"),
    "top_k −1": (json.dumps({"points": CLOUD.tolist(), "top_k": -1}), "top_k", "greater"),
    "top_k over num_grasps": (
        json.dumps({"points": CLOUD.tolist(), "num_grasps": 5, "top_k": 6}),
        "top_k",
        "exceeds num_grasps",
    ),
    "num_grasps as text": (
        json.dumps({"points": CLOUD.tolist(), "num_grasps": "100"}),
        "num_grasps",
        "valid integer",
    ),
    "num_grasps 10.5": (
        json.dumps({"points": CLOUD.tolist(), "num_grasps": 10.5}),
        "num_grasps",
        "valid integer",
    ),
    "num_grasps true": (
        json.dumps({"points": CLOUD.tolist(), "num_grasps": True}),
        "num_grasps",
        "valid integer",
    ),
    "a coordinate as text": (
        json.dumps({"points": [["0.1", 0, 0.6], *CLOUD.tolist()]}),
        "points.0.0",
        "valid number",
    ),
    "table.filter as 'yes'": (
        json.dumps({"points": CLOUD.tolist(), "table": {"filter": "yes"}}),
        "table.filter",
        "valid boolean",
    ),
    "table.height NaN": (
        f'{{"points": {POINTS}, "table": {{"height": NaN}}}}',
        "table.height",
        "finite",
    ),
    "table.height 1e38": (
        f'{{"points": {POINTS}, "table": {{"height": 1e38}}}}',
        "table.height",
        "beyond",
    ),
    "sampler.temperature NaN": (
        f'{{"points": {POINTS}, "sampler": {{"method": "ddpm", "temperature": NaN}}}}',
        "sampler.temperature",
        "finite",
    ),
    "guidance.max_translation Infinity": (
        f'{{"points": {POINTS}, "guidance": {{"max_translation": Infinity}}}}',
        "guidance.max_translation",
        "finite",
    ),
    "guidance.max_rotation_deg subnormal": (
        f'{{"points": {POINTS}, "guidance": {{"max_rotation_deg": 5e-324}}}}',
        "guidance.max_rotation_deg",
        "greater than or equal to 0.001",
    ),
    "seed 2⁶⁴": (json.dumps({"points": CLOUD.tolist(), "seed": 2**64}), "seed", "less than"),
    "unicode junk in a value": (
        json.dumps({"points": CLOUD.tolist(), "sampler": {"method": "ddím\u202e\u0000💥"}}),
        "sampler.method",
        "'ddim' or 'ddpm'",
    ),
    "unicode junk as a key": (
        json.dumps({"points": CLOUD.tolist(), "pöints\u202e💥": 1}),
        "pöints\u202e💥",
        "Extra inputs",
    ),
    # duplicate keys: which value is meant is a guess, so no value is taken
    "duplicate num_grasps": (
        f'{{"points": {POINTS}, "num_grasps": 5, "num_grasps": 7}}',
        "num_grasps",
        "more than once",
    ),
    "duplicate key in an option": (
        f'{{"points": {POINTS}, "sampler": {{"method": "ddim", "method": "ddpm"}}}}',
        "sampler.method",
        "more than once",
    ),
    "duplicate points": (f'{{"points": {POINTS}, "points": [[0, 0, 0]]}}', "points", "once"),
    # bodies that are not one JSON object
    "deeply nested JSON (100 000 levels)": ("[" * 100_000 + "]" * 100_000, "body", "nested"),
    "deeply nested JSON in a field": (
        '{"points": ' + "[" * 100_000 + "]" * 100_000 + "}",
        "body",
        "nested",
    ),
    "empty body": ("", "body", "required"),
    "not JSON": ("{points: [[1, 2, 3]]}", "body", "not valid JSON"),
    "truncated JSON": (f'{{"points": {POINTS}'[:-40], "body", "not valid JSON"),
    "two JSON documents": (f'{{"points": {POINTS}}} {{"seed": 1}}', "body", "Extra data"),
    "a JSON array": (POINTS, "body", "valid dictionary"),
    "a JSON string": ('"points"', "body", "valid dictionary"),
    "invalid UTF-8": (b'{"points": "\xff\xfe"}', "body", "UTF-8"),
    "an integer of 5000 digits": ('{"num_grasps": 1' + "0" * 4999 + "}", "body", "4300 digits"),
}


@pytest.mark.parametrize("case", FIELD_CASES, ids=list(FIELD_CASES))
def test_hostile_body_is_a_422_naming_the_field(server, case, cpu_slowdown):
    content, field, *words = FIELD_CASES[case]
    started = time.perf_counter()
    r = _send(server, content)
    elapsed = time.perf_counter() - started
    _assert_error(r, 422, field, *words)
    assert r.json()["error"] == "invalid_request"
    # 10 s on an idle machine, scaled by how busy the cores are (measured only when it is
    # needed): "answered at once", not "parsed for a long while", whatever else runs
    assert elapsed < 10.0 or elapsed < 10.0 * cpu_slowdown(), f"{elapsed:.1f} s"


BODY = json.dumps({"points": CLOUD.tolist()})
MEDIA_CASES = {
    "text/plain": ("text/plain", BODY, "text/plain is not accepted"),
    "form": ("application/x-www-form-urlencoded", "points=1,2,3", "x-www-form-urlencoded"),
    "multipart": ("multipart/form-data; boundary=x", "--x\r\n\r\n--x--", "multipart/form-data"),
    "none": (None, BODY, "missing"),
    "none, empty body": (None, "", "missing"),
    "application/jsonx": ("application/jsonx", BODY, "not accepted"),
}


@pytest.mark.parametrize("case", MEDIA_CASES, ids=list(MEDIA_CASES))
def test_a_body_not_declared_json_is_a_415(server, case):
    content_type, content, words = MEDIA_CASES[case]
    r = _send(server, content, content_type)
    _assert_error(r, 415, "content-type", words, "application/json")
    assert r.json()["error"] == "unsupported_media_type"


def test_a_million_points_are_refused_quickly(server, cpu_slowdown):
    """10⁶ points fit the 32 MB body limit (compact JSON, or base64) but not the point limit."""
    million = np.zeros((1_000_000, 3), dtype="<f4")
    as_json = '{"points": [' + ",".join(["[0,0,0]"] * 1_000_000) + "]}"
    as_b64 = json.dumps({"points_b64": base64.b64encode(million.tobytes()).decode()})
    for content, field in ((as_json, "points"), (as_b64, "points_b64")):
        started = time.perf_counter()
        r = _send(server, content)
        elapsed = time.perf_counter() - started
        _assert_error(r, 422, field, "1000000 points", "maximum 200000")
        # an idle machine's bound, scaled by the load when it is exceeded
        assert elapsed < 20.0 or elapsed < 20.0 * cpu_slowdown(), f"{field}: {elapsed:.1f} s"


def test_bodies_over_the_limit_are_a_413_with_or_without_content_length(server):
    row = b"[0.1, 0.2, 0.3],"
    big = b'{"points": [' + row * (33 * 2**20 // len(row)) + b"[0, 0, 0]]}"
    _assert_error(_send(server, big), 413, "body", "limit")

    def chunks():  # no Content-Length: the limit is counted as the body streams
        for start in range(0, len(big), 2**20):
            yield big[start : start + 2**20]

    _assert_error(_send(server, chunks()), 413, "body", "limit")


def test_unknown_routes_and_methods_answer_in_the_error_shape(server):
    r = httpx.get(server.url + "/v2/grasps", timeout=5)
    assert r.status_code == 404 and r.json() == {"error": "Not Found", "details": []}
    r = httpx.put(server.url + "/v1/grasps", content=BODY, timeout=5)
    assert r.status_code == 405 and r.json() == {"error": "Method Not Allowed", "details": []}


def test_the_server_still_serves_after_all_of_it(server):
    r = _send(server, f'{{"points": {POINTS}, "num_grasps": 8, "top_k": 4, "seed": 1}}')
    assert r.status_code == 200 and r.json()["counts"]["sampled"] == 8
    metrics = httpx.get(server.url + "/metrics", timeout=5).text
    assert 'status="500"' not in metrics
