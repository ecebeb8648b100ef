"""ASGI middleware: admission control of one route, decided from the request's headers alone.

At the limit a request is answered 503 "busy" + Retry-After before its body is received, so
shedding costs no body read, JSON parse or validation (~10 ms of CPU for a 176 KiB body, and a
body may be 32 MB). A slot is taken before the body is read and given back as the response is
finished, or when the app returns or raises without one (a client that disconnected, an error).
A slot is therefore also held while a body uploads: a slow uploader counts against the limit.

At the limit a request first waits up to `wait_s` (GDN_ADMISSION_WAIT_MS, 200 ms by default) for
a slot, and is answered 503 only when none frees in that time: a worker that is full for a moment
(its requests about to finish: one takes ~0.1 s) does not shed while the kernel hands it a
connection the other worker could have taken. A request that waits holds no slot and reads no
body; it looks for a free slot every `WAIT_POLL_S` (the slots are shared with gRPC's threads, so
a hand-over on the event loop alone would miss theirs).

Requests with a wrong or missing API key (when keys are configured) are passed through without a
slot: the route answers them 401, so a client without a key never learns whether the service is
busy, and cannot take slots from those with one.

The slots are a `Slots`, which the gRPC server of the same process shares (gdn_service.
grpc_server): the limit counts grasp requests of both protocols together.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections import deque

from starlette.routing import BaseRoute, Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from gdn_service.metrics import ServiceMetrics
from gdn_service.routes import bearer_key_matches, error_response

WAIT_POLL_S = 0.005


class Slots:
    """At most `limit` grasp requests admitted at once, over REST and gRPC (thread-safe: REST
    takes slots on the event loop, gRPC on its thread pool)."""

    def __init__(self, limit: int, metrics: ServiceMetrics):
        self.limit = limit
        self.metrics = metrics
        self.in_flight = 0
        self._lock = threading.Lock()

    def try_take(self) -> bool:
        """Take a slot if one is free (a failure is not counted: the caller may wait)."""
        with self._lock:
            if self.in_flight >= self.limit:
                return False
            self.in_flight += 1
        self.metrics.in_flight.inc()
        return True

    def take(self) -> bool:
        """Take a slot; False (and counted as shed) when all are taken."""
        taken = self.try_take()
        if not taken:
            self.metrics.rejected_busy.inc()
        return taken

    def take_within(self, wait_s: float) -> bool:
        """`take`, waiting up to `wait_s` for a slot (gRPC's threads: the wait REST's admission
        makes on the event loop, GDN_ADMISSION_WAIT_MS), looking every WAIT_POLL_S."""
        deadline = time.monotonic() + wait_s
        while not self.try_take():
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                self.metrics.rejected_busy.inc()
                return False
            time.sleep(min(WAIT_POLL_S, remaining))
        return True

    def give_back(self) -> None:
        with self._lock:
            self.in_flight -= 1
        self.metrics.in_flight.dec()


class Admission:
    """At most `limit` requests of `route` at once; more wait up to `wait_s` for a slot, then
    get 503."""

    def __init__(
        self,
        app: ASGIApp,
        route: BaseRoute,
        limit: int,
        retry_after_s: int,
        metrics: ServiceMetrics,
        api_keys: list[str],
        slots: Slots | None = None,
        wait_s: float = 0.0,
    ):
        self.app = app
        self.route = route
        self.retry_after_s = retry_after_s
        self.metrics = metrics
        self.api_keys = api_keys
        self.slots = slots or Slots(limit, metrics)
        self.wait_s = wait_s
        self._waiters: deque[object] = deque()  # requests waiting for a slot, oldest first

    @property
    def limit(self) -> int:
        return self.slots.limit

    @property
    def in_flight(self) -> int:
        return self.slots.in_flight

    def _authorized(self, scope: Scope) -> bool:
        if not self.api_keys:
            return True
        authorization = next((v for k, v in scope.get("headers", []) if k == b"authorization"), b"")
        return bearer_key_matches(authorization.decode("latin-1"), self.api_keys)

    async def _shed(self, scope: Scope, receive: Receive, send: Send, in_flight: int) -> None:
        response = error_response(
            503,
            "busy",
            [{"field": "", "reason": f"{in_flight} requests in flight, the limit"}],
            {"Retry-After": str(self.retry_after_s)},
        )
        await response(scope, receive, send)

    async def _wait_for_slot(self) -> bool:
        """A slot now, or within wait_s, first come first served; False when none freed in
        time. Waiters queue in `_waiters`; only the oldest looks for a free slot, every
        WAIT_POLL_S (a slot may be given back by a gRPC thread, which cannot wake the loop)."""
        if not self._waiters and self.slots.try_take():
            return True
        if self.wait_s <= 0.0:
            return False
        me = object()
        self._waiters.append(me)
        deadline = time.monotonic() + self.wait_s
        try:
            while True:
                if self._waiters[0] is me and self.slots.try_take():
                    return True
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    return False
                await asyncio.sleep(min(WAIT_POLL_S, remaining))
        finally:
            self._waiters.remove(me)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        match, child_scope = self.route.matches(scope)
        if match is not Match.FULL or not self._authorized(scope):
            await self.app(scope, receive, send)
            return
        if not await self._wait_for_slot():
            self.metrics.rejected_busy.inc()
            # as the router would: the request metrics count the 503 under its route
            scope.update(child_scope, route=self.route)
            await self._shed(scope, receive, send, self.slots.limit)
            return
        held = True

        def release() -> None:
            nonlocal held
            if held:
                held = False
                self.slots.give_back()

        async def send_and_release(message: Message) -> None:
            # given back just before the last bytes go out: a client that has its answer and
            # sends the next request at once finds the slot free
            if message["type"] == "http.response.body" and not message.get("more_body", False):
                release()
            await send(message)

        try:
            await self.app(scope, receive, send_and_release)
        finally:
            release()
