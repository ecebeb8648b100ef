"""HTTP routes of API v1. The work is `GraspPipeline.run`; here: threads, errors.

Admission control of POST /v1/grasps (503 "busy" at the concurrency limit) is not here but in
`gdn_service.admission`, which decides before the body is read.
"""

from __future__ import annotations

import hmac
from typing import Annotated, Any

import anyio
from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from gdn_service.json_body import JSONBodyRoute
from gdn_service.metrics import STAGES, ServiceMetrics
from gdn_service.pipeline import GraspPipeline
from gdn_service.schemas import ErrorResponse, GraspRequest, GraspResponse
from gdn_service.validate import InputError


def error_response(status: int, error: str, details: list[dict[str, str]], headers=None):
    body = ErrorResponse(error=error, details=details).model_dump()
    return JSONResponse(status_code=status, content=body, headers=headers)


def validation_details(errors: list[dict[str, Any]]) -> list[dict[str, str]]:
    """pydantic's errors as ErrorResponse details: the dotted field path and the reason (REST's
    422 and gRPC's INVALID_ARGUMENT alike)."""
    return [
        {"field": ".".join(str(p) for p in e["loc"] if p != "body") or "body", "reason": e["msg"]}
        for e in errors
    ]


def bearer_key_matches(authorization: str, keys: list[str]) -> bool:
    """Whether an Authorization header value is `Bearer <one of keys>`.

    Keys are compared in constant time and never logged or echoed.
    """
    scheme, _, token = authorization.partition(" ")
    token_bytes = token.strip().encode()
    matched = False
    for key in keys:  # every key is compared: the time does not depend on which one matched
        matched |= hmac.compare_digest(token_bytes, key.encode())
    return scheme.lower() == "bearer" and matched


def require_api_key(request: Request) -> None:
    """401 unless the bearer token is one of the configured keys (when any are configured)."""
    keys = request.app.state.api_keys
    if keys and not bearer_key_matches(request.headers.get("authorization", ""), keys):
        raise HTTPException(
            status_code=401,
            detail={"error": "unauthorized", "details": []},
            headers={"WWW-Authenticate": "Bearer"},
        )


router = APIRouter()
# /v1/* needs an API key when keys are configured; health and metrics stay open.
v1 = APIRouter(dependencies=[Depends(require_api_key)], route_class=JSONBodyRoute)


def get_pipeline(request: Request) -> GraspPipeline | None:
    return request.app.state.pipeline


def get_metrics(request: Request) -> ServiceMetrics:
    return request.app.state.metrics


Pipeline = Annotated[GraspPipeline | None, Depends(get_pipeline)]
Metrics = Annotated[ServiceMetrics, Depends(get_metrics)]

_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorResponse, "description": "Missing or wrong API key (when configured)."},
    413: {"model": ErrorResponse, "description": "Body over the size limit."},
    415: {"model": ErrorResponse, "description": "Body not sent as application/json."},
    422: {"model": ErrorResponse, "description": "A field is invalid; details name it."},
    503: {"model": ErrorResponse, "description": "Not ready, or busy (see Retry-After)."},
}


@v1.post("/v1/grasps", response_model=GraspResponse, responses=_ERRORS)
async def post_grasps(body: GraspRequest, pipeline: Pipeline, metrics: Metrics):
    """Ranked grasps (T_base_hand) for one partial point cloud and the camera's pose."""
    if pipeline is None:
        return error_response(503, "not_ready", [], {"Retry-After": "1"})
    try:
        response = await anyio.to_thread.run_sync(pipeline.run, body)
    except InputError as exc:
        return error_response(422, "invalid_request", [{"field": exc.field, "reason": exc.reason}])
    for name in STAGES:
        metrics.stage.labels(name).observe(getattr(response.timings_ms, name) / 1000.0)
    return response


@v1.get("/v1/model", responses={401: _ERRORS[401], 503: _ERRORS[503]})
async def get_model(request: Request, pipeline: Pipeline) -> dict[str, Any]:
    """The served model's metadata and the service's limits."""
    if pipeline is None:
        return error_response(503, "not_ready", [], {"Retry-After": "1"})
    return {
        "model": pipeline.model_info.model_dump(),
        "metadata": pipeline.served_metadata(),
        "limits": pipeline.served_limits(),
    }


@router.get("/healthz")
async def healthz() -> dict[str, str]:
    """Liveness: the process answers."""
    return {"status": "ok"}


@router.get("/readyz", responses={503: {"model": ErrorResponse}})
async def readyz(request: Request):
    """Readiness: 200 once the model is loaded and a warm-up inference has run."""
    if request.app.state.pipeline is None:
        failure = request.app.state.load_error
        reason = failure or "loading the model"
        return error_response(503, "not_ready", [{"field": "", "reason": reason}])
    return {"status": "ready"}


@router.get(
    "/metrics",
    response_class=Response,
    responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}}}},
)
async def metrics_endpoint(metrics: Metrics) -> Response:
    """Prometheus metrics of this worker."""
    return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)
