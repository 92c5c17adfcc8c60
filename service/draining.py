"""Graceful shutdown: on SIGTERM the service drains before uvicorn closes its listener.

The drain, in order:
1. new work (`/predict`, `/predict/visualize`) is answered at once with a clean 503 (JSON error, Retry-After,
   `Connection: close`), and `/readyz` and `/v2/health/ready` turn unready; liveness stays up;
2. the requests that arrived before the signal are answered as usual, each response closing its connection;
3. when none is left (or after `drain_timeout_s`), uvicorn closes the listener and the idle connections, then
   the lifespan releases the engine.

A second Ctrl-C skips the wait. In Kubernetes a preStop sleep comes before the signal, so that the endpoints
stop routing to the pod before it refuses anything (deploy/kubernetes/).
"""

from __future__ import annotations

import asyncio
import json
import logging
import socket
import time
from collections.abc import Callable

import uvicorn
from starlette.routing import Match

WORK_PATHS = frozenset({"/predict", "/predict/visualize"})
# uvicorn's wait for open connections after the drain, before the lifespan shuts the engine down.
CLOSE_TIMEOUT_S = 10
log = logging.getLogger("uvicorn.error")


class Drain:
    """The draining flag and the requests that arrived before it was raised and are still being served."""

    def __init__(self) -> None:
        self.draining = False
        self.in_flight = 0

    def begin(self) -> None:
        self.draining = True

    async def wait(self, timeout_s: float, abort: Callable[[], bool] = lambda: False) -> bool:
        """Poll until nothing that arrived before the drain is left; False if the timeout came first."""
        deadline = time.monotonic() + timeout_s
        while self.in_flight and not abort() and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        return self.in_flight == 0


class DrainMiddleware:
    """Counts the requests that arrive before a drain; during it, refuses new work and closes connections.

    Installed inside the request-metrics middleware, so a refused request still has its request id and is
    counted under its route.
    """

    def __init__(self, app, drain: Drain, retry_after_s: int) -> None:  # noqa: ANN001 - an ASGI app
        self.app = app
        self.drain = drain
        self.retry_after_s = retry_after_s

    async def __call__(self, scope, receive, send) -> None:  # noqa: ANN001 - ASGI signature
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        if self.drain.draining:
            if scope["path"] in WORK_PATHS:
                await self._refuse(scope, receive, send)
            else:
                await self.app(scope, receive, self._closing(send))
            return
        self.drain.in_flight += 1
        try:
            await self.app(scope, receive, self._closing(send))
        finally:
            self.drain.in_flight -= 1

    def _closing(self, send):  # noqa: ANN001, ANN202 - ASGI send callables
        """`send` that adds `Connection: close` to a response started while the service drains."""

        async def send_closing(message: dict) -> None:
            if message["type"] == "http.response.start" and self.drain.draining:
                message["headers"] = [*message.get("headers", []), (b"connection", b"close")]
            await send(message)

        return send_closing

    async def _refuse(self, scope: dict, receive, send) -> None:  # noqa: ANN001 - ASGI callables
        # Read the body first: a connection closed with unread bytes is reset, and the client may then
        # lose the 503 it was sent.
        while (message := await receive())["type"] == "http.request" and message.get("more_body"):
            pass
        app = scope.get("app")
        for route in getattr(getattr(app, "router", None), "routes", ()):
            if route.matches(scope)[0] is Match.FULL:
                scope["route"] = route  # the metrics label the route, not "unmatched"
                break
        request_id = scope.get("state", {}).get("request_id")
        body = json.dumps(
            {"error": "the service is shutting down; retry on another replica", "field": None,
             "request_id": request_id}
        ).encode()  # fmt: skip
        headers = [
            (b"content-type", b"application/json"),
            (b"content-length", str(len(body)).encode()),
            (b"retry-after", str(self.retry_after_s).encode()),
            (b"connection", b"close"),
        ]
        await send({"type": "http.response.start", "status": 503, "headers": headers})
        await send({"type": "http.response.body", "body": body})


class DrainingServer(uvicorn.Server):
    """uvicorn's server with the drain run before its own shutdown closes the listener."""

    def __init__(self, config: uvicorn.Config, drain: Drain, timeout_s: float) -> None:
        super().__init__(config)
        self.drain = drain
        self.drain_timeout_s = timeout_s

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        if not self.force_exit:
            self.drain.begin()
            started = time.monotonic()
            log.info(
                "Draining: %d request(s) in flight are answered, new work gets 503 (at most %g s)",
                self.drain.in_flight,
                self.drain_timeout_s,
            )
            if await self.drain.wait(self.drain_timeout_s, lambda: self.force_exit):
                log.info("Drained in %.2f s", time.monotonic() - started)
            else:
                log.warning("Drain ended with %d request(s) still in flight", self.drain.in_flight)
        await super().shutdown(sockets=sockets)
