"""Typed service settings: `TINYPOSE_*` environment variables, overridden by `tinypose serve` flags.

Providers are listed in priority order and filtered by what the installed onnxruntime offers, so the same
settings work on a CPU box, a CUDA server and a Jetson.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from model.errors import ConfigError

DEFAULT_PROVIDERS: tuple[str, ...] = (
    "TensorrtExecutionProvider",
    "CUDAExecutionProvider",
    "CPUExecutionProvider",
)


class ServiceSettings(BaseSettings):
    """Everything the service needs at start-up. Environment: TINYPOSE_MODEL_PATH, TINYPOSE_API_KEY, ..."""

    model_config = SettingsConfigDict(env_prefix="TINYPOSE_", extra="ignore")

    model_path: Path | None = Field(None, description="The exported ONNX engine (`tinypose export`).")
    providers: Annotated[list[str], NoDecode] = Field(
        default_factory=lambda: list(DEFAULT_PROVIDERS),
        description="onnxruntime execution providers in priority order (comma separated in the env var).",
    )
    intra_op_threads: int = Field(0, ge=0, description="onnxruntime intra-op threads; 0 = one per core.")
    intra_op_spin: bool = Field(
        True, description="Let idle onnxruntime threads busy-wait between operators (off: yield the cores)."
    )
    intra_op_spin_between_calls: bool = Field(
        False,
        description="Keep onnxruntime's threads spinning after an engine call returns (its own default). "
        "Off, they stop at once and leave the cores to the HTTP work, decoding and answering, between calls; "
        "spinning inside a call still follows intra_op_spin.",
    )
    api_key: SecretStr | None = Field(None, description="When set, clients must send it as X-API-Key.")
    max_body_bytes: int = Field(10 * 1024 * 1024, gt=0, description="Largest accepted request body.")
    max_pixels: int = Field(40_000_000, gt=0, description="Largest accepted image (width x height).")
    engine_mode: Literal["auto", "batch", "parallel"] = Field(
        "auto",
        description="How the engine keeps the cores busy under load (service/engine_mode.py). batch: "
        "max_concurrency calls at once, each on every core, requests that queued merged into micro-batches; "
        "parallel: parallel_calls single-threaded calls at once, one request each (a lone request still "
        "gets every core); auto: time both on the engine at start-up and keep the faster (batch on a GPU).",
    )
    parallel_calls: int = Field(
        0,
        ge=0,
        description="Engine calls at once in parallel mode, one intra-op thread each; 0 = intra_op_threads, "
        "or one per usable core.",
    )
    max_concurrency: int = Field(1, ge=1, description="Engine calls running at the same time in batch mode.")
    queue_size: int = Field(16, ge=0, description="Requests that may wait; beyond that the answer is 503.")
    batch_max_size: int = Field(
        4,
        ge=1,
        description="Dynamic micro-batching in batch mode: at most this many waiting requests share one "
        "engine call (1 = off). Whether batches beat parallel calls depends on the engine and the CPU: "
        "engine_mode=auto times both at start-up.",
    )
    batch_timeout_ms: float = Field(
        0.0,
        ge=0.0,
        description="How long a batch waits for more requests after taking those already queued; 0 = never "
        "wait, so a lone request is not delayed.",
    )
    fast_jpeg_decode: bool = Field(
        True,
        description="Decode large JPEGs at 1/2, 1/4 or 1/8 size in libjpeg when the engine input is that "
        "much smaller (about 2x faster; pixels within half a grey level of a full decode and resize).",
    )
    suppress_duplicates: bool = Field(
        True,
        description="Drop a detection when a higher-scoring one of its class overlaps its box with IoU above "
        "duplicate_iou or has its 3D centre within duplicate_centre_fraction of the object's diameter; the "
        "default of a request's suppress_duplicates.",
    )
    duplicate_iou: float = Field(0.5, ge=0.0, le=1.0, description="Box IoU above which a detection repeats.")
    duplicate_centre_fraction: float = Field(
        0.25,
        ge=0.0,
        description="3D centres closer than this fraction of the object's diameter are one object (engines "
        "without tinypose.diameters_m use the box rule alone).",
    )
    warmup_runs: int = Field(2, ge=0, description="Engine calls at start-up before /readyz says ready.")
    retry_after_s: int = Field(1, ge=1, description="Retry-After of a 503 when the queue is full.")
    drain_timeout_s: float = Field(
        10.0,
        ge=0.0,
        description="On SIGTERM: how long the requests already inside may take to be answered while new "
        "work gets 503 and /readyz says draining, before the listener closes (service/draining.py).",
    )
    demo_page: bool = Field(
        True,
        description="Serve the browser demo page at GET / (static files in service/static/, outside the API "
        "contract); false in production.",
    )
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)

    @field_validator("providers", mode="before")
    @classmethod
    def _split_providers(cls, value: object) -> object:
        if isinstance(value, str):
            return [name.strip() for name in value.split(",") if name.strip()]
        return value

    @field_validator("api_key", mode="before")
    @classmethod
    def _empty_key_is_none(cls, value: object) -> object:
        return None if value in ("", None) else value


def resolve_providers(requested: list[str] | tuple[str, ...], available: list[str]) -> list[str]:
    """Keep the requested providers that onnxruntime offers, in the requested order; CPU is always last."""
    unknown = [name for name in requested if not name.endswith("ExecutionProvider")]
    if unknown:
        raise ConfigError(f"providers: {unknown} are not onnxruntime execution provider names")
    chosen = [name for name in requested if name in available and name != "CPUExecutionProvider"]
    return [*chosen, "CPUExecutionProvider"]


def load_settings(**overrides: object) -> ServiceSettings:
    """Settings from the environment with explicit overrides (CLI flags) on top; bad values -> ConfigError."""
    from pydantic import ValidationError

    try:
        return ServiceSettings(**{key: value for key, value in overrides.items() if value is not None})
    except ValidationError as err:
        first = err.errors()[0]
        field = ".".join(str(part) for part in first["loc"])
        raise ConfigError(f"setting {field}: {first['msg']}") from None
