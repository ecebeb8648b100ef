"""The Kubernetes manifests validate against the API's JSON schemas (strict: unknown fields fail),
and agree with the service: probes on its routes, CPU matching workers × threads, a grace period
above the preStop drain."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import yaml

K8S = Path(__file__).resolve().parents[2] / "docker" / "k8s"


def _validator() -> list[str]:
    beside_python = Path(sys.executable).parent / "kubernetes-validate"
    return [shutil.which("kubernetes-validate") or str(beside_python), "--strict"]


def test_manifests_validate_strictly():
    files = sorted(str(p) for p in K8S.glob("*.yaml"))
    assert len(files) == 4
    result = subprocess.run([*_validator(), *files], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr


def test_a_typo_is_caught(tmp_path):
    bad = (K8S / "deployment.yaml").read_text().replace("readinessProbe", "readinessProbz")
    (tmp_path / "bad.yaml").write_text(bad)
    result = subprocess.run([*_validator(), str(tmp_path / "bad.yaml")], capture_output=True,
                            text=True, timeout=120)  # fmt: skip
    assert result.returncode != 0


def test_the_deployment_matches_the_service():
    spec = yaml.safe_load((K8S / "deployment.yaml").read_text())["spec"]["template"]["spec"]
    (c,) = spec["containers"]
    env = {e["name"]: e["value"] for e in c["env"]}
    assert c["readinessProbe"]["httpGet"]["path"] == "/readyz"
    assert c["livenessProbe"]["httpGet"]["path"] == "/healthz"
    # gRPC's health of the service (grpc.health.v1) on the port GDN_GRPC_PORT serves
    assert c["startupProbe"]["grpc"] == {"port": int(env["GDN_GRPC_PORT"]),
                                         "service": "gdn.v1.GraspService"}  # fmt: skip
    assert {"name": "grpc", "containerPort": int(env["GDN_GRPC_PORT"])} in c["ports"]
    cores = int(env["GDN_WORKERS"]) * int(env["GDN_THREADS"])
    resources = c["resources"]
    assert float(resources["limits"]["cpu"]) == cores == float(resources["requests"]["cpu"])
    drain = float(c["lifecycle"]["preStop"]["exec"]["command"][-1].split("sleep(")[1].rstrip(")"))
    # the drain, then uvicorn's graceful shutdown (30 s, gdn serve) must fit in the grace period
    assert spec["terminationGracePeriodSeconds"] > drain + 30
