"""Each physical object once: the served answer drops a detection that repeats a higher-scoring one of its
class (overlapping box or nearby 3D centre), switchable per request and per server."""

from __future__ import annotations

import base64
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from model.onnx_contract import EngineMetadata
from service.app import create_app
from service.engine import EngineOutputs
from service.errors import RequestError
from service.inputs import PredictOptions, parse_options
from service.preprocessing import prepare_frame
from service.response import build_detections, distinct_detections
from service.settings import ServiceSettings
from tests.service_onnx_graph import build_contract_graph

CLASS_NAMES = ("box", "can", "mug")
DIAMETERS = (0.2, 0.1, 0.12)
K = np.array([[500.0, 0, 160], [0, 500.0, 128], [0, 0, 1]])
FRAME = prepare_frame(np.zeros((256, 320, 3), np.uint8), K, (256, 320), (0.5,) * 3, (0.25,) * 3)


def _meta(diameters: tuple[float, ...] | None = DIAMETERS) -> EngineMetadata:
    return EngineMetadata("dups", "1", CLASS_NAMES, (256, 320), (0.5,) * 3, (0.25,) * 3, 8, (0, 0, 0), {},
                          diameters_m=diameters)  # fmt: skip


def _outputs(entries: list[tuple[int, float, list[float], list[float]]]) -> EngineOutputs:
    """One image's outputs from (label, score, box xyxy in input pixels, translation in metres)."""
    labels, scores, boxes, translations = (np.array([column]) for column in zip(*entries, strict=True))
    rotations = np.broadcast_to(np.eye(3, dtype=np.float32), (1, len(entries), 3, 3)).copy()
    return EngineOutputs(scores.astype(np.float32), labels.astype(np.int64), boxes.astype(np.float32),
                         rotations, translations.astype(np.float32))  # fmt: skip


def _served(outputs: EngineOutputs, meta: EngineMetadata | None = None, **options: object) -> list:
    chosen = PredictOptions(**{"score_threshold": 0.0, **options})
    return build_detections(outputs, FRAME, K, (256, 320), chosen, meta or _meta())


def _scores(detections: list) -> list[float]:
    return [round(d.score, 3) for d in detections]


def test_an_overlapping_detection_of_the_same_class_is_dropped() -> None:
    outputs = _outputs(
        [(0, 0.9, [10, 10, 60, 60], [0.0, 0.0, 1.0]), (0, 0.8, [14, 12, 64, 62], [0.3, 0.0, 1.0])]
    )
    assert _scores(_served(outputs)) == [0.9]
    assert _scores(_served(outputs, suppress_duplicates=False)) == [0.9, 0.8]


def test_overlapping_detections_of_different_classes_are_kept() -> None:
    # (Bit-identical boxes and poses would be one query under two labels: this one is a pixel apart.)
    outputs = _outputs(
        [(0, 0.9, [10, 10, 60, 60], [0.0, 0.0, 1.0]), (1, 0.8, [11, 10, 61, 60], [0.0, 0.0, 1.0])]
    )
    assert [d.label for d in _served(outputs)] == ["box", "can"]


def test_a_3d_centre_within_a_quarter_diameter_is_the_same_object() -> None:
    # Boxes apart (IoU 0), centres 4 cm apart: one box (diameter 20 cm, reach 5 cm), two cans (reach 2.5 cm).
    near = [[10, 10, 60, 60], [100, 10, 150, 60]]
    boxes = _outputs([(0, 0.9, near[0], [0.0, 0.0, 1.0]), (0, 0.8, near[1], [0.04, 0.0, 1.0])])
    cans = _outputs([(1, 0.9, near[0], [0.0, 0.0, 1.0]), (1, 0.8, near[1], [0.04, 0.0, 1.0])])
    assert _scores(_served(boxes)) == [0.9]
    assert _scores(_served(cans)) == [0.9, 0.8]
    assert _scores(_served(boxes, _meta(diameters=None))) == [0.9, 0.8]  # no diameters: the box rule alone
    assert _scores(_served(boxes, duplicate_centre_fraction=0.1)) == [0.9, 0.8]


def test_suppression_is_greedy_in_score_order() -> None:
    # b repeats a (IoU 7/13) and c repeats b, but c does not repeat a (IoU 1/4): dropping b keeps c.
    a, b, c = [0, 0, 10, 10], [3, 0, 13, 10], [6, 0, 16, 10]
    outputs = _outputs(
        [(2, 0.9, a, [0.0, 0.0, 1.0]), (2, 0.8, b, [1.0, 0.0, 1.0]), (2, 0.7, c, [2.0, 0.0, 1.0])]
    )
    assert _scores(_served(outputs)) == [0.9, 0.7]
    assert _scores(_served(outputs, duplicate_iou=0.6)) == [0.9, 0.8, 0.7]


def test_all_labels_suppresses_nothing() -> None:
    outputs = _outputs(
        [(0, 0.9, [10, 10, 60, 60], [0.0, 0.0, 1.0]), (0, 0.8, [14, 12, 64, 62], [0.3, 0.0, 1.0])]
    )
    assert _scores(_served(outputs, all_labels=True, suppress_duplicates=True)) == [0.9, 0.8]


def _crowded_outputs(seed: int, k: int = 60) -> EngineOutputs:
    """k detections of three classes in a small area, many overlapping, scores with ties."""
    rng = np.random.default_rng(seed)
    corner = rng.uniform(0, 120, (k, 2))
    boxes = np.concatenate([corner, corner + rng.uniform(20, 90, (k, 2))], axis=1)
    translations = np.concatenate([rng.uniform(-0.1, 0.1, (k, 2)), rng.uniform(0.8, 1.0, (k, 1))], axis=1)
    scores = np.round(rng.uniform(0, 1, k), 1)  # many equal scores
    labels = rng.integers(0, 3, k)
    entries = list(zip(labels.tolist(), scores.tolist(), boxes.tolist(), translations.tolist(), strict=True))
    return _outputs(entries)


@pytest.mark.parametrize("seed", range(6))
def test_thresholding_after_suppression_gives_the_answer_served_at_that_threshold(seed: int) -> None:
    outputs = _crowded_outputs(seed)
    everything = _served(outputs)
    assert 5 < len(everything) < 60  # the frame has duplicates, and suppression keeps some of it
    for threshold in (0.05, 0.3, 0.5, 0.7, 0.9, 1.0):
        at_threshold = _served(outputs, score_threshold=threshold)
        assert at_threshold == [d for d in everything if d.score >= threshold], threshold


def test_distinct_detections_of_one_class_all_on_one_spot_keep_one() -> None:
    labels = np.zeros(100, dtype=np.int64)
    boxes = np.tile([10.0, 10.0, 50.0, 50.0], (100, 1))
    translations = np.tile([0.0, 0.0, 1.0], (100, 1))
    assert np.flatnonzero(distinct_detections(labels, boxes, translations, DIAMETERS)).tolist() == [0]
    assert distinct_detections(labels[:1], boxes[:1], translations[:1], DIAMETERS).tolist() == [True]
    assert distinct_detections(labels[:0], boxes[:0], translations[:0], None).tolist() == []


def test_suppress_duplicates_parses_like_all_labels_and_defaults_to_the_server() -> None:
    assert parse_options(None, None, None, CLASS_NAMES).suppress_duplicates is True
    assert parse_options(None, None, None, CLASS_NAMES, None, "false").suppress_duplicates is False
    server_off = PredictOptions(suppress_duplicates=False)
    assert parse_options(None, None, None, CLASS_NAMES, defaults=server_off).suppress_duplicates is False
    assert parse_options(None, None, None, CLASS_NAMES, None, True, server_off).suppress_duplicates is True
    for value in ("maybe", "1", "[]"):
        with pytest.raises(RequestError) as err:
            parse_options(None, None, None, CLASS_NAMES, None, value)
        assert err.value.status == 422 and err.value.field == "suppress_duplicates"


# ----------------------------------------------------------------------------------------------------------
# Over HTTP, against a contract graph whose two cracker boxes are one object seen twice

TWICE = [
    (0, 2.0, (0.5, 0.5), (60, 40), 0.8),
    (0, 1.5, (0.52, 0.5), (60, 40), 0.8),  # the same cracker box, 5 px to the right
    (1, 1.0, (0.5, 0.5), (60, 40), 0.81),  # a sugar box on the same spot: another class
    (2, -0.5, (0.7, 0.6), (20, 20), 0.5),
]
INTRINSICS = {"fx": "500", "fy": "500", "cx": "320", "cy": "240", "score_threshold": "0"}


@pytest.fixture(scope="module")
def twice_graph(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("twice") / "twice.onnx"
    return build_contract_graph(path, with_objects=True, detections=TWICE)


def _client(graph: Path, **settings: object) -> TestClient:
    return TestClient(create_app(ServiceSettings(model_path=graph, providers=["CPUExecutionProvider"],
                                                 warmup_runs=1, **settings)))  # fmt: skip


def _jpeg() -> bytes:
    return cv2.imencode(".jpg", np.full((480, 640, 3), 128, np.uint8))[1].tobytes()


def _json_body() -> dict:
    return {"image_base64": base64.b64encode(_jpeg()).decode(), "fx": 500, "fy": 500, "cx": 320, "cy": 240}


def _labels(client: TestClient, json_body: bool = False, **fields: object) -> list[str]:
    if json_body:
        response = client.post("/predict", json={**_json_body(), "score_threshold": 0, **fields})
    else:
        files = {"image": ("frame.jpg", _jpeg(), "image/jpeg")}
        response = client.post("/predict", files=files, data={**INTRINSICS, **fields})
    assert response.status_code == 200, response.text
    return [d["label"] for d in response.json()["detections"]]


def test_http_the_served_default_names_each_object_once(twice_graph: Path) -> None:
    with _client(twice_graph) as client:
        assert _labels(client) == _labels(client, json_body=True) == ["cracker_box", "sugar_box", "mug"]
        every = ["cracker_box", "cracker_box", "sugar_box", "mug"]
        assert _labels(client, suppress_duplicates="false") == every
        assert _labels(client, json_body=True, suppress_duplicates=False) == every
        assert _labels(client, all_labels="true") == every
        assert client.get("/v1/model").json()["suppress_duplicates"] is True
        bad = client.post("/predict", json={**_json_body(), "suppress_duplicates": "yes"})
        assert bad.status_code == 422 and bad.json()["field"] == "suppress_duplicates"


def test_http_the_server_setting_switches_the_default(twice_graph: Path) -> None:
    with _client(twice_graph, suppress_duplicates=False) as client:
        assert _labels(client) == ["cracker_box", "cracker_box", "sugar_box", "mug"]
        assert _labels(client, suppress_duplicates="true") == ["cracker_box", "sugar_box", "mug"]
        assert client.get("/v1/model").json()["suppress_duplicates"] is False
