"""The engine's default score threshold: written by `tinypose export --score-threshold`, changed in place by
`tinypose set-threshold`, applied to every request that names none, reported by GET /v1/model."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from fastapi.testclient import TestClient

from model.errors import CheckpointError
from service.app import create_app
from service.engine import load_engine
from service.inputs import parse_intrinsics
from service.pipeline import LocalPredictor, PredictOptions
from service.settings import ServiceSettings
from tests.service_exported_engine import REPO, ROOM_CLI
from tests.service_onnx_graph import build_contract_graph

INTRINSICS = {"fx": "500", "fy": "500", "cx": "320", "cy": "240"}
KEY = "tinypose.score_threshold"


def _jpeg() -> bytes:
    image = np.full((480, 640, 3), 128, dtype=np.uint8)
    cv2.circle(image, (320, 240), 120, (30, 200, 90), -1)
    return cv2.imencode(".jpg", image)[1].tobytes()


def _scores(client: TestClient, **fields: str) -> list[float]:
    files = {"image": ("frame.jpg", _jpeg(), "image/jpeg")}
    response = client.post("/predict", files=files, data={**INTRINSICS, **fields})
    assert response.status_code == 200, response.text
    return [d["score"] for d in response.json()["detections"]]


def test_a_request_without_a_threshold_gets_the_engines(tmp_path: Path) -> None:
    graph = build_contract_graph(tmp_path / "m.onnx", metadata_overrides={KEY: "0.3"})
    settings = ServiceSettings(model_path=graph, providers=["CPUExecutionProvider"], warmup_runs=1)
    with TestClient(create_app(settings)) as client:
        assert client.get("/v1/model").json()["score_threshold"] == 0.3
        assert client.get("/v2/models/contract-test").json()["parameters"]["score_threshold"] == 0.3
        default = _scores(client)
        assert default == _scores(client, score_threshold="0.3") and min(default) >= 0.3
        assert len(_scores(client, score_threshold="0.5")) < len(default)  # an explicit threshold wins
        assert len(_scores(client, score_threshold="0")) > len(default)


def test_an_engine_without_the_key_serves_at_one_half(tmp_path: Path) -> None:
    assert (
        load_engine(
            build_contract_graph(tmp_path / "m.onnx"), ["CPUExecutionProvider"]
        ).metadata.score_threshold
        == 0.5
    )


@pytest.mark.parametrize("text", ["1.5", "-0.1", "nan", "half", ""])
def test_a_malformed_threshold_is_one_clear_error(tmp_path: Path, text: str) -> None:
    graph = build_contract_graph(tmp_path / "m.onnx", metadata_overrides={KEY: text})
    with pytest.raises(CheckpointError, match="tinypose.score_threshold must be a number in"):
        load_engine(graph, ["CPUExecutionProvider"])


# ----------------------------------------------------------------------------------------------------------
# Through the real exporter and the metadata-only rewrite (the commands run in subprocesses: torch stays out)


def _model_command(*argv: str) -> None:
    done = subprocess.run([sys.executable, "-c", ROOM_CLI, "model.cli", *argv], cwd=REPO, capture_output=True,
                          text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]


def _answer(engine_path: Path, **options: object) -> list[tuple]:
    local = LocalPredictor(load_engine(engine_path, ["CPUExecutionProvider"], spin=False))
    K = parse_intrinsics(500.0, 500.0, 320.0, 240.0)
    response = local.predict(_jpeg(), K, PredictOptions(**options))
    return [(d.label, d.score, tuple(d.box_xyxy)) for d in response.detections]


def _graph_and_metadata(path: Path) -> tuple[bytes, dict[str, str]]:
    proto = onnx.load(str(path))
    return proto.graph.SerializeToString(), {entry.key: entry.value for entry in proto.metadata_props}


@pytest.fixture(scope="module")
def exported_at_0_3(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("threshold") / "engine.onnx"
    _model_command("export", "--random-init", "--output", str(path), "--height", "192", "--width", "256",
                   "--score-threshold", "0.3")  # fmt: skip
    return path


def test_an_engine_exported_with_a_threshold_serves_at_it_by_default(exported_at_0_3: Path) -> None:
    assert _graph_and_metadata(exported_at_0_3)[1][KEY] == "0.3"
    assert load_engine(exported_at_0_3, ["CPUExecutionProvider"]).metadata.score_threshold == 0.3
    default = _answer(exported_at_0_3)
    assert default == _answer(exported_at_0_3, score_threshold=0.3)
    assert all(score >= 0.3 for _, score, _ in default)
    assert len(_answer(exported_at_0_3, score_threshold=0.0)) > len(default)


def test_set_threshold_rewrites_only_the_metadata(exported_at_0_3: Path, tmp_path: Path) -> None:
    engine = tmp_path / "copy.onnx"
    engine.write_bytes(exported_at_0_3.read_bytes())
    scores = sorted(score for _, score, _ in _answer(engine, score_threshold=0.0))
    middle = scores[len(scores) // 2]  # half of this frame's answer lies above it
    graph_before, metadata_before = _graph_and_metadata(engine)
    _model_command("set-threshold", str(engine), repr(middle))
    graph_after, metadata_after = _graph_and_metadata(engine)
    assert graph_after == graph_before  # the weights and the graph byte for byte
    assert metadata_after == {**metadata_before, KEY: repr(middle)}
    default = _answer(engine)
    assert default == _answer(engine, score_threshold=middle)
    assert 0 < len(default) < len(scores)


@pytest.mark.parametrize(("argv", "message"), [
    (["1.5"], "must be a number in [0, 1]"),
    (["0.4", "missing.onnx"], "engine file not found"),
])  # fmt: skip
def test_set_threshold_refuses_in_one_line(tmp_path: Path, argv: list[str], message: str) -> None:
    engine = build_contract_graph(tmp_path / "m.onnx")
    target = str(tmp_path / argv[1]) if len(argv) > 1 else str(engine)
    done = subprocess.run([sys.executable, "tinypose.py", "set-threshold", target, argv[0]], cwd=REPO,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 2 and message in done.stderr and len(done.stderr.strip().splitlines()) == 1
