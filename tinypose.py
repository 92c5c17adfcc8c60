"""The `tinypose` command: one entry point that dispatches to the model, training and service rooms.

Each room owns a small `cli.py` that declares its sub-commands with argparse only; the heavy imports
(torch, onnxruntime, moderngl) happen inside the command that needs them, so `tinypose serve` and
`tinypose predict --server` never load torch.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from model.errors import TinyPoseError

ROOMS = ("model.cli", "training.cli", "service.cli")


def build_parser() -> argparse.ArgumentParser:
    """Collect every room's sub-commands into one parser."""
    import importlib

    parser = argparse.ArgumentParser(
        prog="tinypose",
        description="TinyDETR-Pose: 6DoF object pose estimation in one forward pass.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for room in ROOMS:
        importlib.import_module(room).register(sub)
    return parser


def parse(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Parse a command line; `key=value` overrides may stand anywhere, before or after options."""
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:
        # argparse takes one run of positionals: `train --config F a=1 --name N b=2` leaves `b=2` over.
        if hasattr(args, "overrides") and all("=" in word and not word.startswith("-") for word in extra):
            args.overrides = [*args.overrides, *extra]
        else:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; user errors become a one-line message and a non-zero exit code."""
    args = parse(argv)
    try:
        code = args.run(args)
    except TinyPoseError as err:
        print(f"tinypose {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"tinypose {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
