"""Sub-commands of the training room: synth, check-dataset, train, eval, and `export --validate`.

Each command module declares its arguments at import time with argparse only and imports torch, moderngl
and friends inside its `run` function. `training.export_command` adds the validation options to the model
room's `export`, so `tinypose.py` registers the model room first.
"""

from __future__ import annotations

import argparse
import importlib

COMMAND_MODULES = (
    "training.synthesis.command",
    "training.check_dataset",
    "training.train_command",
    "training.evaluation.command",
    "training.export_command",
)


def register(subparsers: argparse._SubParsersAction) -> None:
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
