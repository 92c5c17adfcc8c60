"""Soak: one replica at concurrency 4 on 127.0.0.1 for 10 minutes; its resident memory must stay flat.

    python benchmarks/soak.py [--model FILE.onnx] [--duration 600] [--warmup 60] [--json soak.json]

Starts `tinypose serve` on 127.0.0.1 (default: the bundled engine, default settings), drives it with the
load generator (closed loop, concurrency 4, a 640x480 JPEG) and every `--interval` seconds samples the
server's resident memory (VmRSS), its CPU time and its engine counter from /metrics. Reports throughput and
latency of the whole run, the resident memory after the first `--warmup` seconds (min, max, last, and the
spread (max - min) / min, target <= 5 %), its trend in MiB per hour, the CPU cores the server used and the
throughput of each minute. The load generator shares the machine with the server, as in the other benchmarks.
Exits 1 when the spread is above the target.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # run as `python benchmarks/soak.py`
from benchmarks.service_latency import INTRINSICS, resident_mib, start_server  # noqa: E402
from loadtest.loadtest import Report, print_report, run_http, synthetic_jpeg  # noqa: E402

BUNDLED = REPO / "model" / "weights" / "tinydetr_pose_synth_ycbv.onnx"
MAX_DURATION_S = 3600.0
FLAT_TARGET = 0.05


@dataclass
class Sample:
    t_s: float  # since the load started
    rss_mib: float
    cpu_s: float  # the server's user + system time
    inferences: float  # tinypose_engine_inferences_total


@dataclass
class SoakResult:
    duration_s: float
    warmup_s: float
    rss_first_mib: float  # the first sample, right after the load began
    rss_min_mib: float  # from here on: after the warm-up
    rss_max_mib: float
    rss_last_mib: float
    rss_spread: float  # (max - min) / min
    rss_trend_mib_per_h: float  # least-squares slope
    cpu_cores: float
    per_minute_rps: list[float]
    flat: bool


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def engine_inferences(url: str) -> float:
    text = httpx.get(url + "/metrics", timeout=5).text
    for line in text.splitlines():
        if line.startswith("tinypose_engine_inferences_total "):
            return float(line.split()[1])
    return float("nan")


def analyse(samples: list[Sample], warmup_s: float, duration_s: float) -> SoakResult:
    """Memory flatness after the warm-up, CPU cores and per-minute throughput from the samples."""
    steady = [s for s in samples if s.t_s >= warmup_s] or samples[-1:]
    rss = np.array([s.rss_mib for s in steady])
    t = np.array([s.t_s for s in steady])
    trend = float(np.polyfit(t, rss, 1)[0] * 3600) if len(steady) > 1 else 0.0
    first, last = steady[0], steady[-1]
    span = last.t_s - first.t_s
    cores = (last.cpu_s - first.cpu_s) / span if span > 0 else float("nan")
    per_minute = []
    for start in np.arange(0.0, samples[-1].t_s - 59.0, 60.0):
        window = [s for s in samples if start <= s.t_s <= start + 60.0]
        if len(window) > 1 and window[-1].t_s > window[0].t_s:
            rate = (window[-1].inferences - window[0].inferences) / (window[-1].t_s - window[0].t_s)
            per_minute.append(round(rate, 2))
    spread = float((rss.max() - rss.min()) / rss.min())
    return SoakResult(duration_s, warmup_s, samples[0].rss_mib, float(rss.min()), float(rss.max()),
                      float(rss[-1]), spread, trend, cores, per_minute, spread <= FLAT_TARGET)  # fmt: skip


def soak(model: Path, duration_s: float, warmup_s: float, interval_s: float,
         serve_args: list[str]) -> tuple[Report, SoakResult, list[Sample], str]:  # fmt: skip
    """The load, the memory analysis, the samples and the engine mode the server chose (GET /v1/model):
    parallel holds a second session, so it decides the memory a replica needs."""
    image = synthetic_jpeg(480, 640)
    process, url = start_server(model, serve_args)
    engine_mode = str(httpx.get(url + "/v1/model", timeout=5).json().get("engine_mode", "unknown"))
    reports: list[Report] = []
    samples: list[Sample] = []
    try:
        load = threading.Thread(
            target=lambda: reports.append(
                run_http(url, image, INTRINSICS, "concurrency", 4, 0, duration_s, None)
            )
        )
        started = time.perf_counter()

        def sample() -> None:
            now, pid = time.perf_counter() - started, process.pid
            samples.append(Sample(now, resident_mib(pid), cpu_seconds(pid), engine_inferences(url)))

        load.start()
        while load.is_alive():
            sample()
            load.join(timeout=max(0.0, interval_s - (time.perf_counter() - started - samples[-1].t_s)))
        sample()
    finally:
        process.terminate()
        process.wait(timeout=60)
    return reports[0], analyse(samples, warmup_s, duration_s), samples, engine_mode


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", type=Path, default=BUNDLED, help="ONNX engine (default: the bundled one)")
    parser.add_argument("--duration", type=float, default=600.0, help="seconds of load (default 600)")
    parser.add_argument("--warmup", type=float, default=60.0, help="seconds before memory must be flat")
    parser.add_argument("--interval", type=float, default=5.0, help="seconds between samples")
    parser.add_argument("--serve-args", default="", help="extra `tinypose serve` flags")
    parser.add_argument("--json", type=Path, help="also write the result and the samples as JSON")
    args = parser.parse_args(argv)
    if not 0 < args.duration <= MAX_DURATION_S:
        parser.error(f"--duration must be in (0, {MAX_DURATION_S:g}]")
    if not 0 <= args.warmup < args.duration or args.interval <= 0:
        parser.error("--warmup must be below --duration and --interval above 0")
    report, result, samples, engine_mode = soak(args.model, args.duration, args.warmup, args.interval,
                                   args.serve_args.split())  # fmt: skip
    print_report(report)
    verdict = "met" if result.flat else "MISSED"
    print(f"engine {args.model.name} in {engine_mode} mode, {os.cpu_count()} CPUs, {len(samples)} samples "
          f"({args.interval:g} s)")  # fmt: skip
    print(f"resident memory: {result.rss_first_mib:.0f} MiB as the load began; after {args.warmup:g} s: "
          f"min {result.rss_min_mib:.1f}, max {result.rss_max_mib:.1f}, last {result.rss_last_mib:.1f} MiB, "
          f"spread {result.rss_spread:.2%} (target <= {FLAT_TARGET:.0%}: {verdict}), "
          f"trend {result.rss_trend_mib_per_h:+.1f} MiB/h")  # fmt: skip
    print(f"server CPU {result.cpu_cores:.2f} cores; throughput by minute (req/s): {result.per_minute_rps}")
    if args.json:
        samples_json = [asdict(s) for s in samples]
        payload = {"report": asdict(report), "result": asdict(result), "engine_mode": engine_mode,
                   "samples": samples_json}  # fmt: skip
        args.json.write_text(json.dumps(payload, indent=2))
    return 0 if result.flat else 1


if __name__ == "__main__":
    sys.exit(main())
