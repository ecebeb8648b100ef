"""HTTP routes of API v1. The work is `GraspPipeline.run`; here: threads, errors, the request's
deadline and its cancellation when the client leaves.

The checks before the work (the key, the content type, the body's size and time, admission: 503
"busy" at the concurrency limit) are not here but in `gdn_service.body_limit` and
`gdn_service.admission`, which run before the body is parsed.
"""

from __future__ import annotations

from typing import Annotated, Any

import anyio
from fastapi import APIRouter, Depends, Header, HTTPException, Request
from fastapi.responses import Response
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from gdn_service.access import bearer_key_matches, error_response, unauthorized_body
from gdn_service.deadline import TIMEOUT_HEADER, WorkBudget, WorkStoppedError, request_timeout
from gdn_service.json_body import JSONBodyRoute
from gdn_service.metrics import STAGES, ServiceMetrics
from gdn_service.pipeline import GraspPipeline
from gdn_service.schemas import ErrorResponse, GraspRequest, GraspResponse
from gdn_service.state import service_state
from gdn_service.validate import InputError

# Declares the scheme in the OpenAPI document; the key itself is checked below (and, for the
# grasp route, by gdn_service.admission before the body is received).
bearer = HTTPBearer(
    auto_error=False,
    description="`Authorization: Bearer <key>`, needed on /v1/* when the server sets "
    "GDN_API_KEYS (health and metrics stay open).",
)


def require_api_key(
    request: Request, _: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]
) -> None:
    """401 unless the bearer token is one of the configured keys (when any are configured)."""
    keys = service_state(request).api_keys
    if keys and not bearer_key_matches(request.headers.get("authorization", ""), keys):
        raise HTTPException(
            status_code=401,
            detail=unauthorized_body(),
            headers={"WWW-Authenticate": "Bearer"},
        )


router = APIRouter()
# /v1/* needs an API key when keys are configured; health and metrics stay open.
v1 = APIRouter(dependencies=[Depends(require_api_key)], route_class=JSONBodyRoute)


def get_pipeline(request: Request) -> GraspPipeline | None:
    return service_state(request).pipeline


def get_metrics(request: Request) -> ServiceMetrics:
    return service_state(request).metrics


Pipeline = Annotated[GraspPipeline | None, Depends(get_pipeline)]
Metrics = Annotated[ServiceMetrics, Depends(get_metrics)]

_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorResponse, "description": "Missing or wrong API key (when configured)."},
    413: {"model": ErrorResponse, "description": "Body over the size limit."},
    415: {"model": ErrorResponse, "description": "Body not sent as application/json."},
    422: {"model": ErrorResponse, "description": "A field is invalid; details name it."},
    503: {"model": ErrorResponse, "description": "Not ready, or busy (see Retry-After)."},
}


@v1.post(
    "/v1/grasps",
    response_model=GraspResponse,
    responses={
        **_ERRORS,
        408: {"model": ErrorResponse, "description": "The body took longer than the limit."},
        504: {
            "model": ErrorResponse,
            "description": "The request's deadline (the server's, or X-Request-Timeout) passed: "
            "the work stopped.",
        },
    },
)
async def post_grasps(
    body: GraspRequest,
    request: Request,
    pipeline: Pipeline,
    metrics: Metrics,
    x_request_timeout: Annotated[
        float | None,
        Header(
            alias=TIMEOUT_HEADER,
            gt=0,
            le=3600,
            description="The client's own timeout (s): the work stops when it passes, if it "
            "is shorter than the server's GDN_REQUEST_TIMEOUT_S.",
        ),
    ] = None,
):
    """Ranked grasps (T_base_hand) for one partial point cloud and the camera's pose."""
    if pipeline is None:
        return error_response(503, "not_ready", [], {"Retry-After": "1"})
    settings = service_state(request).settings
    budget = WorkBudget(request_timeout(settings.request_timeout_s, x_request_timeout))
    response, failure = None, None
    async with anyio.create_task_group() as watching:
        # a client that disconnects stops the work at the next step: its slot frees
        watching.start_soon(_cancel_on_disconnect, request, budget)
        try:
            response = await anyio.to_thread.run_sync(pipeline.run, body, budget.check)
        except (InputError, WorkStoppedError) as exc:  # answered outside the task group, which
            failure = exc  # would wrap them in an ExceptionGroup
        finally:
            watching.cancel_scope.cancel()
    if isinstance(failure, InputError):
        details = [{"field": failure.field, "reason": failure.reason}]
        return error_response(422, "invalid_request", details)
    if isinstance(failure, WorkStoppedError):
        if failure.reason == "cancelled":  # nobody is listening; counted in the metrics
            return error_response(499, "client_closed_request", [])
        reason = f"{failure.detail} before {failure.stage}; the work stopped"
        return error_response(504, "deadline_exceeded", [{"field": "", "reason": reason}])
    for name in STAGES:
        metrics.stage.labels(name).observe(getattr(response.timings_ms, name) / 1000.0)
    # pydantic's own serialiser writes the JSON in one call: returned as a model, FastAPI would
    # validate it again against response_model and encode it field by field (1.3 ms for top_k
    # 10, 15 ms for 100 here, against 0.03 and 0.3); the same JSON (tests/service/test_api.py)
    return Response(response.model_dump_json(), media_type="application/json")


async def _cancel_on_disconnect(request: Request, budget: WorkBudget) -> None:
    """Wait for the connection's next message (its body was received): a disconnect."""
    while True:
        message = await request.receive()
        if message["type"] == "http.disconnect":
            budget.cancel("the client disconnected")
            return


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
    if service_state(request).draining:
        reason = "shutting down: in-flight requests finish, new ones go elsewhere"
        return error_response(503, "draining", [{"field": "", "reason": reason}])
    if service_state(request).pipeline is None:
        failure = service_state(request).load_error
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
