"""Graceful shutdown: SIGTERM drains (new work 503, /readyz unready, what is inside answered), then exits.

The app-level checks run in-process on the contract graph; the signal test runs a real `tinypose serve`
subprocess on 127.0.0.1 with the exported engine under the load generator at concurrency 4, and checks the
clients' answers against the server's access log.
"""

from __future__ import annotations

import asyncio
import http.client
import re
import signal
import socket
import threading
import time
from collections import Counter
from pathlib import Path
from urllib.parse import urlparse

import pytest
from fastapi.testclient import TestClient

from benchmarks.service_latency import start_server
from loadtest.loadtest import encode_predict_body, run_http, synthetic_jpeg
from service.app import create_app
from service.draining import Drain
from service.settings import ServiceSettings
from tests.service_exported_engine import session_engine
from tests.service_onnx_graph import build_contract_graph

INTRINSICS = (600.0, 600.0, 320.0, 240.0)
FIELDS = {"fx": "600", "fy": "600", "cx": "320", "cy": "240"}


@pytest.fixture(scope="module")
def graph_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_contract_graph(tmp_path_factory.mktemp("graph") / "contract.onnx")


def test_a_draining_app_refuses_new_work_cleanly_and_turns_unready(graph_path: Path) -> None:
    settings = ServiceSettings(model_path=graph_path, providers=["CPUExecutionProvider"], warmup_runs=1)
    files = {"image": ("frame.jpg", synthetic_jpeg(), "image/jpeg")}
    with TestClient(create_app(settings)) as client:
        drain: Drain = client.app.state.tinypose.drain
        assert client.post("/predict", files=files, data=FIELDS).status_code == 200
        assert drain.in_flight == 0 and not drain.draining
        assert "connection" not in client.get("/readyz").headers
        drain.begin()
        refused = client.post("/predict", files=files, data=FIELDS, headers={"X-Request-ID": "drain-1"})
        visualize = client.post("/predict/visualize", files=files, data=FIELDS)
        ready, live = client.get("/readyz"), client.get("/healthz")
        v2_ready, v2_live = client.get("/v2/health/ready"), client.get("/v2/health/live")
        model_ready = client.get("/v2/models/contract-test/ready")
        metrics = client.get("/metrics").text
    assert refused.status_code == 503 and visualize.status_code == 503
    assert refused.json() == {
        "error": "the service is shutting down; retry on another replica",
        "field": None,
        "request_id": "drain-1",
    }
    assert refused.headers["retry-after"] == "1" and refused.headers["connection"] == "close"
    assert refused.headers["x-request-id"] == "drain-1"
    assert ready.status_code == 503 and ready.json() == {"status": "draining"}
    assert v2_ready.status_code == 400 and model_ready.status_code == 400
    assert live.status_code == 200 and v2_live.status_code == 200  # alive: no restart while draining
    assert live.headers["connection"] == "close"  # every answer of the drain closes its connection
    assert 'tinypose_requests_total{method="POST",route="/predict",status="503"} 1.0' in metrics
    assert 'route="/predict/visualize",status="503"} 1.0' in metrics


def test_drain_waits_for_what_is_inside_and_no_longer_than_its_timeout() -> None:
    async def go() -> tuple[bool, float, bool, bool]:
        drain = Drain()
        drain.in_flight = 1
        started = time.monotonic()
        timed_out = await drain.wait(0.1)
        waited = time.monotonic() - started
        aborted = await drain.wait(30.0, abort=lambda: True)

        async def finish() -> None:
            await asyncio.sleep(0.05)
            drain.in_flight = 0

        task = asyncio.create_task(finish())
        done = await drain.wait(30.0)
        await task
        return timed_out, waited, aborted, done

    timed_out, waited, aborted, done = asyncio.run(go())
    assert not timed_out and 0.1 <= waited < 1.0
    assert not aborted and done


def _get_status(port: int, path: str) -> int | None:
    """One GET on a fresh connection; None once nothing listens."""
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    try:
        connection.request("GET", path)
        response = connection.getresponse()
        response.read()
        return response.status
    except ConnectionRefusedError:
        return None
    finally:
        connection.close()


def _access_log_counts(log_text: str) -> Counter:
    """Responses the server started for POST /predict, by status, from uvicorn's access log."""
    return Counter(re.findall(r'"POST /predict HTTP/1\.1" (\d{3})', log_text))


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_sigterm_under_load_answers_every_request_before_the_listener_closes(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    """SIGTERM at concurrency 4: every request the server read is answered; then connections are refused.

    A request whose body is held back across the signal keeps the drain open: /readyz must say 503 while it
    is inside, and the request must still be answered 200 once its body arrives.

    What counts as lost is decided against the server's own access log: every response it started must have
    reached the client with the same status. A connection the kernel queued at the instant the listener
    closed is reset without the server ever reading its request (TCP offers no way around it; a preStop
    delay keeps real traffic away from that instant), so resets and refusals are allowed only when the
    counts match, which proves those requests were never read.
    """
    engine = session_engine(tmp_path_factory)
    log_path = tmp_path_factory.mktemp("serve") / "serve.log"
    with log_path.open("w") as log:
        serve_args = ["--providers", "CPUExecutionProvider", "--log-level", "info"]
        process, url = start_server(engine, serve_args, log)
    port = urlparse(url).port
    frame = synthetic_jpeg()
    body, content_type = encode_predict_body(frame, INTRINSICS)
    held = socket.create_connection(("127.0.0.1", port), timeout=30)
    reports: list = []
    try:
        head = (
            f"POST /predict HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: {content_type}\r\n"
            f"Content-Length: {len(body)}\r\n\r\n"
        ).encode()
        held.sendall(head + body[: len(body) // 2])  # inside the server, waiting for the rest
        load = threading.Thread(
            target=lambda: reports.append(
                run_http(url, frame, INTRINSICS, "concurrency", 4, 0, 4.5, None, honour_retry_after=True)
            )
        )
        load.start()
        time.sleep(2.0)  # under load
        process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 20
        readiness: list[int | None] = []
        while time.monotonic() < deadline and 503 not in readiness and None not in readiness:
            readiness.append(_get_status(port, "/readyz"))
            time.sleep(0.01)
        assert readiness[-1] == 503, f"/readyz never said draining: {readiness}"
        assert process.poll() is None  # the held request keeps the listener open
        held.sendall(body[len(body) // 2 :])
        answer = http.client.HTTPResponse(held)
        answer.begin()
        answer.read()
        assert answer.status == 200 and answer.getheader("connection") == "close"
        returncode = process.wait(timeout=30)
        assert _get_status(port, "/healthz") is None  # the listener is closed
        load.join(timeout=30)
    finally:
        held.close()
        if process.poll() is None:
            process.kill()
            process.wait(timeout=10)
    assert returncode in (0, -signal.SIGTERM)  # uvicorn re-raises the signal it handled
    log_text = log_path.read_text()
    assert "Drained in" in log_text, log_text[-2000:]  # nothing was left in flight when the listener closed
    (report,) = reports
    assert report.requests >= 4, report  # answered 200 under load before and during the drain
    served = _access_log_counts(log_text)
    received = Counter({"200": report.requests + 1, "503": report.errors_by_status.get("503", 0)})  # +1: held
    assert served == received, f"server answered {dict(served)}, clients received {dict(received)}"
    never_read = ("ConnectionRefusedError", "ConnectionResetError", "RemoteDisconnected", "BrokenPipeError")
    other = {k: v for k, v in report.errors_by_status.items() if k != "503" and k not in never_read}
    assert not other, f"unexpected client errors at shutdown: {report.errors_by_status}"
