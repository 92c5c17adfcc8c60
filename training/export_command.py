"""`tinypose export --validate DATA` and `--calibration DATA`: the model room's export, with dataset frames.

`model/cli.py` declares `tinypose export` and knows nothing of datasets; this module adds the options that
read one to that parser and wraps its `run`: the calibration frames of `--quantize int8` (a BOP split
letterboxed and normalised as the service does, `training/quantize_calibration.py`) and the validation of
the engine against its checkpoint. The evaluation (a training-room concept) thus stays on this side of the
import arrow. argparse only at import time.
"""

from __future__ import annotations

import argparse
import functools
from pathlib import Path

# Allowed drop of the mean ADD-S AUC (points) of the engine below its PyTorch checkpoint, per precision.
DEFAULT_MAX_AUC_DROP = {"float32": 0.5, "int8": 1.0}
DEFAULT_CALIBRATION_IMAGES = 32


def register(subparsers: argparse._SubParsersAction) -> None:
    """Extend the `export` command registered before (by `model.cli`); a no-op where it is absent."""
    parser = subparsers.choices.get("export")
    if parser is None:
        return
    parser.add_argument(
        "--calibration",
        type=Path,
        metavar="DATA",
        help="BOP dataset root whose --calibration-split frames calibrate --quantize int8 (use another split "
        "than --validate's)",
    )
    parser.add_argument(
        "--calibration-split", default="train_synt", help="split of --calibration (default: train_synt)"
    )
    parser.add_argument(
        "--calibration-images",
        type=int,
        default=DEFAULT_CALIBRATION_IMAGES,
        metavar="N",
        help=f"frames of the split to calibrate on, spread over it (default: {DEFAULT_CALIBRATION_IMAGES})",
    )
    parser.add_argument(
        "--validate",
        type=Path,
        metavar="DATA",
        help="BOP dataset root: evaluate the engine and the checkpoint on --validate-split and fail when the "
        "engine's ADD-S AUC is more than --max-auc-drop below PyTorch's (needs --weights)",
    )
    parser.add_argument("--validate-split", default="test", help="split of --validate (default: test)")
    parser.add_argument(
        "--max-auc-drop",
        type=float,
        help="allowed ADD-S AUC drop in points (default: 0.5 for a float32 engine, 1.0 for --quantize int8)",
    )
    parser.set_defaults(run=functools.partial(run, export=parser.get_default("run")))


def run(args: argparse.Namespace, export) -> int:
    """Export with `export(args)`, calibrated on --calibration's frames where quantised; with --validate,
    score engine and checkpoint and fail on a large drop."""
    from model.errors import ConfigError

    if args.validate is not None and args.weights is None:
        raise ConfigError("--validate compares the engine with its checkpoint: give --weights")
    quantize = getattr(args, "quantize", None)
    if args.calibration is not None:
        if not quantize:
            raise ConfigError("--calibration gives the frames of --quantize int8: give --quantize int8")
        if args.calibration_images < 1:
            raise ConfigError(f"--calibration-images {args.calibration_images}: need at least 1")
        from training.quantize_calibration import CalibrationFrames

        args.calibration_frames = CalibrationFrames(
            args.calibration, args.calibration_split, args.calibration_images
        )
    max_drop = args.max_auc_drop
    if max_drop is None:
        max_drop = DEFAULT_MAX_AUC_DROP[quantize or "float32"]
    code = export(args)
    if args.validate is None:
        return code
    from training.evaluation.command import validate_onnx_against_torch

    scores = validate_onnx_against_torch(
        args.output, args.weights, args.validate, args.validate_split, max_drop, ema=args.ema
    )
    print(
        f"validated on {args.validate}/{args.validate_split}: ADD-S AUC torch {scores['torch']:.2f}, "
        f"onnx {quantize or 'float32'} {scores['onnx']:.2f} (change {-scores['drop']:+.2f}, allowed drop "
        f"{max_drop})"
    )
    return code
