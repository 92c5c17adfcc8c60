"""The app against a tiny contract-honouring ONNX graph: correct answers, every bad input a 4xx, metrics."""

from __future__ import annotations

import base64
import json
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families

from service.app import create_app
from service.engine import load_engine
from service.settings import ServiceSettings
from tests.service_onnx_graph import build_contract_graph

INTRINSICS = {"fx": "500", "fy": "500", "cx": "320", "cy": "240"}


@pytest.fixture(scope="module")
def graph_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_contract_graph(tmp_path_factory.mktemp("graph") / "contract.onnx")


def _client(graph_path: Path, **overrides: object) -> TestClient:
    settings = ServiceSettings(model_path=graph_path, providers=["CPUExecutionProvider"], warmup_runs=1,
                               **overrides)  # fmt: skip
    return TestClient(create_app(settings))


@pytest.fixture(scope="module")
def client(graph_path: Path):
    with _client(graph_path, max_body_bytes=2_000_000, max_pixels=5_000_000) as client:
        yield client


def _jpeg(height: int = 480, width: int = 640, value: int = 128) -> bytes:
    image = np.full((height, width, 3), value, dtype=np.uint8)
    cv2.circle(image, (width // 2, height // 2), min(height, width) // 4, (30, 200, 90), -1)
    return cv2.imencode(".jpg", image)[1].tobytes()


def _post(client: TestClient, data: dict | None = None, image: bytes | None = None, route: str = "/predict"):
    files = {"image": ("frame.jpg", _jpeg() if image is None else image, "image/jpeg")}
    return client.post(route, files=files, data=INTRINSICS if data is None else data)


def _assert_error(response, status: int, field: str | None = None) -> dict:
    assert response.status_code == status, response.text
    body = response.json()
    assert body["error"]
    if field is not None:
        assert body["field"] == field, body
    return body


def _png_header_only(width: int, height: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + chunk + struct.pack(">I", zlib.crc32(chunk))


# ----------------------------------------------------------------------------------------------------------


def test_predict_maps_results_back_to_the_original_image(client: TestClient) -> None:
    response = _post(client, data={**INTRINSICS, "score_threshold": "0.3"})
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["image"] == {"width": 640, "height": 480}
    assert body["camera_frame"] == "opencv_camera"
    assert body["model_name"] == "contract-test" and body["request_id"]
    scores = [d["score"] for d in body["detections"]]
    assert scores == sorted(scores, reverse=True) and min(scores) >= 0.3 and len(scores) == 3
    for det in body["detections"]:
        x0, y0, x1, y1 = det["box_xyxy"]
        # The graph's translation is its box centre back-projected: mapped back, the two must agree.
        np.testing.assert_allclose(det["center_px"], [(x0 + x1) / 2, (y0 + y1) / 2], atol=1e-2)
        assert det["depth_m"] == pytest.approx(det["translation_m"][2])
        R = np.array(det["rotation"])
        x, y, z, w = det["quaternion_xyzw"]
        assert w >= 0 and np.linalg.norm([x, y, z, w]) == pytest.approx(1.0)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)
        assert z == pytest.approx(np.sin(0.15), abs=1e-5) and w == pytest.approx(np.cos(0.15), abs=1e-5)
    # 640x480 into 256x192 is a pure 2.5x scale: the first box (centre of the input, 60x40) maps exactly.
    first = body["detections"][0]
    np.testing.assert_allclose(first["box_xyxy"], [245, 190, 395, 290], atol=1e-3)
    assert set(body["timings"]) == {"decode_ms", "preprocess_ms", "queue_ms", "inference_ms",
                                    "postprocess_ms", "total_ms"}  # fmt: skip


def test_predict_filters_and_json_body_and_K(client: TestClient) -> None:
    only_mug = _post(client, data={**INTRINSICS, "score_threshold": "0", "classes": "mug"}).json()
    assert [d["label"] for d in only_mug["detections"]] == ["mug"]
    top1 = _post(client, data={**INTRINSICS, "score_threshold": "0", "max_detections": "1"}).json()
    assert len(top1["detections"]) == 1
    K = [[500, 0, 320], [0, 500, 240], [0, 0, 1]]
    # 1.0 is an integer to JSON Schema, in a JSON body and as form text alike.
    top1_json = client.post("/predict", json={"image_base64": base64.b64encode(_jpeg()).decode(), "K": K,
                                              "score_threshold": 0, "max_detections": 1.0})  # fmt: skip
    top1_form = _post(client, data={**INTRINSICS, "score_threshold": "0", "max_detections": "1.0"})
    assert len(top1_json.json()["detections"]) == len(top1_form.json()["detections"]) == 1
    via_K = _post(client, data={"K": json.dumps(K)}).json()
    via_json = client.post(
        "/predict", json={"image_base64": base64.b64encode(_jpeg()).decode(), "K": K}
    ).json()
    via_params = _post(client).json()
    assert via_K["detections"] == via_json["detections"] == via_params["detections"]
    # The graph's four entries are four queries, so asking for every label changes nothing (JSON or form).
    all_json = client.post(
        "/predict", json={"image_base64": base64.b64encode(_jpeg()).decode(), "K": K, "all_labels": True}
    ).json()
    all_form = _post(client, data={**INTRINSICS, "all_labels": "true"}).json()
    assert all_json["detections"] == all_form["detections"] == via_params["detections"]


def test_visualize_returns_a_jpeg_of_the_frame(client: TestClient) -> None:
    response = _post(client, route="/predict/visualize")
    assert response.status_code == 200 and response.headers["content-type"] == "image/jpeg"
    drawn = cv2.imdecode(np.frombuffer(response.content, np.uint8), cv2.IMREAD_COLOR)
    assert drawn.shape == (480, 640, 3)
    plain = cv2.imdecode(np.frombuffer(_jpeg(), np.uint8), cv2.IMREAD_COLOR)
    assert np.abs(drawn.astype(int) - plain.astype(int)).max() > 100  # something was drawn


@pytest.mark.parametrize(
    ("image", "status", "field"),
    [
        (b"this is not an image at all", 400, "image"),
        (_jpeg()[:2000], 400, "image"),  # truncated JPEG
        (
            cv2.imencode(".png", np.zeros((480, 640, 3), np.uint8))[1].tobytes()[:80],
            400,
            "image",
        ),  # truncated PNG
        (b"", 400, "image"),
        (_png_header_only(100_000, 100_000), 413, "image"),  # decompression bomb, rejected from the header
    ],
    ids=["not-an-image", "truncated-jpeg", "truncated-png", "empty", "bomb"],
)
def test_bad_images_are_4xx(client: TestClient, image: bytes, status: int, field: str) -> None:
    _assert_error(_post(client, image=image), status, field)


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({}, "fx"),
        ({**INTRINSICS, "fx": "abc"}, "fx"),
        ({**INTRINSICS, "fy": "nan"}, "fy"),
        ({**INTRINSICS, "cx": "inf"}, "cx"),
        ({**INTRINSICS, "fx": "0"}, "fx"),
        ({**INTRINSICS, "fy": "-3"}, "fy"),
        ({**INTRINSICS, "cx": "5000"}, "cx"),
        ({**INTRINSICS, "cy": "-900"}, "cy"),
        ({**INTRINSICS, "fx": "1e300"}, "fx"),  # finite, but inf once letterboxed into float32
        ({**INTRINSICS, "fy": "5e-324"}, "fy"),  # > 0, yet 0 in float32
        ({**INTRINSICS, "fx": "0.5"}, "fx"),  # metres, not pixels
        ({"K": "[[1e300, 0, 320], [0, 500, 240], [0, 0, 1]]"}, "K"),
        ({"K": "[[500, 0, 320], [0, 1e-3, 240], [0, 0, 1]]"}, "K"),
        ({"K": "[[500, 1e300, 320], [0, 500, 240], [0, 0, 1]]"}, "K"),  # skew
        ({"fx": "500", "fy": "500", "cx": "320"}, "cy"),
        ({"K": "[[500, 0, 320], [0, 500, 240]]"}, "K"),
        ({"K": "[[500, 0, 320], [0, 500, 240], [0, 0, 2]]"}, "K"),
        ({"K": "not json"}, "K"),
        ({"K": '[[500, 0, "x"], [0, 500, 240], [0, 0, 1]]'}, "K[0][2]"),
        ({**INTRINSICS, "K": "[[1, 0, 0], [0, 1, 0], [0, 0, 1]]"}, "K"),
        ({**INTRINSICS, "score_threshold": "2"}, "score_threshold"),
        ({**INTRINSICS, "max_detections": "0"}, "max_detections"),
        ({**INTRINSICS, "classes": "banana"}, "classes"),
        ({**INTRINSICS, "all_labels": "maybe"}, "all_labels"),
        # Form text is held to what the contract's types mean: JSON's number spelling, true/false.
        ({**INTRINSICS, "fx": " 500"}, "fx"),
        ({**INTRINSICS, "fx": "5_00"}, "fx"),
        ({**INTRINSICS, "cx": "\u0663\u0662\u0660"}, "cx"),  # Arabic-Indic digits, which float() would take
        ({**INTRINSICS, "fx": ""}, "fx"),
        ({**INTRINSICS, "all_labels": "1"}, "all_labels"),
        ({**INTRINSICS, "max_detections": "2.5"}, "max_detections"),
        ({**INTRINSICS, "classes": "\u00b2"}, "classes"),  # a digit to str.isdigit(), not to int()
        ({**INTRINSICS, "classes": "[" + "1" * 5000 + "]"}, "classes"),
        ({"K": "[[500, 0, 320], [0, 500, 240], [1e-9, 0, 1]]"}, "K"),
        ({"K": "[" * 100_000}, "K"),
        ({**INTRINSICS, "colour": "red"}, "colour"),
    ],
)
def test_bad_intrinsics_and_options_are_422_naming_the_field(
    client: TestClient, data: dict, field: str
) -> None:
    _assert_error(_post(client, data=data), 422, field)


def test_bad_json_bodies(client: TestClient) -> None:
    numbers = {name: float(value) for name, value in INTRINSICS.items()}
    _assert_error(client.post("/predict", json={"image_base64": "%%%", **numbers}), 400, "image_base64")
    _assert_error(client.post("/predict", json={"image_base64": "", **INTRINSICS}), 422, "fx")  # strings
    _assert_error(client.post("/predict", json={"image_base64": 5}), 422, "image_base64")
    _assert_error(client.post("/predict", json={"image_base64": "", "fx": "abc"}), 422, "fx")
    bad_json = client.post("/predict", content=b"{not json", headers={"content-type": "application/json"})
    _assert_error(bad_json, 422)


def test_body_limit_content_type_and_missing_part(client: TestClient) -> None:
    _assert_error(_post(client, image=b"\xff\xd8" + b"\0" * 2_100_000), 413)
    _assert_error(client.post("/predict", content=b"hello", headers={"content-type": "text/plain"}), 415)
    _assert_error(client.post("/predict", content=b"hello"), 415)
    _assert_error(client.post("/predict", data=INTRINSICS, files={"other": ("x", b"1")}), 422, "image")
    broken = {"content-type": "multipart/form-data"}
    _assert_error(client.post("/predict", content=b"--x\r\n", headers=broken), 400)


def test_probes_model_and_kserve_routes(client: TestClient) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    assert client.get("/readyz").status_code == 200
    info = client.get("/v1/model").json()
    assert info["class_names"] == ["cracker_box", "sugar_box", "mug"]
    assert (info["input_height"], info["input_width"]) == (192, 256)
    assert info["providers"] == ["CPUExecutionProvider"]
    assert client.get("/v2/health/live").status_code == 200
    assert client.get("/v2/health/ready").status_code == 200
    assert client.get("/v2/models/contract-test/ready").status_code == 200
    _assert_error(client.get("/v2/models/other/ready"), 404)
    _assert_error(client.get("/v2/models/%C2%93/ready"), 404)
    meta = client.get("/v2/models/contract-test").json()
    assert [t["name"] for t in meta["inputs"]] == ["images", "intrinsics"]
    assert meta["inputs"][0] == {"name": "images", "datatype": "FP32", "shape": [-1, 3, 192, 256]}
    _assert_error(client.get("/v2/models/other"), 404)
    _assert_error(client.get("/no/such/route"), 404)


def test_metrics_count_the_bad_requests(graph_path: Path) -> None:
    with _client(graph_path) as client:
        _post(client, image=b"not an image")
        _post(client, data={**INTRINSICS, "fx": "nan"})
        client.post("/predict", content=b"x", headers={"content-type": "text/plain"})
        assert _post(client).status_code == 200
        assert client.get("/healthz").status_code == 200
        text = client.get("/metrics").text
    assert 'tinypose_requests_total{method="POST",route="/predict",status="400"} 1.0' in text
    assert 'tinypose_requests_total{method="POST",route="/predict",status="422"} 1.0' in text
    assert 'tinypose_requests_total{method="POST",route="/predict",status="415"} 1.0' in text
    assert 'tinypose_requests_total{method="POST",route="/predict",status="200"} 1.0' in text
    assert 'tinypose_stage_duration_seconds_count{stage="inference"} 1.0' in text
    assert "tinypose_model_load_seconds" in text and "tinypose_queue_depth 0.0" in text


def test_api_key(graph_path: Path) -> None:
    with _client(graph_path, api_key="s3cret") as client:
        _assert_error(_post(client), 401, "X-API-Key")
        files = {"image": ("f.jpg", _jpeg(), "image/jpeg")}
        wrong = client.post("/predict", files=files, data=INTRINSICS, headers={"X-API-Key": "s3cre"})
        _assert_error(wrong, 401)
        _assert_error(client.get("/v1/model"), 401)
        ok = client.post("/predict", files=files, data=INTRINSICS, headers={"X-API-Key": "s3cret"})
        assert ok.status_code == 200
        assert client.get("/healthz").status_code == 200  # probes stay open


def test_queue_full_is_503_with_retry_after(graph_path: Path) -> None:
    with _client(graph_path, max_concurrency=1, queue_size=0) as client:
        state = client.app.state.tinypose
        state.scheduler._admitted = state.scheduler.capacity  # the pipeline is full
        response = _post(client)
        _assert_error(response, 503)
        assert response.headers["retry-after"] == "1"
        state.scheduler._admitted = 0
        assert _post(client).status_code == 200


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"tinypose.format_version": None}, "not a TinyDETR-Pose engine"),
        ({"tinypose.class_names": "not json"}, "class_names"),
        ({"tinypose.format_version": "7"}, "format_version"),
    ],
)
def test_foreign_models_fail_in_one_line(tmp_path: Path, overrides: dict, message: str) -> None:
    from model.errors import CheckpointError

    path = build_contract_graph(tmp_path / "m.onnx", metadata_overrides=overrides)
    with pytest.raises(CheckpointError, match=message):
        load_engine(path, ["CPUExecutionProvider"])


def test_missing_and_corrupt_model_files(tmp_path: Path) -> None:
    from model.errors import CheckpointError

    with pytest.raises(CheckpointError, match="not found"):
        load_engine(tmp_path / "absent.onnx", ["CPUExecutionProvider"])
    corrupt = tmp_path / "corrupt.onnx"
    corrupt.write_bytes(b"\x08\x07garbage" * 10)
    with pytest.raises(CheckpointError, match="cannot load ONNX model"):
        load_engine(corrupt, ["CPUExecutionProvider"])


def test_micro_batching_gives_the_same_answers(graph_path: Path) -> None:
    import concurrent.futures

    with _client(
        graph_path, engine_mode="batch", batch_max_size=4, batch_timeout_ms=20, max_concurrency=1
    ) as client:
        with concurrent.futures.ThreadPoolExecutor(4) as pool:
            answers = list(pool.map(lambda _: _post(client).json(), range(4)))
        text = client.get("/metrics").text
    assert all(a["detections"] == answers[0]["detections"] for a in answers)
    values = {
        sample.name: sample.value
        for family in text_string_to_metric_families(text)
        for sample in family.samples
        if sample.name.startswith("tinypose_engine_")
    }
    assert values["tinypose_engine_inferences_total"] == 4
    assert 1 <= values["tinypose_engine_executions_total"] <= 4


# ----------------------------------------------------------------------------------------------------------
# Optional object metadata: BOP ids and model boxes


@pytest.fixture(scope="module")
def objects_client(tmp_path_factory: pytest.TempPathFactory):
    path = build_contract_graph(tmp_path_factory.mktemp("objects") / "objects.onnx", with_objects=True)
    with _client(path) as client:
        yield client


def test_object_metadata_is_parsed(tmp_path: Path) -> None:
    meta = load_engine(
        build_contract_graph(tmp_path / "m.onnx", with_objects=True), ["CPUExecutionProvider"]
    ).metadata
    assert meta.obj_ids == (2, 3, 14)
    assert meta.object_boxes is not None and len(meta.object_boxes) == 3
    assert meta.object_boxes[1].min_m == (-0.05, -0.09, -0.02)
    assert meta.object_boxes[1].size_m == (0.1, 0.18, 0.04)
    assert meta.diameters_m == (0.28, 0.21, 0.17)
    assert meta.obj_id(2) == 14
    corners = meta.object_boxes[0].corners_m()
    np.testing.assert_allclose(corners.min(axis=0), [-0.08, -0.11, -0.03])
    np.testing.assert_allclose(corners.max(axis=0), [0.08, 0.11, 0.03])
    assert len({tuple(c) for c in corners.round(6)}) == 8


def test_engines_without_object_metadata_still_work(client: TestClient, graph_path: Path) -> None:
    meta = load_engine(graph_path, ["CPUExecutionProvider"]).metadata
    assert meta.obj_ids is None and meta.object_boxes is None and meta.diameters_m is None
    detections = _post(client).json()["detections"]
    assert detections and all(d["obj_id"] is None for d in detections)
    objects = client.get("/v1/model").json()["objects"]
    assert [o["label"] for o in objects] == ["cracker_box", "sugar_box", "mug"]
    assert all(o["obj_id"] is None and o["box_size_m"] is None for o in objects)
    parameters = client.get("/v2/models/contract-test").json()["parameters"]  # no object fields
    assert parameters == {"class_names": ["cracker_box", "sugar_box", "mug"], "score_threshold": 0.5}


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"tinypose.obj_ids": "[2, 3]"}, "tinypose.obj_ids must list 3 entries"),
        ({"tinypose.obj_ids": "[2, 3, "}, "tinypose.obj_ids is not JSON"),
        ({"tinypose.obj_ids": '["a", "b", "c"]'}, "tinypose.obj_ids must hold one integer"),
        ({"tinypose.obj_ids": "[2, 2, 14]"}, "tinypose.obj_ids repeats"),
        (
            {"tinypose.object_box_size_m": "[[0.1, 0.1, 0.1], [0.1, 0.1], [0.1, 0.1, 0.1]]"},
            "tinypose.object_box_size_m must hold 3",
        ),  # fmt: skip
        (
            {"tinypose.object_box_size_m": "[[0.1, 0.1, 0.1], [0.1, -0.1, 0.1], [0.1, 0.1, 0.1]]"},
            "tinypose.object_box_size_m must hold 3 positive",
        ),  # fmt: skip
        ({"tinypose.object_box_min_m": '{"a": 1}'}, "tinypose.object_box_min_m must list 3 entries"),
        ({"tinypose.object_box_size_m": None}, "tinypose.object_box_size_m is missing"),
        ({"tinypose.diameters_m": "[0.1, 0.2, 0.3, 0.4]"}, "tinypose.diameters_m must list 3 entries"),
        ({"tinypose.diameters_m": "[0.1, null, 0.3]"}, "tinypose.diameters_m must hold one positive"),
    ],
)
def test_malformed_object_metadata_is_one_clear_error(tmp_path: Path, overrides: dict, message: str) -> None:
    from model.errors import CheckpointError

    path = build_contract_graph(tmp_path / "m.onnx", metadata_overrides=overrides, with_objects=True)
    with pytest.raises(CheckpointError, match=message) as err:
        load_engine(path, ["CPUExecutionProvider"])
    assert str(path) in str(err.value)


def test_detections_model_info_and_kserve_name_the_objects(objects_client: TestClient) -> None:
    detections = _post(objects_client, data={**INTRINSICS, "score_threshold": "0"}).json()["detections"]
    by_label = {"cracker_box": 2, "sugar_box": 3, "mug": 14}
    assert len(detections) == 4
    assert all(d["obj_id"] == by_label[d["label"]] for d in detections)
    objects = objects_client.get("/v1/model").json()["objects"]
    assert [o["obj_id"] for o in objects] == [2, 3, 14]
    assert objects[2]["box_size_m"] == [0.12, 0.1, 0.08] and objects[2]["box_min_m"] == [-0.06, -0.05, -0.04]
    assert objects[0]["diameter_m"] == 0.28
    parameters = objects_client.get("/v2/models/contract-test").json()["parameters"]
    assert parameters["obj_ids"] == [2, 3, 14]
    assert parameters["object_box_size_m"][1] == [0.1, 0.18, 0.04]


def _project_corners(det: dict, box_min: list[float], box_size: list[float], K: np.ndarray) -> np.ndarray:
    """Independent of service.visualize: the 8 model-frame corners, posed and projected with K."""
    lo, hi = np.array(box_min), np.array(box_min) + np.array(box_size)
    corners = np.array([[(lo, hi)[sx][0], (lo, hi)[sy][1], (lo, hi)[sz][2]]
                        for sx in (0, 1) for sy in (0, 1) for sz in (0, 1)])  # fmt: skip
    cam = corners @ np.array(det["rotation"]).T + np.array(det["translation_m"])
    pixels = cam @ K.T
    return pixels[:, :2] / pixels[:, 2:]


def _patch_change(drawn: np.ndarray, plain: np.ndarray, uv: np.ndarray, radius: int = 3) -> int:
    col, row = int(np.floor(uv[0])), int(np.floor(uv[1]))
    a = drawn[row - radius : row + radius + 1, col - radius : col + radius + 1].astype(int)
    b = plain[row - radius : row + radius + 1, col - radius : col + radius + 1].astype(int)
    return int(np.abs(a - b).max())


def test_visualize_draws_the_true_projected_box_corners(objects_client: TestClient) -> None:
    from service.schemas import Detection
    from service.visualize import render_detections

    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    # The first contract detection (cracker_box, obj 2): the true box is much larger than the estimate.
    det = _post(objects_client, data={**INTRINSICS, "max_detections": "1"}).json()["detections"][0]
    box_min, box_size = [[-0.2, -0.15, -0.1]], [[0.4, 0.3, 0.2]]
    corners = _project_corners(det, box_min[0], box_size[0], K)
    assert ((corners > 8) & (corners < [632, 472])).all()
    image = np.full((480, 640, 3), 128, dtype=np.uint8)
    plain = cv2.imdecode(cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])[1], 1)
    from model.onnx_contract import ObjectBox

    boxes = [ObjectBox(tuple(box_min[0]), tuple(box_size[0]))]  # type: ignore[arg-type]
    decode = lambda jpeg: cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)  # noqa: E731
    true_box = decode(render_detections(image, [Detection(**det)], K, boxes))
    estimated = decode(render_detections(image, [Detection(**det)], K, None))
    for uv in corners:
        assert _patch_change(true_box, plain, uv) > 60, uv
        assert _patch_change(estimated, plain, uv) < 30, uv  # the fallback cube does not reach there

    # Through the app, with the engine's own boxes and the request's original K.
    response = _post(objects_client, route="/predict/visualize", data={**INTRINSICS, "max_detections": "1"})
    assert response.status_code == 200
    drawn = decode(response.content)
    plain_frame = decode(_jpeg())
    from tests.service_onnx_graph import OBJECT_METADATA

    app_corners = _project_corners(
        det, OBJECT_METADATA["object_box_min_m"][0], OBJECT_METADATA["object_box_size_m"][0], K
    )
    for uv in app_corners:
        assert _patch_change(drawn, plain_frame, uv) > 60, uv
