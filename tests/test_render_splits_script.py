"""scripts/render_synth_ycbv.sh and configs/synth-ycbv-splits.txt, the one list of the recipe's data."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "render_synth_ycbv.sh"
LIST = REPO / "configs" / "synth-ycbv-splits.txt"


def _rows() -> list[list[str]]:
    lines = LIST.read_text().splitlines()
    return [line.split() for line in lines if line.strip() and not line.startswith("#")]


def _run(*splits: str, **env: str) -> subprocess.CompletedProcess:
    full_env = {**os.environ, "YCB_MODELS": "/scans", "DATA": "/tmp/data", "TINYPOSE": "echo", **env}
    return subprocess.run(
        ["bash", str(SCRIPT), *splits], env=full_env, capture_output=True, text=True, timeout=60
    )


def test_the_split_list_is_well_formed():
    rows = _rows()
    assert all(len(row) == 8 for row in rows), rows
    names = [row[0] for row in rows]
    seeds = [int(row[1]) for row in rows]
    assert len(set(names)) == len(names) and len(set(seeds)) == len(seeds)
    assert "val_synt" in names and sum(name.startswith("train_") for name in names) >= 1
    assert all(0.0 <= float(row[2]) < 1.0 and int(row[3]) >= 1 and int(row[4]) >= 0 for row in rows)
    from training.synthesis.config import CameraConfig

    for row in rows:  # the camera: `ycbv` or fx,fy,cx,cy,width,height, as `tinypose synth --camera` takes it
        CameraConfig.parse(row[5])
    import tinypose
    from training.synthesis.command import config_from_args

    for row in rows:  # the places behind others and the elevation range: what `tinypose synth` accepts
        args = ["synth", "--out", "x", "--behind", row[6], "--camera-elevation", row[7]]
        config_from_args(tinypose.parse(args))
    selection = [row for row in rows if row[0] in ("val_synt", "val_synt_wide")]
    assert len(selection) == 2 and all(row[6:] == ["0", "15,75"] for row in selection)  # as they were
    occluded = next(row for row in rows if row[0] == "val_synt_occ")  # laid out like the occluded training
    training_layouts = [row[6:] for row in rows if row[0].startswith("train_")]
    assert float(occluded[6]) > 0 and occluded[6:] in training_layouts


def test_named_splits_render_with_their_seed_jitter_size_and_distractors():
    result = _run("train_synt2", "val_synt")
    assert result.returncode == 0, result.stderr
    commands = [line for line in result.stdout.splitlines() if line.startswith("synth ")]
    assert len(commands) == 2  # in list order: val_synt first
    val, train = (command.split() for command in commands)
    for argv, split in ((val, "val_synt"), (train, "train_synt2")):
        row = next(row for row in _rows() if row[0] == split)
        assert argv[argv.index("--split") + 1] == split
        assert argv[argv.index("--seed") + 1] == row[1]
        assert argv[argv.index("--camera-jitter") + 1] == row[2]
        assert argv[argv.index("--scenes") + 1] == row[3]
        assert argv[argv.index("--model-distractors") + 1] == row[4]
        assert argv[argv.index("--behind") + 1] == row[6]
        assert argv[argv.index("--camera-elevation") + 1] == row[7]
        assert argv[argv.index("--models") + 1] == "/scans"
        assert argv[argv.index("--out") + 1] == "/tmp/data"
        assert argv[argv.index("--objects") + 1] == "ycbv:2,4,5,12,14,15"
        assert argv[argv.index("--camera") + 1] == "ycbv"  # named like any other camera


def test_a_split_with_another_camera_renders_through_it():
    row = next(row for row in _rows() if row[5] != "ycbv")
    result = _run(row[0])
    assert result.returncode == 0, result.stderr
    (command,) = (line.split() for line in result.stdout.splitlines() if line.startswith("synth "))
    assert command[command.index("--camera") + 1] == row[5]
    assert command[command.index("--camera-jitter") + 1] == row[2]


def test_no_split_named_renders_the_whole_list():
    result = _run()
    assert result.returncode == 0, result.stderr
    rendered = [line.split()[-1] for line in result.stdout.splitlines() if line.startswith("synth ")]
    assert rendered == [row[0] for row in _rows()]


def test_an_unknown_split_or_missing_scans_stop_with_one_line():
    result = _run("train_synt999")
    assert result.returncode == 2
    assert result.stderr.strip() == f"render_synth_ycbv: no split 'train_synt999' in configs/{LIST.name}"
    result = _run(YCB_MODELS="")
    assert result.returncode != 0 and "YCB_MODELS" in result.stderr
