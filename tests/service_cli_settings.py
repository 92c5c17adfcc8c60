"""`tinypose serve` flags through the service's own parser into its settings, in a fresh interpreter (the
CLI as a user starts it, with no state from the test process)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def serve_settings(flag_runs: list[list[str]], fields: list[str]) -> list[str]:
    """One line per run of flags: the named ServiceSettings fields, space-separated, as `print` shows them."""
    script = (
        "import argparse\n"
        "from service import cli\n"
        "parser = argparse.ArgumentParser()\n"
        "cli.register(parser.add_subparsers(dest='command'))\n"
        f"for flags in {flag_runs!r}:\n"
        "    settings = cli._settings_from_args(parser.parse_args(['serve', '--model', 'x.onnx', *flags]))\n"
        f"    print(*(getattr(settings, field) for field in {fields!r}))\n"
    )
    command = [sys.executable, "-c", script]
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, check=True)
    return result.stdout.splitlines()
