"""What wraps every route: the request-id and metrics middleware (outermost; the drain middleware of
`service/draining.py` sits inside it) and the handlers that turn every exception into the JSON error body."""

from __future__ import annotations

import logging
import time
import uuid

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from service import schemas
from service.errors import OverloadedError, RequestError
from service.metrics import ServiceMetrics

log = logging.getLogger("tinypose.service")


class RequestMetricsMiddleware:
    """Outermost: gives each request its id (X-Request-ID when valid, else a new one) and counts it, with its
    latency, under its route template and status; holds the in-flight gauge."""

    def __init__(self, app, metrics: ServiceMetrics) -> None:  # noqa: ANN001 - an ASGI app
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope, receive, send) -> None:  # noqa: ANN001 - ASGI signature
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        request_id = _request_id(scope)
        scope.setdefault("state", {})["request_id"] = request_id
        status = {"code": 500}

        async def send_with_id(message: dict) -> None:
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
                message["headers"] = [*message.get("headers", []), (b"x-request-id", request_id.encode())]
            await send(message)

        self.metrics.in_flight.inc()
        started = time.perf_counter()
        try:
            await self.app(scope, receive, send_with_id)
        finally:
            self.metrics.in_flight.dec()
            route = getattr(scope.get("route"), "path", None) or "unmatched"
            self.metrics.requests.labels(route, scope["method"], str(status["code"])).inc()
            self.metrics.request_seconds.labels(route).observe(time.perf_counter() - started)


def _request_id(scope: dict) -> str:
    for name, value in scope.get("headers", []):
        if name == b"x-request-id":
            text = value.decode("latin-1")
            if 0 < len(text) <= 128 and text.isascii() and text.isprintable():
                return text
    return uuid.uuid4().hex


def error_response(
    status: int, message: str, field: str | None, request: Request, headers: dict | None = None
) -> JSONResponse:
    body = schemas.ErrorResponse(
        error=message, field=field, request_id=getattr(request.state, "request_id", None)
    )
    return JSONResponse(body.model_dump(), status_code=status, headers=headers)


async def on_request_error(request: Request, err: RequestError) -> JSONResponse:
    return error_response(err.status, err.message, err.field, request)


async def on_overload(request: Request, err: OverloadedError) -> JSONResponse:
    headers = {"Retry-After": str(err.retry_after_s)}
    return error_response(503, str(err), None, request, headers=headers)


async def on_http_error(request: Request, err: StarletteHTTPException) -> JSONResponse:
    return error_response(err.status_code, str(err.detail), None, request, headers=err.headers)


async def on_validation_error(request: Request, err: RequestValidationError) -> JSONResponse:
    first = err.errors()[0] if err.errors() else {"loc": (), "msg": "invalid request"}
    field = ".".join(str(part) for part in first["loc"][1:]) or None
    return error_response(422, str(first["msg"]), field, request)


async def on_bug(request: Request, err: Exception) -> JSONResponse:
    log.exception("unhandled error on %s", request.url.path)
    return error_response(500, "internal server error", None, request)


ERROR_HANDLERS = (
    (RequestError, on_request_error),
    (OverloadedError, on_overload),
    (StarletteHTTPException, on_http_error),
    (RequestValidationError, on_validation_error),
    (Exception, on_bug),
)


def install_error_handlers(app: FastAPI) -> None:
    """Every exception becomes the JSON ErrorResponse: a client's mistake its 4xx naming the field, overload
    a 503 with Retry-After, anything unforeseen a logged 500."""
    for exception, handler in ERROR_HANDLERS:
        app.add_exception_handler(exception, handler)
