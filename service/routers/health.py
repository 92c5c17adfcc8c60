"""What the platform polls: liveness (/healthz), readiness (/readyz: engine loaded and warmed up, not
draining) and the Prometheus metrics (/metrics). Never behind the API key."""

from __future__ import annotations

from fastapi import APIRouter, Depends
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST

from service import schemas
from service.deps import AppState, RouteAuth, app_state


async def healthz() -> schemas.ProbeResponse:
    return schemas.ProbeResponse(status="ok")


async def readyz(state: AppState = Depends(app_state)) -> Response:
    if state.drain.draining:
        return JSONResponse({"status": "draining"}, status_code=503)
    if state.ready:
        return JSONResponse({"status": "ok"})
    return JSONResponse({"status": "engine not ready"}, status_code=503)


async def metrics(state: AppState = Depends(app_state)) -> Response:
    return Response(state.metrics.render(), media_type=CONTENT_TYPE_LATEST)


def add_routes(router: APIRouter, auth: RouteAuth) -> None:
    """The probes and metrics are open whatever the key (`auth` is not applied)."""
    router.add_api_route("/healthz", healthz, methods=["GET"], response_model=schemas.ProbeResponse,
                         summary="Liveness")  # fmt: skip
    router.add_api_route(
        "/readyz",
        readyz,
        methods=["GET"],
        response_model=schemas.ProbeResponse,
        responses={503: {"model": schemas.ProbeResponse}},
        summary="Readiness: engine loaded and warmed up",
    )
    router.add_api_route(
        "/metrics",
        metrics,
        methods=["GET"],
        response_class=Response,
        responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}}}},
        summary="Prometheus metrics",
    )
