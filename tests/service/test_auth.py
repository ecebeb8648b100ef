"""Optional API-key auth on /v1/*: 401 without detail for a missing or wrong key, 200 with the
right one, health and metrics open. In-process (TestClient): auth is checked before the model."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from gdn_service.main import create_app
from gdn_service.settings import ServiceSettings


@pytest.fixture(scope="module")
def client(shipped_model):
    settings = ServiceSettings(model_dir=shipped_model, api_keys="k-one, k-two")
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.mark.parametrize(
    "headers",
    [{}, {"Authorization": "Bearer nope"}, {"Authorization": "k-one"},
     {"Authorization": "Basic k-one"}, {"Authorization": "Bearer k-one-and-more"}],
)  # fmt: skip
def test_missing_or_wrong_keys_are_401_without_detail(client, headers):
    model = client.get("/v1/model", headers=headers)
    grasps = client.post("/v1/grasps", json={"points": [[0, 0, 0]]}, headers=headers)
    for r in (model, grasps):
        assert r.status_code == 401
        assert r.json() == {"error": "unauthorized", "details": []}
        assert "k-one" not in r.text and r.headers["WWW-Authenticate"] == "Bearer"


def test_either_configured_key_opens_v1(client):
    for key in ("k-one", "k-two"):
        r = client.get("/v1/model", headers={"Authorization": f"Bearer {key}"})
        assert r.status_code in (200, 503)  # 503 only while the model is still loading
        assert "k-one" not in r.text  # the limits echoed by /v1/model hide the keys


def test_health_and_metrics_stay_open(client):
    assert client.get("/healthz").status_code == 200
    assert client.get("/metrics").status_code == 200
    assert client.get("/readyz").status_code in (200, 503)


def test_no_keys_configured_means_no_auth(shipped_model):
    with TestClient(create_app(ServiceSettings(model_dir=shipped_model))) as c:
        assert c.get("/v1/model").status_code in (200, 503)
