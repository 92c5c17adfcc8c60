"""GET /v1/model: what the loaded engine is, knows and runs on, and the defaults a request gets."""

from __future__ import annotations

from fastapi import APIRouter, Depends

from model.onnx_contract import EngineMetadata
from service import schemas
from service.deps import AppState, RouteAuth, app_state, ready_engine
from service.engine import Engine
from service.openapi import SERVICE_VERSION, error_responses


async def model_info(
    state: AppState = Depends(app_state), engine: Engine = Depends(ready_engine)
) -> schemas.ModelInfo:
    meta, settings, plan = engine.metadata, state.settings, state.plan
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
        objects=model_objects(meta),
        providers=engine.providers,
        onnxruntime_version=engine.onnxruntime_version,
        service_version=SERVICE_VERSION,
        engine_mode=plan.mode if plan else "batch",
        batch_max_size=plan.batch_max_size if plan else settings.batch_max_size,
        max_concurrency=plan.calls if plan else settings.max_concurrency,
    )


def model_objects(meta: EngineMetadata) -> list[schemas.ModelObject]:
    """One entry per class, in class-index order; the object fields are None where the engine lacks them."""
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


def add_routes(router: APIRouter, auth: RouteAuth) -> None:
    router.add_api_route(
        "/v1/model",
        model_info,
        methods=["GET"],
        response_model=schemas.ModelInfo,
        responses={**error_responses(503), **auth.errors},
        openapi_extra=auth.extra,
        dependencies=auth.dependencies,
    )
