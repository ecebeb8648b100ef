"""The Python SDK of the GDN grasp service: NumPy in, NumPy out.

Example (with a server from `gdn serve` on the default port)::

    import numpy as np
    from gdn_client import GraspClient

    points = np.random.default_rng(0).uniform(-0.03, 0.03, (2000, 3)) + [0, 0, 0.6]
    with GraspClient("http://127.0.0.1:8000") as client:
        result = client.grasps(points, T_base_camera=np.eye(4), num_grasps=100, top_k=5, seed=0)
    result.poses          # (k, 4, 4) T_base_hand, best first
    result.scores         # (k,)
    result.response.counts

Request and response models are the service's own (`gdn_service.schemas`), so the SDK cannot
drift from the API. Clouds above `B64_THRESHOLD` points travel as `points_b64` (float32).
Connection errors, 429 and 503 are retried with exponential backoff and jitter, honouring the
server's Retry-After; other errors raise `GraspServiceError` carrying the server's error body.
"""

from __future__ import annotations

import asyncio
import base64
import random
import time
from dataclasses import dataclass
from typing import Any

import httpx
import numpy as np

from gdn_service.schemas import ErrorResponse, GraspRequest, GraspResponse

B64_THRESHOLD = 5000
RETRY_STATUS = (429, 503)


class GraspServiceError(RuntimeError):
    """A non-retryable error answer (or retries exhausted); `.error` holds the server's body."""

    def __init__(self, status: int, error: ErrorResponse | None, text: str):
        detail = "; ".join(f"{d.field}: {d.reason}" for d in error.details) if error else text
        super().__init__(f"HTTP {status}: {error.error if error else 'error'} ({detail})")
        self.status = status
        self.error = error


@dataclass(frozen=True)
class GraspResult:
    """The parsed response and its grasps as arrays."""

    response: GraspResponse
    poses: np.ndarray  # (k, 4, 4) T_base_hand, best first
    scores: np.ndarray  # (k,)
    widths: np.ndarray  # (k,)


@dataclass(frozen=True)
class RetryPolicy:
    attempts: int = 4  # tries in all
    base_delay_s: float = 0.1  # first backoff; doubles each retry
    max_delay_s: float = 5.0

    def __post_init__(self) -> None:
        if self.attempts < 1:
            raise ValueError(f"attempts must be ≥ 1, got {self.attempts}")

    def next_delay(self, attempt: int, response: httpx.Response | None) -> float | None:
        """Seconds to wait before retrying after `attempt` (0-based) ended with `response`
        (None: a connection error); None when this attempt's outcome is final."""
        if attempt == self.attempts - 1:
            return None
        if response is None:
            return self.delay(attempt, None)
        if response.status_code in RETRY_STATUS:
            return self.delay(attempt, response.headers.get("Retry-After"))
        return None

    def delay(self, attempt: int, retry_after: str | None) -> float:
        if retry_after is not None:
            try:
                return min(float(retry_after), self.max_delay_s)
            except ValueError:
                pass
        backoff = min(self.base_delay_s * 2**attempt, self.max_delay_s)
        return backoff * (0.5 + random.random() / 2)  # jitter: spread retries of many clients


def build_request(
    points: np.ndarray, T_base_camera: np.ndarray | None = None, **options: Any
) -> GraspRequest:
    """A `GraspRequest` from an (n, 3) cloud (camera frame) and T_base_camera (4, 4)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {points.shape}")
    cloud: dict[str, Any]
    if len(points) > B64_THRESHOLD:
        raw = np.ascontiguousarray(points, dtype="<f4").tobytes()
        cloud = {"points_b64": base64.b64encode(raw).decode("ascii")}
    else:
        cloud = {"points": points.tolist()}
    pose = None if T_base_camera is None else np.asarray(T_base_camera, dtype=float).tolist()
    return GraspRequest(**cloud, camera_pose=pose, **options)


def _result(response: GraspResponse) -> GraspResult:
    k = len(response.grasps)
    return GraspResult(
        response=response,
        poses=np.array([g.pose for g in response.grasps]).reshape(k, 4, 4),
        scores=np.array([g.score for g in response.grasps]),
        widths=np.array([g.width for g in response.grasps]),
    )


def _error(response: httpx.Response) -> GraspServiceError:
    try:
        body = ErrorResponse.model_validate(response.json())
    except (ValueError, TypeError):
        body = None
    return GraspServiceError(response.status_code, body, response.text[:500])


def _checked(response: httpx.Response) -> httpx.Response:
    if response.status_code >= 400:
        raise _error(response)
    return response


def _body(points: np.ndarray, T_base_camera: np.ndarray | None, options: dict) -> dict:
    request = build_request(points, T_base_camera, **options)
    return request.model_dump(mode="json", exclude_none=True)


def _headers(api_key: str | None) -> dict[str, str]:
    return {"Authorization": f"Bearer {api_key}"} if api_key else {}


class GraspClient:
    """Synchronous client. `timeout` in seconds per attempt; `api_key` sent as a bearer token."""

    def __init__(
        self,
        url: str = "http://127.0.0.1:8000",
        timeout: float = 10.0,
        retry: RetryPolicy | None = None,
        api_key: str | None = None,
    ):
        self.retry = retry or RetryPolicy()
        self._http = httpx.Client(base_url=url, timeout=timeout, headers=_headers(api_key))

    def __enter__(self) -> GraspClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _send(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        for attempt in range(self.retry.attempts):
            try:
                response = self._http.request(method, path, **kwargs)
            except httpx.TransportError:
                delay = self.retry.next_delay(attempt, None)
                if delay is None:
                    raise
            else:
                delay = self.retry.next_delay(attempt, response)
                if delay is None:
                    return _checked(response)
            time.sleep(delay)
        raise AssertionError("the retry loop returns or raises on its last attempt")

    def grasps(
        self, points: np.ndarray, T_base_camera: np.ndarray | None = None, **options: Any
    ) -> GraspResult:
        """Ranked grasps for an (n, 3) camera-frame cloud; options as `GraspRequest`'s fields."""
        response = self._send("POST", "/v1/grasps", json=_body(points, T_base_camera, options))
        return _result(GraspResponse.model_validate(response.json()))

    def model(self) -> dict[str, Any]:
        """The served model's metadata and the service's limits."""
        return self._send("GET", "/v1/model").json()

    def ready(self) -> bool:
        """True once the service has loaded its model (no retries)."""
        try:
            return self._http.get("/readyz").status_code == 200
        except httpx.TransportError:
            return False


class AsyncGraspClient:
    """The asyncio twin of `GraspClient` (same arguments, same results)."""

    def __init__(
        self,
        url: str = "http://127.0.0.1:8000",
        timeout: float = 10.0,
        retry: RetryPolicy | None = None,
        api_key: str | None = None,
    ):
        self.retry = retry or RetryPolicy()
        self._http = httpx.AsyncClient(base_url=url, timeout=timeout, headers=_headers(api_key))

    async def __aenter__(self) -> AsyncGraspClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        await self._http.aclose()

    async def _send(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        for attempt in range(self.retry.attempts):
            try:
                response = await self._http.request(method, path, **kwargs)
            except httpx.TransportError:
                delay = self.retry.next_delay(attempt, None)
                if delay is None:
                    raise
            else:
                delay = self.retry.next_delay(attempt, response)
                if delay is None:
                    return _checked(response)
            await asyncio.sleep(delay)
        raise AssertionError("the retry loop returns or raises on its last attempt")

    async def grasps(
        self, points: np.ndarray, T_base_camera: np.ndarray | None = None, **options: Any
    ) -> GraspResult:
        body = _body(points, T_base_camera, options)
        response = await self._send("POST", "/v1/grasps", json=body)
        return _result(GraspResponse.model_validate(response.json()))

    async def model(self) -> dict[str, Any]:
        return (await self._send("GET", "/v1/model")).json()

    async def ready(self) -> bool:
        try:
            return (await self._http.get("/readyz")).status_code == 200
        except httpx.TransportError:
            return False
