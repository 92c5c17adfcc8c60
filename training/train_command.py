"""`tinypose train --config FILE [key=value ...] [--resume] [--name NAME]` (argparse only at import time)."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "train",
        help="train TinyDETR-Pose on a BOP dataset",
        description="Train TinyDETR-Pose. Multi-GPU: torchrun --nproc_per_node N tinypose.py train ...",
    )
    parser.add_argument("--config", help="YAML training config (configs/*.yaml); defaults if omitted")
    parser.add_argument(
        "overrides", nargs="*", metavar="key=value", help="config overrides, e.g. optim.lr=2e-4"
    )
    parser.add_argument("--name", help="run name: the folder runs/NAME (overrides the config's name)")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue runs/NAME from its last.pt under its saved config; overrides may change only how long "
        "and at what rate it goes on (epochs, optim.lr_drop_step, optim.lr_drop_factor, ema.*, logging)",
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from training.config import load_config
    from training.loop import train

    overrides = list(args.overrides) + ([f"name={args.name}"] if args.name else [])
    config = load_config(args.config, overrides)
    run_dir = train(config, resume=args.resume, resume_overrides=tuple(overrides))
    print(f"tinypose train: done, {run_dir}")
    return 0
