"""The held-out synthetic test split of the bundled model, and its pinned accuracy.

The split is regenerated from a seed that training never used (`tinypose synth`, deterministic), so CI can
score the shipped ONNX engine on exactly the images it was measured on and fail when accuracy drops.

    python -m training.evaluation.heldout --onnx model/weights/tinydetr_pose_synth_ycbv.onnx \\
        [--write model/weights/metrics.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

# Training used seeds 1 (train_synt) and 2 (val_synt); see configs/synth-ycbv.yaml.
HELDOUT_SYNTH_ARGS: tuple[str, ...] = (
    "--objects", "ycbv:2,4,5,12,14,15", "--scenes", "2", "--images-per-scene", "25", "--seed", "1000",
    "--objects-per-image", "3,5", "--split", "test_synt", "--workers", "1", "--no-progress",
)  # fmt: skip
HELDOUT_SPLIT = "test_synt"
# A detection "counts" from this score on. The bundled model is young and its scores stay below 0.3 (see
# model/weights/MODEL_CARD.md); raise this with the model, and re-pin metrics.json.
DETECTION_SCORE_THRESHOLD = 0.2


def generate_heldout(root: Path) -> Path:
    """Render the held-out split into `root` with the user-facing command."""
    import tinypose

    code = tinypose.main(["synth", "--out", str(root), *HELDOUT_SYNTH_ARGS])
    if code != 0:
        raise RuntimeError(f"tinypose synth failed with exit code {code}")
    return root


def evaluate_engine(onnx_path: Path, root: Path) -> dict[str, Any]:
    """ADD-S / ADD(-S) AUC (mean over objects, per object) and detection recall of an engine on the split."""
    from training.evaluation import predictors
    from training.evaluation.data import load_evaluation_data
    from training.evaluation.evaluate import EvaluationConfig, evaluate_predictions

    data = load_evaluation_data(root, HELDOUT_SPLIT)
    predictor = predictors.OnnxPredictor(onnx_path, data.obj_ids)
    predictions = predictors.predict_records(predictor, data.records)
    result = evaluate_predictions(data.records, data.models, predictions, EvaluationConfig(bop=False))
    return {
        "split": {"synth_args": list(HELDOUT_SYNTH_ARGS), "name": HELDOUT_SPLIT, "images": len(data.records)},
        "instances": len(result.instances),
        "auc_adds_mean": result.auc_adds.mean,
        "auc_add_s_mean": result.auc_add_s.mean,
        "auc_adds_per_object": {str(k): v for k, v in sorted(result.auc_adds.per_object.items())},
        "auc_add_s_per_object": {str(k): v for k, v in sorted(result.auc_add_s.per_object.items())},
        "detection_recall": result.detection_recall(DETECTION_SCORE_THRESHOLD),
        "detection_score_threshold": DETECTION_SCORE_THRESHOLD,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--onnx", type=Path, required=True)
    parser.add_argument("--data", type=Path, default=Path("data/heldout"), help="where the split is rendered")
    parser.add_argument("--write", type=Path, help="write the metrics JSON (the pinned values) here")
    args = parser.parse_args(argv)
    if not (args.data / HELDOUT_SPLIT).is_dir():
        generate_heldout(args.data)
    metrics = evaluate_engine(args.onnx, args.data)
    print(json.dumps(metrics, indent=2))
    if args.write:
        args.write.write_text(json.dumps(metrics, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
