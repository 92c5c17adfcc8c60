"""The app factory: `create_app(settings, engine)` builds the FastAPI app from the routers; its lifespan loads
and warms the engine and runs the scheduler.

Routes (`service/routers/`): POST /predict (multipart or JSON), POST /predict/visualize (JPEG), GET /healthz,
/readyz, /metrics, /v1/model and the KServe v2 health and metadata routes. Every client mistake is a JSON
`ErrorResponse` with a 4xx status naming the field; overload is a 503 with Retry-After; nothing a client
sends yields a 500 (`service/middleware.py`).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import AsyncIterator

from fastapi import FastAPI

from model.errors import ConfigError
from service.batching import InferenceScheduler
from service.demo import add_demo_routes
from service.deps import AppState, RouteAuth
from service.draining import Drain, DrainMiddleware
from service.engine import Engine, load_engine, provider_mismatch
from service.engine_mode import plan_engine
from service.metrics import ServiceMetrics
from service.middleware import RequestMetricsMiddleware, install_error_handlers, log
from service.openapi import DESCRIPTION, SERVICE_VERSION, TITLE
from service.routers import health, kserve, model, predict
from service.settings import ServiceSettings


@contextlib.asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Load the engine unless one was given, warm it up, choose its mode (service/engine_mode.py), start the
    scheduler; on the way out, stop it."""
    state: AppState = app.state.tinypose
    settings = state.settings
    if state.engine is None:
        if settings.model_path is None:
            raise ConfigError("no model: set TINYPOSE_MODEL_PATH or pass --model")
        state.engine = load_engine(
            settings.model_path, settings.providers, settings.intra_op_threads, settings.intra_op_spin,
            settings.intra_op_spin_between_calls,
        )  # fmt: skip
    state.metrics.model_load_seconds.set(state.engine.load_seconds)
    mismatch = provider_mismatch(state.engine.metadata, state.engine.providers)
    if mismatch:
        log.warning("engine %s: %s", state.engine.path, mismatch)
    started = time.perf_counter()
    state.engine.warm_up(settings.warmup_runs, settings.batch_max_size)
    state.plan = plan = plan_engine(settings, state.engine)  # auto times batch against parallel calls
    state.metrics.model_warmup_seconds.set(time.perf_counter() - started)
    parallel = plan.parallel_engine is not None
    state.scheduler = InferenceScheduler(
        plan.parallel_engine or state.engine,
        state.metrics,
        max_concurrency=plan.calls,
        queue_size=settings.queue_size,
        batch_max_size=plan.batch_max_size,
        batch_timeout_ms=settings.batch_timeout_ms,
        retry_after_s=settings.retry_after_s,
        solo_engine=state.engine if parallel else None,
    )
    await state.scheduler.start()
    state.ready = True
    log.info("engine %s ready on %s; %s", state.engine.path, state.engine.providers, plan.describe())
    try:
        yield
    finally:
        state.ready = False
        await state.scheduler.stop()


def create_app(settings: ServiceSettings | None = None, engine: Engine | None = None) -> FastAPI:
    """Build the app. Without `engine`, the lifespan loads `settings.model_path` (ConfigError if unset)."""
    settings = settings or ServiceSettings()
    state = AppState(settings=settings, metrics=ServiceMetrics(), drain=Drain(), engine=engine)
    app = FastAPI(title=TITLE, version=SERVICE_VERSION, description=DESCRIPTION, lifespan=lifespan)
    app.state.tinypose = state
    app.add_middleware(DrainMiddleware, drain=state.drain, retry_after_s=settings.retry_after_s)
    app.add_middleware(RequestMetricsMiddleware, metrics=state.metrics)  # outermost
    install_error_handlers(app)
    auth = RouteAuth.for_settings(settings)
    for routes in (predict, health, model, kserve):  # added to the app's own router: one flat route list
        routes.add_routes(app.router, auth)
    add_demo_routes(app, settings)  # GET /, the browser page (off with demo_page=false)
    return app
