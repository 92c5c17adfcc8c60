"""How the engine keeps the CPU cores busy under load, chosen at start-up (`engine_mode`).

Two ways to run several requests' worth of work on a few cores:
- batch: one engine call at a time on every core (onnxruntime's intra-op threads), with the requests that
  queued while it ran merged into one micro-batch. A small engine gains from it: fixed per-call costs are
  paid once per batch.
- parallel: one single-threaded engine call per core at once, each request its own call. A large engine
  gains from it: each thread works through whole operators with no hand-off to the other cores, where one
  call spread over all of them waits at every operator for the slowest. A request that finds the engine
  idle and nobody waiting still runs alone on every core (the session of batch mode), so the latency of a
  lone request does not change.

Which is faster depends on the engine, the CPU and what else runs on it. On the 2-core machine of the
README's numbers, with nothing else running, one single-threaded call per core ran 28 % (640x640 engine)
and 37 % (the bundled 256x320 one) more images per second than back-to-back batches of four; with a
training run holding one of the two cores, the 640x640 engine timed the same either way. So `auto` (the
default) times both on the loaded engine after warm-up, on the same number of images, and keeps the
faster; parallel has to win by `PARALLEL_MARGIN`, since it costs a second session's memory (about 60 MiB
for the bundled engine, 110-140 MiB for a 640x640 one) and a closer result is within the noise of one timing,
where either mode serves about as fast. The timing measures the machine as it is at start-up: pin
`engine_mode` where the load beside the service changes. `auto` keeps batch mode without timing on a GPU
provider (a GPU wants batches), on a single core and without warm-up runs (`warmup_runs=0` asks for no
engine calls before ready). The timing runs the engine for about ten images' worth of calls before
/readyz says ready: 12 s at 640x640 on 2 cores with a training run holding one of them, 4 s for the
bundled engine.
"""

from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from service.engine import Engine
from service.settings import ServiceSettings

PARALLEL_MARGIN = 1.05
CGROUP_CPU_MAX = Path("/sys/fs/cgroup/cpu.max")


@dataclass(frozen=True)
class EnginePlan:
    """What `engine_mode` resolved to: how many calls run at once, the micro-batch limit, and in parallel
    mode the single-threaded session those calls use; `measured` holds auto's images/s per mode."""

    mode: Literal["batch", "parallel"]
    calls: int
    batch_max_size: int
    parallel_engine: Engine | None = None
    measured: dict[str, float] = field(default_factory=dict)
    reason: str = ""

    def describe(self) -> str:
        rates = ", ".join(f"{mode} {rate:.2f} images/s" for mode, rate in self.measured.items())
        shape = f"{self.calls} single-threaded calls at once" if self.mode == "parallel" else (
            f"{self.calls} call(s) at once, micro-batches of up to {self.batch_max_size}"
        )  # fmt: skip
        return f"engine mode {self.mode}: {shape} ({self.reason}{'; ' + rates if rates else ''})"


def cgroup_cpu_limit(path: Path = CGROUP_CPU_MAX) -> int | None:
    """Whole CPUs a cgroup v2 quota allows ("200000 100000" -> 2), None without a quota."""
    try:
        quota, period = path.read_text().split()[:2]
    except (OSError, ValueError):
        return None
    if quota == "max":
        return None
    return max(1, int(quota) // int(period))


def usable_cores(cpu_max: Path = CGROUP_CPU_MAX) -> int:
    """CPUs this process may run on: its affinity mask, capped by a container's CPU quota, which the
    affinity mask does not show (a pod limited to 2 CPUs on a 32-core node)."""
    try:
        count = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        count = os.cpu_count() or 1
    limit = cgroup_cpu_limit(cpu_max)
    return min(count, limit) if limit else count


def parallel_call_count(settings: ServiceSettings, cores: int | None = None) -> int:
    """Calls at once in parallel mode: `parallel_calls`, else the cores one call may use in batch mode
    (`intra_op_threads`, set to a pod's CPU request in the manifests), else one per usable core."""
    return settings.parallel_calls or settings.intra_op_threads or cores or usable_cores()


def images_per_second(engine: Engine, calls: int, batch: int, rounds: int = 1) -> float:
    """Throughput of `calls` threads each running `rounds` engine calls of `batch` images back to back."""
    images, intrinsics = engine.dummy_inputs(batch)

    def work() -> None:
        for _ in range(rounds):
            engine.run(images, intrinsics)

    threads = [threading.Thread(target=work, name=f"tinypose-timing-{index}") for index in range(calls)]
    started = time.perf_counter()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return calls * rounds * batch / (time.perf_counter() - started)


def open_parallel_engine(engine: Engine, settings: ServiceSettings, calls: int) -> Engine:
    """A second session of the same engine with one intra-op thread, warmed up (unless `warmup_runs` is 0)
    by `calls` calls at once: concurrent calls take their own buffers from the arena on first use."""
    spin, spin_between_calls = settings.intra_op_spin, settings.intra_op_spin_between_calls
    narrow = Engine(engine.path, engine.providers, 1, spin, spin_between_calls)
    if settings.warmup_runs:
        images_per_second(narrow, calls, 1)
    return narrow


def plan_engine(settings: ServiceSettings, engine: Engine, cores: int | None = None) -> EnginePlan:
    """Resolve `engine_mode` for the loaded, warmed-up engine (see the module docstring)."""
    batch = EnginePlan("batch", settings.max_concurrency, settings.batch_max_size)
    calls = parallel_call_count(settings, cores)
    if settings.engine_mode == "batch":
        return replace(batch, reason="as configured")
    if settings.engine_mode == "parallel":
        narrow = open_parallel_engine(engine, settings, calls)
        return EnginePlan("parallel", calls, 1, narrow, reason="as configured")
    if engine.providers != ["CPUExecutionProvider"]:
        return replace(batch, reason=f"auto on {engine.providers[0]}")
    if calls < 2:
        return replace(batch, reason="auto on a single core")
    if settings.warmup_runs == 0:
        return replace(batch, reason="auto without warm-up runs")
    narrow = open_parallel_engine(engine, settings, calls)
    # The same images for both: one round of micro-batches, and as many parallel rounds as cover it.
    batch_images = settings.max_concurrency * settings.batch_max_size
    parallel_rate = images_per_second(narrow, calls, 1, rounds=math.ceil(batch_images / calls))
    batch_rate = images_per_second(engine, settings.max_concurrency, settings.batch_max_size)
    return choose(batch, narrow, calls, {"parallel": parallel_rate, "batch": batch_rate})


def choose(batch: EnginePlan, narrow: Engine, calls: int, measured: dict[str, float]) -> EnginePlan:
    """Auto's rule: parallel when it timed at least PARALLEL_MARGIN times faster, else batch."""
    if measured["parallel"] >= measured["batch"] * PARALLEL_MARGIN:
        return EnginePlan("parallel", calls, 1, narrow, measured, "auto: timed faster")
    reason = f"auto: parallel not {PARALLEL_MARGIN - 1:.0%} faster"
    return replace(batch, measured=measured, reason=reason)
