"""The BOP reader, the YCB-V presets, the torch Dataset and collate, and every malformed-input error."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from model import camera
from model.config import ModelConfig
from model.errors import DatasetError
from tests.bop_fixtures import make_bop_dataset
from training.bop import BopDataset, load_targets
from training.data import TARGET_KEYS, PoseDataset, collate, label_map_from_obj_ids
from training.ycbv import ycbv_keyframes, ycbv_records

SMALL_CONFIG = ModelConfig(input_height=128, input_width=192)


@pytest.fixture(scope="module")
def fixture_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("bop")
    make_bop_dataset(root, split="train", scene_ids=(0, 1), images_per_scene=3, seed=1)
    make_bop_dataset(root, split="test", scene_ids=(48,), images_per_scene=3, seed=2)
    return root


@pytest.fixture()
def broken_root(fixture_root: Path, tmp_path: Path) -> Path:
    """A private copy to damage."""
    root = tmp_path / "copy"
    shutil.copytree(fixture_root, root)
    return root


# ---------------------------------------------------------------------------------------------------------
# Models


def test_models_sample_exactly_n_points_reproducibly_on_the_surface(fixture_root: Path) -> None:
    dataset = BopDataset(fixture_root)
    models = dataset.models()
    assert sorted(models) == [1, 2, 3]
    again = BopDataset(fixture_root).models()
    for obj_id, model in models.items():
        assert model.points_m.shape == (512, 3)
        np.testing.assert_array_equal(model.points_m, again[obj_id].points_m)
        # metres: every point lies inside the model's box, converted from mm
        lo, hi = model.bbox_min_m, model.bbox_min_m + model.bbox_size_m
        assert np.all(model.points_m >= lo - 1e-6) and np.all(model.points_m <= hi + 1e-6)
        assert model.diameter_m == pytest.approx(dataset.models_info[obj_id]["diameter"] / 1000.0)
        assert 0.05 < model.diameter_m < 0.1
    assert dataset.models(num_points=100)[1].points_m.shape == (100, 3)
    assert not np.array_equal(dataset.models(seed=5)[1].points_m, models[1].points_m)
    # the box has area-weighted samples: its largest faces (60 x 40 mm) get the most points
    box = models[1].points_m
    on_z_faces = np.isclose(np.abs(box[:, 2]), 0.015, atol=1e-6).mean()
    assert on_z_faces == pytest.approx(2 * 60 * 40 / (2 * (60 * 40 + 60 * 30 + 40 * 30)), abs=0.08)


def test_symmetries_follow_bop_toolkit_and_map_the_object_onto_itself(fixture_root: Path) -> None:
    models = BopDataset(fixture_root).models()
    assert len(models[3].symmetries) == 1  # identity only
    assert len(models[1].symmetries) == 4  # identity + three 180 degree flips
    assert len(models[2].symmetries) == 2 * 315  # (1 + 1 discrete) x ceil(pi / 0.01) continuous steps
    for obj_id in (1, 2):
        model = models[obj_id]
        vertices_m = model.vertices_mm / 1000.0
        for R, t_m in model.symmetries[:: max(1, len(model.symmetries) // 20)]:
            assert t_m.shape == (3,)
            moved = model.points_m @ R.T + t_m
            # every moved surface point is still on the surface: near its nearest original point
            gaps = np.linalg.norm(moved[:, None] - model.points_m[None], axis=-1).min(axis=1)
            assert np.median(gaps) < 0.01 * model.diameter_m + 0.004
            assert np.abs(moved).max() <= np.abs(vertices_m).max() * 1.05


# ---------------------------------------------------------------------------------------------------------
# Records


def test_records_read_cameras_instances_in_metres_and_image_sizes(fixture_root: Path) -> None:
    dataset = BopDataset(fixture_root)
    assert dataset.splits() == ["test", "train"]
    assert dataset.scene_ids("train") == [0, 1]
    records = dataset.records("train")
    assert len(records) == 6
    scene_gt = json.loads((fixture_root / "train" / "000001" / "scene_gt.json").read_text())
    record = next(r for r in records if (r.scene_id, r.im_id) == (1, 2))
    assert (record.width, record.height) == (160, 120)
    assert record.depth_scale == pytest.approx(0.1)
    assert record.rgb_path.name == "000002.png" and record.depth_path.name == "000002.png"
    assert len(record.instances) == len(scene_gt["2"])
    for inst, gt in zip(record.instances, scene_gt["2"], strict=True):
        np.testing.assert_allclose(inst.t_m * 1000.0, gt["cam_t_m2c"])
        np.testing.assert_allclose(inst.R.reshape(-1), gt["cam_R_m2c"])
        assert inst.obj_id == gt["obj_id"]
        assert inst.mask_visib_path.is_file() and inst.mask_path.is_file()
        assert 0.0 <= inst.visib_fract <= 1.0


def test_scene_image_and_visibility_selection(fixture_root: Path) -> None:
    dataset = BopDataset(fixture_root)
    assert [r.scene_id for r in dataset.records("train", scenes=[1])] == [1, 1, 1]
    picked = dataset.records("train", images=[(0, 2), (1, 0)])
    assert [(r.scene_id, r.im_id) for r in picked] == [(0, 2), (1, 0)]
    everything = dataset.records("train")
    visib = [inst.visib_fract for r in everything for inst in r.instances]
    threshold = float(np.median(visib))
    filtered = dataset.records("train", min_visib_fract=threshold)
    kept = [inst.visib_fract for r in filtered for inst in r.instances]
    assert kept and min(kept) >= threshold and len(kept) == sum(v >= threshold for v in visib)
    assert len(dataset.records("train", min_visib_fract=1.01, keep_empty=False)) == 0


def test_bop19_targets_and_ycbv_presets(fixture_root: Path) -> None:
    dataset = BopDataset(fixture_root)
    targets = dataset.targets_bop19()
    assert targets and {(t.scene_id, t.im_id) for t in targets} <= {(48, 0), (48, 1), (48, 2)}
    assert targets == load_targets(fixture_root / "test_targets_bop19.json")
    bop19 = ycbv_records(dataset, "test_bop19")
    assert {(r.scene_id, r.im_id) for r in bop19} == {(t.scene_id, t.im_id) for t in targets}
    with pytest.raises(DatasetError, match="unknown YCB-V preset"):
        ycbv_records(dataset, "train_everything")
    # PoseCNN's keyframe list is the user's own copy: without it the error says where to get it
    with pytest.raises(DatasetError, match="keyframe.txt.*YCB_Video_toolbox"):
        ycbv_records(dataset, "test_keyframe")


def test_ycbv_keyframe_preset(fixture_root: Path, posecnn_keyframes: Path, tmp_path: Path) -> None:
    dataset = BopDataset(fixture_root)
    keyframes = ycbv_keyframes(posecnn_keyframes)
    assert len(keyframes) == 2949 and keyframes[0] == (48, 1)
    assert {s for s, _ in keyframes} == set(range(48, 60))
    # the fixture's test scene 48 holds images 0..2, of which only 1 is a PoseCNN keyframe
    picked = ycbv_records(dataset, "test_keyframe", keyframes_path=posecnn_keyframes)
    assert [(r.scene_id, r.im_id) for r in picked] == [(48, 1)]
    # by default the list is read from the dataset root
    root = tmp_path / "ycbv"
    shutil.copytree(fixture_root, root)
    shutil.copy(posecnn_keyframes, root / "keyframe.txt")
    assert [(r.scene_id, r.im_id) for r in ycbv_records(BopDataset(root), "test_keyframe")] == [(48, 1)]


# ---------------------------------------------------------------------------------------------------------
# Dataset and collate


def test_pose_dataset_yields_the_architecture_targets_and_collates(fixture_root: Path) -> None:
    dataset = BopDataset(fixture_root)
    models = dataset.models()
    records = dataset.records("train")
    data = PoseDataset(records, models, SMALL_CONFIG)
    image, K, target, meta = data[0]
    assert image.shape == (3, 128, 192) and image.dtype == torch.float32
    assert K.shape == (3, 3)
    assert tuple(target) == TARGET_KEYS
    n = len(target["labels"])
    assert n == len(records[0].instances) == len(meta["gt_ids"])
    assert target["boxes"].shape == (n, 4) and target["points"].shape == (n, 512, 3)
    assert target["rotations"].shape == (n, 3, 3) and target["translations"].shape == (n, 3)
    assert target["centers"].shape == (n, 2) and target["log_depth"].shape == (n,)
    assert target["labels"].dtype == torch.int64 and target["obj_ids"].dtype == torch.int64
    np.testing.assert_array_equal(target["labels"].numpy(), target["obj_ids"].numpy() - 1)
    # the padding of the letterbox normalises to about zero, and centres are the projected origins
    assert float(image[:, 0, 0].abs().max()) < 0.05
    for i in range(n):
        uv = camera.project(target["translations"][i].double().numpy(), K.double().numpy())
        np.testing.assert_allclose(target["centers"][i].numpy() * [192, 128], uv, atol=1e-3)
        f = np.sqrt(K[0, 0].item() * K[1, 1].item())
        expected = np.log(target["translations"][i, 2].item() * 1000.0 / f)
        assert target["log_depth"][i].item() == pytest.approx(expected, abs=1e-5)
    assert torch.all((target["boxes"] >= 0) & (target["boxes"] <= 1))
    images, intrinsics, targets, metas = collate([data[0], data[1], data[2]])
    assert images.shape == (3, 3, 128, 192) and intrinsics.shape == (3, 3, 3)
    assert len(targets) == 3 and len(metas) == 3 and metas[1]["im_id"] == records[1].im_id
    loader = torch.utils.data.DataLoader(data, batch_size=2, collate_fn=collate)
    assert next(iter(loader))[0].shape == (2, 3, 128, 192)


def test_label_map_is_dense_in_obj_id_order() -> None:
    assert label_map_from_obj_ids([5, 1, 3, 5]) == {1: 0, 3: 1, 5: 2}


# ---------------------------------------------------------------------------------------------------------
# Malformed input: one DatasetError that names the file (and the field)


def _error(root: Path, call: str = "records") -> DatasetError:
    with pytest.raises(DatasetError) as info:
        dataset = BopDataset(root)
        if call == "records":
            dataset.records("train")
        elif call == "models":
            dataset.models()
    return info.value


def test_error_folder_that_is_not_bop(tmp_path: Path) -> None:
    (tmp_path / "photos").mkdir()
    err = _error(tmp_path)
    assert str(tmp_path) in str(err) and "models_info.json" in str(err)
    assert "not found" in str(_error(tmp_path / "nowhere"))


def test_error_missing_scene_file(broken_root: Path) -> None:
    (broken_root / "train" / "000001" / "scene_camera.json").unlink()
    assert "000001/scene_camera.json" in str(_error(broken_root))


def test_error_missing_image_file(broken_root: Path) -> None:
    (broken_root / "train" / "000000" / "rgb" / "000001.png").unlink()
    err = _error(broken_root)
    assert "000000/rgb/000001.png" in str(err) and "not found" in str(err)


def test_error_missing_model_file(broken_root: Path) -> None:
    (broken_root / "models" / "obj_000002.ply").unlink()
    assert "obj_000002.ply" in str(_error(broken_root, "models"))


def test_error_bad_json(broken_root: Path) -> None:
    (broken_root / "train" / "000000" / "scene_gt.json").write_text('{"0": [')
    err = _error(broken_root)
    assert "000000/scene_gt.json" in str(err) and "invalid JSON" in str(err)
    (broken_root / "models" / "models_info.json").write_text("not json")
    assert "models_info.json" in str(_error(broken_root))


def test_error_unknown_object_id(broken_root: Path) -> None:
    path = broken_root / "train" / "000001" / "scene_gt.json"
    scene_gt = json.loads(path.read_text())
    scene_gt["1"][0]["obj_id"] = 42
    path.write_text(json.dumps(scene_gt))
    err = _error(broken_root)
    assert "000001/scene_gt.json" in str(err) and "[1[0].obj_id]" in str(err) and "42" in str(err)
    assert err.field == "1[0].obj_id"


def test_error_image_count_mismatch(broken_root: Path) -> None:
    path = broken_root / "train" / "000000" / "scene_camera.json"
    scene_camera = json.loads(path.read_text())
    del scene_camera["2"]
    path.write_text(json.dumps(scene_camera))
    err = _error(broken_root)
    assert "000000/scene_camera.json" in str(err) and "2 images but scene_gt.json has 3" in str(err)


def test_error_instance_count_mismatch(broken_root: Path) -> None:
    path = broken_root / "train" / "000000" / "scene_gt_info.json"
    info = json.loads(path.read_text())
    info["0"] = info["0"][:-1]
    path.write_text(json.dumps(info))
    err = _error(broken_root)
    assert "000000/scene_gt_info.json" in str(err) and "[0]" in str(err)


def test_error_missing_or_bad_field(broken_root: Path) -> None:
    path = broken_root / "train" / "000000" / "scene_camera.json"
    scene_camera = json.loads(path.read_text())
    scene_camera["1"]["cam_K"] = [1, 2, 3]
    path.write_text(json.dumps(scene_camera))
    err = _error(broken_root)
    assert "000000/scene_camera.json" in str(err) and err.field == "1.cam_K"
    path = broken_root / "models" / "models_info.json"
    info = json.loads(path.read_text())
    del info["3"]["diameter"]
    path.write_text(json.dumps(info))
    err = _error(broken_root)
    assert "models_info.json" in str(err) and err.field == "3.diameter"


def test_error_bad_targets_file(fixture_root: Path, tmp_path: Path) -> None:
    path = tmp_path / "targets.json"
    path.write_text(json.dumps([{"scene_id": 48, "im_id": 1}]))
    with pytest.raises(DatasetError) as info:
        load_targets(path)
    assert "targets.json" in str(info.value) and info.value.field == "[0].obj_id"
