"""End to end with the real exporter: a uvicorn server on 127.0.0.1, the httpx client, the committed
openapi.yaml as the response contract, and schemathesis finding no 5xx."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest
import yaml

from service.client import AsyncTinyPoseClient, ServiceError, TinyPoseClient
from tests.service_exported_engine import REPO, running_server, session_engine

pytestmark = pytest.mark.slow
K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def engine_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return session_engine(tmp_path_factory)


def rendered_frame(height: int = 480, width: int = 640) -> bytes:
    """A frame with a 3D box rendered by projecting its edges with K (what a camera would see)."""
    image = np.full((height, width, 3), (90, 110, 130), np.uint8)
    corners = np.array([[x, y, z] for x in (-0.05, 0.05) for y in (-0.04, 0.04) for z in (-0.03, 0.03)])
    uv = (corners + [0.02, -0.01, 0.7]) @ K.T
    uv = (uv[:, :2] / uv[:, 2:]).astype(int)
    hull = cv2.convexHull(uv.astype(np.int32))
    cv2.fillConvexPoly(image, hull, (40, 160, 220))
    return cv2.imencode(".jpg", image)[1].tobytes()


@pytest.fixture(scope="module")
def server(engine_path: Path):
    with running_server(engine_path) as url:
        yield url


def _response_validator(schema_name: str) -> jsonschema.Draft202012Validator:
    spec = yaml.safe_load((REPO / "openapi.yaml").read_text())
    return jsonschema.Draft202012Validator(
        {"$ref": f"#/components/schemas/{schema_name}", "components": spec["components"]}
    )


def test_real_server_answers_a_rendered_frame_per_the_committed_contract(server: str) -> None:
    frame = rendered_frame()
    with TinyPoseClient(server) as client:
        result = client.predict(frame, (600.0, 600.0, 320.0, 240.0), score_threshold=0.0, max_detections=5)
        fields = {"fx": "600", "fy": "600", "cx": "320", "cy": "240", "score_threshold": "0"}
        raw = client._http.post("/predict", files={"image": ("f.jpg", frame)}, data=fields)
        info = client.model_info()
        jpeg = client.visualize(frame, K.tolist(), score_threshold=0.0, max_detections=3)
        with pytest.raises(ServiceError) as bad:
            client.predict(b"not an image", (600.0, 600.0, 320.0, 240.0))
        assert bad.value.status == 400 and bad.value.field == "image"
        assert client.healthy()
    assert raw.status_code == 200
    _response_validator("PredictResponse").validate(raw.json())
    _response_validator("ModelInfo").validate(info.model_dump())
    assert info.model_name == result.model_name == "tinydetr-pose-tiny"
    assert (info.input_height, info.input_width) == (192, 256)
    assert len(result.detections) == 5 and result.image.width == 640
    for det in result.detections:
        # Independent check of the pose maths: the centre is t projected with the request's K.
        t = np.array(det.translation_m)
        np.testing.assert_allclose(det.center_px, (K @ t)[:2] / t[2], rtol=1e-6)
        R = np.array(det.rotation)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-4)
    assert cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR).shape == (480, 640, 3)


def test_async_client_against_the_real_server(server: str) -> None:
    async def go() -> list:
        async with AsyncTinyPoseClient(server) as client:
            calls = [client.predict(rendered_frame(), (600.0, 600.0, 320.0, 240.0), 0.0, 2) for _ in range(3)]
            return await asyncio.gather(*calls)

    results = asyncio.run(go())
    # Concurrent requests may share one micro-batched engine call: equal up to float rounding.
    for result in results[1:]:
        assert [d.class_id for d in result.detections] == [d.class_id for d in results[0].detections]
        for mine, first in zip(result.detections, results[0].detections, strict=True):
            np.testing.assert_allclose(mine.translation_m, first.translation_m, rtol=1e-4, atol=1e-6)
            np.testing.assert_allclose(mine.box_xyxy, first.box_xyxy, rtol=1e-4, atol=1e-3)
    assert len({r.request_id for r in results}) == 3


def test_load_generator_is_bounded_and_counts_every_request(server: str, engine_path: Path) -> None:
    from loadtest.loadtest import main as loadtest_main
    from loadtest.loadtest import run_http, run_raw_engine

    frame = rendered_frame()
    closed = run_http(server, frame, (600.0, 600.0, 320.0, 240.0), "concurrency", 2, 0, 30.0, max_requests=6)
    assert closed.requests == 6 and not closed.errors_by_status and closed.p50_ms > 0
    started = time.perf_counter()
    opened = run_http(server, frame, (600.0, 600.0, 320.0, 240.0), "rate", 0, 20.0, 0.5, max_requests=None)
    assert time.perf_counter() - started < 20  # 10 scheduled starts in 0.5 s, then the stragglers finish
    assert opened.requests == 10 and not opened.errors_by_status
    raw = run_raw_engine(engine_path, frame, (600.0, 600.0, 320.0, 240.0), 1, 30.0, max_requests=3)
    assert raw.requests == 3
    with pytest.raises(SystemExit, match="refusing"):
        loadtest_main(["--url", "http://192.0.2.1:8000", "--max-requests", "1"])


@pytest.fixture(scope="module")
def api_schema(engine_path: Path):
    import schemathesis
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.engine import load_engine
    from service.settings import ServiceSettings

    engine = load_engine(engine_path, ["CPUExecutionProvider"])
    app = create_app(ServiceSettings(warmup_runs=1, max_body_bytes=1_000_000), engine)
    with TestClient(app):  # runs the lifespan: engine warmed, scheduler started
        yield schemathesis.openapi.from_asgi("/openapi.json", app)


def test_schemathesis_finds_no_server_error(api_schema) -> None:  # noqa: ANN001 - a schemathesis schema
    """Property-based requests from the app's own OpenAPI: never a 5xx, every answer as documented."""
    from hypothesis import HealthCheck, given, settings
    from schemathesis.checks import not_a_server_error
    from schemathesis.specs.openapi.checks import response_schema_conformance

    operations = [result.ok() for result in api_schema.get_all_operations()]
    assert {op.path for op in operations} >= {"/predict", "/predict/visualize", "/v1/model", "/healthz"}
    for operation in operations:

        @given(case=operation.as_strategy())
        @settings(max_examples=6, deadline=None, database=None, suppress_health_check=list(HealthCheck))
        def check(case) -> None:  # noqa: ANN001 - a schemathesis Case
            case.call_and_validate(checks=[not_a_server_error, response_schema_conformance])

        check()
