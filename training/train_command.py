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
    """Train; a run stopped by SIGTERM / SIGINT (last.pt written) exits with 128 + the signal's number."""
    import signal

    from training.config import load_config
    from training.loop import Trainer

    overrides = list(args.overrides) + ([f"name={args.name}"] if args.name else [])
    config = load_config(args.config, overrides)
    trainer = Trainer(config, resume=args.resume, resume_overrides=tuple(overrides))
    run_dir = trainer.fit()
    if trainer.stopped_by in signal.Signals.__members__:
        return 128 + signal.Signals[trainer.stopped_by].value
    print(f"tinypose train: {'stopped' if trainer.stopped_by else 'done'}, {run_dir}")
    return 0
