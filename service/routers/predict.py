"""POST /predict and POST /predict/visualize: a request's validated inputs, decoded and letterboxed in a
worker thread, through the scheduler's engine, then the response (or the frame drawn with it)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from fastapi import APIRouter, Depends, Request
from fastapi.responses import Response
from starlette.concurrency import run_in_threadpool

from service import schemas
from service.deps import AppState, RouteAuth, app_state
from service.errors import OverloadedError
from service.inputs import parse_predict_request
from service.openapi import JPEG_RESPONSE, PREDICT_BODY, PREDICT_ERRORS
from service.preprocessing import decode_and_prepare
from service.response import build_detections, predict_response


@dataclass(frozen=True)
class PredictOutcome:
    response: schemas.PredictResponse
    image_rgb: np.ndarray  # as decoded: the full frame when run_predict was asked for it
    K: np.ndarray


async def run_predict(request: Request, state: AppState, full_image: bool = False) -> PredictOutcome:
    """One request through the pipeline; admission (a 503 when the queue is full) covers decode to answer."""
    started = time.perf_counter()
    parsed = await parse_predict_request(
        request, state.settings.max_body_bytes, state.class_names(), state.predict_defaults()
    )
    if state.scheduler is None or state.engine is None or not state.ready:
        raise OverloadedError(state.settings.retry_after_s)
    meta = state.engine.metadata
    async with state.scheduler.admission():
        # The full frame only when it is drawn on; otherwise a large JPEG may decode reduced.
        decoded = await run_in_threadpool(
            decode_and_prepare, parsed.image_bytes, parsed.K, parsed.K_from_matrix, meta.input_hw,
            meta.image_mean, meta.image_std, state.settings.max_pixels,
            state.settings.fast_jpeg_decode and not full_image,
        )  # fmt: skip
        header, frame = decoded.header, decoded.frame
        result = await state.scheduler.infer(frame.tensor, frame.intrinsics)
        inferred = time.perf_counter()
        detections = build_detections(
            result.outputs, frame, parsed.K, (header.height, header.width), parsed.options, meta
        )
        finished = time.perf_counter()
    response = predict_response(
        request.state.request_id, meta, decoded, detections, result.queue_ms, result.inference_ms,
        postprocess_ms=(finished - inferred) * 1e3, total_ms=(finished - started) * 1e3,
    )  # fmt: skip
    state.metrics.observe_stages(response.timings.model_dump())
    return PredictOutcome(response, decoded.image_rgb, parsed.K)


async def predict(request: Request, state: AppState = Depends(app_state)) -> schemas.PredictResponse:
    return (await run_predict(request, state)).response


async def predict_visualize(request: Request, state: AppState = Depends(app_state)) -> Response:
    from service.visualize import render_detections

    outcome = await run_predict(request, state, full_image=True)
    boxes = state.engine.metadata.object_boxes if state.engine else None
    jpeg = await run_in_threadpool(
        render_detections, outcome.image_rgb, outcome.response.detections, outcome.K, boxes
    )
    return Response(jpeg, media_type="image/jpeg")


def add_routes(router: APIRouter, auth: RouteAuth) -> None:
    router.add_api_route(
        "/predict",
        predict,
        methods=["POST"],
        response_model=schemas.PredictResponse,
        responses={**PREDICT_ERRORS, **auth.errors},
        openapi_extra={**PREDICT_BODY, **auth.extra},
        dependencies=auth.dependencies,
        summary="Detect objects and estimate their 6DoF poses",
    )
    router.add_api_route(
        "/predict/visualize",
        predict_visualize,
        methods=["POST"],
        response_class=Response,
        responses={**JPEG_RESPONSE, **PREDICT_ERRORS, **auth.errors},
        openapi_extra={**PREDICT_BODY, **auth.extra},
        dependencies=auth.dependencies,
        summary="The frame as JPEG with each object's 3D box and axes drawn",
    )
