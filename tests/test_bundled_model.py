"""The bundled model: its files, and its accuracy on the held-out synthetic splits pinned in metrics.json.

The splits are rendered by their seeds with the YCB textured scans (kept beside the repository, see
conftest.py), so these tests skip where the scans are absent.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
WEIGHTS = ROOT / "model" / "weights"
ONNX = WEIGHTS / "tinydetr_pose_synth_ycbv.onnx"
CHECKPOINT = WEIGHTS / "tinydetr_pose_synth_ycbv.pt"
PINNED = WEIGHTS / "metrics.json"
ALLOWED_DROP = 2.0  # AUC points, recall and precision in per cent
OTHER_CAMERA_SLACK = 1.0  # AUC points the other camera's gap to the training camera may grow


def pinned(split: str) -> dict:
    return json.loads(PINNED.read_text())[split]


def test_bundled_files_fit_the_size_budget_and_load():
    from model.checkpoint import load_model

    assert ONNX.stat().st_size + CHECKPOINT.stat().st_size <= 50e6
    _, checkpoint = load_model(CHECKPOINT)
    assert checkpoint.metadata["obj_ids"] == [2, 4, 5, 12, 14, 15]


@pytest.fixture(scope="module")
def heldout_root(tmp_path_factory: pytest.TempPathFactory, ycb_textured_models: Path) -> Path:
    """The held-out splits, rendered once by their seeds for the tests below."""
    from training.evaluation.heldout import HELDOUT_SPLIT, OTHER_CAMERA_SPLIT, generate_heldout

    root = tmp_path_factory.mktemp("heldout")
    for split in (HELDOUT_SPLIT, OTHER_CAMERA_SPLIT):
        generate_heldout(root, ycb_textured_models, split, workers=2)  # the same images as one worker
    return root


@pytest.fixture(scope="module")
def heldout_measured(heldout_root: Path) -> dict:
    """The bundled engine's held-out metrics, measured here as `heldout.py --write` measured the pins."""
    from training.evaluation.heldout import HELDOUT_SPLIT, OTHER_CAMERA_SPLIT, evaluate_engine

    return {
        split: evaluate_engine(ONNX, heldout_root, split) for split in (HELDOUT_SPLIT, OTHER_CAMERA_SPLIT)
    }


@pytest.mark.slow
@pytest.mark.parametrize("split", ["test_synt", "test_synt_f900"])
def test_bundled_engine_keeps_its_pinned_accuracy(heldout_measured, split):
    pin, measured = pinned(split), heldout_measured[split]
    assert measured["instances"] == pin["instances"]  # the same split was rendered
    assert measured["detection_score_threshold"] == pin["detection_score_threshold"]
    assert measured["auc_adds_mean"] >= pin["auc_adds_mean"] - ALLOWED_DROP, measured
    assert measured["detection_recall"] >= pin["detection_recall"] - ALLOWED_DROP, measured
    served, served_pin = measured["served_answer"], pin["served_answer"]
    assert served["precision"] >= served_pin["precision"] - ALLOWED_DROP / 100, served
    assert served["recall"] >= served_pin["recall"] - ALLOWED_DROP / 100, served


@pytest.mark.slow
def test_another_camera_costs_no_more_than_pinned(heldout_measured):
    """Depth is regressed for a canonical focal length, so f = 900 px should cost little: the gap between the
    training camera's and the other camera's mean ADD-S AUC must not grow beyond the pinned one."""
    main, other = heldout_measured["test_synt"], heldout_measured["test_synt_f900"]
    pinned_gap = pinned("test_synt")["auc_adds_mean"] - pinned("test_synt_f900")["auc_adds_mean"]
    gap = main["auc_adds_mean"] - other["auc_adds_mean"]
    assert gap <= pinned_gap + OTHER_CAMERA_SLACK, (gap, pinned_gap)


@pytest.mark.slow
def test_camera_swap_shows_the_held_out_scenes_through_the_other_camera(
    heldout_root, ycb_textured_models, tmp_path
):
    from dataclasses import replace

    from training.evaluation.heldout import CAMERA_SWAP, HELDOUT_CONFIG, OTHER_CAMERA_CONFIG, SPLITS
    from training.synthesis.generate import generate

    through_f900 = SPLITS[CAMERA_SWAP["test_synt"]["f900"]]
    assert through_f900.camera == OTHER_CAMERA_CONFIG.camera
    # nothing else changes
    assert replace(through_f900, camera=HELDOUT_CONFIG.camera, split="test_synt") == HELDOUT_CONFIG
    # Each image is drawn from its own seed, so image 0 of each scene is that of the whole split.
    models = str(ycb_textured_models)
    first_images = replace(through_f900, images_per_scene=1, split="swap", models_dir=models)
    generate(first_images, tmp_path, progress=False)
    for scene in ("000000", "000001"):
        swapped = json.loads((tmp_path / "swap" / scene / "scene_gt.json").read_text())["0"]
        original = json.loads((heldout_root / "test_synt" / scene / "scene_gt.json").read_text())["0"]
        assert [gt["obj_id"] for gt in swapped] == [gt["obj_id"] for gt in original]
        K = json.loads((tmp_path / "swap" / scene / "scene_camera.json").read_text())["0"]["cam_K"]
        assert (K[0], K[4], K[2], K[5]) == (900.0, 900.0, 320.0, 240.0)


@pytest.mark.slow
def test_the_service_answers_with_the_pinned_accuracy(heldout_root, heldout_measured):
    """metrics.json's AUC and recall are measured with training's predictor (full decode); users get the
    service's pipeline. With full decode the two must agree; the served default (libjpeg's reduced decode,
    pixels within half a grey level) keeps the accuracy pinned for it."""
    from service.pipeline import LocalPredictor
    from training.evaluation.data import load_evaluation_data
    from training.evaluation.heldout import HELDOUT_SPLIT, service_pipeline_accuracy
    from training.evaluation.served import load_served_engine

    measured = heldout_measured[HELDOUT_SPLIT]
    full_decode = LocalPredictor(load_served_engine(ONNX).engine, fast_jpeg_decode=False)
    data = load_evaluation_data(heldout_root, HELDOUT_SPLIT)
    full = service_pipeline_accuracy(full_decode, data, measured["detection_score_threshold"])
    assert full["auc_adds_mean"] == pytest.approx(measured["auc_adds_mean"], abs=0.05)
    assert full["detection_recall"] == pytest.approx(measured["detection_recall"], abs=0.05)
    fast, pin = measured["service_pipeline"], pinned(HELDOUT_SPLIT)["service_pipeline"]
    assert fast["fast_jpeg_decode"] and pin["fast_jpeg_decode"]
    assert fast["auc_adds_mean"] >= pin["auc_adds_mean"] - ALLOWED_DROP, (fast, pin)
    assert fast["detection_recall"] >= pin["detection_recall"] - ALLOWED_DROP, (fast, pin)


@pytest.mark.slow
def test_sample_frame_is_regenerated_by_its_seed_and_scored(tmp_path, ycb_textured_models):
    """The README's sample frame comes from heldout.SAMPLE_CONFIG: same objects and poses, and scored."""
    import numpy as np

    from training.evaluation.heldout import sample_frame_report

    rows = sample_frame_report(ONNX, tmp_path / "sample", ycb_textured_models)
    scene_gt = json.loads((tmp_path / "sample" / "sample" / "000000" / "scene_gt.json").read_text())["0"]
    sample = json.loads((ROOT / "examples" / "sample_frame.json").read_text())
    assert [gt["obj_id"] for gt in scene_gt] == [obj["obj_id"] for obj in sample["objects"]]
    for gt, obj in zip(scene_gt, sample["objects"], strict=True):
        np.testing.assert_allclose(np.reshape(gt["cam_R_m2c"], (3, 3)), obj["R"], atol=1e-9)
        np.testing.assert_allclose(np.asarray(gt["cam_t_m2c"]) / 1000.0, obj["t_m"], atol=1e-9)
    assert sorted(row["obj_id"] for row in rows) == sorted(obj["obj_id"] for obj in sample["objects"])
    assert all(np.isfinite(row["adds_over_diameter"]) for row in rows)
