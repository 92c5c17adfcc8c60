"""The FastAPI app: `create_app(settings, engine)` builds it, the lifespan loads and warms the engine.

Routes: POST /predict (multipart or JSON), POST /predict/visualize (JPEG), GET /healthz, /readyz, /v1/model,
/metrics and the KServe v2 health and metadata routes. Every client mistake is a JSON `ErrorResponse` with
a 4xx status naming the field; overload is a 503 with Retry-After; nothing a client sends yields a 500.
"""

from __future__ import annotations

import base64
import binascii
import contextlib
import hmac
import logging
import time
import uuid
from collections.abc import AsyncIterator
from dataclasses import dataclass

import numpy as np
from fastapi import Depends, FastAPI, Request, Security
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from fastapi.security import APIKeyHeader
from prometheus_client import CONTENT_TYPE_LATEST
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.formparsers import MultiPartException

from model.errors import ConfigError
from service import schemas
from service.batching import InferenceScheduler
from service.demo import add_demo_routes
from service.draining import Drain, DrainMiddleware
from service.engine import Engine, EngineMetadata, load_engine
from service.errors import OverloadedError, RequestError
from service.metrics import ServiceMetrics
from service.pipeline import PredictOptions, build_detections, parse_options
from service.preprocessing import decode_and_prepare, parse_intrinsics
from service.settings import ServiceSettings

SERVICE_VERSION = "0.1.0"
API_KEY_HEADER = "X-API-Key"
REQUEST_ID_HEADER = "X-Request-ID"
log = logging.getLogger("tinypose.service")

# ----------------------------------------------------------------------------------------------------------
# OpenAPI descriptions of the hand-parsed bodies (one route, two content types)


def _field(kind: str, description: str, **constraints: object) -> dict:
    return {"type": kind, **constraints, "description": description}


# Form fields carry their values as text: numbers spelled as in JSON, booleans as true/false, K as JSON.
MULTIPART_SCHEMA = {
    "type": "object",
    "required": ["image"],
    "properties": {
        "image": _field("string", f"The image file: {schemas.IMAGE_RULE}", format="binary"),
        "fx": _field("number", "Focal length x, pixels of the original image.", exclusiveMinimum=0),
        "fy": _field("number", "Focal length y, pixels of the original image.", exclusiveMinimum=0),
        "cx": _field(
            "number", f"Principal point x, pixels of the original image, {schemas.PRINCIPAL_POINT_RULE}."
        ),
        "cy": _field(
            "number", f"Principal point y, pixels of the original image, {schemas.PRINCIPAL_POINT_RULE}."
        ),
        "K": {
            **schemas.pinhole_matrix_schema(),
            "description": f"Instead of fx..cy: 3x3 row-major JSON array (pixels); its principal point "
            f"{schemas.PRINCIPAL_POINT_RULE}.",
        },
        "score_threshold": _field(
            "number", f"Keep detections with score >= this; {schemas.THRESHOLD_RULE}.", minimum=0, maximum=1
        ),
        "max_detections": _field("integer", "Keep at most this many.", minimum=1),
        "classes": _field(
            "string", f"Keep only these classes, comma-separated or a JSON list: {schemas.CLASSES_RULE}."
        ),
        "all_labels": _field(
            "boolean",
            "true: list an object under every class above the threshold, not once under its best "
            "(and suppress no duplicates).",
        ),
        "suppress_duplicates": _field("boolean", schemas.SUPPRESS_DUPLICATES_RULE),
    },
    "additionalProperties": False,
    # The intrinsics: fx, fy, cx and cy, or K, never both (`false`: the field must be absent).
    "anyOf": [
        {"title": "fx, fy, cx and cy", "required": list(schemas.PINHOLE_FIELDS), "properties": {"K": False}},
        {"title": "K", "required": ["K"], "properties": dict.fromkeys(schemas.PINHOLE_FIELDS, False)},
    ],
}
PREDICT_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": MULTIPART_SCHEMA,
                "encoding": {"image": {"contentType": ", ".join(schemas.IMAGE_MEDIA_TYPES)}},
            },
            "application/json": {"schema": schemas.PredictJSONRequest.model_json_schema()},
        },
    }
}


def _errors(*codes: int) -> dict[int | str, dict]:
    return {code: {"model": schemas.ErrorResponse} for code in codes}


PREDICT_ERRORS = _errors(400, 413, 415, 422, 503)
JPEG_RESPONSE = {200: {"content": {"image/jpeg": {"schema": {"type": "string", "format": "binary"}}}}}


@dataclass
class AppState:
    settings: ServiceSettings
    metrics: ServiceMetrics
    drain: Drain  # SIGTERM: see service/draining.py
    engine: Engine | None = None
    scheduler: InferenceScheduler | None = None
    ready: bool = False

    def predict_defaults(self) -> PredictOptions:
        """What a request leaves out: the server's duplicate rule (the threshold is the engine's)."""
        return PredictOptions(
            suppress_duplicates=self.settings.suppress_duplicates,
            duplicate_iou=self.settings.duplicate_iou,
            duplicate_centre_fraction=self.settings.duplicate_centre_fraction,
        )


@dataclass(frozen=True)
class ParsedPredict:
    image_bytes: bytes
    K: np.ndarray
    K_from_matrix: bool
    options: PredictOptions


@dataclass(frozen=True)
class PredictOutcome:
    response: schemas.PredictResponse
    image_rgb: np.ndarray  # as decoded: the full frame when run_predict was asked for it
    K: np.ndarray


# ----------------------------------------------------------------------------------------------------------
# Request parsing


async def read_body_limited(request: Request, limit: int) -> bytes:
    """The body, refusing (413) a declared or streamed length above `limit` without buffering it all."""
    declared = request.headers.get("content-length")
    if declared is not None:
        try:
            declared_bytes = int(declared)
        except ValueError:
            raise RequestError(400, "invalid Content-Length header") from None
        if declared_bytes > limit:
            raise RequestError(413, f"request body of {declared_bytes} bytes exceeds the limit of {limit}")
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise RequestError(413, f"request body exceeds the limit of {limit} bytes")
        chunks.append(chunk)
    body = b"".join(chunks)
    request._body = body  # so request.form() parses the bytes already read
    return body


def _media_type(request: Request) -> str:
    return request.headers.get("content-type", "").split(";")[0].strip().lower()


async def parse_predict_request(request: Request, state: AppState) -> ParsedPredict:
    media_type = _media_type(request)
    if media_type not in ("multipart/form-data", "application/json"):
        raise RequestError(
            415,
            f"unsupported content type {media_type or 'none'!r}: use multipart/form-data or application/json",
        )
    body = await read_body_limited(request, state.settings.max_body_bytes)
    if not body:
        raise RequestError(400, "empty request body")
    if media_type == "application/json":
        return _parse_json_body(body, state)
    return await _parse_multipart(request, state)


def _parse_json_body(body: bytes, state: AppState) -> ParsedPredict:
    try:
        payload = schemas.PredictJSONRequest.model_validate_json(body)
    except ValidationError as err:
        first = err.errors()[0]
        field = ".".join(str(part) for part in first["loc"]) or "body"
        raise RequestError(422, first["msg"], field=field) from None
    text = payload.image_base64.strip()
    if text.startswith("data:") and "," in text:
        text = text.split(",", 1)[1]
    try:
        image_bytes = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise RequestError(400, "not valid base64", field="image_base64") from None
    K = parse_intrinsics(payload.fx, payload.fy, payload.cx, payload.cy, payload.K)
    options = parse_options(
        payload.score_threshold,
        payload.max_detections,
        payload.classes,
        _class_names(state),
        payload.all_labels,
        payload.suppress_duplicates,
        state.predict_defaults(),
    )
    return ParsedPredict(image_bytes, K, payload.K is not None, options)


async def _parse_multipart(request: Request, state: AppState) -> ParsedPredict:
    limit = state.settings.max_body_bytes
    try:
        form = await request.form(max_files=2, max_fields=32, max_part_size=limit)
    except MultiPartException as err:
        raise RequestError(400, f"malformed multipart body: {err.message}") from None
    try:
        upload = form.get("image")
        if upload is None:
            raise RequestError(422, "missing (send the image as a file part named 'image')", field="image")
        if not isinstance(upload, UploadFile):
            raise RequestError(422, "must be a file part (with a filename), not a text field", field="image")
        image_bytes = await upload.read()

        def text(name: str) -> str | None:
            value = form.get(name)
            if isinstance(value, UploadFile):
                raise RequestError(422, "must be a text field, not a file", field=name)
            return value

        unknown = sorted(set(form.keys()) - set(MULTIPART_SCHEMA["properties"]))
        if unknown:
            raise RequestError(422, "unknown field (see the multipart schema)", field=unknown[0][:64])
        K_text = text("K")
        K = parse_intrinsics(text("fx"), text("fy"), text("cx"), text("cy"), K_text)
        options = parse_options(
            text("score_threshold"),
            text("max_detections"),
            text("classes"),
            _class_names(state),
            text("all_labels"),
            text("suppress_duplicates"),
            state.predict_defaults(),
        )
    finally:
        await form.close()
    return ParsedPredict(image_bytes, K, K_text is not None, options)


def _class_names(state: AppState) -> tuple[str, ...]:
    return state.engine.metadata.class_names if state.engine else ()


# ----------------------------------------------------------------------------------------------------------
# The pipeline


async def run_predict(request: Request, state: AppState, full_image: bool = False) -> PredictOutcome:
    started = time.perf_counter()
    parsed = await parse_predict_request(request, state)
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
        t3 = time.perf_counter()
        detections = build_detections(
            result.outputs, frame, parsed.K, (header.height, header.width), parsed.options, meta
        )
        finished = time.perf_counter()
    timings = schemas.Timings(
        decode_ms=decoded.decode_ms,
        preprocess_ms=decoded.preprocess_ms,
        queue_ms=result.queue_ms,
        inference_ms=result.inference_ms,
        postprocess_ms=(finished - t3) * 1e3,
        total_ms=(finished - started) * 1e3,
    )
    state.metrics.observe_stages(timings.model_dump())
    response = schemas.PredictResponse(
        request_id=request.state.request_id,
        model_name=meta.model_name,
        model_version=meta.model_version,
        image=schemas.ImageSize(width=header.width, height=header.height),
        timings=timings,
        detections=detections,
    )
    return PredictOutcome(response, decoded.image_rgb, parsed.K)


# ----------------------------------------------------------------------------------------------------------
# Middleware: request id, in-flight gauge, counts and latency by route template


class RequestMetricsMiddleware:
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


# ----------------------------------------------------------------------------------------------------------
# The app


def _error_response(
    status: int, message: str, field: str | None, request: Request, headers=None
) -> JSONResponse:  # noqa: ANN001
    body = schemas.ErrorResponse(
        error=message, field=field, request_id=getattr(request.state, "request_id", None)
    )
    return JSONResponse(body.model_dump(), status_code=status, headers=headers)


def create_app(settings: ServiceSettings | None = None, engine: Engine | None = None) -> FastAPI:
    """Build the app. Without `engine`, the lifespan loads `settings.model_path` (ConfigError if unset)."""
    settings = settings or ServiceSettings()
    state = AppState(settings=settings, metrics=ServiceMetrics(), drain=Drain(), engine=engine)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if state.engine is None:
            if settings.model_path is None:
                raise ConfigError("no model: set TINYPOSE_MODEL_PATH or pass --model")
            state.engine = load_engine(
                settings.model_path, settings.providers, settings.intra_op_threads, settings.intra_op_spin
            )
        state.metrics.model_load_seconds.set(state.engine.load_seconds)
        warmup_seconds = state.engine.warm_up(settings.warmup_runs, settings.batch_max_size)
        state.metrics.model_warmup_seconds.set(warmup_seconds)
        state.scheduler = InferenceScheduler(
            state.engine,
            state.metrics,
            max_concurrency=settings.max_concurrency,
            queue_size=settings.queue_size,
            batch_max_size=settings.batch_max_size,
            batch_timeout_ms=settings.batch_timeout_ms,
            retry_after_s=settings.retry_after_s,
        )
        await state.scheduler.start()
        state.ready = True
        log.info("engine %s ready on %s", state.engine.path, state.engine.providers)
        try:
            yield
        finally:
            state.ready = False
            await state.scheduler.stop()

    app = FastAPI(
        title="TinyDETR-Pose",
        version=SERVICE_VERSION,
        description="6DoF object pose estimation from one RGB frame and its camera intrinsics. Poses are "
        "in the OpenCV camera frame (x right, y down, z forward), translations in metres, quaternions "
        "(x, y, z, w).",
        lifespan=lifespan,
    )
    app.state.tinypose = state
    app.add_middleware(DrainMiddleware, drain=state.drain, retry_after_s=settings.retry_after_s)
    app.add_middleware(RequestMetricsMiddleware, metrics=state.metrics)  # outermost
    _install_error_handlers(app)

    api_key_header = APIKeyHeader(name=API_KEY_HEADER, auto_error=False)

    def require_api_key(key: str | None = Security(api_key_header)) -> None:
        expected = settings.api_key
        if expected is None:
            return
        given = (key or "").encode("utf-8", "surrogateescape")
        if not hmac.compare_digest(given, expected.get_secret_value().encode("utf-8")):
            raise RequestError(401, "missing or invalid API key", field=API_KEY_HEADER)

    protected = [Depends(require_api_key)]
    # The contract describes the server as configured: with a key every protected route answers 401 without
    # it; without one the header is optional (the empty requirement) and ignored.
    auth_errors = _errors(401) if settings.api_key is not None else {}
    auth_extra = {} if settings.api_key is not None else {"security": [{}]}

    @app.post(
        "/predict",
        response_model=schemas.PredictResponse,
        responses={**PREDICT_ERRORS, **auth_errors},
        openapi_extra={**PREDICT_BODY, **auth_extra},
        dependencies=protected,
        summary="Detect objects and estimate their 6DoF poses",
    )
    async def predict(request: Request) -> schemas.PredictResponse:
        return (await run_predict(request, state)).response

    @app.post(
        "/predict/visualize",
        response_class=Response,
        responses={**JPEG_RESPONSE, **PREDICT_ERRORS, **auth_errors},
        openapi_extra={**PREDICT_BODY, **auth_extra},
        dependencies=protected,
        summary="The frame as JPEG with each object's 3D box and axes drawn",
    )
    async def predict_visualize(request: Request) -> Response:
        from service.visualize import render_detections

        outcome = await run_predict(request, state, full_image=True)
        boxes = state.engine.metadata.object_boxes if state.engine else None
        jpeg = await run_in_threadpool(
            render_detections, outcome.image_rgb, outcome.response.detections, outcome.K, boxes
        )
        return Response(jpeg, media_type="image/jpeg")

    @app.get("/healthz", response_model=schemas.ProbeResponse, summary="Liveness")
    async def healthz() -> schemas.ProbeResponse:
        return schemas.ProbeResponse(status="ok")

    @app.get(
        "/readyz",
        response_model=schemas.ProbeResponse,
        responses={503: {"model": schemas.ProbeResponse}},
        summary="Readiness: engine loaded and warmed up",
    )
    async def readyz() -> Response:
        if state.drain.draining:
            return JSONResponse({"status": "draining"}, status_code=503)
        if state.ready:
            return JSONResponse({"status": "ok"})
        return JSONResponse({"status": "engine not ready"}, status_code=503)

    @app.get(
        "/v1/model",
        response_model=schemas.ModelInfo,
        responses={**_errors(503), **auth_errors},
        openapi_extra=auth_extra,
        dependencies=protected,
    )
    async def model_info() -> schemas.ModelInfo:
        engine = _engine(state)
        meta = engine.metadata
        return schemas.ModelInfo(
            model_name=meta.model_name,
            model_version=meta.model_version,
            format_version="1",
            class_names=list(meta.class_names),
            input_height=meta.input_hw[0],
            input_width=meta.input_hw[1],
            num_select=meta.num_select,
            score_threshold=meta.score_threshold,
            suppress_duplicates=settings.suppress_duplicates,
            objects=_model_objects(meta),
            providers=engine.providers,
            onnxruntime_version=engine.onnxruntime_version,
            service_version=SERVICE_VERSION,
            batch_max_size=settings.batch_max_size,
            max_concurrency=settings.max_concurrency,
        )

    @app.get(
        "/metrics",
        response_class=Response,
        responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}}}},
        summary="Prometheus metrics",
    )
    async def metrics() -> Response:
        return Response(state.metrics.render(), media_type=CONTENT_TYPE_LATEST)

    _add_kserve_routes(app, state, protected, auth_errors, auth_extra)
    add_demo_routes(app, settings)  # GET /, the browser page (off with demo_page=false)
    return app


def _model_objects(meta: EngineMetadata) -> list[schemas.ModelObject]:
    objects = []
    for class_id, label in enumerate(meta.class_names):
        box = meta.object_box(class_id)
        objects.append(
            schemas.ModelObject(
                class_id=class_id,
                label=label,
                obj_id=meta.obj_id(class_id),
                box_min_m=None if box is None else list(box.min_m),
                box_size_m=None if box is None else list(box.size_m),
                diameter_m=None if meta.diameters_m is None else meta.diameters_m[class_id],
            )
        )
    return objects


def _kserve_parameters(meta: EngineMetadata) -> schemas.ModelObjectParameters:
    """The class names, default score threshold, and the object ids and box sizes when known."""
    boxes = meta.object_boxes
    return schemas.ModelObjectParameters(
        class_names=list(meta.class_names),
        score_threshold=meta.score_threshold,
        obj_ids=None if meta.obj_ids is None else list(meta.obj_ids),
        object_box_size_m=None if boxes is None else [list(box.size_m) for box in boxes],
        object_box_min_m=None if boxes is None else [list(box.min_m) for box in boxes],
    )


def _engine(state: AppState) -> Engine:
    if state.engine is None or not state.ready:
        raise OverloadedError(state.settings.retry_after_s)
    return state.engine


def _add_kserve_routes(
    app: FastAPI, state: AppState, protected: list, auth_errors: dict, auth_extra: dict
) -> None:
    """KServe v2 / Open Inference Protocol health and metadata: 200 = true, 400 = false, empty body; a model
    name the server does not serve is a 404 with the JSON error body."""
    empty = {200: {"description": "True"}, 400: {"description": "False"}}

    def probe(flag: bool) -> Response:
        return Response(status_code=200 if flag else 400)

    @app.get("/v2/health/live", response_class=Response, responses=empty, tags=["kserve-v2"])
    async def v2_live() -> Response:
        return probe(True)

    @app.get("/v2/health/ready", response_class=Response, responses=empty, tags=["kserve-v2"])
    async def v2_ready() -> Response:
        return probe(state.ready and not state.drain.draining)

    @app.get("/v2", response_model=schemas.ServerMetadata, tags=["kserve-v2"])
    async def v2_server() -> schemas.ServerMetadata:
        return schemas.ServerMetadata(name="tinypose", version=SERVICE_VERSION, extensions=[])

    def known_model(model_name: str, model_version: str | None) -> Engine:
        engine = _engine(state)
        meta = engine.metadata
        if model_name != meta.model_name or model_version not in (None, meta.model_version):
            raise StarletteHTTPException(404, f"unknown model {model_name!r} (serving {meta.model_name!r})")
        return engine

    def metadata(engine: Engine) -> schemas.ModelMetadata:
        def tensors(items: list) -> list[schemas.TensorMetadata]:
            return [
                schemas.TensorMetadata(
                    name=item.name,
                    datatype=_KSERVE_TYPES.get(item.type, item.type),
                    shape=[dim if isinstance(dim, int) else -1 for dim in item.shape],
                )
                for item in items
            ]

        return schemas.ModelMetadata(
            name=engine.metadata.model_name,
            versions=[engine.metadata.model_version],
            platform="onnxruntime_onnx",
            inputs=tensors(engine.session.get_inputs()),
            outputs=tensors(engine.session.get_outputs()),
            parameters=_kserve_parameters(engine.metadata),
        )

    model_errors = {**_errors(404, 422, 503), **auth_errors}

    @app.get("/v2/models/{model_name}", response_model=schemas.ModelMetadata, responses=model_errors,
             openapi_extra=auth_extra, dependencies=protected, response_model_exclude_none=True,
             tags=["kserve-v2"])  # fmt: skip
    async def v2_model(model_name: str) -> schemas.ModelMetadata:
        return metadata(known_model(model_name, None))

    @app.get("/v2/models/{model_name}/versions/{model_version}", response_model=schemas.ModelMetadata,
             responses=model_errors, openapi_extra=auth_extra, dependencies=protected,
             response_model_exclude_none=True, tags=["kserve-v2"])  # fmt: skip
    async def v2_model_version(model_name: str, model_version: str) -> schemas.ModelMetadata:
        return metadata(known_model(model_name, model_version))

    @app.get("/v2/models/{model_name}/ready", response_class=Response,
             responses={**empty, **_errors(404, 422)}, tags=["kserve-v2"])  # fmt: skip
    async def v2_model_ready(model_name: str) -> Response:
        meta = state.engine.metadata if state.engine else None
        if meta is not None and meta.model_name != model_name:
            raise StarletteHTTPException(404, f"unknown model {model_name!r} (serving {meta.model_name!r})")
        ready = state.ready and not state.drain.draining
        return probe(ready and meta is not None)


_KSERVE_TYPES = {"tensor(float)": "FP32", "tensor(int64)": "INT64", "tensor(float16)": "FP16"}


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(RequestError)
    async def on_request_error(request: Request, err: RequestError) -> JSONResponse:
        return _error_response(err.status, err.message, err.field, request)

    @app.exception_handler(OverloadedError)
    async def on_overload(request: Request, err: OverloadedError) -> JSONResponse:
        headers = {"Retry-After": str(err.retry_after_s)}
        return _error_response(503, str(err), None, request, headers=headers)

    @app.exception_handler(StarletteHTTPException)
    async def on_http_error(request: Request, err: StarletteHTTPException) -> JSONResponse:
        return _error_response(err.status_code, str(err.detail), None, request, headers=err.headers)

    @app.exception_handler(RequestValidationError)
    async def on_validation_error(request: Request, err: RequestValidationError) -> JSONResponse:
        first = err.errors()[0] if err.errors() else {"loc": (), "msg": "invalid request"}
        field = ".".join(str(part) for part in first["loc"][1:]) or None
        return _error_response(422, str(first["msg"]), field, request)

    @app.exception_handler(Exception)
    async def on_bug(request: Request, err: Exception) -> JSONResponse:
        log.exception("unhandled error on %s", request.url.path)
        return _error_response(500, "internal server error", None, request)
