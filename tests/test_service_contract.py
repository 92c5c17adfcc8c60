"""Repository-level contracts of the service: torch-free imports, the committed openapi.yaml, the Dockerfiles
(hadolint) and the container entry point (run outside Docker)."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]


def test_service_imports_no_torch() -> None:
    code = (
        "import sys\n"
        "import service.app, service.cli, service.client, service.visualize, service.batching\n"
        "service.app.create_app()\n"
        "banned = {'torch', 'scipy', 'trimesh', 'moderngl'}\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in banned)\n"
        "print(heavy)\n"
        "sys.exit(1 if heavy else 0)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, f"service pulled in {done.stdout} {done.stderr[-1000:]}"


def test_committed_openapi_matches_the_app() -> None:
    from service.cli import openapi_yaml

    committed = REPO / "openapi.yaml"
    assert committed.is_file(), "openapi.yaml missing: run `tinypose openapi --output openapi.yaml`"
    assert yaml.safe_load(openapi_yaml()) == yaml.safe_load(committed.read_text()), (
        "openapi.yaml drifted from the app: regenerate with `tinypose openapi --output openapi.yaml`"
    )


def test_openapi_states_units_frame_and_quaternion_order() -> None:
    spec = yaml.safe_load((REPO / "openapi.yaml").read_text())
    detection = spec["components"]["schemas"]["Detection"]["properties"]
    assert "metres" in detection["translation_m"]["description"]
    assert "OpenCV camera frame" in detection["rotation"]["description"]
    assert "(x, y, z, w)" in detection["quaternion_xyzw"]["description"]
    responses = spec["paths"]["/predict"]["post"]["responses"]
    assert {"200", "400", "413", "415", "422", "503"} <= set(responses)
    assert {"multipart/form-data", "application/json"} == set(
        spec["paths"]["/predict"]["post"]["requestBody"]["content"]
    )


PROTECTED = {
    ("/predict", "post"),
    ("/predict/visualize", "post"),
    ("/v1/model", "get"),
    ("/v2/models/{model_name}", "get"),
    ("/v2/models/{model_name}/versions/{model_version}", "get"),
}


def test_openapi_describes_the_api_key_as_configured() -> None:
    from service.app import create_app
    from service.settings import ServiceSettings

    default = yaml.safe_load((REPO / "openapi.yaml").read_text())
    keyed = create_app(ServiceSettings(model_path=None, api_key="k")).openapi()
    for spec, required in ((default, False), (keyed, True)):
        for path, methods in spec["paths"].items():
            for method, operation in methods.items():
                security = operation.get("security")
                if (path, method) not in PROTECTED:
                    assert security is None and "401" not in operation["responses"], (path, method)
                elif required:  # the key or a 401 with the JSON error body
                    assert security == [{"APIKeyHeader": []}], (path, method)
                    assert operation["responses"]["401"]["content"]["application/json"], (path, method)
                else:  # accepted and ignored: never a 401
                    assert sorted(security, key=len) == [{}, {"APIKeyHeader": []}], (path, method)
                    assert "401" not in operation["responses"], (path, method)


def test_openapi_requires_the_intrinsics_one_way_or_the_other() -> None:
    import jsonschema

    content = yaml.safe_load((REPO / "openapi.yaml").read_text())["paths"]["/predict"]["post"]["requestBody"]
    pinhole = {"fx": 500, "fy": 500, "cx": 320, "cy": 240}
    K = [[500, 0, 320], [0, 500, 240], [0, 0, 1]]
    for media_type, image in (("multipart/form-data", "..."), ("application/json", "aGk=")):
        schema = content["content"][media_type]["schema"]
        field = "image" if media_type == "multipart/form-data" else "image_base64"
        valid = jsonschema.Draft202012Validator(schema).is_valid
        assert valid({field: image, **pinhole}) and valid({field: image, "K": K}), media_type
        assert not valid({field: image}), media_type
        assert not valid({field: image, **pinhole, "K": K}), media_type
        assert not valid({field: image, "fx": 500, "fy": 500, "cx": 320}), media_type
        assert not valid({field: image, "K": [[500, 0, 320], [0, 500, 240], [0, 0, 2]]}), media_type


def test_openapi_declares_the_404_of_an_unknown_model() -> None:
    spec = yaml.safe_load((REPO / "openapi.yaml").read_text())
    ready = spec["paths"]["/v2/models/{model_name}/ready"]["get"]["responses"]
    error = {"$ref": "#/components/schemas/ErrorResponse"}
    assert ready["404"]["content"]["application/json"]["schema"] == error


@pytest.mark.parametrize("dockerfile", sorted(p.name for p in (REPO / "docker").glob("Dockerfile*")))
def test_hadolint_passes(dockerfile: str) -> None:
    hadolint = shutil.which("hadolint") or str(Path(sys.executable).parent / "hadolint")
    done = subprocess.run([hadolint, str(REPO / "docker" / dockerfile)], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr


def _fake_tinypose(tmp_path: Path) -> Path:
    """A stand-in for the `tinypose` executable that records the arguments it was exec'd with."""
    fake = tmp_path / "tinypose"
    fake.write_text('#!/bin/sh\necho "$@" > "$ARGS_FILE"\n')
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    return fake


def _entrypoint(env: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    full_env = {"PATH": os.environ["PATH"], **env}
    return subprocess.run(["sh", str(REPO / "docker" / "entrypoint.sh"), *args], env=full_env,
                          capture_output=True, text=True, timeout=30)  # fmt: skip


def test_entrypoint_execs_tinypose_serve_with_the_settings(tmp_path: Path) -> None:
    model = tmp_path / "model.onnx"
    model.write_bytes(b"x")
    args_file = tmp_path / "args"
    env = {"TINYPOSE_BIN": str(_fake_tinypose(tmp_path)), "TINYPOSE_MODEL_PATH": str(model),
           "TINYPOSE_PORT": "9001", "ARGS_FILE": str(args_file)}  # fmt: skip
    done = _entrypoint(env, "--max-concurrency", "2")
    assert done.returncode == 0, done.stderr
    assert args_file.read_text().split() == ["serve", "--model", str(model), "--host", "0.0.0.0",
                                             "--port", "9001", "--max-concurrency", "2"]  # fmt: skip


def test_entrypoint_refuses_a_missing_model(tmp_path: Path) -> None:
    unset = _entrypoint({"TINYPOSE_BIN": str(_fake_tinypose(tmp_path))})
    assert unset.returncode == 64 and "TINYPOSE_MODEL_PATH" in unset.stderr
    absent = _entrypoint({"TINYPOSE_MODEL_PATH": str(tmp_path / "nope.onnx")})
    assert absent.returncode == 66 and "not found" in absent.stderr


def test_serve_with_a_bad_model_exits_with_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not onnx")
    # The service's `serve` command with tinypose.py's error mapping (tinypose.main needs every room).
    script = (
        "import argparse, sys\nfrom service import cli\nfrom model.errors import TinyPoseError\n"
        "p = argparse.ArgumentParser(prog='tinypose'); cli.register(p.add_subparsers(dest='command'))\n"
        "a = p.parse_args(sys.argv[1:])\n"
        "try:\n    sys.exit(a.run(a))\n"
        "except TinyPoseError as err:\n"
        "    print(f'tinypose {a.command}: error: {err}', file=sys.stderr)\n    sys.exit(2)\n"
    )
    done = subprocess.run([sys.executable, "-c", script, "serve", "--model", str(bad)], cwd=REPO,
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot load ONNX model" in lines[0] and str(bad) in lines[0]
