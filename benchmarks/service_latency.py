"""Service overhead against the raw engine, measured in the same run on the same frame and machine.

    python benchmarks/service_latency.py [--model FILE.onnx] [--duration 15]

Without --model it exports a random-init engine of --height x --width (default 512x640, with the fused
attention of the CPU engines) with the real exporter; any exported engine, e.g. a 640x640 one, is measured
with --model. It starts `tinypose serve` on 127.0.0.1 and prints one table: /predict p50 at concurrency 1 on
a 640x480 JPEG against the raw engine's p50 (the tax; target: at most +5 ms), /predict throughput at
concurrency 4 against the best throughput the raw engine reaches without HTTP (the ratio; target: at least
90 %), where the tax goes (the response's stage timings, the engine call inside the server against the raw
one, CPU time per request), the engine mode the server chose and its resident memory.

The raw engine's best at concurrency 4 is the fastest of three ways to run four frames' work: four calls at
once on one session with onnxruntime's default threads, back-to-back batches of four, and one
single-threaded call per core at once (whichever the server chose, it is compared with the best of all).

The c=1 comparison runs in `--rounds` interleaved pairs (HTTP then raw, then raw then HTTP, ...) and reports
the median of the per-round differences: on a shared machine the engine's own latency drifts between minutes
by more than the overhead being measured, and adjacent slices see the same drift. The per-request tax
(client latency minus the engine call the same request made inside the server) does not depend on that
drift at all, and CPU time per request (all threads of the server, against the raw engine's process) shows
what the server spends besides the engine even where another load takes the cores. Concurrency 4 runs in
as many interleaved rounds: the first times all three raw ways, later ones the fastest of them again, and
the ratio is the median of the rounds' ratios.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # run as `python benchmarks/service_latency.py`
from loadtest.loadtest import Report, print_report, run_http, run_raw_engine, synthetic_jpeg  # noqa: E402

ROOM_CLI = """
import argparse, importlib, sys
parser = argparse.ArgumentParser(prog="tinypose")
importlib.import_module(sys.argv[1]).register(parser.add_subparsers(dest="command", required=True))
args = parser.parse_args(sys.argv[2:])
sys.exit(args.run(args))
"""
INTRINSICS = (600.0, 600.0, 320.0, 240.0)


def export_engine(path: Path, height: int, width: int) -> Path:
    command = [sys.executable, "-c", ROOM_CLI, "model.cli", "export", "--random-init", "--output", str(path),
               "--height", str(height), "--width", str(width)]  # fmt: skip
    subprocess.run(command, cwd=REPO, check=True, capture_output=True, timeout=900)
    return path


def cpu_seconds(pid: int) -> float:
    """User and system CPU time of a process, all its threads (clock ticks of /proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def resident_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def start_server(model: Path, extra: list[str], log: IO | None = None) -> tuple[subprocess.Popen, str]:
    """`tinypose serve` on a free port of 127.0.0.1 once /readyz answers; its output to `log` if given."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    command = [sys.executable, "-c", ROOM_CLI, "service.cli", "serve", "--model", str(model), "--host",
               "127.0.0.1", "--port", str(port), "--log-level", "warning", *extra]  # fmt: skip
    process = subprocess.Popen(command, cwd=REPO, stdout=log, stderr=subprocess.STDOUT if log else None)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise SystemExit("server exited during start-up")
        try:
            if httpx.get(url + "/readyz", timeout=2).status_code == 200:
                return process, url
        except httpx.HTTPError:
            time.sleep(0.5)
    process.terminate()
    raise SystemExit("server not ready in 300 s")


@dataclass
class C1Round:
    http: Report  # with the server's CPU time per request
    raw: Report
    stages: list[tuple[float, dict]]  # (client latency ms, the response's timings) per request


def measure_http(
    url: str, pid: int, image: bytes, concurrency: int, duration_s: float
) -> tuple[Report, list[tuple[float, dict]]]:
    """/predict in a closed loop, with the server's CPU time per request and each response's timings."""
    stages: list[tuple[float, dict]] = []
    cpu_before = cpu_seconds(pid)
    report = run_http(url, image, INTRINSICS, "concurrency", concurrency, 0, duration_s, None,
                      stage_timings=stages)  # fmt: skip
    if report.requests:
        report.cpu_ms_per_request = (cpu_seconds(pid) - cpu_before) * 1e3 / report.requests
    report.name = f"http c={concurrency}"
    return report, stages


def interleaved_c1(url: str, pid: int, model: Path, image: bytes, rounds: int, duration_s: float) -> list:
    """`rounds` adjacent c=1 slices of HTTP and the raw engine, alternating which of the two goes first."""
    measured = []
    for index in range(rounds):
        if index % 2 == 0:
            http, stages = measure_http(url, pid, image, 1, duration_s)
            raw = run_raw_engine(model, image, INTRINSICS, 1, duration_s, None)
        else:
            raw = run_raw_engine(model, image, INTRINSICS, 1, duration_s, None)
            http, stages = measure_http(url, pid, image, 1, duration_s)
        measured.append(C1Round(http, raw, stages))
    return measured


@dataclass
class C4Round:
    http: Report
    raw: list[Report]  # the raw ways timed in this round

    @property
    def best(self) -> Report:
        return max(self.raw, key=lambda report: report.throughput_rps)

    @property
    def ratio(self) -> float:
        best = self.best.throughput_rps
        return self.http.throughput_rps / best if best else float("nan")


def raw_c4(model: Path, image: bytes, duration_s: float, way: str | None = None) -> list[Report]:
    """The raw engine's ways to run four frames' work (only `way`, a report name, when given)."""
    cores = len(os.sched_getaffinity(0))
    ways = {
        "raw engine x4": dict(threads=4),
        "raw engine x1 batch 4": dict(threads=1, batch=4),
        f"raw engine x{cores}, 1 thread": dict(threads=cores, intra_op_threads=1),
    }  # fmt: skip
    return [run_raw_engine(model, image, INTRINSICS, duration_s=duration_s, max_requests=None, **kwargs)
            for name, kwargs in ways.items() if way in (None, name)]  # fmt: skip


def interleaved_c4(url: str, pid: int, model: Path, image: bytes, rounds: int, duration_s: float) -> list:
    """`rounds` adjacent slices of /predict at concurrency 4 and the raw engine, alternating which goes
    first; the first round times every raw way, later rounds the fastest of the first."""
    measured: list[C4Round] = []
    for index in range(rounds):
        way = measured[0].best.name if measured else None
        if index % 2 == 0:
            http, _ = measure_http(url, pid, image, 4, duration_s)
            raw = raw_c4(model, image, duration_s, way)
        else:
            raw = raw_c4(model, image, duration_s, way)
            http, _ = measure_http(url, pid, image, 4, duration_s)
        measured.append(C4Round(http, raw))
    return measured


def median(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


def print_table(rounds: list[C1Round], c4: list[C4Round], rss: tuple[float, float]) -> None:
    """One markdown table: the tax and the ratio, then where the time goes."""
    stages = [item for one in rounds for item in one.stages]
    timing = {key: median([t[key] for _, t in stages]) for key in stages[0][1]} if stages else {}
    tax = median([one.http.p50_ms - one.raw.p50_ms for one in rounds])
    per_request = median([latency - t["inference_ms"] for latency, t in stages])
    in_server = timing.get("inference_ms", float("nan"))
    raw_p50 = median([one.raw.p50_ms for one in rounds])
    http_latency = median([latency for latency, _ in stages])
    raw_cpu = median([one.raw.cpu_ms_per_request or float("nan") for one in rounds])
    http_cpu = median([one.http.cpu_ms_per_request or float("nan") for one in rounds])
    ratio = median([one.ratio for one in c4])
    raw4 = ", ".join(f"{one.best.throughput_rps:.2f}" for one in c4)
    http4 = ", ".join(f"{one.http.throughput_rps:.2f}" for one in c4)
    raw_rounds = ", ".join(f"{one.raw.p50_ms:.1f}" for one in rounds)
    http_rounds = ", ".join(f"{one.http.p50_ms:.1f}" for one in rounds)
    rows = [
        ("| | raw engine | `/predict` over HTTP | tax or ratio |", "|---|---:|---:|---:|"),
        (f"| concurrency 1, p50 ms ({len(rounds)} interleaved rounds) | {raw_rounds} | {http_rounds} | "
         f"**{tax:+.1f} ms** (median of the rounds; target <= +5) |",),
        (f"| concurrency 4, req/s ({len(c4)} interleaved rounds) | {raw4} (best: {c4[0].best.name}) | "
         f"{http4} | **{ratio:.1%}** (median of the rounds' ratios; target >= 90 %) |",),
        (f"| per request at c=1: latency minus its engine call, p50 | | {http_latency:.1f} - "
         f"{in_server:.1f} ms | {per_request:+.1f} ms |",),
        (f"| engine call at c=1, p50 (raw / inside the server) | {raw_p50:.1f} ms | {in_server:.1f} ms | "
         f"{in_server - raw_p50:+.1f} ms |",),
        (f"| CPU per request at c=1, all threads | {raw_cpu:.1f} ms | {http_cpu:.1f} ms | "
         f"{http_cpu - raw_cpu:+.1f} ms |",),
    ]  # fmt: skip
    if timing:
        keys = ("decode_ms", "preprocess_ms", "queue_ms", "postprocess_ms")
        inside = " + ".join(f"{key.removesuffix('_ms')} {timing[key]:.2f}" for key in keys)
        outside = http_latency - timing["total_ms"]
        rows.append((f"| server stages at c=1, medians ms | | {inside} | HTTP, framework and hand-offs "
                     f"{outside:.2f} |",))  # fmt: skip
    rows.append((f"| server resident memory | | {rss[0]:.0f} MiB after warm-up, {rss[1]:.0f} MiB after the "
                 "load | |",))  # fmt: skip
    for row in rows:
        print("\n".join(row))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", type=Path, help="the engine to serve (default: a random-init export)")
    parser.add_argument("--height", type=int, default=512, help="random-init engine input height")
    parser.add_argument("--width", type=int, default=640, help="random-init engine input width")
    parser.add_argument("--duration", type=float, default=15.0, help="seconds per measurement")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved c=1 HTTP/raw pairs")
    parser.add_argument(
        "--serve-args", default="", help="extra `tinypose serve` flags, e.g. '--batch-max-size 1'"
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        model = args.model or export_engine(Path(tmp) / "bench.onnx", args.height, args.width)
        image = synthetic_jpeg(480, 640)
        process, url = start_server(model, args.serve_args.split())
        try:
            rss = resident_mib(process.pid)
            mode = httpx.get(url + "/v1/model", timeout=10).json()
            rounds = interleaved_c1(url, process.pid, model, image, max(args.rounds, 1), args.duration)
            c4 = interleaved_c4(url, process.pid, model, image, max(args.rounds, 1), args.duration)
            rss_after = resident_mib(process.pid)
        finally:
            process.terminate()
            process.wait(timeout=30)
    for one in rounds:
        print_report(one.raw)
        print_report(one.http)
    for one in c4:
        for report in (*one.raw, one.http):
            print_report(report)
    engine = f"{model.name}" if args.model else f"random-init {args.height}x{args.width}"
    load = os.getloadavg()[0]
    calls, batch = mode["max_concurrency"], mode["batch_max_size"]
    chosen = f"{mode['engine_mode']} ({calls} calls at once, batches of up to {batch})"
    print(f"\nengine {engine}, JPEG {len(image)} bytes 640x480, serve flags {args.serve_args or 'none'}, "
          f"engine mode {chosen}, load average {load:.1f} on {os.cpu_count()} CPUs\n")  # fmt: skip
    print_table(rounds, c4, (rss, rss_after))
    return 0


if __name__ == "__main__":
    sys.exit(main())
