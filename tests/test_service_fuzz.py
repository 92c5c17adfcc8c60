"""The HTTP contract against the server as it runs: schemathesis with every check, against `tinypose serve`
of the bundled model on 127.0.0.1, once without an API key (the committed openapi.yaml, the default
configuration's contract) and once with one (the contract that server serves, which requires the key).
Bounded: a fixed seed, a fixed example count and a time limit; any finding fails the test."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
import yaml

from tests.service_exported_engine import REPO, running_server

pytestmark = pytest.mark.slow
MODEL = REPO / "model" / "weights" / "tinydetr_pose_synth_ycbv.onnx"
HOOKS = REPO / "tests" / "service_fuzz_hooks.py"
# The variable through which the hooks learn the model's classes. The hooks module is loaded only by the
# fuzzer's process, never imported here: importing it registers its case filter with schemathesis for this
# whole pytest process, where it would reject the in-process schemathesis test's cases.
CLASSES_ENV = "TINYPOSE_FUZZ_CLASSES"
SEED, EXAMPLES, TIME_LIMIT_S = 1, 10, 150
# Idle engine threads yield the cores between operators: the fuzzer shares them with the server.
SERVE_OPTIONS = ("--no-intra-op-spin", "--log-level", "warning")


def _schemathesis() -> str:
    return shutil.which("schemathesis") or str(Path(sys.executable).parent / "schemathesis")


def _fuzz(location: str, url: str, workdir: Path, api_key: str | None = None) -> None:
    """`schemathesis run` with every check against `url`; fails the test with its report on any finding."""
    assert f'CLASSES_ENV = "{CLASSES_ENV}"' in HOOKS.read_text(), "the hooks read another variable"
    headers = {} if api_key is None else {"X-API-Key": api_key}
    classes = httpx.get(f"{url}/v1/model", headers=headers, timeout=30).json()["class_names"]
    python_path = os.pathsep.join(filter(None, [str(REPO / "tests"), os.environ.get("PYTHONPATH")]))
    env = {**os.environ, "PYTHONPATH": python_path, "SCHEMATHESIS_HOOKS": "service_fuzz_hooks",
           CLASSES_ENV: json.dumps(classes)}  # fmt: skip
    command = [_schemathesis(), "run", location, "--url", url, "--checks", "all", "--seed", str(SEED),
               "--max-examples", str(EXAMPLES), "--request-timeout", "60"]  # fmt: skip
    for name, value in headers.items():
        command += ["--header", f"{name}: {value}"]
    # In an empty directory: no project config is picked up and no example database carries over.
    done = subprocess.run(command, cwd=workdir, env=env, capture_output=True, text=True, timeout=TIME_LIMIT_S)
    report = done.stdout[-12000:] + done.stderr[-3000:]
    assert done.returncode == 0, report
    assert "No issues found" in done.stdout, report


def test_without_an_api_key_the_committed_contract_holds(tmp_path: Path) -> None:
    with running_server(MODEL, *SERVE_OPTIONS) as url:
        served = httpx.get(f"{url}/openapi.json", timeout=30).json()
        assert served == yaml.safe_load((REPO / "openapi.yaml").read_text()), "served spec != openapi.yaml"
        _fuzz(str(REPO / "openapi.yaml"), url, tmp_path)


def test_with_an_api_key_the_served_contract_holds(tmp_path: Path) -> None:
    key = "fuzz-key-0123456789"
    with running_server(MODEL, *SERVE_OPTIONS, "--api-key", key) as url:
        for headers in ({}, {"X-API-Key": "wrong"}):
            assert httpx.get(f"{url}/v1/model", headers=headers, timeout=30).status_code == 401
        spec = httpx.get(f"{url}/openapi.json", timeout=30).json()
        assert spec["paths"]["/predict"]["post"]["security"] == [{"APIKeyHeader": []}]
        _fuzz(f"{url}/openapi.json", url, tmp_path, api_key=key)
