"""Test-only: export a random-init engine with the real exporter, once per pytest session, and run
`tinypose serve` on an engine as a real server on 127.0.0.1.

Runs the model room's `tinypose export --random-init` command (its `model.cli.register` alone, so a room
being edited elsewhere cannot break it) or, before that CLI existed, the exporter's Python API; always in a
subprocess so the test process itself stays torch-free.
"""

from __future__ import annotations

import contextlib
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
HEIGHT, WIDTH = 192, 256

_API_SCRIPT = """
import sys, torch
from model.config import ModelConfig
from model.export import export_onnx
from model.tinydetr_pose import build_model
torch.manual_seed(0)
height, width = int(sys.argv[2]), int(sys.argv[3])
model = build_model(ModelConfig(input_height=height, input_width=width)).eval()
export_onnx(model, sys.argv[1], (height, width), model_version="random-init")
"""


# `tinypose ROOM-COMMAND ...` with only one room's sub-commands registered.
ROOM_CLI = """
import argparse, importlib, sys
parser = argparse.ArgumentParser(prog="tinypose")
importlib.import_module(sys.argv[1]).register(parser.add_subparsers(dest="command", required=True))
args = parser.parse_args(sys.argv[2:])
sys.exit(args.run(args))
"""


def export_random_engine(output: Path, height: int = HEIGHT, width: int = WIDTH) -> Path:
    if (REPO / "model" / "cli.py").is_file():
        size = ["--height", str(height), "--width", str(width)]
        command = [
            sys.executable,
            "-c",
            ROOM_CLI,
            "model.cli",
            "export",
            "--random-init",
            "--output",
            str(output),
        ]
        command += size
    else:
        command = [sys.executable, "-c", _API_SCRIPT, str(output), str(height), str(width)]
    done = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and output.is_file(), f"export failed: {done.stderr[-2000:]}"
    return output


def session_engine(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One exported engine shared by every test file of the session."""
    path = tmp_path_factory.getbasetemp() / f"random_init_{HEIGHT}x{WIDTH}.onnx"
    return path if path.is_file() else export_random_engine(path)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@contextlib.contextmanager
def running_server(model: Path, *options: str, ready_timeout_s: float = 120) -> Iterator[str]:
    """`tinypose serve` (the service room's command) of `model` on 127.0.0.1 at a free port, on the CPU;
    yields its URL once /readyz says ready and stops it afterwards. Its log goes to a file, so a long run
    never blocks on a full pipe."""
    from service.client import TinyPoseClient

    port = free_port()
    command = [sys.executable, "-c", ROOM_CLI, "service.cli", "serve", "--model", str(model), "--host",
               "127.0.0.1", "--port", str(port), "--providers", "CPUExecutionProvider", *options]  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryFile("w+") as log:
        process = subprocess.Popen(command, cwd=REPO, stdout=log, stderr=subprocess.STDOUT, text=True)
        try:
            with TinyPoseClient(url, timeout=5) as client:
                deadline = time.monotonic() + ready_timeout_s
                while not _ready(client):
                    if process.poll() is not None:
                        log.seek(0)
                        pytest.fail(f"tinypose serve exited with {process.returncode}: {log.read()[-3000:]}")
                    if time.monotonic() > deadline:
                        pytest.fail("tinypose serve did not become ready")
                    time.sleep(0.3)
            yield url
        finally:
            process.terminate()
            process.wait(timeout=30)


def _ready(client) -> bool:  # noqa: ANN001 - a service.client.TinyPoseClient
    try:
        return client.ready()
    except Exception:  # noqa: BLE001 - not listening yet
        return False
