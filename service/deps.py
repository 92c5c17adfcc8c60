"""What the routes depend on: the app's state, the API key check, the engine once it is ready; and how the
configured key shapes the contract of the protected routes (`RouteAuth`)."""

from __future__ import annotations

import hmac
from dataclasses import dataclass, field

from fastapi import Depends, Request, Security
from fastapi.security import APIKeyHeader

from service.batching import InferenceScheduler
from service.draining import Drain
from service.engine import Engine
from service.engine_mode import EnginePlan
from service.errors import OverloadedError, RequestError
from service.inputs import PredictOptions
from service.metrics import ServiceMetrics
from service.openapi import error_responses
from service.settings import ServiceSettings

API_KEY_HEADER = "X-API-Key"


@dataclass
class AppState:
    """One app's settings, metrics, drain flag (SIGTERM: service/draining.py), engine, its mode and the
    scheduler; the lifespan fills in the engine, the plan and the scheduler and says when it is ready."""

    settings: ServiceSettings
    metrics: ServiceMetrics
    drain: Drain
    engine: Engine | None = None
    plan: EnginePlan | None = None
    scheduler: InferenceScheduler | None = None
    ready: bool = False

    def predict_defaults(self) -> PredictOptions:
        """What a request leaves out: the server's duplicate rule (the threshold is the engine's)."""
        return PredictOptions(
            suppress_duplicates=self.settings.suppress_duplicates,
            duplicate_iou=self.settings.duplicate_iou,
            duplicate_centre_fraction=self.settings.duplicate_centre_fraction,
        )

    def class_names(self) -> tuple[str, ...]:
        return self.engine.metadata.class_names if self.engine else ()


async def app_state(request: Request) -> AppState:
    return request.app.state.tinypose


async def ready_engine(state: AppState = Depends(app_state)) -> Engine:
    """The engine, or a 503 with Retry-After while it is not loaded and warmed up."""
    if state.engine is None or not state.ready:
        raise OverloadedError(state.settings.retry_after_s)
    return state.engine


api_key_header = APIKeyHeader(name=API_KEY_HEADER, auto_error=False)


async def require_api_key(request: Request, key: str | None = Security(api_key_header)) -> None:
    """A 401 unless the request carries the configured key (constant-time comparison); no key, no check."""
    expected = request.app.state.tinypose.settings.api_key
    if expected is None:
        return
    given = (key or "").encode("utf-8", "surrogateescape")
    if not hmac.compare_digest(given, expected.get_secret_value().encode("utf-8")):
        raise RequestError(401, "missing or invalid API key", field=API_KEY_HEADER)


@dataclass(frozen=True)
class RouteAuth:
    """What the API key adds to a protected route: the check, and the contract describing the server as
    configured. With a key every protected route answers 401 without it; without one the header is optional
    (the empty security requirement) and ignored."""

    dependencies: list = field(default_factory=lambda: [Depends(require_api_key)])
    errors: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    @classmethod
    def for_settings(cls, settings: ServiceSettings) -> RouteAuth:
        if settings.api_key is not None:
            return cls(errors=error_responses(401))
        return cls(extra={"security": [{}]})
