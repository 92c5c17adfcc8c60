"""Load test of a running service on 127.0.0.1, with the raw engine measured in the same run.

    python loadtest/loadtest.py --url http://127.0.0.1:8000 --mode concurrency --concurrency 4 \
        --duration 20 --model model.onnx
    python loadtest/loadtest.py --url http://127.0.0.1:8000 --mode rate --rate 5 --duration 20

Modes: `concurrency` keeps N requests in flight (closed loop); `rate` starts requests on a fixed schedule
(open loop) and measures latency from the scheduled start, so a stalled server is not hidden (coordinated
omission). Reports throughput, p50/p95/p99, errors by status and, with --model, the raw engine's throughput
and latency on the same frame, so the service overhead is a ratio.
"""

from __future__ import annotations

import argparse
import http.client
import json
import queue
import sys
import threading
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from urllib.parse import urlparse

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

MAX_DURATION_S = 600.0
LOCAL_HOSTS = {"127.0.0.1", "localhost", "::1"}


@dataclass
class Report:
    name: str
    requests: int
    duration_s: float
    throughput_rps: float
    p50_ms: float
    p95_ms: float
    p99_ms: float
    mean_ms: float
    errors_by_status: dict[str, int] = field(default_factory=dict)
    # CPU time of the measured process (all its threads) per answered request, where it was measured.
    cpu_ms_per_request: float | None = None


def summarise(
    name: str, latencies_s: list[float], duration_s: float, errors: Counter | None = None
) -> Report:
    ms = np.asarray(latencies_s, dtype=np.float64) * 1e3
    pct = np.percentile(ms, [50, 95, 99]) if len(ms) else [float("nan")] * 3
    return Report(name, len(ms), duration_s, len(ms) / duration_s if duration_s > 0 else 0.0,
                  float(pct[0]), float(pct[1]), float(pct[2]), float(ms.mean()) if len(ms) else float("nan"),
                  {str(k): v for k, v in (errors or Counter()).items()})  # fmt: skip


def synthetic_jpeg(height: int = 480, width: int = 640, seed: int = 0) -> bytes:
    """A textured 640x480 frame (random blobs) so JPEG size and decode time are realistic."""
    import cv2

    rng = np.random.default_rng(seed)
    image = cv2.GaussianBlur(rng.integers(0, 255, (height, width, 3), dtype=np.uint8), (0, 0), 3)
    for _ in range(12):
        centre = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        colour = tuple(int(c) for c in rng.integers(0, 255, 3))
        cv2.circle(image, centre, int(rng.integers(10, 80)), colour, -1)
    return cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()


def check_local(url: str) -> None:
    host = urlparse(url).hostname
    if host not in LOCAL_HOSTS:
        raise SystemExit(f"loadtest: refusing {url}: only 127.0.0.1 / localhost may be load-tested")


def encode_predict_body(image: bytes, intrinsics: tuple[float, float, float, float]) -> tuple[bytes, str]:
    """The multipart /predict body (encoded once by httpx) and its Content-Type."""
    import httpx

    fields = dict(zip(("fx", "fy", "cx", "cy"), (repr(v) for v in intrinsics), strict=True))
    request = httpx.Request("POST", "http://127.0.0.1/predict", files={"image": ("frame.jpg", image)},
                            data=fields)  # fmt: skip
    return request.read(), request.headers["content-type"]


class _Connection:
    """One keep-alive HTTP/1.1 connection of the standard library, reopened after a failure.

    The generator shares the CPU with the server it measures, so its own cost per request must be small:
    a request costs about 0.4 ms of client CPU here, against about 1.9 ms through httpx's AsyncClient,
    and everything the client spends is otherwise measured as service overhead.
    """

    def __init__(self, url: str, timeout_s: float) -> None:
        parsed = urlparse(url)
        self.host, self.port = parsed.hostname or "127.0.0.1", parsed.port or 80
        self.timeout_s = timeout_s
        self.conn: http.client.HTTPConnection | None = None
        self.retry_after_s: float | None = None  # the last response's Retry-After, in seconds
        self.body = b""  # the last response's body

    def post(self, path: str, body: bytes, headers: dict[str, str]) -> int:
        if self.conn is None:
            self.conn = http.client.HTTPConnection(self.host, self.port, timeout=self.timeout_s)
        try:
            self.conn.request("POST", path, body=body, headers=headers)
            response = self.conn.getresponse()
            self.body = response.read()
            retry_after = response.getheader("Retry-After")
            self.retry_after_s = float(retry_after) if retry_after and retry_after.isdigit() else None
            return response.status
        except (OSError, http.client.HTTPException):
            self.close()
            raise

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None


def run_http(
    url: str,
    image: bytes,
    intrinsics: tuple[float, float, float, float],
    mode: str,
    concurrency: int,
    rate: float,
    duration_s: float,
    max_requests: int | None,
    api_key: str | None = None,
    max_in_flight: int = 64,
    honour_retry_after: bool = False,
    stage_timings: list[tuple[float, dict]] | None = None,
) -> Report:
    """POST the frame to /predict in closed-loop (`concurrency`) or open-loop (`rate`) mode.

    In rate mode, latency counts from each request's scheduled start, so a server that stalls is not
    hidden by the generator waiting for it (coordinated omission); at most `max_in_flight` requests are
    outstanding, and a start that finds them all busy waits, still timed from its schedule.
    With `honour_retry_after`, a worker that gets a 503 with Retry-After waits that long (within the
    duration) before its next request, as a well-behaved client does. `stage_timings`, when given, receives
    (client latency in ms, the response's `timings`) for every answered request.
    """
    check_local(url)
    body, content_type = encode_predict_body(image, intrinsics)
    headers = {"Content-Type": content_type, **({"X-API-Key": api_key} if api_key else {})}
    latencies: list[float] = []
    errors: Counter = Counter()
    lock = threading.Lock()
    budget = max_requests if max_requests is not None else 10**12
    started = time.perf_counter()
    deadline = started + duration_s

    def record(connection: _Connection, scheduled: float) -> None:
        try:
            status: int | str = connection.post("/predict", body, headers)
        except (OSError, http.client.HTTPException) as err:
            status = type(err).__name__
        finished = time.perf_counter()
        with lock:
            if status == 200:
                latencies.append(finished - scheduled)
                if stage_timings is not None:
                    timings = json.loads(connection.body)["timings"]
                    stage_timings.append(((finished - scheduled) * 1e3, timings))
            else:
                errors[status] += 1
        if honour_retry_after and status == 503 and connection.retry_after_s:
            time.sleep(max(0.0, min(connection.retry_after_s, deadline - time.perf_counter())))

    if mode == "concurrency":
        issued = [0]

        def closed_loop() -> None:
            connection = _Connection(url, timeout_s=60)
            try:
                while time.perf_counter() < deadline:
                    with lock:
                        if issued[0] >= budget:
                            return
                        issued[0] += 1
                    record(connection, time.perf_counter())
            finally:
                connection.close()

        workers = [threading.Thread(target=closed_loop) for _ in range(concurrency)]
    else:
        schedule: queue.Queue[float | None] = queue.Queue()
        count = 0
        while count < budget and started + count / rate < deadline:
            schedule.put(started + count / rate)
            count += 1

        def open_loop() -> None:
            connection = _Connection(url, timeout_s=60)
            try:
                while (scheduled := schedule.get()) is not None:
                    time.sleep(max(0.0, scheduled - time.perf_counter()))
                    record(connection, scheduled)
            finally:
                connection.close()

        size = max(1, min(max_in_flight, count))
        for _ in range(size):
            schedule.put(None)
        workers = [threading.Thread(target=open_loop) for _ in range(size)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()
    return summarise(f"http {mode}", latencies, time.perf_counter() - started, errors)


_RAW_ENGINES: dict[tuple[str, int], tuple[object, set]] = {}


def _raw_engine(model: Path, intra_op_threads: int):  # noqa: ANN202 - service.engine.Engine, imported lazily
    """One session per (model, thread count) for the whole run, with the (batch, calls) shapes it has
    already been warmed up at: rounds of a benchmark reuse it instead of loading and warming it again."""
    from service.engine import load_engine

    key = (str(model), intra_op_threads)
    if key not in _RAW_ENGINES:
        engine = load_engine(model, ["CUDAExecutionProvider", "CPUExecutionProvider"], intra_op_threads)
        _RAW_ENGINES[key] = (engine, set())
    return _RAW_ENGINES[key]


def run_raw_engine(
    model: Path, image: bytes, intrinsics: tuple[float, float, float, float], threads: int,
    duration_s: float, max_requests: int | None, batch: int = 1, intra_op_threads: int = 0,
) -> Report:  # fmt: skip
    """The same frame through decode-free engine calls only: the ceiling the service is compared with.

    `threads` calls at once, each of `batch` copies of the frame, on a session with `intra_op_threads`
    onnxruntime threads (0: its default, one per core) and onnxruntime's own spinning; counts images.
    Each shape is first run once untimed, so no timed call pays onnxruntime's first allocations."""
    from service.inputs import parse_intrinsics
    from service.preprocessing import decode_image, prepare_frame

    engine, warmed = _raw_engine(model, intra_op_threads)
    meta = engine.metadata
    frame = prepare_frame(decode_image(image, 10**9), parse_intrinsics(*intrinsics), meta.input_hw,
                          meta.image_mean, meta.image_std)  # fmt: skip
    tensor = np.repeat(frame.tensor, batch, axis=0) if batch > 1 else frame.tensor
    K = np.repeat(frame.intrinsics, batch, axis=0) if batch > 1 else frame.intrinsics
    if (batch, threads) not in warmed:
        engine.warm_up(1)
        warm = [threading.Thread(target=engine.run, args=(tensor, K)) for _ in range(threads)]
        for thread in warm:
            thread.start()
        for thread in warm:
            thread.join()
        warmed.add((batch, threads))
    latencies: list[float] = []
    lock = threading.Lock()
    budget = max_requests if max_requests is not None else 10**12
    cpu_started = time.process_time()
    started = time.perf_counter()
    deadline = started + duration_s

    def worker() -> None:
        while time.perf_counter() < deadline:
            with lock:
                if len(latencies) >= budget:
                    return
            t0 = time.perf_counter()
            engine.run(tensor, K)
            with lock:
                latencies.extend([time.perf_counter() - t0] * batch)

    pool = [threading.Thread(target=worker) for _ in range(threads)]
    for thread in pool:
        thread.start()
    for thread in pool:
        thread.join()
    name = f"raw engine x{threads}" + (f" batch {batch}" if batch > 1 else "")
    name += f", {intra_op_threads} thread" if intra_op_threads else ""
    report = summarise(name, latencies, time.perf_counter() - started)
    if latencies:
        report.cpu_ms_per_request = (time.process_time() - cpu_started) * 1e3 / len(latencies)
    return report


def print_report(report: Report) -> None:
    errors = ", ".join(f"{k}: {v}" for k, v in report.errors_by_status.items()) or "none"
    print(f"{report.name:24s} n={report.requests:5d}  {report.throughput_rps:7.2f} req/s  "
          f"p50 {report.p50_ms:7.1f} ms  p95 {report.p95_ms:7.1f} ms  p99 {report.p99_ms:7.1f} ms  "
          f"errors: {errors}")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--mode", choices=("concurrency", "rate"), default="concurrency")
    parser.add_argument("--concurrency", type=int, default=4)
    parser.add_argument("--rate", type=float, default=5.0, help="requests per second in rate mode")
    parser.add_argument("--duration", type=float, default=20.0, help=f"seconds (at most {MAX_DURATION_S:g})")
    parser.add_argument("--max-requests", type=int, help="stop after this many requests")
    parser.add_argument("--image", type=Path, help="frame to send (default: a synthetic 640x480 JPEG)")
    parser.add_argument("--intrinsics", default="600,600,320,240", help="fx,fy,cx,cy of the frame")
    parser.add_argument("--model", type=Path, help="the served ONNX engine, for the raw-engine baseline")
    parser.add_argument("--api-key")
    parser.add_argument(
        "--honour-retry-after", action="store_true", help="after a 503 with Retry-After, wait that long"
    )
    parser.add_argument("--json", type=Path, help="also write the reports as JSON")
    args = parser.parse_args(argv)
    check_local(args.url)
    if not 0 < args.duration <= MAX_DURATION_S:
        parser.error(f"--duration must be in (0, {MAX_DURATION_S:g}]")
    intrinsics = tuple(float(v) for v in args.intrinsics.split(","))
    image = args.image.read_bytes() if args.image else synthetic_jpeg()
    reports = [run_http(args.url, image, intrinsics, args.mode, args.concurrency, args.rate, args.duration,
                        args.max_requests, args.api_key,
                        honour_retry_after=args.honour_retry_after)]  # fmt: skip
    if args.model:
        threads = args.concurrency if args.mode == "concurrency" else 1
        reports.append(
            run_raw_engine(args.model, image, intrinsics, threads, args.duration, args.max_requests)
        )
    for report in reports:
        print_report(report)
    if len(reports) == 2 and reports[1].throughput_rps > 0:
        http, raw = reports
        print(f"service/raw throughput ratio {http.throughput_rps / raw.throughput_rps:.3f}, "
              f"p50 overhead {http.p50_ms - raw.p50_ms:+.1f} ms")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps([asdict(r) for r in reports], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
