"""What became of each request of a load test, and the figures over many (locust-free).

Outcomes: `ok` (200), `shed` (503 "busy" with a Retry-After header), `refused_after_close`
(connection refused once the server was told to stop), `refused`, `reset` (the connection broke
with the request sent: reset, aborted or closed without an answer), `timeout`, `error` (any other
client error) and `http_<code>` for any other status.
"""

from __future__ import annotations

import json
import statistics
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import requests

OK, SHED, REFUSED, REFUSED_AFTER_CLOSE, RESET, TIMEOUT, ERROR = (
    "ok",
    "shed",
    "refused",
    "refused_after_close",
    "reset",
    "timeout",
    "error",
)
RECOVERY_TOLERANCE = 0.2  # back to within 20 % of the steady p50 …
RECOVERY_WINDOW = 5  # … as the median latency of this many consecutive requests


def _causes(exc: BaseException) -> Iterator[BaseException]:
    """exc and every exception it wraps (causes, contexts, urllib3's `reason`, args)."""
    seen: set[int] = set()
    stack = [exc]
    while stack:
        e = stack.pop()
        if id(e) in seen:
            continue
        seen.add(id(e))
        yield e
        linked = (e.__cause__, e.__context__, getattr(e, "reason", None), *e.args)
        stack.extend(x for x in linked if isinstance(x, BaseException))


def classify_error(exc: BaseException, closed: bool) -> str:
    """The outcome of a request that got no HTTP answer; `closed`: the server was told to stop.

    A refused connection never carried the request (the listener was gone); a reset, abort or
    close without an answer broke a request that had been sent.
    """
    causes = list(_causes(exc))
    if any(isinstance(e, requests.Timeout | TimeoutError) for e in causes):
        return TIMEOUT
    if any(isinstance(e, ConnectionRefusedError) for e in causes):
        return REFUSED_AFTER_CLOSE if closed else REFUSED
    # http.client.RemoteDisconnected (closed without an answer) is a ConnectionResetError
    if any(
        isinstance(e, ConnectionResetError | ConnectionAbortedError | BrokenPipeError)
        for e in causes
    ):
        return RESET
    return ERROR


def classify_response(status: int, retry_after: str | None, body: bytes) -> str:
    """The outcome of an HTTP answer: `shed` needs 503, error "busy" and a Retry-After."""
    if status == 200:
        return OK
    if status == 503 and retry_after is not None:
        try:
            if json.loads(body).get("error") == "busy":
                return SHED
        except (ValueError, AttributeError):
            pass
    return f"http_{status}"


def classify_grpc(code: str, details: str, trailing: dict, closed: bool) -> str:
    """The outcome of a GenerateGrasps call, by its status code's name ("OK", …): `shed` needs
    RESOURCE_EXHAUSTED with `retry-after-ms` and the ErrorResponse "busy" (a message over the
    size limit is RESOURCE_EXHAUSTED too, without them); UNAVAILABLE without a connection
    (refused, or the server draining refused the new RPC: neither ran it) is refused, one
    whose connection broke is a reset; DEADLINE_EXCEEDED a timeout."""
    if code == "OK":
        return OK
    if code == "RESOURCE_EXHAUSTED" and "retry-after-ms" in trailing and details.startswith("busy"):
        return SHED
    if code == "DEADLINE_EXCEEDED":
        return TIMEOUT
    if code == "UNAVAILABLE":
        text = details.lower()
        if any(w in text for w in ("reset", "socket closed", "broken pipe", "rst_stream")):
            return RESET
        return REFUSED_AFTER_CLOSE if closed else REFUSED
    return f"grpc_{code.lower()}"


@dataclass(frozen=True)
class Record:
    start: float  # time.monotonic() when the request was sent
    end: float
    outcome: str
    status: int  # HTTP status, 0: no HTTP answer; gRPC: the status code's number (OK: 0)
    retry_after: str | None = None

    @property
    def latency_s(self) -> float:
        return self.end - self.start


@dataclass
class Recorder:
    """Every request of one scenario, and a budget: users stop when `limit` requests were sent.

    `closed_at` (time.monotonic) is when the server was sent SIGTERM, if it was.
    """

    limit: int
    records: list[Record] = field(default_factory=list)
    sent: int = 0
    in_flight: int = 0
    closed_at: float | None = None

    def take(self) -> bool:
        if self.sent >= self.limit:
            return False
        self.sent += 1
        return True

    def closed(self, at: float) -> bool:
        return self.closed_at is not None and at >= self.closed_at


def latency_ms(records: list[Record], outcome: str = OK) -> dict[str, float]:
    ms = np.array([1000.0 * r.latency_s for r in records if r.outcome == outcome])
    if len(ms) == 0:
        return {"n": 0}
    q = {f"p{k}_ms": float(np.percentile(ms, k)) for k in (50, 95, 99)}
    return {"n": len(ms), **q, "mean_ms": float(ms.mean()), "max_ms": float(ms.max())}


def rate(
    records: list[Record],
    start: float,
    end: float,
    outcome: str | None = None,
    by_end: bool = False,
) -> float:
    """Requests/s (of one outcome, or all) that started in [start, end), or ended there."""
    n = sum(
        start <= (r.end if by_end else r.start) < end and outcome in (None, r.outcome)
        for r in records
    )
    return n / (end - start)


def counts(records: list[Record]) -> dict[str, int]:
    return dict(Counter(r.outcome for r in records))


def recovery_time(records: list[Record], since: float, steady_p50_ms: float) -> float | None:
    """Seconds from `since` until the first RECOVERY_WINDOW consecutive requests (by start) that
    are all 200s with a median latency within RECOVERY_TOLERANCE of the steady p50; None if
    there were none. (A shed request is not back to full speed.)"""
    ordered = sorted(records, key=lambda r: r.start)
    limit_s = (1 + RECOVERY_TOLERANCE) * steady_p50_ms / 1000.0
    for i in range(len(ordered) - RECOVERY_WINDOW + 1):
        window = ordered[i : i + RECOVERY_WINDOW]
        if all(r.outcome == OK for r in window) and (
            statistics.median(r.latency_s for r in window) <= limit_s
        ):
            return max(0.0, window[0].start - since)
    return None
