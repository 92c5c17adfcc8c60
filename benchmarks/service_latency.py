"""Service overhead against the raw engine, measured in the same run on the same frame and machine.

    python benchmarks/service_latency.py [--model FILE.onnx] [--duration 15]

Without --model it exports a random-init 640x512 engine with the real exporter. It starts `tinypose serve`
on 127.0.0.1 and reports: /predict p50 at concurrency 1 on a 640x480 JPEG vs the raw engine's p50
(target: at most +5 ms), /predict throughput at concurrency 4 vs the raw engine's back-to-back throughput
(target: at least 90 %), and the server's resident memory after warm-up.

The c=1 comparison runs in `--rounds` interleaved pairs (HTTP then raw, then raw then HTTP, ...) and reports
the median of the per-round differences: on a shared machine the engine's own latency drifts between minutes
by more than the overhead being measured, and adjacent slices see the same drift.
"""

from __future__ import annotations

import argparse
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # run as `python benchmarks/service_latency.py`
from loadtest.loadtest import print_report, run_http, run_raw_engine, synthetic_jpeg  # noqa: E402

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


def resident_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def start_server(model: Path, extra: list[str]) -> tuple[subprocess.Popen, str]:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    command = [sys.executable, "-c", ROOM_CLI, "service.cli", "serve", "--model", str(model), "--host",
               "127.0.0.1", "--port", str(port), "--log-level", "warning", *extra]  # fmt: skip
    process = subprocess.Popen(command, cwd=REPO)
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


def interleaved_c1(url: str, model: Path, image: bytes, rounds: int, duration_s: float) -> list[tuple]:
    """(http, raw) reports of `rounds` adjacent c=1 slices, alternating which of the two goes first."""
    measure_http = partial(run_http, url, image, INTRINSICS, "concurrency", 1, 0, duration_s, None)
    measure_raw = partial(run_raw_engine, model, image, INTRINSICS, 1, duration_s, None)
    pairs = []
    for index in range(rounds):
        if index % 2 == 0:
            http = measure_http()
            raw = measure_raw()
        else:
            raw = measure_raw()
            http = measure_http()
        pairs.append((http, raw))
    return pairs


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", type=Path)
    parser.add_argument("--height", type=int, default=512)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--duration", type=float, default=15.0, help="seconds per measurement")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved c=1 HTTP/raw pairs")
    parser.add_argument(
        "--serve-args", default="", help="extra `tinypose serve` flags, e.g. '--batch-max-size 4'"
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        model = args.model or export_engine(Path(tmp) / "bench.onnx", args.height, args.width)
        image = synthetic_jpeg(480, 640)
        process, url = start_server(model, args.serve_args.split())
        try:
            rss = resident_mib(process.pid)
            pairs = interleaved_c1(url, model, image, max(args.rounds, 1), args.duration)
            http4 = run_http(url, image, INTRINSICS, "concurrency", 4, 0, args.duration, None)
            raw4 = run_raw_engine(model, image, INTRINSICS, 4, args.duration, None)
            rss_after = resident_mib(process.pid)
        finally:
            process.terminate()
            process.wait(timeout=30)
    for http1, raw1 in pairs:
        print_report(raw1)
        print_report(http1)
    for report in (raw4, http4):
        print_report(report)
    differences = [http.p50_ms - raw.p50_ms for http, raw in pairs]
    best_raw = max(raw4.throughput_rps, *(raw.throughput_rps for _, raw in pairs))
    engine = f"{model.name}" if args.model else f"random-init {args.height}x{args.width}"
    print(f"JPEG {len(image)} bytes 640x480, engine {engine}")
    rounds = ", ".join(f"{raw.p50_ms:.1f} -> {http.p50_ms:.1f}" for http, raw in pairs)
    print(f"c=1 p50 overhead: {statistics.median(differences):+.2f} ms, median of {len(pairs)} interleaved "
          f"rounds (raw -> /predict p50 ms: {rounds}; target <= +5 ms)")  # fmt: skip
    print(f"c=4 throughput: {http4.throughput_rps / best_raw:.1%} of the raw engine's best "
          f"({best_raw:.2f} req/s; target >= 90 %)")  # fmt: skip
    print(f"server RSS after warm-up: {rss:.0f} MiB, after the load: {rss_after:.0f} MiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
