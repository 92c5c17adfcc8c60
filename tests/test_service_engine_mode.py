"""The engine mode chosen at start-up (service/engine_mode.py) and how the scheduler runs parallel mode: a
lone request gets the session with every core, concurrent ones one single-threaded call each, never more
calls than cores and never a parallel call beside the lone one."""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service import engine_mode
from service.app import create_app
from service.batching import InferenceScheduler
from service.engine import EngineOutputs, load_engine
from service.engine_mode import EnginePlan, cgroup_cpu_limit, parallel_call_count, plan_engine, usable_cores
from service.metrics import ServiceMetrics
from service.settings import ServiceSettings
from tests.service_cli_settings import serve_settings
from tests.service_onnx_graph import build_contract_graph

CPU = ["CPUExecutionProvider"]
INTRINSICS = {"fx": "500", "fy": "500", "cx": "320", "cy": "240"}


@pytest.fixture(scope="module")
def graph_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_contract_graph(tmp_path_factory.mktemp("graph") / "contract.onnx")


def _settings(graph_path: Path, **overrides: object) -> ServiceSettings:
    return ServiceSettings(model_path=graph_path, providers=CPU, **{"warmup_runs": 1, **overrides})


@pytest.mark.parametrize(
    ("text", "cpus"),
    [("200000 100000\n", 2), ("150000 100000", 1), ("50000 100000", 1), ("max 100000", None), ("", None)],
)
def test_cgroup_quota_in_whole_cpus(tmp_path: Path, text: str, cpus: int | None) -> None:
    (tmp_path / "cpu.max").write_text(text)
    assert cgroup_cpu_limit(tmp_path / "cpu.max") == cpus
    assert cgroup_cpu_limit(tmp_path / "absent") is None


def test_usable_cores_are_capped_by_the_quota(tmp_path: Path) -> None:
    (tmp_path / "cpu.max").write_text("100000 100000")
    assert usable_cores(tmp_path / "cpu.max") == 1
    assert usable_cores(tmp_path / "absent") >= 1


def test_parallel_calls_come_from_the_settings_then_the_threads_then_the_cores() -> None:
    assert parallel_call_count(ServiceSettings(parallel_calls=3, intra_op_threads=2), cores=8) == 3
    assert parallel_call_count(ServiceSettings(intra_op_threads=2), cores=8) == 2
    assert parallel_call_count(ServiceSettings(), cores=8) == 8


def _rates(monkeypatch: pytest.MonkeyPatch, parallel: float, batch: float) -> list[tuple[int, int, int]]:
    """Replace the timing with fixed rates (one-thread sessions are the parallel ones); returns the
    (calls, batch, rounds) of every timed run."""
    runs: list[tuple[int, int, int]] = []

    def fake(engine, calls: int, batch_size: int, rounds: int = 1) -> float:
        runs.append((calls, batch_size, rounds))
        threads = engine.session.get_session_options().intra_op_num_threads
        return parallel if threads == 1 else batch

    monkeypatch.setattr(engine_mode, "images_per_second", fake)
    return runs


@pytest.mark.parametrize(("parallel", "batch", "chosen"), [(2.0, 1.3, "parallel"), (10.0, 9.7, "batch")])
def test_auto_keeps_the_mode_that_timed_faster(
    monkeypatch: pytest.MonkeyPatch, graph_path: Path, parallel: float, batch: float, chosen: str
) -> None:
    runs = _rates(monkeypatch, parallel, batch)
    engine = load_engine(graph_path, CPU)
    plan = plan_engine(_settings(graph_path), engine, cores=2)
    assert plan.mode == chosen and plan.measured == {"parallel": parallel, "batch": batch}
    # Warm-up of the parallel session, then the same 4 images each: 2 calls x 2 rounds, one batch of 4.
    assert runs == [(2, 1, 1), (2, 1, 2), (1, 4, 1)]
    if chosen == "parallel":
        assert (plan.calls, plan.batch_max_size) == (2, 1)
        assert plan.parallel_engine.session.get_session_options().intra_op_num_threads == 1
    else:
        assert (plan.calls, plan.batch_max_size, plan.parallel_engine) == (1, 4, None)
    assert chosen in plan.describe()


def test_a_parallel_win_inside_the_margin_keeps_batch(
    monkeypatch: pytest.MonkeyPatch, graph_path: Path
) -> None:
    _rates(monkeypatch, parallel=1.04, batch=1.0)
    assert plan_engine(_settings(graph_path), load_engine(graph_path, CPU), cores=2).mode == "batch"


@pytest.mark.parametrize(
    ("overrides", "providers", "cores", "reason"),
    [
        ({}, ["CUDAExecutionProvider", "CPUExecutionProvider"], 2, "CUDAExecutionProvider"),
        ({}, CPU, 1, "single core"),
        ({"warmup_runs": 0}, CPU, 2, "without warm-up"),
        ({"engine_mode": "batch"}, CPU, 2, "as configured"),
    ],
)
def test_batch_without_timing(
    monkeypatch: pytest.MonkeyPatch, overrides: dict, providers: list[str], cores: int, reason: str
) -> None:
    runs = _rates(monkeypatch, parallel=9.0, batch=1.0)
    plan = plan_engine(ServiceSettings(**overrides), SimpleNamespace(providers=providers), cores=cores)
    assert (plan.mode, plan.parallel_engine, runs) == ("batch", None, [])
    assert reason in plan.reason


def test_parallel_as_configured_opens_a_one_thread_session(graph_path: Path) -> None:
    plan = plan_engine(
        _settings(graph_path, engine_mode="parallel", parallel_calls=3), load_engine(graph_path, CPU)
    )
    assert (plan.mode, plan.calls, plan.batch_max_size, plan.measured) == ("parallel", 3, 1, {})
    assert plan.parallel_engine.session.get_session_options().intra_op_num_threads == 1


def test_parallel_without_warm_up_runs_no_call(monkeypatch: pytest.MonkeyPatch, graph_path: Path) -> None:
    runs = _rates(monkeypatch, parallel=1.0, batch=1.0)
    settings = _settings(graph_path, engine_mode="parallel", warmup_runs=0)
    assert plan_engine(settings, load_engine(graph_path, CPU), cores=2).mode == "parallel"
    assert runs == []


def test_the_benchmarks_raw_ways_count_images(graph_path: Path) -> None:
    """The raw baseline's batched and single-threaded ways (benchmarks/service_latency.py) count images."""
    from loadtest.loadtest import run_raw_engine, synthetic_jpeg

    frame = synthetic_jpeg(120, 160)
    batched = run_raw_engine(graph_path, frame, (200.0, 200.0, 80.0, 60.0), 1, 30.0, 6, batch=3)
    narrow = run_raw_engine(graph_path, frame, (200.0, 200.0, 80.0, 60.0), 2, 30.0, 4, intra_op_threads=1)
    assert batched.requests % 3 == 0 and 6 <= batched.requests <= 8
    assert (batched.name, narrow.name) == ("raw engine x1 batch 3", "raw engine x2, 1 thread")
    assert 4 <= narrow.requests <= 5


class TimedEngine:
    """Takes `seconds` per call; records which engine ran and how many calls of either were in flight."""

    def __init__(self, name: str, seconds: float, log: list, state: dict) -> None:
        self.name, self.seconds, self.log, self.state = name, seconds, log, state

    def run(self, images: np.ndarray, intrinsics: np.ndarray) -> EngineOutputs:
        with self.state["lock"]:
            self.state["in_flight"] += 1
            self.log.append((self.name, self.state["in_flight"]))
        time.sleep(self.seconds)
        with self.state["lock"]:
            self.state["in_flight"] -= 1
        n = len(images)
        return EngineOutputs(np.zeros((n, 1)), np.zeros((n, 1), np.int64), np.zeros((n, 1, 4)),
                             np.zeros((n, 1, 3, 3)), np.zeros((n, 1, 3)))  # fmt: skip


def _parallel_scheduler(seconds: float) -> tuple[InferenceScheduler, list]:
    log: list[tuple[str, int]] = []
    state = {"lock": threading.Lock(), "in_flight": 0}
    narrow, wide = TimedEngine("narrow", seconds, log, state), TimedEngine("wide", seconds, log, state)
    scheduler = InferenceScheduler(narrow, ServiceMetrics(), max_concurrency=2, batch_max_size=1,
                                   solo_engine=wide)  # fmt: skip
    return scheduler, log


async def _run(scheduler: InferenceScheduler, bursts: list[int], gap_s: float) -> None:
    """`bursts[i]` requests at once, `gap_s` apart, each burst waited for."""
    await scheduler.start()
    try:
        for count in bursts:
            image = np.zeros((1, 3, 2, 2), np.float32), np.eye(3, dtype=np.float32)[None]
            await asyncio.gather(*(scheduler.infer(*image) for _ in range(count)))
            await asyncio.sleep(gap_s)
    finally:
        await scheduler.stop()


def test_a_lone_request_runs_on_every_core() -> None:
    scheduler, log = _parallel_scheduler(seconds=0.01)
    asyncio.run(_run(scheduler, [1, 1, 1], gap_s=0.01))
    assert log == [("wide", 1)] * 3


def test_concurrent_requests_run_one_call_per_core_never_beside_the_lone_one() -> None:
    scheduler, log = _parallel_scheduler(seconds=0.1)
    asyncio.run(_run(scheduler, [5], gap_s=0.0))
    # The first found the engine idle and ran alone; the others waited for it, then two at a time.
    assert log[0] == ("wide", 1)
    assert [name for name, _ in log[1:]] == ["narrow"] * 4
    assert max(in_flight for _, in_flight in log) == 2
    assert scheduler._running == 0 and scheduler._waiting == 0


def test_parallel_mode_does_not_batch() -> None:
    with pytest.raises(ValueError, match="batch_max_size"):
        InferenceScheduler(
            SimpleNamespace(), ServiceMetrics(), batch_max_size=4, solo_engine=SimpleNamespace()
        )


def _jpeg() -> bytes:
    import cv2

    image = np.full((480, 640, 3), 128, np.uint8)
    cv2.circle(image, (320, 240), 120, (30, 200, 90), -1)
    return cv2.imencode(".jpg", image)[1].tobytes()


@pytest.mark.parametrize("mode", ["batch", "parallel"])
def test_both_modes_give_the_same_answers_and_say_which_runs(graph_path: Path, mode: str) -> None:
    import concurrent.futures

    files = {"image": ("frame.jpg", _jpeg(), "image/jpeg")}
    with TestClient(create_app(_settings(graph_path, engine_mode=mode, parallel_calls=2))) as client:
        with concurrent.futures.ThreadPoolExecutor(4) as pool:
            answers = list(
                pool.map(lambda _: client.post("/predict", files=files, data=INTRINSICS), range(6))
            )
        info = client.get("/v1/model").json()
        plan: EnginePlan = client.app.state.tinypose.plan
    assert all(a.status_code == 200 for a in answers)
    assert all(a.json()["detections"] == answers[0].json()["detections"] for a in answers)
    assert answers[0].json()["detections"]
    expected = (mode, 2, 1) if mode == "parallel" else (mode, 1, 4)
    assert (info["engine_mode"], info["max_concurrency"], info["batch_max_size"]) == expected
    assert plan.mode == mode


def test_serve_flags_map_to_the_settings() -> None:
    runs = [[], ["--engine-mode", "parallel", "--parallel-calls", "3"], ["--engine-mode", "batch"]]
    lines = serve_settings(runs, ["engine_mode", "parallel_calls"])
    assert lines == ["auto 0", "parallel 3", "batch 0"]
