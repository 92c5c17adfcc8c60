"""KServe v2 / Open Inference Protocol health and metadata: 200 = true, 400 = false, empty body; a model name
the server does not serve is a 404 with the JSON error body."""

from __future__ import annotations

from fastapi import APIRouter, Depends
from fastapi.responses import Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from model.onnx_contract import EngineMetadata
from service import schemas
from service.deps import AppState, RouteAuth, app_state, ready_engine
from service.engine import Engine
from service.openapi import PROBE_RESPONSES, SERVICE_VERSION, error_responses

TAGS = ["kserve-v2"]
_KSERVE_TYPES = {"tensor(float)": "FP32", "tensor(int64)": "INT64", "tensor(float16)": "FP16"}


def probe(flag: bool) -> Response:
    return Response(status_code=200 if flag else 400)


async def v2_live() -> Response:
    return probe(True)


async def v2_ready(state: AppState = Depends(app_state)) -> Response:
    return probe(state.ready and not state.drain.draining)


async def v2_server() -> schemas.ServerMetadata:
    return schemas.ServerMetadata(name="tinypose", version=SERVICE_VERSION, extensions=[])


async def v2_model(model_name: str, state: AppState = Depends(app_state)) -> schemas.ModelMetadata:
    return model_metadata(await known_model(state, model_name, None))


async def v2_model_version(
    model_name: str, model_version: str, state: AppState = Depends(app_state)
) -> schemas.ModelMetadata:
    return model_metadata(await known_model(state, model_name, model_version))


async def v2_model_ready(model_name: str, state: AppState = Depends(app_state)) -> Response:
    meta = state.engine.metadata if state.engine else None
    if meta is not None and meta.model_name != model_name:
        raise StarletteHTTPException(404, f"unknown model {model_name!r} (serving {meta.model_name!r})")
    ready = state.ready and not state.drain.draining
    return probe(ready and meta is not None)


async def known_model(state: AppState, model_name: str, model_version: str | None) -> Engine:
    """The engine when it serves that name (and version, when given): else a 404, a 503 while not ready."""
    engine = await ready_engine(state)
    meta = engine.metadata
    if model_name != meta.model_name or model_version not in (None, meta.model_version):
        raise StarletteHTTPException(404, f"unknown model {model_name!r} (serving {meta.model_name!r})")
    return engine


def model_metadata(engine: Engine) -> schemas.ModelMetadata:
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
        parameters=model_parameters(engine.metadata),
    )


def model_parameters(meta: EngineMetadata) -> schemas.ModelObjectParameters:
    """The class names, default score threshold, and the object ids and box sizes when known."""
    boxes = meta.object_boxes
    return schemas.ModelObjectParameters(
        class_names=list(meta.class_names),
        score_threshold=meta.score_threshold,
        obj_ids=None if meta.obj_ids is None else list(meta.obj_ids),
        object_box_size_m=None if boxes is None else [list(box.size_m) for box in boxes],
        object_box_min_m=None if boxes is None else [list(box.min_m) for box in boxes],
    )


def add_routes(router: APIRouter, auth: RouteAuth) -> None:
    metadata_route = {
        "response_model": schemas.ModelMetadata,
        "responses": {**error_responses(404, 422, 503), **auth.errors},
        "openapi_extra": auth.extra,
        "dependencies": auth.dependencies,
        "response_model_exclude_none": True,
    }
    probe_route = {"response_class": Response, "responses": PROBE_RESPONSES}
    get = {"methods": ["GET"], "tags": TAGS}
    router.add_api_route("/v2/health/live", v2_live, **get, **probe_route)
    router.add_api_route("/v2/health/ready", v2_ready, **get, **probe_route)
    router.add_api_route("/v2", v2_server, **get, response_model=schemas.ServerMetadata)
    router.add_api_route("/v2/models/{model_name}", v2_model, **get, **metadata_route)
    router.add_api_route("/v2/models/{model_name}/versions/{model_version}", v2_model_version, **get,
                         **metadata_route)  # fmt: skip
    router.add_api_route("/v2/models/{model_name}/ready", v2_model_ready, **get, response_class=Response,
                         responses={**PROBE_RESPONSES, **error_responses(404, 422)})  # fmt: skip
