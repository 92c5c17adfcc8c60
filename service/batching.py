"""Bounded, off-event-loop engine calls with admission control and optional dynamic micro-batching.

Admission: at most `max_concurrency + queue_size` requests are inside the pipeline; the next one gets an
`OverloadedError` (-> 503 with Retry-After) at once, so latency stays bounded under overload instead of
growing with an unbounded queue. Engine calls run in a dedicated thread pool of `max_concurrency` threads
(onnxruntime releases the GIL). With `batch_max_size > 1`, requests waiting for the engine are merged into
one call of up to N images, waiting at most T ms for the batch to fill (Triton's max_queue_delay).

In parallel mode (`solo_engine` given, service/engine_mode.py) `engine` is a single-threaded session and
up to `max_concurrency` unbatched calls run at once, one per core. A request that finds no call running and
nobody else waiting runs on `solo_engine`, which uses every core, and no other call starts until it returns:
the cores are never asked for more threads than they have.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from service.engine import Engine, EngineOutputs
from service.errors import OverloadedError
from service.metrics import ServiceMetrics


@dataclass(frozen=True)
class EngineResult:
    outputs: EngineOutputs  # this request's slice, batch dimension 1
    queue_ms: float
    inference_ms: float
    batch_size: int


@dataclass
class _Pending:
    images: np.ndarray
    intrinsics: np.ndarray
    future: asyncio.Future
    enqueued: float


class InferenceScheduler:
    def __init__(
        self,
        engine: Engine,
        metrics: ServiceMetrics,
        max_concurrency: int = 1,
        queue_size: int = 16,
        batch_max_size: int = 1,
        batch_timeout_ms: float = 2.0,
        retry_after_s: int = 1,
        solo_engine: Engine | None = None,
    ) -> None:
        if solo_engine is not None and batch_max_size > 1:
            raise ValueError("parallel mode (solo_engine) runs unbatched calls: batch_max_size must be 1")
        self.engine = engine
        self.solo_engine = solo_engine
        self.metrics = metrics
        self.capacity = max_concurrency + queue_size
        self.batch_max_size = batch_max_size
        self.batch_timeout_s = batch_timeout_ms / 1e3
        self.retry_after_s = retry_after_s
        self.max_concurrency = max_concurrency
        self._admitted = 0
        self._waiting = 0
        self._running = 0  # unbatched engine calls in flight
        self._executor = ThreadPoolExecutor(max_workers=max_concurrency, thread_name_prefix="tinypose-engine")
        self._slots: asyncio.Semaphore | None = None
        self._queue: asyncio.Queue[_Pending] | None = None
        self._batchers: list[asyncio.Task] = []

    async def start(self) -> None:
        """Create the loop-bound primitives (and the batching tasks) inside the running event loop."""
        self._slots = asyncio.Semaphore(self.max_concurrency)
        if self.batch_max_size > 1:
            self._queue = asyncio.Queue()
            self._batchers = [asyncio.create_task(self._batch_loop()) for _ in range(self.max_concurrency)]

    async def stop(self) -> None:
        for task in self._batchers:
            task.cancel()
        for task in self._batchers:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._executor.shutdown(wait=False, cancel_futures=True)

    @contextlib.asynccontextmanager
    async def admission(self) -> AsyncIterator[None]:
        """Hold a place in the pipeline for a whole request, or raise OverloadedError when it is full."""
        if self._admitted >= self.capacity:
            self.metrics.rejected.inc()
            raise OverloadedError(self.retry_after_s)
        self._admitted += 1
        try:
            yield
        finally:
            self._admitted -= 1

    async def infer(self, images: np.ndarray, intrinsics: np.ndarray) -> EngineResult:
        """Run one image (batch 1) through the engine, directly or inside a micro-batch."""
        if self._slots is None:
            raise RuntimeError("InferenceScheduler.start() was not awaited")
        enqueued = time.perf_counter()
        self._set_waiting(+1)
        if self._queue is not None:
            future = asyncio.get_running_loop().create_future()
            await self._queue.put(_Pending(images, intrinsics, future, enqueued))
            return await future
        try:
            solo = await self._take_lane()
        finally:
            self._set_waiting(-1)
        engine = self.solo_engine if solo else self.engine
        try:
            started = time.perf_counter()
            outputs = await asyncio.get_running_loop().run_in_executor(
                self._executor, engine.run, images, intrinsics
            )
        finally:
            self._leave_lane(solo)
        finished = time.perf_counter()
        self.metrics.engine_executions.inc()
        self.metrics.engine_inferences.inc()
        return EngineResult(outputs, (started - enqueued) * 1e3, (finished - started) * 1e3, 1)

    async def _take_lane(self) -> bool:
        """Wait for a free engine call; True when it runs alone on `solo_engine`, holding every slot. The
        caller still counts in `_waiting`, so "nobody else waits" is `_waiting == 1`: then no other call
        holds or awaits a slot, and taking the rest returns at once."""
        assert self._slots is not None
        await self._slots.acquire()
        solo = self.solo_engine is not None and self._running == 0 and self._waiting == 1
        if solo:
            for _ in range(self.max_concurrency - 1):
                await self._slots.acquire()
        self._running += 1
        return solo

    def _leave_lane(self, solo: bool) -> None:
        assert self._slots is not None
        self._running -= 1
        for _ in range(self.max_concurrency if solo else 1):
            self._slots.release()

    def _set_waiting(self, delta: int) -> None:
        self._waiting += delta
        self.metrics.queue_depth.set(self._waiting)

    async def _batch_loop(self) -> None:
        assert self._queue is not None and self._slots is not None
        loop = asyncio.get_running_loop()
        while True:
            first = await self._queue.get()
            batch = [first]
            # Whatever already waits joins at once; only then wait up to the timeout for more. With a
            # timeout of 0 a lone request never waits, and under load the engine takes the whole queue.
            while len(batch) < self.batch_max_size and not self._queue.empty():
                batch.append(self._queue.get_nowait())
            deadline = time.perf_counter() + self.batch_timeout_s
            while len(batch) < self.batch_max_size:
                remaining = deadline - time.perf_counter()
                if remaining <= 0:
                    break
                try:
                    batch.append(await asyncio.wait_for(self._queue.get(), remaining))
                except TimeoutError:
                    break
            batch = [item for item in batch if not item.future.done()]
            if not batch:
                continue
            self._set_waiting(-len(batch))
            images, intrinsics = _stack(batch)
            started = time.perf_counter()
            try:
                async with self._slots:
                    outputs = await loop.run_in_executor(self._executor, self.engine.run, images, intrinsics)
            except Exception as err:  # hand the failure to every waiting request
                for item in batch:
                    if not item.future.done():
                        item.future.set_exception(err)
                continue
            finished = time.perf_counter()
            self.metrics.engine_executions.inc()
            self.metrics.engine_inferences.inc(len(batch))
            for index, item in enumerate(batch):
                if not item.future.done():
                    item.future.set_result(
                        EngineResult(
                            outputs.item(index),
                            (started - item.enqueued) * 1e3,
                            (finished - started) * 1e3,
                            len(batch),
                        )
                    )


def _stack(batch: list[_Pending]) -> tuple[np.ndarray, np.ndarray]:
    """The batch's engine inputs; a batch of one passes its arrays as they are (a 640x640 frame is 4.9 MB,
    a millisecond to copy)."""
    if len(batch) == 1:
        return batch[0].images, batch[0].intrinsics
    images = np.concatenate([item.images for item in batch])
    return images, np.concatenate([item.intrinsics for item in batch])
