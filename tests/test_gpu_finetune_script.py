"""scripts/gpu_finetune.sh, the one-job GPU fine-tune, run whole on the CPU on tiny settings: it renders its
data, trains in two timed phases (the second a `--resume` with the rate dropped), exports, cuts large files
into parts, and scores the engine."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import onnx
import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "gpu_finetune.sh"
NAME = "tinydetr_pose_synth_ycbv"


@pytest.mark.slow
def test_gpu_finetune_job_runs_on_the_cpu_and_brings_back_its_weights(tmp_path):
    out, work = tmp_path / "out", tmp_path / "work"
    wheels = tmp_path / "wheels"  # a machine without some package gets it from WHEELS, offline
    wheels.mkdir()
    _write_wheel(wheels, "tinypose_job_probe", "RESULT = 42\n")
    env = {
        **os.environ,
        "PYTHON": sys.executable,
        "OMP_NUM_THREADS": "1",
        "DEVICE": "cpu",
        "WORK": str(work),
        "SPLITS": "5:0.2:4:760,760,320,240,640,480",
        "SCENES": "1",
        "IMAGES_PER_SCENE": "4",
        "VAL_IMAGES": "2",
        "TRAIN_SECONDS": "4",
        "DROP_SECONDS": "2",
        "BATCH": "2",
        "PART_MIB": "8",  # smaller than the engine and the checkpoint: both come back in parts
        "VERSION": "job-test",
        "EXTRA": "val_every=100000 data.workers=0",
        "WHEELS": str(wheels),
    }
    env.pop("MODELS", None)  # procedural colours on the bundled geometry: no textured scans needed
    result = subprocess.run(
        ["bash", str(SCRIPT), str(out)], env=env, capture_output=True, text=True, timeout=900
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    log = (out / "job.log").read_text()
    assert (work / "site" / "tinypose_job_probe.py").read_text() == "RESULT = 42\n"
    assert "device=cpu gpus=1" in log
    camera = "camera 760,760,320,240,640,480"
    assert f"render train_synt_s5 (camera jitter 0.2, up to 4 distractor models, {camera})" in log
    assert "(time_limit_s=4); last.pt written" in log
    assert "resumed, changed optim.lr_drop_step, time_limit_s" in log

    # Both phases trained: the rate was dropped at the step the first phase reached, and the second went on.
    last = torch.load(work / "runs" / "gpu-finetune" / "last.pt", weights_only=True)
    drop_step = last["train_config"]["optim"]["lr_drop_step"]
    assert 1 <= drop_step < last["train_state"]["step"]
    assert last["train_config"]["data"]["train_splits"] == ["train_synt_s5"]

    # The engine and the checkpoint came back in parts that join to the exported files.
    def joined(name: str) -> bytes:
        parts = sorted(out.glob(f"{name}.part*"))
        assert len(parts) >= 2 and all(p.stat().st_size <= 8 * 1024 * 1024 for p in parts), parts
        whole = b"".join(p.read_bytes() for p in parts)
        assert whole == (work / "export" / name).read_bytes()
        return whole

    metadata = {p.key: p.value for p in onnx.load_from_string(joined(f"{NAME}.onnx")).metadata_props}
    assert metadata["tinypose.model_version"] == "job-test"
    joined(f"{NAME}.pt")
    checkpoint = torch.load(work / "export" / f"{NAME}.pt", weights_only=True)
    assert checkpoint["metadata"]["step"] == last["train_state"]["step"]

    assert (out / "config.yaml").is_file() and (out / "results.csv").is_file()
    calibration = json.loads((out / "val_calibration.json").read_text())
    assert "served" in calibration and "auc_adds" in calibration  # scored on the exported engine


def _write_wheel(folder: Path, module: str, source: str) -> Path:
    """A minimal pure-Python wheel holding one module (PEP 427 layout)."""
    info = f"{module}-0.1.dist-info"
    path = folder / f"{module}-0.1-py3-none-any.whl"
    with zipfile.ZipFile(path, "w") as wheel:
        wheel.writestr(f"{module}.py", source)
        wheel.writestr(f"{info}/METADATA", f"Metadata-Version: 2.1\nName: {module}\nVersion: 0.1\n")
        wheel.writestr(
            f"{info}/WHEEL",
            "Wheel-Version: 1.0\nGenerator: tests\nRoot-Is-Purelib: true\nTag: py3-none-any\n",
        )
        wheel.writestr(f"{info}/RECORD", "")
    return path
