"""The held-out synthetic test splits of the bundled model, and its pinned accuracy.

The splits are regenerated from seeds that training never used (the synthetic generator, deterministic),
with the YCB textured scans as models (`--models DIR`: one folder per object, e.g. `025_mug/textured.obj`),
so CI can score the shipped ONNX engine on exactly the images it was measured on and fail when accuracy
drops: `test_synt` with the YCB-V camera (as in training), `test_synt_f900` with another camera (f = 900 px,
principal point at the image centre, no jitter), and the sample frame of the README. Each split is a typed
`SynthConfig`; the metrics record the settings in which it differs from `tinypose synth`'s defaults.
`--camera-swap` renders each split's scenes through the other's camera too, to tell the camera's effect
from the scenes'.

    python -m training.evaluation.heldout --onnx model/weights/tinydetr_pose_synth_ycbv.onnx \
        --models YCB_MODELS [--write model/weights/metrics.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from model.errors import TinyPoseError
from model.typed_config import to_mapping
from training.synthesis.config import CameraConfig, SynthConfig, preset

if TYPE_CHECKING:
    from service.pipeline import LocalPredictor

# Six YCB-V objects, 3-5 of them per image, rendered by one worker (the images do not depend on it).
_COMMON = replace(
    preset("default"),
    objects="ycbv:2,4,5,12,14,15",
    workers=1,
    scene=replace(preset("default").scene, min_objects=3, max_objects=5),
)
# Training used seeds 11 (train_synt) and 12 (val_synt); see configs/synth-ycbv.yaml.
HELDOUT_SPLIT = "test_synt"
HELDOUT_CONFIG = replace(_COMMON, scenes=2, images_per_scene=25, seed=1000, split=HELDOUT_SPLIT)
OTHER_CAMERA_SPLIT = "test_synt_f900"
OTHER_CAMERA_CONFIG = replace(
    _COMMON,
    scenes=2,
    images_per_scene=25,
    seed=1001,
    split=OTHER_CAMERA_SPLIT,
    camera=CameraConfig(
        fx=900.0, fy=900.0, cx=320.0, cy=240.0, width=640, height=480,
        focal_jitter=0.0, aspect_jitter=0.0, principal_jitter_px=0.0,
    ),
)  # fmt: skip
# examples/sample_frame.jpg is image 0 of this one-image scene (its .json says so); the README's request.
SAMPLE_CONFIG = replace(
    _COMMON,
    scenes=1,
    images_per_scene=1,
    seed=2026,
    split="sample",
    scene=replace(_COMMON.scene, min_objects=4, max_objects=4),
)
# The two held-out splits' scenes each seen through both cameras (same seeds: the same objects, layout and
# light; the camera, and so the view, changes), so that the camera's share of the gap between the two
# splits is measured with the scenes held fixed: {scenes' split: {camera: split seen through it}}.
CAMERAS = {"ycbv": HELDOUT_CONFIG.camera, "f900": OTHER_CAMERA_CONFIG.camera}
CAMERA_SWAP = {
    HELDOUT_SPLIT: {"ycbv": HELDOUT_SPLIT, "f900": "test_synt_through_f900"},
    OTHER_CAMERA_SPLIT: {"ycbv": "test_synt_f900_through_ycbv", "f900": OTHER_CAMERA_SPLIT},
}
_SCENES = {HELDOUT_SPLIT: HELDOUT_CONFIG, OTHER_CAMERA_SPLIT: OTHER_CAMERA_CONFIG}
SPLITS: dict[str, SynthConfig] = {
    **_SCENES,
    "sample": SAMPLE_CONFIG,
    **{
        split: replace(_SCENES[scenes], camera=CAMERAS[camera], split=split)
        for scenes, by_camera in CAMERA_SWAP.items()
        for camera, split in by_camera.items()
        if split != scenes
    },
}
# The bundled model's goal on the sample frame: every visible object within this fraction of its diameter.
SAMPLE_ADDS_DIAMETER_FRACTION = 0.1


def generate_heldout(root: Path, models_dir: Path, split: str = HELDOUT_SPLIT, workers: int = 1) -> Path:
    """Render one held-out split (test_synt, test_synt_f900 or sample) into `root` with the generator; the
    images are the same for any number of `workers` (each is drawn from its own seed)."""
    from training.synthesis.generate import generate

    generate(replace(SPLITS[split], models_dir=str(models_dir), workers=workers), root, progress=False)
    return root


def ensure_heldout(root: Path, models_dir: Path, split: str) -> Path:
    """`generate_heldout` where `root` does not hold the split yet (its images depend only on its seed)."""
    if not (root / split).is_dir():
        generate_heldout(root, models_dir, split)
    return root


def split_settings(split: str) -> dict[str, Any]:
    """The split's settings that differ from `tinypose synth`'s defaults (the models folder aside)."""
    return _differences(to_mapping(SPLITS[split]), to_mapping(SynthConfig()))


def _differences(values: dict[str, Any], defaults: dict[str, Any]) -> dict[str, Any]:
    changed = {}
    for key, value in values.items():
        if isinstance(value, dict):
            if inner := _differences(value, defaults[key]):
                changed[key] = inner
        elif value != defaults[key]:
            changed[key] = value
    return changed


def _evaluate_split(onnx_path: Path, root: Path, split: str) -> tuple[Any, Any]:
    """(EvaluationData, EvaluationResult) of the engine on `root/split`, ADD-S metrics only (no BOP19)."""
    from training.evaluation import predictors
    from training.evaluation.data import load_evaluation_data
    from training.evaluation.evaluate import EvaluationConfig, evaluate_predictions

    data = load_evaluation_data(root, split)
    predictor = predictors.OnnxPredictor(onnx_path, data.obj_ids)
    predictions = predictors.predict_records(predictor, data.records)
    return data, evaluate_predictions(data.records, data.models, predictions, EvaluationConfig(bop=False))


def sample_frame_report(onnx_path: Path, root: Path, models_dir: Path) -> list[dict[str, Any]]:
    """Each object of the sample frame: its assigned detection's score and ADD-S, also as a fraction of the
    object's diameter (the README request's frame, regenerated by seed into `root`)."""
    ensure_heldout(root, models_dir, "sample")
    data, result = _evaluate_split(onnx_path, root, "sample")
    rows = []
    for instance in result.instances:
        diameter_m = float(data.models[instance.obj_id].info["diameter"]) / 1000.0
        rows.append({
            "obj_id": instance.obj_id,
            "visib_fract": instance.visib_fract,
            "score": instance.score,
            "adds_m": instance.adds_m,
            "adds_over_diameter": instance.adds_m / diameter_m,
            "within_goal": instance.adds_m <= SAMPLE_ADDS_DIAMETER_FRACTION * diameter_m,
        })  # fmt: skip
    return rows


def camera_swap_report(onnx_path: Path, root: Path, models_dir: Path) -> dict[str, dict[str, float]]:
    """Mean ADD-S AUC of each held-out split's scenes through both cameras: {split: {camera: AUC}}. The
    difference within a row is the camera's effect alone; between rows, the scenes'."""
    report: dict[str, dict[str, float]] = {}
    for scenes, by_camera in CAMERA_SWAP.items():
        report[scenes] = {}
        for camera, split in by_camera.items():
            ensure_heldout(root, models_dir, split)
            report[scenes][camera] = float(_evaluate_split(onnx_path, root, split)[1].auc_adds.mean)
    return report


def real_frame_report(
    onnx_path: Path,
    real_root: Path,
    models_dir: Path,
    split: str = "test",
    local: LocalPredictor | None = None,
) -> dict[str, Any]:
    """The service's default answer on a real BOP split (e.g. the real YCB-V frame): precision, recall and,
    per ground-truth object the engine knows, its best detection's score, IoU, ADD-S and ADD-S / diameter.
    `local`: the engine already opened for the service's pipeline (else it is opened here)."""
    from training.evaluation.data import load_evaluation_data
    from training.evaluation.served import score_answers, serve_records
    from training.synthesis.model_folders import bop_models_folder

    present = {
        int(gt["obj_id"])
        for path in (real_root / split).glob("*/scene_gt.json")
        for entries in json.loads(path.read_text()).values()
        for gt in entries
    }
    with bop_models_folder(models_dir, only=present) as bop_models:
        data = load_evaluation_data(real_root, split, models_dir=bop_models)
        answers = serve_records(local or onnx_path, data.records)
        served = score_answers(data.records, data.models, answers)
    rows = [
        {"scene_id": r.scene_id, "im_id": r.im_id, "obj_id": r.obj_id, "visib_fract": r.visib_fract,
         "score": r.score, "iou": r.iou, "adds_m": r.adds_m if r.score is not None else None,
         "adds_over_diameter": r.adds_over_diameter if r.score is not None else None,
         "found": bool(r.found and r.score >= answers.default_threshold)}
        for r in served.per_instance
    ]  # fmt: skip
    return {"split": str(real_root.name), "served_answer": served.to_dict(), "objects": rows}


def service_pipeline_accuracy(local: LocalPredictor, data: Any, threshold: float) -> dict[str, Any]:
    """Mean ADD-S AUC and detection recall at `threshold` of a split's image files posted through the
    service's own pipeline as `local` is set up (its JPEG decode above all: libjpeg's reduced decode by
    default), every (query, class) pair scored as the AUC protocol wants. The pinned AUC and recall come
    from training's predictor (full decode); this is what a client of the service gets."""
    from training.evaluation.evaluate import EvaluationConfig, evaluate_predictions
    from training.evaluation.results_csv import Prediction
    from training.evaluation.served import serve_records

    every_pair = serve_records(local, data.records, all_labels=True)  # at threshold 0, as the AUC wants
    predictions = [
        Prediction(record.scene_id, record.im_id, d.obj_id, d.score, d.R, d.t_m)
        for record, answer in zip(data.records, every_pair.answers, strict=True)
        for d in answer
    ]
    result = evaluate_predictions(data.records, data.models, predictions, EvaluationConfig(bop=False))
    return {
        "fast_jpeg_decode": local.fast_jpeg_decode,
        "auc_adds_mean": result.auc_adds.mean,
        "detection_recall": result.detection_recall(threshold),
    }


def evaluate_engine(
    onnx_path: Path, root: Path, split: str = HELDOUT_SPLIT, local: LocalPredictor | None = None
) -> dict[str, Any]:
    """ADD-S / ADD(-S) AUC (mean over objects, per object), detection recall at the served threshold, the
    same two through the service's default pipeline, and precision and recall of the service's default
    answer (with and without its duplicate suppression), of an engine on one held-out split. The answer is
    served once, without the suppression, and suppressed afterwards by the service's own rule; `local`: the
    engine already opened for the service's pipeline."""
    from training.evaluation import served as serving

    data, result = _evaluate_split(onnx_path, root, split)
    local = local or serving.load_served_engine(onnx_path)
    unsuppressed = serving.serve_records(local, data.records, suppress_duplicates=False)
    served = serving.score_answers(data.records, data.models, serving.without_duplicates(unsuppressed))
    with_duplicates = serving.score_answers(data.records, data.models, unsuppressed)
    # A detection "counts" for the recall from the served threshold on.
    threshold = unsuppressed.default_threshold
    return {
        "split": {"name": split, "images": len(data.records), "synth_settings": split_settings(split)},
        "instances": len(result.instances),
        "auc_adds_mean": result.auc_adds.mean,
        "auc_add_s_mean": result.auc_add_s.mean,
        "auc_adds_per_object": {str(k): v for k, v in sorted(result.auc_adds.per_object.items())},
        "auc_add_s_per_object": {str(k): v for k, v in sorted(result.auc_add_s.per_object.items())},
        "detection_recall": result.detection_recall(threshold),
        "detection_score_threshold": threshold,
        "service_pipeline": service_pipeline_accuracy(local, data, threshold),
        "served_answer": served.to_dict(),
        "served_answer_without_duplicate_suppression": with_duplicates.to_dict(),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--onnx", type=Path, required=True)
    parser.add_argument("--models", type=Path, required=True, help="the YCB textured scans (one folder each)")
    parser.add_argument(
        "--data", type=Path, default=Path("data/heldout"), help="where the splits are rendered"
    )
    parser.add_argument("--write", type=Path, help="write the metrics JSON (the pinned values) here")
    parser.add_argument(
        "--real",
        type=Path,
        metavar="DIR",
        help="also score the service's answer on this real BOP split (folder with test/)",
    )
    parser.add_argument("--sample", type=Path, metavar="DIR",
                        help="instead: score the README's sample frame, regenerated into DIR")  # fmt: skip
    parser.add_argument(
        "--camera-swap",
        action="store_true",
        help="instead: the mean ADD-S AUC of both held-out splits' scenes through both cameras (YCB-V's and "
        "f = 900 px), which separates the camera's effect from the scenes'",
    )
    args = parser.parse_args(argv)
    try:
        return _run(args)
    except TinyPoseError as err:
        print(f"heldout: error: {err}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    if args.sample:
        for row in sample_frame_report(args.onnx, args.sample, args.models):
            print(f"obj {row['obj_id']:3d}  visible {row['visib_fract']:.2f}  score {row['score'] or 0:.3f}  "
                  f"ADD-S {row['adds_m'] * 1000:7.1f} mm = {row['adds_over_diameter']:6.1%} of the diameter"
                  f"  {'ok' if row['within_goal'] else 'above the 10 % goal'}")  # fmt: skip
        return 0
    if args.camera_swap:
        print(f"{'scenes of':<16}{'YCB-V camera':>14}{'f = 900 px':>12}{'camera effect':>15}")
        for scenes, auc in camera_swap_report(args.onnx, args.data, args.models).items():
            print(f"{scenes:<16}{auc['ycbv']:>14.2f}{auc['f900']:>12.2f}{auc['f900'] - auc['ycbv']:>+15.2f}")
        return 0
    from training.evaluation.served import load_served_engine

    local = load_served_engine(args.onnx)  # one engine session for every split
    metrics = {}
    for split in (HELDOUT_SPLIT, OTHER_CAMERA_SPLIT):
        ensure_heldout(args.data, args.models, split)
        metrics[split] = evaluate_engine(args.onnx, args.data, split, local)
    if args.real:
        metrics["real_" + args.real.name] = real_frame_report(args.onnx, args.real, args.models, local=local)
    print(json.dumps(metrics, indent=2))
    if args.write:
        args.write.write_text(json.dumps(metrics, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
