"""`tinypose eval (--weights CKPT | --onnx FILE | --results CSV) --data DIR --split S [...]`.

Declares arguments only; numpy, torch, onnxruntime and the renderer are imported inside `run`.
"""

from __future__ import annotations

import argparse
import json
import re
from dataclasses import replace
from pathlib import Path
from typing import Any

DEFAULT_METHOD = "tinydetrpose"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "eval",
        help="score poses on a BOP split: AUC of ADD-S / ADD(-S) and BOP19 AR",
        description="Evaluate our checkpoint, an exported ONNX engine or any method's BOP result CSV.",
    )
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--weights", type=Path, help="our checkpoint (.pt)")
    source.add_argument("--onnx", type=Path, help="an engine written by `tinypose export`")
    source.add_argument(
        "--results", type=Path, help="a BOP result CSV (scene_id,im_id,obj_id,score,R,t,time)"
    )
    parser.add_argument("--data", type=Path, required=True, help="BOP dataset root")
    parser.add_argument(
        "--models",
        type=Path,
        help="object models when DIR has none: a BOP models folder, or textured scans (one folder per "
        "object, as `tinypose synth --models` takes them), converted into BOP models in a temporary folder",
    )
    parser.add_argument("--split", required=True, help="split folder, e.g. test")
    parser.add_argument("--targets", type=Path, help="targets JSON restricting the evaluated instances")
    parser.add_argument("--json", type=Path, help="write the metrics as JSON here")
    parser.add_argument("--report", type=Path, help="folder for tables, curves, drawn images and the CSV")
    parser.add_argument("--method", default=DEFAULT_METHOD, help="method name of the written result CSV")
    parser.add_argument(
        "--symmetric",
        default="13,16,19,20,21",
        help="object ids scored with ADD-S in ADD(-S) (default: PoseCNN's YCB-V set), or 'models' for "
        "every object with symmetries in models_info.json",
    )
    parser.add_argument("--no-bop", action="store_true", help="skip BOP19 AR")
    parser.add_argument("--no-vsd", action="store_true", help="skip VSD (no rendering)")
    parser.add_argument("--min-score", type=float, default=0.0, help="drop detections below this score")
    parser.add_argument("--device", default="cpu", help="torch device for --weights")
    parser.add_argument(
        "--ema",
        action="store_true",
        help="with --weights runs/NAME/last.pt: score its EMA weights (best.pt has them at epoch ends only)",
    )
    parser.add_argument("--draw", type=int, default=8, help="images with drawn poses in the report")
    parser.add_argument(
        "--served",
        action="store_true",
        help="with --onnx: also score the service's default answer (one detection per object above the "
        "default threshold): precision, recall, what the wrong detections and the misses are, and per "
        "instance its best detection's score, IoU and ADD-S",
    )
    parser.add_argument(
        "--keep-duplicates",
        action="store_true",
        help="with --served: score the answer without the service's duplicate suppression",
    )
    parser.add_argument(
        "--calibrate",
        action="store_true",
        help="with --served: precision and recall of the served answer at thresholds 0.05-0.95 (steps of "
        "0.01; every 0.05 printed, all in --json) and the "
        "threshold to serve (the best F1, the highest threshold on near-ties within 0.005, or see "
        "--min-precision); run it on a validation split",
    )
    parser.add_argument(
        "--min-precision",
        type=float,
        metavar="P",
        help="with --calibrate: the threshold of highest recall among those with precision >= P",
    )
    parser.add_argument(
        "--error-budget",
        action="store_true",
        help="also the ADD-S AUC with true depth, centre, translation or rotation swapped in: which head "
        "limits the accuracy",
    )
    parser.add_argument(
        "--baseline",
        type=Path,
        metavar="PATH",
        help="another engine (.onnx), checkpoint (.pt) or BOP result CSV (.csv) scored on the same split: "
        "the difference in mean ADD-S AUC with a 95 %% interval from a paired bootstrap over images",
    )
    parser.set_defaults(run=run)


def parse_symmetric(text: str) -> frozenset[int] | None:
    from model.errors import ConfigError

    if text.strip().lower() == "models":
        return None
    try:
        return frozenset(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ConfigError(
            f"--symmetric: expected comma-separated object ids or 'models', got {text!r}"
        ) from None


def dataset_name(root: Path) -> str:
    """A name for the result file: the dataset folder without the characters BOP file names reserve."""
    return re.sub(r"[^A-Za-z0-9]", "", root.resolve().name) or "dataset"


def run(args: argparse.Namespace) -> int:
    from model.errors import ConfigError
    from training.evaluation.data import load_evaluation_data
    from training.evaluation.evaluate import EvaluationConfig

    if args.ema and args.weights is None:  # before the data loads: fail in a second, not after it
        raise ConfigError("--ema picks the averaged weights of a checkpoint: give --weights")

    config = EvaluationConfig(
        symmetric_obj_ids=parse_symmetric(args.symmetric), bop=not args.no_bop, vsd=not args.no_vsd
    )
    if args.served and args.onnx is None:
        raise ConfigError("--served scores the service's answer of an engine: give --onnx")
    if args.baseline is not None:
        check_baseline(args.baseline)
    from training.synthesis.model_folders import bop_models_folder

    with bop_models_folder(args.models) as models_dir:
        data = load_evaluation_data(args.data, args.split, args.targets, models_dir=models_dir)
        return _evaluate(args, data, config)


def _evaluate(args: argparse.Namespace, data: Any, config: Any) -> int:
    from training.evaluation.data import load_depth_mm, renderer_factory
    from training.evaluation.evaluate import evaluate_predictions

    predictions = produce_predictions(args, data)
    factory = renderer_factory() if config.bop and config.vsd else None
    result = evaluate_predictions(
        data.records, data.models, predictions, config, targets=data.targets,
        load_depth=load_depth_mm, renderer_factory=factory, bop_targets=data.bop_targets,
    )  # fmt: skip
    summary = result.to_json_dict()
    from training.evaluation import report

    names = object_names(data)
    print(report.terminal_table(result, names))
    if args.served:
        from training.evaluation.served import error_breakdown, format_instances, score_answers, serve_records

        answers = serve_records(args.onnx, data.records, suppress_duplicates=not args.keep_duplicates)
        served = score_answers(data.records, data.models, answers)
        print(format_instances(served.per_instance, names))
        print(f"served answer at score >= {answers.default_threshold:g}: precision {served.precision:.3f}, "
              f"recall {served.recall:.3f} ({served.true_positives} of {served.detections} detections "
              f"right, {served.instances} instances, IoU >= 0.5)")  # fmt: skip
        errors = error_breakdown(data.records, answers)
        print(errors.format())
        summary["served"] = {**served.to_dict(), "errors": errors.to_dict()}
        if args.calibrate:
            from training.evaluation.served import choose_threshold, threshold_sweep

            sweep = threshold_sweep(data.records, answers)
            chosen = choose_threshold(sweep, args.min_precision)
            for point in sweep:  # the sweep every 0.05, and the threshold chosen
                if round(point.threshold * 100) % 5 == 0 or point.threshold == chosen.threshold:
                    print(f"threshold {point.threshold:.2f}: precision {point.precision:.3f}, "
                          f"recall {point.recall:.3f}")  # fmt: skip
            print(f"threshold to serve: {chosen.threshold:.2f} (precision {chosen.precision:.3f}, "
                  f"recall {chosen.recall:.3f}); set it with tinypose export --score-threshold")  # fmt: skip
            summary["served"]["calibration"] = {"chosen": chosen.threshold,
                                                "sweep": [vars(p) for p in sweep]}  # fmt: skip
    if args.error_budget:
        from training.evaluation.error_budget import error_budget, error_budget_json, format_error_budget

        budget = error_budget(data.records, data.models, result, config)
        print(format_error_budget(budget))
        summary["error_budget"] = error_budget_json(budget)
    if args.baseline:
        from training.evaluation.compare import paired_bootstrap

        baseline_predictions = predictions_from(args.baseline, check_baseline(args.baseline), args, data)
        baseline = evaluate_predictions(
            data.records, data.models, baseline_predictions, replace(config, bop=False), targets=data.targets
        )
        comparison = paired_bootstrap(
            result.instances, baseline.instances, max_distance_m=config.max_distance_m
        )
        print(comparison.format())
        summary["baseline"] = {"path": str(args.baseline), **comparison.to_dict()}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2) + "\n")
    if args.report:
        report.write_report(args.report, result, data, names, max_images=args.draw)
        if args.results is None:
            from training.evaluation.results_csv import result_filename, write_results

            name = result_filename(args.method, dataset_name(args.data), re.sub(r"[_-]", "", args.split))
            write_results(args.report / name, predictions)
    return 0


def produce_predictions(args: argparse.Namespace, data: Any) -> list:
    if args.results is not None:
        return predictions_from(args.results, ".csv", args, data)
    if args.onnx is not None:
        return predictions_from(args.onnx, ".onnx", args, data)
    return predictions_from(args.weights, ".pt", args, data, ema=args.ema)


def predictions_from(path: Path, kind: str, args: argparse.Namespace, data: Any, ema: bool = False) -> list:
    """Predictions of a BOP result CSV (`.csv`, read), an engine (`.onnx`) or a checkpoint (`.pt`, run)."""
    from training.evaluation import predictors

    if kind == ".csv":
        return predictors.csv_predictions(path, data.records)
    if kind == ".onnx":
        predictor = predictors.OnnxPredictor(path, data.obj_ids, args.min_score)
    else:
        predictor = predictors.TorchPredictor(path, data.obj_ids, args.min_score, args.device, ema=ema)
    return predictors.predict_records(predictor, data.records, progress=_progress)


def check_baseline(path: Path) -> str:
    """The suffix of a usable `--baseline` file; a one-line error for a missing file or an unknown kind."""
    from model.errors import ConfigError

    if not path.is_file():
        raise ConfigError(f"--baseline: no such file: {path}")
    suffix = path.suffix.lower()
    if suffix not in (".onnx", ".pt", ".csv"):
        raise ConfigError(f"--baseline: expected a .onnx, .pt or .csv file, got {path.name}")
    return suffix


def _progress(items):
    try:
        from tqdm import tqdm
    except ImportError:
        return items
    return tqdm(items, desc="predict", unit="img")


def object_names(data: Any) -> dict[int, str]:
    """YCB-V object names when the dataset has YCB-V's 21 objects, else obj_OOOOOO."""
    from model.config import YCBV_CLASS_NAMES

    if data.obj_ids == list(range(1, len(YCBV_CLASS_NAMES) + 1)):
        return {i: YCBV_CLASS_NAMES[i - 1] for i in data.obj_ids}
    return {i: f"obj_{i:06d}" for i in data.obj_ids}


def validate_onnx_against_torch(
    onnx_path: str | Path,
    weights: str | Path,
    data: str | Path,
    split: str,
    max_drop: float = 0.5,
    ema: bool = False,
) -> dict[str, float]:
    """Evaluate the ONNX engine and the checkpoint it came from on one split (ADD-S AUC, mean over objects).

    Raises `model.errors.CheckpointError` when the engine scores more than `max_drop` AUC points below
    PyTorch; the message names the engine's precision (float32 or int8, from its metadata). Returns
    {"torch": auc, "onnx": auc, "drop": torch - onnx}. Used by `tinypose export --validate`.
    """
    from model.errors import CheckpointError
    from model.onnx_contract import parse_metadata
    from training.evaluation import predictors
    from training.evaluation.data import load_evaluation_data
    from training.evaluation.evaluate import EvaluationConfig, evaluate_predictions

    dataset = load_evaluation_data(data, split)
    config = EvaluationConfig(bop=False)
    torch_predictor = predictors.TorchPredictor(weights, dataset.obj_ids, ema=ema)
    onnx_predictor = predictors.OnnxPredictor(onnx_path, torch_predictor.obj_ids)
    precision = parse_metadata(
        onnx_predictor.session.get_modelmeta().custom_metadata_map, onnx_path
    ).precision
    scores = {}
    for name, predictor in (("torch", torch_predictor), ("onnx", onnx_predictor)):
        predictions = predictors.predict_records(predictor, dataset.records)
        scores[name] = evaluate_predictions(
            dataset.records, dataset.models, predictions, config
        ).auc_adds.mean
    scores["drop"] = scores["torch"] - scores["onnx"]
    if scores["drop"] > max_drop:
        raise CheckpointError(
            onnx_path,
            f"{precision} engine's ADD-S AUC {scores['onnx']:.2f} is {scores['drop']:.2f} points below "
            f"PyTorch's {scores['torch']:.2f} on {split} (allowed {max_drop})",
        )
    return scores
