"""Python clients of the service (httpx, sync and async) that return the typed response models.

    with TinyPoseClient("http://127.0.0.1:8000") as client:
        result = client.predict("frame.jpg", intrinsics=(fx, fy, cx, cy))
        for det in result.detections: print(det.label, det.obj_id, det.translation_m)

A non-2xx answer raises `ServiceError` (a TinyPoseError) with the status, message and field.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import httpx

from model.errors import TinyPoseError
from service.schemas import ModelInfo, PredictResponse

IntrinsicsLike = Sequence[float] | Sequence[Sequence[float]]


class ServiceError(TinyPoseError):
    def __init__(self, status: int, message: str, field: str | None = None) -> None:
        super().__init__(f"HTTP {status}: {message}" + (f" [{field}]" if field else ""))
        self.status = status
        self.message = message
        self.field = field


def _image_bytes(image: bytes | str | Path) -> bytes:
    if isinstance(image, bytes):
        return image
    path = Path(image)
    if not path.is_file():
        raise TinyPoseError(f"{path}: image file not found")
    return path.read_bytes()


def _form_fields(
    intrinsics: IntrinsicsLike,
    score_threshold: float | None,
    max_detections: int | None,
    classes: Sequence[str | int] | None,
    all_labels: bool = False,
    suppress_duplicates: bool | None = None,
) -> dict[str, str]:
    values = list(intrinsics)
    if len(values) == 4 and all(isinstance(v, int | float) for v in values):
        fields = {name: repr(float(v)) for name, v in zip(("fx", "fy", "cx", "cy"), values, strict=True)}
    else:
        fields = {"K": json.dumps([[float(v) for v in row] for row in values])}  # type: ignore[union-attr]
    if score_threshold is not None:
        fields["score_threshold"] = repr(float(score_threshold))
    if max_detections is not None:
        fields["max_detections"] = str(int(max_detections))
    if classes is not None:
        fields["classes"] = json.dumps(list(classes))
    if all_labels:
        fields["all_labels"] = "true"
    if suppress_duplicates is not None:
        fields["suppress_duplicates"] = "true" if suppress_duplicates else "false"
    return fields


def _check(response: httpx.Response) -> httpx.Response:
    if response.is_success:
        return response
    try:
        body = response.json()
        message, field = str(body.get("error", response.text)), body.get("field")
    except (ValueError, AttributeError):
        message, field = response.text[:200] or response.reason_phrase, None
    raise ServiceError(response.status_code, message, field)


def _headers(api_key: str | None) -> dict[str, str]:
    return {"X-API-Key": api_key} if api_key else {}


class TinyPoseClient:
    """Blocking client; one keep-alive connection pool per instance."""

    def __init__(self, base_url: str, api_key: str | None = None, timeout: float = 30.0) -> None:
        self._http = httpx.Client(base_url=base_url, headers=_headers(api_key), timeout=timeout)

    def __enter__(self) -> TinyPoseClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _post(self, route: str, image, intrinsics, **filters) -> httpx.Response:  # noqa: ANN001, ANN003
        files = {"image": ("image", _image_bytes(image), "application/octet-stream")}
        return _check(self._http.post(route, files=files, data=_form_fields(intrinsics, **filters)))

    def predict(
        self,
        image: bytes | str | Path,
        intrinsics: IntrinsicsLike,
        score_threshold: float | None = None,
        max_detections: int | None = None,
        classes: Sequence[str | int] | None = None,
        all_labels: bool = False,
        suppress_duplicates: bool | None = None,
    ) -> PredictResponse:
        """POST /predict; `intrinsics` is (fx, fy, cx, cy) or a 3x3 K in original-image pixels. Options left
        None take the server's defaults (the engine's score threshold, the server's duplicate rule)."""
        response = self._post(
            "/predict", image, intrinsics,
            score_threshold=score_threshold,
            max_detections=max_detections,
            classes=classes,
            all_labels=all_labels,
            suppress_duplicates=suppress_duplicates,
        )  # fmt: skip
        return PredictResponse.model_validate_json(response.content)

    def visualize(
        self,
        image: bytes | str | Path,
        intrinsics: IntrinsicsLike,
        score_threshold: float | None = None,
        max_detections: int | None = None,
        classes: Sequence[str | int] | None = None,
        all_labels: bool = False,
        suppress_duplicates: bool | None = None,
    ) -> bytes:
        """POST /predict/visualize: the annotated frame as JPEG bytes."""
        return self._post(
            "/predict/visualize", image, intrinsics,
            score_threshold=score_threshold,
            max_detections=max_detections,
            classes=classes,
            all_labels=all_labels,
            suppress_duplicates=suppress_duplicates,
        ).content  # fmt: skip

    def model_info(self) -> ModelInfo:
        return ModelInfo.model_validate_json(_check(self._http.get("/v1/model")).content)

    def healthy(self) -> bool:
        return self._http.get("/healthz").status_code == 200

    def ready(self) -> bool:
        return self._http.get("/readyz").status_code == 200


class AsyncTinyPoseClient:
    """The same API for asyncio code: `async with AsyncTinyPoseClient(url) as c: await c.predict(...)`."""

    def __init__(self, base_url: str, api_key: str | None = None, timeout: float = 30.0) -> None:
        self._http = httpx.AsyncClient(base_url=base_url, headers=_headers(api_key), timeout=timeout)

    async def __aenter__(self) -> AsyncTinyPoseClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _post(self, route: str, image, intrinsics, **filters) -> httpx.Response:  # noqa: ANN001, ANN003
        files = {"image": ("image", _image_bytes(image), "application/octet-stream")}
        return _check(await self._http.post(route, files=files, data=_form_fields(intrinsics, **filters)))

    async def predict(
        self,
        image: bytes | str | Path,
        intrinsics: IntrinsicsLike,
        score_threshold: float | None = None,
        max_detections: int | None = None,
        classes: Sequence[str | int] | None = None,
        all_labels: bool = False,
        suppress_duplicates: bool | None = None,
    ) -> PredictResponse:
        response = await self._post(
            "/predict", image, intrinsics,
            score_threshold=score_threshold,
            max_detections=max_detections,
            classes=classes,
            all_labels=all_labels,
            suppress_duplicates=suppress_duplicates,
        )  # fmt: skip
        return PredictResponse.model_validate_json(response.content)

    async def visualize(
        self,
        image: bytes | str | Path,
        intrinsics: IntrinsicsLike,
        score_threshold: float | None = None,
        max_detections: int | None = None,
        classes: Sequence[str | int] | None = None,
        all_labels: bool = False,
        suppress_duplicates: bool | None = None,
    ) -> bytes:
        response = await self._post(
            "/predict/visualize", image, intrinsics,
            score_threshold=score_threshold,
            max_detections=max_detections,
            classes=classes,
            all_labels=all_labels,
            suppress_duplicates=suppress_duplicates,
        )  # fmt: skip
        return response.content

    async def model_info(self) -> ModelInfo:
        return ModelInfo.model_validate_json(_check(await self._http.get("/v1/model")).content)

    async def ready(self) -> bool:
        return (await self._http.get("/readyz")).status_code == 200
