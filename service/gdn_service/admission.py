"""ASGI middleware: admission control of one route, decided from the request's headers alone.

At the limit a request is answered 503 "busy" + Retry-After before its body is received, so
shedding costs no body read, JSON parse or validation (~10 ms of CPU for a 176 KiB body, and a
body may be 32 MB). A slot is taken before the body is read and given back as the response is
finished, or when the app returns or raises without one (a client that disconnected, an error).
A slot is therefore also held while a body uploads: a slow uploader counts against the limit.

At the limit a request first waits up to `wait_s` (GDN_ADMISSION_WAIT_MS, 200 ms by default) for
a slot, first come first served, and is answered 503 only when none frees in that time: a worker
that is full for a moment (its requests about to finish: one takes ~0.1 s) does not shed while
the kernel hands it a connection the other worker could have taken. A request that waits holds no
slot and reads no body; a slot given back passes straight to the first waiter.

Requests with a wrong or missing API key (when keys are configured) are passed through without a
slot: the route answers them 401, so a client without a key never learns whether the service is
busy, and cannot take slots from those with one.
"""

from __future__ import annotations

import asyncio
from collections import deque

from starlette.routing import BaseRoute, Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from gdn_service.metrics import ServiceMetrics
from gdn_service.routes import bearer_key_matches, error_response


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
        wait_s: float = 0.0,
    ):
        self.app = app
        self.route = route
        self.limit = limit
        self.retry_after_s = retry_after_s
        self.metrics = metrics
        self.api_keys = api_keys
        self.wait_s = wait_s
        self.in_flight = 0
        # requests waiting for a slot, oldest first: a future each, resolved when handed one
        self._waiters: deque[asyncio.Future[None]] = deque()

    def _authorized(self, scope: Scope) -> bool:
        if not self.api_keys:
            return True
        authorization = next((v for k, v in scope.get("headers", []) if k == b"authorization"), b"")
        return bearer_key_matches(authorization.decode("latin-1"), self.api_keys)

    async def _shed(self, scope: Scope, receive: Receive, send: Send) -> None:
        self.metrics.rejected_busy.inc()
        response = error_response(
            503,
            "busy",
            [{"field": "", "reason": f"{self.in_flight} requests in flight, the limit"}],
            {"Retry-After": str(self.retry_after_s)},
        )
        await response(scope, receive, send)

    def _give_back(self) -> None:
        """A slot ends: it passes to the oldest waiter still waiting, else it is free."""
        while self._waiters:
            waiter = self._waiters.popleft()
            if not waiter.done():  # (one that timed out or left is cancelled)
                waiter.set_result(None)
                return
        self.in_flight -= 1
        self.metrics.in_flight.dec()

    async def _wait_for_slot(self) -> bool:
        """Wait up to wait_s for a slot handed over by `_give_back`; True once holding one."""
        if self.wait_s <= 0.0:
            return False
        waiter = asyncio.get_running_loop().create_future()
        self._waiters.append(waiter)
        try:
            await asyncio.wait_for(waiter, self.wait_s)
        except TimeoutError:
            pass  # (a slot handed over in the same instant still counts: checked below)
        except BaseException:
            # cancelled (the client left, the server stops) after a slot was handed over
            if waiter.done() and not waiter.cancelled():
                self._give_back()
            raise
        finally:
            if waiter in self._waiters:
                self._waiters.remove(waiter)
        return waiter.done() and not waiter.cancelled()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        match, child_scope = self.route.matches(scope)
        if match is not Match.FULL or not self._authorized(scope):
            await self.app(scope, receive, send)
            return
        if self.in_flight >= self.limit or self._waiters:
            # full (or others already waiting, who come first): wait a moment for a slot
            if not await self._wait_for_slot():
                # as the router would: the request metrics count the 503 under its route
                scope.update(child_scope, route=self.route)
                await self._shed(scope, receive, send)
                return
            # handed over by a finishing request: in_flight already counts it
        else:
            # no await between the check and the increment: one event loop admits one at a time
            self.in_flight += 1
            self.metrics.in_flight.inc()
        held = True

        def release() -> None:
            nonlocal held
            if held:
                held = False
                self._give_back()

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
