"""How the service runs onnxruntime: spinning stops between engine calls unless the settings keep it, the
raw engine keeps onnxruntime's own defaults, and a micro-batch of one reaches the engine without a copy."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from model.errors import ConfigError
from service.app import create_app
from service.batching import InferenceScheduler
from service.engine import Engine, EngineOutputs, load_engine
from service.metrics import ServiceMetrics
from service.settings import ServiceSettings, load_settings
from tests.service_cli_settings import serve_settings
from tests.service_onnx_graph import build_contract_graph

SPIN_STOP = "session.force_spinning_stop"
SPIN = "session.intra_op.allow_spinning"


@pytest.fixture(scope="module")
def graph_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_contract_graph(tmp_path_factory.mktemp("graph") / "contract.onnx")


def _entry(engine: Engine, key: str) -> str:
    return engine.session.get_session_options().get_session_config_entry(key)


def test_the_setting_defaults_to_stopping_the_spin_and_reads_the_environment(monkeypatch) -> None:
    assert ServiceSettings().intra_op_spin_between_calls is False
    monkeypatch.setenv("TINYPOSE_INTRA_OP_SPIN_BETWEEN_CALLS", "true")
    assert ServiceSettings().intra_op_spin_between_calls is True
    monkeypatch.setenv("TINYPOSE_INTRA_OP_SPIN_BETWEEN_CALLS", "sometimes")
    with pytest.raises(ConfigError, match="intra_op_spin_between_calls"):
        load_settings()


def test_engine_options_reach_the_session(graph_path: Path) -> None:
    default = load_engine(graph_path, ["CPUExecutionProvider"])  # onnxruntime's defaults: the raw baseline
    assert (_entry(default, SPIN), _entry(default, SPIN_STOP)) == ("1", "0")
    stopping = load_engine(graph_path, ["CPUExecutionProvider"], spin=True, spin_between_calls=False)
    assert (_entry(stopping, SPIN), _entry(stopping, SPIN_STOP)) == ("1", "1")
    quiet = load_engine(graph_path, ["CPUExecutionProvider"], spin=False, spin_between_calls=False)
    assert _entry(quiet, SPIN) == "0"
    images, intrinsics = stopping.dummy_inputs(2)
    answers = (engine.run(images, intrinsics).as_tuple() for engine in (default, stopping))
    for left, right in zip(*answers, strict=True):
        np.testing.assert_array_equal(left, right)


@pytest.mark.parametrize("between_calls", [False, True])
def test_the_app_opens_its_engine_with_the_setting(graph_path: Path, between_calls: bool) -> None:
    settings = ServiceSettings(model_path=graph_path, providers=["CPUExecutionProvider"], warmup_runs=1,
                               intra_op_spin_between_calls=between_calls)  # fmt: skip
    with TestClient(create_app(settings)) as client:
        assert client.get("/readyz").status_code == 200
        engine = client.app.state.tinypose.engine
        assert _entry(engine, SPIN_STOP) == ("0" if between_calls else "1")


def test_serve_flag_maps_to_the_setting() -> None:
    runs = [[], ["--intra-op-spin-between-calls"], ["--no-intra-op-spin-between-calls"]]
    lines = serve_settings(runs, ["intra_op_spin_between_calls"])
    assert lines == ["False", "True", "False"]


class ArrayRecorder:
    """Keeps the arrays each call receives; answers with zeros of the contract's shapes."""

    def __init__(self) -> None:
        self.calls: list[tuple[np.ndarray, np.ndarray]] = []

    def run(self, images: np.ndarray, intrinsics: np.ndarray) -> EngineOutputs:
        self.calls.append((images, intrinsics))
        n = len(images)
        return EngineOutputs(np.zeros((n, 1)), np.zeros((n, 1), np.int64), np.zeros((n, 1, 4)),
                             np.zeros((n, 1, 3, 3)), np.zeros((n, 1, 3)))  # fmt: skip


def test_a_batch_of_one_reaches_the_engine_without_a_copy() -> None:
    engine = ArrayRecorder()
    scheduler = InferenceScheduler(engine, ServiceMetrics(), batch_max_size=4, batch_timeout_ms=0.0)
    images = np.ones((1, 3, 4, 4), np.float32)
    intrinsics = np.eye(3, dtype=np.float32)[None]

    async def one() -> None:
        await scheduler.start()
        try:
            await scheduler.infer(images, intrinsics)
        finally:
            await scheduler.stop()

    asyncio.run(one())
    assert len(engine.calls) == 1
    assert engine.calls[0][0] is images and engine.calls[0][1] is intrinsics
