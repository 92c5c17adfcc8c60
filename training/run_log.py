"""A run's log beside its checkpoints: `results.csv` (one row per epoch) and `results.png` (its curves).

Drawing the curves with matplotlib costs about a second, more than a whole epoch of a small run, so the
CSV is written every epoch and the picture at most every `PLOT_EVERY_S` seconds and at the end of the run.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Any

PLOT_EVERY_S = 60.0


def write_results(run_dir: Path, history: list[dict[str, Any]], plot: bool = True) -> None:
    """results.csv (one row per epoch, every key that any row has) and, if `plot`, results.png."""
    columns: list[str] = []
    for row in history:
        columns += [k for k in row if k not in columns]
    tmp = run_dir / "results.csv.tmp"
    with tmp.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        writer.writerows(history)
    os.replace(tmp, run_dir / "results.csv")
    if plot:
        plot_results(run_dir, history, columns)


def plot_results(run_dir: Path, history: list[dict[str, Any]], columns: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [c for c in columns if c not in ("epoch", "step", "time")]
    cols = 4
    rows = max(1, math.ceil(len(shown) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False)
    epochs = [row["epoch"] for row in history]
    for ax, name in zip(axes.flat, shown, strict=False):
        ax.plot(epochs, [row.get(name, float("nan")) for row in history], marker=".")
        ax.set_title(name, fontsize=9)
    for ax in list(axes.flat)[len(shown) :]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(run_dir / "results.png", dpi=80)
    plt.close(fig)
