"""The scheduler's micro-batching: with a zero timeout a lone request never waits, and the engine takes
everything that queued while it was busy."""

from __future__ import annotations

import asyncio
import threading
import time

import numpy as np

from service.batching import InferenceScheduler
from service.engine import EngineOutputs
from service.metrics import ServiceMetrics


class RecordingEngine:
    """A stand-in for `service.engine.Engine` that takes `seconds` per call and records batch sizes."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.batch_sizes: list[int] = []
        self.lock = threading.Lock()

    def run(self, images: np.ndarray, intrinsics: np.ndarray) -> EngineOutputs:
        with self.lock:
            self.batch_sizes.append(len(images))
        time.sleep(self.seconds)
        n = len(images)
        marker = images[:, 0, 0, 0].reshape(n, 1)  # echo each image's id so slices can be checked
        return EngineOutputs(marker, np.zeros((n, 1), np.int64), np.zeros((n, 1, 4)),
                             np.zeros((n, 1, 3, 3)), np.zeros((n, 1, 3)))  # fmt: skip


def _image(index: int) -> tuple[np.ndarray, np.ndarray]:
    return np.full((1, 3, 2, 2), float(index), np.float32), np.eye(3, dtype=np.float32)[None]


async def _submit_all(scheduler: InferenceScheduler, count: int, gap_s: float) -> list:
    await scheduler.start()
    try:
        tasks = []
        for index in range(count):
            tasks.append(asyncio.create_task(scheduler.infer(*_image(index))))
            await asyncio.sleep(gap_s)
        return await asyncio.gather(*tasks)
    finally:
        await scheduler.stop()


def test_zero_timeout_batches_what_queued_while_the_engine_was_busy() -> None:
    engine = RecordingEngine(seconds=0.2)
    scheduler = InferenceScheduler(engine, ServiceMetrics(), batch_max_size=4, batch_timeout_ms=0.0)
    results = asyncio.run(_submit_all(scheduler, count=5, gap_s=0.01))
    assert engine.batch_sizes == [1, 4]
    assert [float(r.outputs.scores[0, 0]) for r in results] == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert [r.batch_size for r in results] == [1, 4, 4, 4, 4]


def test_zero_timeout_does_not_delay_a_lone_request() -> None:
    engine = RecordingEngine(seconds=0.0)
    scheduler = InferenceScheduler(engine, ServiceMetrics(), batch_max_size=4, batch_timeout_ms=0.0)
    started = time.perf_counter()
    asyncio.run(_submit_all(scheduler, count=1, gap_s=0.0))
    assert engine.batch_sizes == [1]
    assert time.perf_counter() - started < 0.5


def test_a_timeout_waits_for_late_requests_to_fill_the_batch() -> None:
    engine = RecordingEngine(seconds=0.0)
    scheduler = InferenceScheduler(engine, ServiceMetrics(), batch_max_size=3, batch_timeout_ms=300.0)
    asyncio.run(_submit_all(scheduler, count=3, gap_s=0.02))
    assert engine.batch_sizes == [3]
