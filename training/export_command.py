"""`tinypose export --validate DATA`: the model room's export, then the engine checked against its checkpoint.

`model/cli.py` declares `tinypose export` and knows nothing of datasets; this module adds the validation
options to that parser and wraps its `run`, so the evaluation (a training-room concept) stays on this side of
the import arrow. argparse only at import time.
"""

from __future__ import annotations

import argparse
import functools
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    """Extend the `export` command registered before (by `model.cli`); a no-op where it is absent."""
    parser = subparsers.choices.get("export")
    if parser is None:
        return
    parser.add_argument(
        "--validate",
        type=Path,
        metavar="DATA",
        help="BOP dataset root: evaluate the engine and the checkpoint on --validate-split and fail when the "
        "engine's ADD-S AUC is more than --max-auc-drop below PyTorch's (needs --weights)",
    )
    parser.add_argument("--validate-split", default="test", help="split of --validate (default: test)")
    parser.add_argument("--max-auc-drop", type=float, default=0.5, help="allowed AUC drop in points")
    parser.set_defaults(run=functools.partial(run, export=parser.get_default("run")))


def run(args: argparse.Namespace, export) -> int:
    """Export with `export(args)`; with --validate, score engine and checkpoint and fail on a large drop."""
    from model.errors import ConfigError

    if args.validate is not None and args.weights is None:
        raise ConfigError("--validate compares the engine with its checkpoint: give --weights")
    code = export(args)
    if args.validate is None:
        return code
    from training.evaluation.command import validate_onnx_against_torch

    scores = validate_onnx_against_torch(
        args.output, args.weights, args.validate, args.validate_split, args.max_auc_drop, ema=args.ema
    )
    print(
        f"validated on {args.validate}/{args.validate_split}: ADD-S AUC torch {scores['torch']:.2f}, "
        f"onnx {scores['onnx']:.2f} (drop {scores['drop']:.2f} <= {args.max_auc_drop})"
    )
    return code
