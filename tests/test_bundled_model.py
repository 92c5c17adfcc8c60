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
