"""`tinypose check-dataset`: a sound dataset passes, each kind of damage is reported with its file."""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from model.errors import DatasetError
from tests.bop_fixtures import make_bop_dataset
from training import check_dataset


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="tinypose")
    check_dataset.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["check-dataset", *argv])
    return args.run(args)


@pytest.fixture(scope="module")
def sound_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("doctor")
    make_bop_dataset(root, split="train", scene_ids=(0, 1), images_per_scene=2, seed=5)
    make_bop_dataset(root, split="test", scene_ids=(48,), images_per_scene=2, seed=6, rgb_suffix=".jpg")
    return root


@pytest.fixture()
def root(sound_root: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "copy"
    shutil.copytree(sound_root, copy)
    return copy


def _edit_json(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def _problems(root: Path, capsys: pytest.CaptureFixture) -> str:
    capsys.readouterr()
    assert _run([str(root)]) == 1
    out = capsys.readouterr().out
    assert "dataset has problems" in out
    return "\n".join(line for line in out.splitlines() if line.startswith("problem: "))


def test_sound_dataset_passes_and_draws_overlays(
    sound_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out_dir = tmp_path / "overlays"
    assert _run([str(sound_root), "--overlays", str(out_dir), "--num-overlays", "3"]) == 0
    out = capsys.readouterr().out
    assert "dataset is sound" in out and "0 problems" in out and "3 models" in out
    written = sorted(out_dir.glob("*.png"))
    assert len(written) == 3
    overlay = cv2.imread(str(written[0]))
    record_name = written[0].stem.split("_")  # split_scene_image
    rgb_folder = sound_root / record_name[0] / record_name[1] / "rgb"
    original = cv2.imread(str(next(rgb_folder.glob(f"{record_name[2]}.*"))))
    assert overlay.shape == original.shape
    # the drawing adds saturated colours (points, boxes, axes) that the dimmed image does not have
    assert (overlay.max(axis=2) >= 250).sum() > 50
    assert _run([str(sound_root), "--split", "test"]) == 0


def test_not_a_bop_folder_raises(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="not a BOP dataset"):
        _run([str(tmp_path)])


def test_translations_in_metres_are_reported(root: Path, capsys: pytest.CaptureFixture) -> None:
    def to_metres(scene_gt: dict) -> None:
        for gts in scene_gt.values():
            for gt in gts:
                gt["cam_t_m2c"] = [v / 1000.0 for v in gt["cam_t_m2c"]]

    for scene in ("000000", "000001"):
        _edit_json(root / "train" / scene / "scene_gt.json", to_metres)
    problems = _problems(root, capsys)
    assert "train: objects sit at a median" in problems and "looks like metres" in problems


def test_wrong_depth_scale_is_reported(root: Path, capsys: pytest.CaptureFixture) -> None:
    def wrong_scale(scene_camera: dict) -> None:
        for camera in scene_camera.values():
            camera["depth_scale"] = 1.0

    path = root / "train" / "000001" / "scene_camera.json"
    _edit_json(path, wrong_scale)
    problems = _problems(root, capsys)
    assert f"{path}: depth png x depth_scale" in problems and "factor of about 0.1" in problems
    assert "000000/scene_camera.json" not in problems


def test_mask_counts_and_boxes_against_gt_info(root: Path, capsys: pytest.CaptureFixture) -> None:
    path = root / "train" / "000000" / "scene_gt_info.json"

    def damage(info: dict) -> None:
        info["0"][0]["px_count_visib"] += 100
        info["0"][0]["visib_fract"] = info["0"][0]["px_count_visib"] / info["0"][0]["px_count_all"]
        info["1"][1]["bbox_visib"][0] += 5

    _edit_json(path, damage)
    problems = _problems(root, capsys)
    assert f"{path}: [0[0].px_count_visib]" in problems
    assert f"{path}: [1[1].bbox_visib]" in problems


def test_visib_fract_inconsistent_with_counts(root: Path, capsys: pytest.CaptureFixture) -> None:
    path = root / "test" / "000048" / "scene_gt_info.json"
    _edit_json(path, lambda info: info["1"][0].update(visib_fract=0.5 * info["1"][0]["visib_fract"]))
    assert f"{path}: [1[0].visib_fract]" in _problems(root, capsys)


def test_K_for_another_resolution(root: Path, capsys: pytest.CaptureFixture) -> None:
    path = root / "train" / "000001" / "scene_camera.json"
    _edit_json(path, lambda cams: cams["0"].update(cam_K=[520.0, 0, 400.0, 0, 520.0, 300.0, 0, 0, 1]))
    problems = _problems(root, capsys)
    assert f"{path}: [0.cam_K] principal point" in problems and "outside the 160x120 image" in problems


def test_missing_mask_file_and_bad_json_are_listed(root: Path, capsys: pytest.CaptureFixture) -> None:
    missing = root / "train" / "000000" / "mask_visib" / "000001_000002.png"
    missing.unlink()
    (root / "train" / "000001" / "scene_gt.json").write_text("{")
    problems = _problems(root, capsys)
    assert f"{missing}: mask_visib file not found" in problems
    assert "000001/scene_gt.json: invalid JSON" in problems


def test_model_diameter_in_metres_and_bad_symmetry(root: Path, capsys: pytest.CaptureFixture) -> None:
    path = root / "models" / "models_info.json"

    def damage(info: dict) -> None:
        info["2"]["diameter"] /= 1000.0
        info["1"]["symmetries_discrete"][0] = [float(v) for v in np.diag([-1.0, 1, 1, 1]).reshape(-1)]

    _edit_json(path, damage)
    problems = _problems(root, capsys)
    assert "obj_000002.ply: mesh diameter" in problems and "models_info looks like metres" in problems
    assert f"{path}: [1.symmetries_discrete[0]] is not a rotation" in problems


def test_image_of_the_wrong_size(root: Path, capsys: pytest.CaptureFixture) -> None:
    path = root / "train" / "000000" / "rgb" / "000001.png"
    cv2.imwrite(str(path), np.zeros((60, 80, 3), np.uint8))
    assert f"{path}: image is 80x60" in _problems(root, capsys)
