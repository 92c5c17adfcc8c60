"""Test-only: export a random-init engine with the real exporter, once per pytest session.

Runs the model room's `tinypose export --random-init` command (its `model.cli.register` alone, so a room
being edited elsewhere cannot break it) or, before that CLI existed, the exporter's Python API; always in a
subprocess so the test process itself stays torch-free.
"""

from __future__ import annotations

import subprocess
import sys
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
