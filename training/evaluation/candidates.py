"""The candidates of a fine-tuning run side by side, from the JSON that `tinypose eval` wrote for each.

A run ends in a few candidates (its end, its end averaged with its start, the engine it should replace), each
scored on the validation splits by `scripts/score_candidates.sh`. This module reads those files,
`CANDIDATE.SPLIT.json`, and prints the table a selection rule is applied to: the mean ADD-S AUC per split,
the served answer at the calibrated threshold, the paired bootstrap against the baseline and the occluded
split per visibility stratum. It decides nothing: the rule, written before the run, does.

    python -m training.evaluation.candidates runs/NAME/candidates
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from training.evaluation.error_budget import visibility_label

SELECTION_SPLITS = ("val_synt", "val_synt_wide")  # the splits a version is chosen on
OCCLUDED_SPLIT = "val_synt_occ"  # heavy occlusion, reported per visibility stratum


@dataclass(frozen=True)
class CandidateSummary:
    """One candidate's figures on the validation splits (ADD-S AUC as the mean over objects, percent)."""

    name: str
    auc: dict[str, float]  # split -> mean ADD-S AUC, for the splits that were scored
    threshold: float | None  # calibrated on val_synt (`--calibrate`)
    precision: float | None  # of the served answer on val_synt at that threshold
    recall: float | None
    difference: float | None  # against the baseline on val_synt (`--baseline`)
    interval_95: tuple[float, float] | None
    strata: list[dict[str, Any]]  # the occluded split's `error_budget.by_visibility`

    @property
    def selection_mean(self) -> float | None:
        """The mean over the selection splits, when all of them were scored."""
        if not all(split in self.auc for split in SELECTION_SPLITS):
            return None
        return sum(self.auc[split] for split in SELECTION_SPLITS) / len(SELECTION_SPLITS)


def _calibrated(served: dict[str, Any] | None) -> tuple[float | None, float | None, float | None]:
    """The calibrated threshold and the served precision and recall there (None without `--calibrate`)."""
    calibration = (served or {}).get("calibration")
    if not calibration:
        return None, None, None
    chosen = float(calibration["chosen"])
    point = min(calibration["sweep"], key=lambda p: abs(float(p["threshold"]) - chosen))
    return chosen, float(point["precision"]), float(point["recall"])


def summarise_candidate(name: str, by_split: dict[str, dict[str, Any]]) -> CandidateSummary:
    """A candidate's summary from its `tinypose eval --json` outputs, keyed by split."""
    auc = {split: float(metrics["auc_adds"]["mean"]) for split, metrics in by_split.items()}
    selection = by_split.get(SELECTION_SPLITS[0], {})
    threshold, precision, recall = _calibrated(selection.get("served"))
    difference, interval = None, None
    if baseline := selection.get("baseline"):
        low, high = baseline["interval_95"]
        difference, interval = float(baseline["difference"]), (float(low), float(high))
    occluded = by_split.get(OCCLUDED_SPLIT, {})
    return CandidateSummary(
        name=name,
        auc=auc,
        threshold=threshold,
        precision=precision,
        recall=recall,
        difference=difference,
        interval_95=interval,
        strata=list(occluded.get("error_budget", {}).get("by_visibility", [])),
    )


def load_candidates(folder: Path) -> list[CandidateSummary]:
    """Every candidate with at least one `CANDIDATE.SPLIT.json` in `folder`, in name order."""
    found: dict[str, dict[str, dict[str, Any]]] = {}
    for path in sorted(folder.glob("*.json")):
        name, _, split = path.stem.partition(".")
        if not split:
            continue
        found.setdefault(name, {})[split] = json.loads(path.read_text())
    return [summarise_candidate(name, by_split) for name, by_split in sorted(found.items())]


def _number(value: float | None, digits: int = 2) -> str:
    return "" if value is None else f"{value:.{digits}f}"


def format_table(candidates: list[CandidateSummary]) -> str:
    """A markdown table: one row per candidate, then the occluded split per visibility stratum."""
    splits = [*SELECTION_SPLITS, OCCLUDED_SPLIT]
    header = ["candidate", *splits, "mean of " + " and ".join(SELECTION_SPLITS), "calibrated thr, P / R",
              f"against the baseline on {SELECTION_SPLITS[0]} (95 % interval)"]  # fmt: skip
    lines = ["| " + " | ".join(header) + " |", "|---" + "|---:" * (len(splits) + 1) + "|---|---|"]
    for c in candidates:
        served = "" if c.threshold is None else f"{c.threshold:.2f}, {c.precision:.3f} / {c.recall:.3f}"
        against = ""
        if c.difference is not None and c.interval_95 is not None:
            against = f"{c.difference:+.2f} ({c.interval_95[0]:+.2f} to {c.interval_95[1]:+.2f})"
        cells = [c.name, *(_number(c.auc.get(s)) for s in splits), _number(c.selection_mean), served, against]
        lines.append("| " + " | ".join(cells) + " |")
    strata = [c for c in candidates if c.strata]
    if strata:
        bounds = [(s["low"], s["high"], s["instances"]) for s in strata[0].strata]
        lines += ["", f"{OCCLUDED_SPLIT}, pooled ADD-S AUC by visible fraction:", ""]
        names = [f"{visibility_label(lo, hi)} ({n})" for lo, hi, n in bounds]
        lines.append("| candidate | " + " | ".join(names) + " |")
        lines.append("|---" + "|---:" * len(bounds) + "|")
        for c in strata:
            lines.append(
                f"| {c.name} | " + " | ".join(f"{s['auc_adds_pooled']:.2f}" for s in c.strata) + " |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="the folder of CANDIDATE.SPLIT.json files")
    args = parser.parse_args(argv)
    if not args.folder.is_dir():
        print(f"candidates: no folder {args.folder}", file=sys.stderr)
        return 2
    candidates = load_candidates(args.folder)
    if not candidates:
        print(f"candidates: no CANDIDATE.SPLIT.json in {args.folder}", file=sys.stderr)
        return 2
    print(format_table(candidates))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
