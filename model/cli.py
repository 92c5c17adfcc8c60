"""Sub-commands of the model room: export, set-threshold, average, info, import-lwdetr.

Arguments are declared with argparse only; torch and onnx are imported inside `run`, so building the
`tinypose` parser stays cheap.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from model.errors import ConfigError

if TYPE_CHECKING:
    import torch

    from model.checkpoint import Checkpoint


def register(subparsers: argparse._SubParsersAction) -> None:
    _register_export(subparsers)
    _register_set_threshold(subparsers)
    _register_average(subparsers)
    _register_info(subparsers)
    _register_import(subparsers)


def _add_size(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--height", type=int, help="network input height (multiple of 64; default: config)")
    parser.add_argument("--width", type=int, help="network input width (multiple of 64; default: config)")


def _add_preset(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", default="tiny", help="model preset without --weights (tiny, small)")


def _register_export(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("export", help="export the model with decoding to one ONNX file")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--weights", type=Path, help="a tinydetr-pose checkpoint")
    source.add_argument("--random-init", action="store_true", help="an untrained network (tests, benchmarks)")
    parser.add_argument(
        "--ema",
        action="store_true",
        help="with --weights runs/NAME/last.pt: export its EMA weights (best.pt has them at epoch ends only)",
    )
    parser.add_argument("--output", type=Path, required=True, help="the .onnx file to write")
    _add_size(parser)
    _add_preset(parser)
    parser.add_argument("--seed", type=int, default=0, help="initialisation seed for --random-init")
    parser.add_argument("--model-version", help="metadata model version (default: the checkpoint's)")
    parser.add_argument(
        "--score-threshold",
        type=float,
        metavar="X",
        help="the engine's default score threshold in [0, 1]: what the service applies to a request that "
        "names none (default: 0.5); change it later with `tinypose set-threshold`",
    )
    parser.add_argument(
        "--target",
        choices=("onnxruntime", "tensorrt"),
        help="the runtime that will load the engine (default: onnxruntime). onnxruntime: for `tinypose "
        "serve` on CPU (or CUDA); the encoder attention is onnxruntime's fused MultiHeadAttention, faster "
        "there, which TensorRT cannot load. tensorrt: for Jetson, trtexec or onnxruntime's TensorRT "
        "provider; the standard graph, only ops TensorRT 8.5 parses (checked at export). Both answer the "
        "same; the metadata tinypose.attention says which (fused, standard)",
    )
    parser.add_argument(
        "--fused-attention",
        action="store_true",
        help="deprecated: the same as --target onnxruntime, now the default",
    )
    parser.add_argument(
        "--native-layernorm",
        action="store_true",
        help="keep ONNX LayerNormalization (with --target tensorrt it then needs TensorRT >= 8.6); by "
        "default it is written out as elementwise ops, which onnxruntime fuses back",
    )
    parser.add_argument(
        "--fp16-weights",
        action="store_true",
        help="store the weights as float16 (half the file; computation stays float32)",
    )
    parser.add_argument(
        "--quantize",
        choices=("int8",),
        help="int8: static INT8 (QDQ) quantisation of the encoder and projector, calibrated on the frames of "
        "--calibration DATA (model/quantize.py), for onnxruntime on CPU (not with --target tensorrt); "
        "decoder, heads and decoding stay float32",
    )
    parser.add_argument(
        "--save-inference-checkpoint",
        type=Path,
        metavar="PT",
        help="also write the deployable checkpoint of --weights (query group 0 only, float16 storage) and "
        "export the engine from it, so the engine equals one exported from PT later",
    )
    # `--validate DATA` (the engine scored against its checkpoint) and `--calibration DATA` (the frames of
    # --quantize) are added by training/export_command.py: they read datasets.
    parser.set_defaults(run=run_export)


def _register_set_threshold(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "set-threshold", help="set an exported engine's default score threshold (metadata only, in place)"
    )
    parser.add_argument("engine", type=Path, metavar="ENGINE", help="an engine written by tinypose export")
    parser.add_argument("threshold", type=float, metavar="X", help="the default score threshold in [0, 1]")
    parser.set_defaults(run=run_set_threshold)


def _register_average(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "average",
        help="average the weights of a fine-tuned checkpoint with those it started from (an inference "
        "checkpoint out)",
    )
    parser.add_argument(
        "start", type=Path, metavar="START", help="the checkpoint the fine-tuning started from"
    )
    parser.add_argument(
        "tuned", type=Path, metavar="TUNED", help="the fine-tuned checkpoint (its metadata is kept)"
    )
    parser.add_argument("--output", type=Path, required=True, help="the averaged inference checkpoint")
    parser.add_argument(
        "--fraction", type=float, default=0.5, help="share of TUNED in the average, in [0, 1] (default 0.5)"
    )
    parser.add_argument(
        "--ema", action="store_true", help="take TUNED's EMA weights (a training run's last.pt)"
    )
    parser.set_defaults(run=run_average)


def _register_info(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("info", help="parameter counts and FLOPs of the model")
    parser.add_argument("--weights", type=Path, help="a tinydetr-pose checkpoint (default: a fresh preset)")
    _add_size(parser)
    _add_preset(parser)
    parser.set_defaults(run=run_info)


def _register_import(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("import-lwdetr", help="convert an LW-DETR or CAEv2 checkpoint to ours")
    parser.add_argument(
        "checkpoint", type=Path, metavar="CKPT", help="LW-DETR {'model', 'args'} or CAEv2 file"
    )
    parser.add_argument("--output", type=Path, required=True, help="the tinydetr-pose checkpoint to write")
    parser.add_argument(
        "--classes",
        type=Path,
        help="class names, one per line or a JSON list (default: the 21 YCB-V objects)",
    )
    parser.add_argument(
        "--id-map",
        type=Path,
        help="JSON list: for each of our classes the file's class-head row to copy (-1: fresh init)",
    )
    _add_preset(parser)
    parser.add_argument("--group-detr", type=int, help="query groups of the target (default: the preset's)")
    parser.set_defaults(run=run_import)


def _model_from_args(args: argparse.Namespace):
    """(model, checkpoint or None) from --weights or --preset, with --height/--width applied."""
    import torch

    from model.checkpoint import load_model
    from model.config import preset
    from model.tinydetr_pose import build_model

    if getattr(args, "weights", None):
        model, checkpoint = load_model(args.weights, ema=getattr(args, "ema", False))
    else:
        torch.manual_seed(getattr(args, "seed", 0))
        model, checkpoint = build_model(preset(args.preset)).eval(), None
    return model, checkpoint


def _input_hw(args: argparse.Namespace, config) -> tuple[int, int]:
    height = args.height if args.height is not None else config.input_height
    width = args.width if args.width is not None else config.input_width
    config.replace(input_height=height, input_width=width)  # validates: multiples of 64
    return height, width


def export_target(args: argparse.Namespace) -> str:
    """The --target of an export, honouring the deprecated --fused-attention (it prints why it is)."""
    import sys

    from model.export import DEFAULT_TARGET, TARGET_ONNXRUNTIME

    if not getattr(args, "fused_attention", False):
        return args.target or DEFAULT_TARGET
    if args.target not in (None, TARGET_ONNXRUNTIME):
        raise ConfigError(f"--fused-attention (deprecated) means --target onnxruntime; drop it for "
                          f"--target {args.target}")  # fmt: skip
    print("warning: --fused-attention is deprecated: --target onnxruntime is the default", file=sys.stderr)
    return TARGET_ONNXRUNTIME


def run_export(args: argparse.Namespace) -> int:
    from model.export import TARGET_TENSORRT, export_onnx, score_threshold_text

    target = export_target(args)
    if args.save_inference_checkpoint is not None and args.weights is None:
        raise ConfigError("--save-inference-checkpoint needs --weights")
    if args.ema and args.weights is None:
        raise ConfigError("--ema picks the averaged weights of a checkpoint: give --weights")
    if args.score_threshold is not None:
        score_threshold_text(args.score_threshold)  # a bad value fails before the export
    if args.quantize and target == TARGET_TENSORRT:
        raise ConfigError(
            f"--quantize {args.quantize} writes onnxruntime's CPU INT8 graph (uint8 activations), which "
            "TensorRT does not take: export --target tensorrt in float32 and let TensorRT build its fp16 or "
            "INT8 engine (trtexec --fp16 / --int8)"
        )
    calibration = getattr(args, "calibration_frames", None)
    if args.quantize and calibration is None:
        raise ConfigError(f"--quantize {args.quantize} needs calibration frames: give --calibration DATA")
    if args.quantize and args.fp16_weights:
        raise ConfigError("--fp16-weights stores float weights; an --quantize int8 engine stores int8 ones")
    if args.save_inference_checkpoint is not None:
        # The engine is exported from the checkpoint as written (float16 storage), so that it equals the
        # engine a later `tinypose export --weights` of that checkpoint makes, the one a bundle ships.
        from model.checkpoint import read_checkpoint

        source = read_checkpoint(args.weights, ema=args.ema)
        model, checkpoint = _save_inference_checkpoint(source, args.save_inference_checkpoint)
    else:
        model, checkpoint = _model_from_args(args)
    input_hw = _input_hw(args, model.config)
    version = args.model_version or (
        str(checkpoint.metadata.get("model_version", "unversioned"))
        if checkpoint
        else "untrained-random-init"
    )
    float_output = args.output.with_name(args.output.name + ".float32.tmp") if args.quantize else args.output
    path = export_onnx(
        model,
        float_output,
        input_hw,
        model_version=version,
        native_layer_norm=args.native_layernorm,
        objects=checkpoint.metadata if checkpoint else None,
        fp16_weights=args.fp16_weights,
        score_threshold=args.score_threshold,
        target=target,
    )
    if args.quantize:
        path = _quantize(path, args.output, calibration, model.config, input_hw)
    precision = args.quantize or "float32"
    print(
        f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB,"
        f" input {input_hw[0]}x{input_hw[1]}, {precision}, target {target}, version {version})"
    )
    if target == TARGET_TENSORRT and args.native_layernorm:
        print("note: LayerNormalization kept (--native-layernorm): TensorRT >= 8.6 parses it, 8.5 does not")
    return 0


def _quantize(float_path: Path, output: Path, calibration, config, input_hw: tuple[int, int]) -> Path:
    """The INT8 engine of a float32 export, calibrated on `calibration(input_hw, mean, std)`'s feeds."""
    from model.quantize import quantize_engine

    try:
        return quantize_engine(float_path, output, calibration(input_hw, config.image_mean, config.image_std))
    finally:
        float_path.unlink(missing_ok=True)


def run_set_threshold(args: argparse.Namespace) -> int:
    from model.export import set_score_threshold

    if not args.engine.is_file():
        raise ConfigError(f"{args.engine}: engine file not found")
    set_score_threshold(args.engine, args.threshold)
    print(f"{args.engine}: default score threshold {args.threshold:g}")
    return 0


def run_average(args: argparse.Namespace) -> int:
    from model.checkpoint import average_checkpoints, read_checkpoint

    start, tuned = read_checkpoint(args.start), read_checkpoint(args.tuned, ema=args.ema)
    averaged = average_checkpoints(start, tuned, args.fraction)
    averaged.metadata["averaged"] = {
        "start": args.start.name,
        "tuned": args.tuned.name,
        "fraction": args.fraction,
    }
    _save_inference_checkpoint(averaged, args.output)
    return 0


def _save_inference_checkpoint(checkpoint: Checkpoint, output: Path) -> tuple[torch.nn.Module, Checkpoint]:
    """Write the deployable form of `checkpoint` and return (model, checkpoint) loaded back from it."""
    import os

    import torch

    from model.checkpoint import inference_checkpoint, load_model

    output.parent.mkdir(parents=True, exist_ok=True)
    tmp = output.with_name(output.name + ".tmp")
    torch.save(inference_checkpoint(checkpoint, half=True), tmp)
    os.replace(tmp, output)
    loaded = load_model(output)  # proves it loads strictly into the network its config describes
    print(f"wrote {output} ({output.stat().st_size / 1e6:.1f} MB, group 0, float16 storage)")
    return loaded


def run_info(args: argparse.Namespace) -> int:
    import torch

    from model.flops import describe

    torch.set_num_threads(max(1, torch.get_num_threads()))
    model, _ = _model_from_args(args)
    print(describe(model, _input_hw(args, model.config)))
    return 0


def run_import(args: argparse.Namespace) -> int:
    import torch

    from model.checkpoint import save_checkpoint
    from model.config import preset
    from model.lwdetr_import import import_checkpoint
    from model.tinydetr_pose import build_model

    changes: dict = {}
    if args.classes:
        names = read_class_names(args.classes)
        changes.update(class_names=names, num_classes=len(names))
    if args.group_detr is not None:
        changes["group_detr"] = args.group_detr
    config = preset(args.preset, **changes)
    id_map = read_id_map(args.id_map) if args.id_map else None
    torch.manual_seed(0)
    model = build_model(config)
    report = import_checkpoint(args.checkpoint, model, id_map)
    save_checkpoint(
        args.output,
        model,
        config,
        metadata={
            "model_version": f"imported-{args.checkpoint.stem}",
            "imported_from": str(args.checkpoint),
            "import_summary": report.summary(),
        },
    )
    print(report.summary())
    print(f"wrote {args.output}")
    return 0


def read_class_names(path: Path) -> tuple[str, ...]:
    """A JSON list of names, or one name per line (blank lines and # comments ignored)."""
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read class names ({err.strerror})") from err
    if text.lstrip().startswith("["):
        try:
            names = json.loads(text)
        except json.JSONDecodeError as err:
            raise ConfigError(f"{path}: invalid JSON ({err})") from err
    else:
        names = [
            line.strip() for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")
        ]
    if not names or not all(isinstance(n, str) and n for n in names):
        raise ConfigError(f"{path}: expected a non-empty list of class names")
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: class names are not unique")
    return tuple(names)


def read_id_map(path: Path) -> list[int]:
    try:
        rows = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ConfigError(f"{path}: cannot read the id map ({err})") from err
    if not isinstance(rows, list) or not all(isinstance(r, int) for r in rows):
        raise ConfigError(f"{path}: the id map must be a JSON list of integers")
    return rows
