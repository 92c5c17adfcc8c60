"""The bundled model: its files, and its accuracy on the held-out synthetic split pinned in metrics.json."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
WEIGHTS = ROOT / "model" / "weights"
ONNX = WEIGHTS / "tinydetr_pose_synth_ycbv.onnx"
CHECKPOINT = WEIGHTS / "tinydetr_pose_synth_ycbv.pt"
PINNED = WEIGHTS / "metrics.json"
ALLOWED_DROP = 2.0  # points


def test_bundled_files_fit_the_size_budget_and_load():
    from model.checkpoint import load_model

    assert ONNX.stat().st_size + CHECKPOINT.stat().st_size <= 50e6
    _, checkpoint = load_model(CHECKPOINT)
    assert checkpoint.metadata["obj_ids"] == [2, 4, 5, 12, 14, 15]


@pytest.mark.slow
def test_bundled_engine_keeps_its_pinned_accuracy_on_the_heldout_split(tmp_path):
    from training.evaluation.heldout import evaluate_engine, generate_heldout

    pinned = json.loads(PINNED.read_text())
    measured = evaluate_engine(ONNX, generate_heldout(tmp_path / "heldout"))
    assert measured["instances"] == pinned["instances"]  # the same split was rendered
    assert measured["detection_score_threshold"] == pinned["detection_score_threshold"]
    assert measured["auc_adds_mean"] >= pinned["auc_adds_mean"] - ALLOWED_DROP, measured
    assert measured["detection_recall"] >= pinned["detection_recall"] - ALLOWED_DROP, measured


@pytest.mark.slow
def test_sample_frame_is_regenerated_by_its_seed_and_scored(tmp_path):
    """The README's sample frame comes from SAMPLE_SYNTH_ARGS: same objects and poses, and it is scored."""
    import numpy as np

    from training.evaluation.heldout import sample_frame_report

    rows = sample_frame_report(ONNX, tmp_path / "sample")
    scene_gt = json.loads((tmp_path / "sample" / "sample" / "000000" / "scene_gt.json").read_text())["0"]
    sample = json.loads((ROOT / "examples" / "sample_frame.json").read_text())
    assert [gt["obj_id"] for gt in scene_gt] == [obj["obj_id"] for obj in sample["objects"]]
    for gt, obj in zip(scene_gt, sample["objects"], strict=True):
        np.testing.assert_allclose(np.reshape(gt["cam_R_m2c"], (3, 3)), obj["R"], atol=1e-9)
        np.testing.assert_allclose(np.asarray(gt["cam_t_m2c"]) / 1000.0, obj["t_m"], atol=1e-9)
    assert sorted(row["obj_id"] for row in rows) == sorted(obj["obj_id"] for obj in sample["objects"])
    assert all(np.isfinite(row["adds_over_diameter"]) for row in rows)
