"""The candidates table (training/evaluation/candidates.py) and scripts/score_candidates.sh that feeds it.

The JSON files are built from the evaluation's own result types, so a change of what `tinypose eval --json`
writes breaks these tests rather than the table."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

from training.evaluation.candidates import load_candidates, main
from training.evaluation.compare import PairedComparison
from training.evaluation.error_budget import ErrorBudget, VisibilityStratum, error_budget_json
from training.evaluation.evaluate import AucSummary
from training.evaluation.served import ThresholdPoint

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "score_candidates.sh"


def _auc(mean: float) -> dict:
    return {"auc_adds": AucSummary(mean=mean, pooled=mean - 1.0, per_object={2: mean}).to_dict()}


def _served(chosen: float) -> dict:
    sweep = [
        ThresholdPoint(0.30, 0.86, 0.85),
        ThresholdPoint(0.35, 0.905, 0.81),
        ThresholdPoint(0.40, 0.92, 0.78),
    ]
    return {
        "precision": 0.95,
        "recall": 0.69,
        "calibration": {"chosen": chosen, "sweep": [vars(p) for p in sweep]},
    }


def _budget(low_stratum_auc: float) -> dict:
    strata = [
        VisibilityStratum(0.0, 0.3, 106, 40, low_stratum_auc, 36.0, 0.19, 0.4),
        VisibilityStratum(0.9, 1.0, 500, 10, 71.0, 80.0, 0.05, 0.9),
    ]
    budget = ErrorBudget({"as predicted": 56.0}, 606, 50, 0.03, 0.06, 0.01, 0.0, 0.8, strata)
    return {"error_budget": error_budget_json(budget)}


def _write(folder: Path, name: str, split: str, payload: dict) -> None:
    (folder / f"{name}.{split}.json").write_text(json.dumps(payload))


def test_the_table_gives_each_candidate_its_splits_served_answer_and_bootstrap(
    tmp_path: Path, capsys
) -> None:
    comparison = PairedComparison(auc=67.4, baseline_auc=67.0, low=-0.8, high=1.5, better_fraction=0.7,
                                  images=100, resamples=2000)  # fmt: skip
    _write(
        tmp_path, "avg", "val_synt", {**_auc(67.4), "served": _served(0.35), "baseline": comparison.to_dict()}
    )
    _write(tmp_path, "avg", "val_synt_wide", _auc(63.0))
    _write(tmp_path, "avg", "val_synt_occ", {**_auc(57.6), **_budget(14.0)})
    _write(tmp_path, "baseline", "val_synt", {**_auc(67.0), "served": _served(0.35)})
    (tmp_path / "notes.json").write_text("{}")  # not CANDIDATE.SPLIT.json: ignored

    avg, baseline = load_candidates(tmp_path)
    assert avg.name == "avg" and baseline.name == "baseline"
    assert avg.selection_mean == (67.4 + 63.0) / 2 and baseline.selection_mean is None  # no val_synt_wide
    assert (avg.threshold, avg.precision, avg.recall) == (0.35, 0.905, 0.81)
    assert avg.difference == comparison.difference and avg.interval_95 == (-0.8, 1.5)
    assert baseline.difference is None and baseline.strata == []

    assert main([str(tmp_path)]) == 0
    table = capsys.readouterr().out
    assert "| avg | 67.40 | 63.00 | 57.60 | 65.20 | 0.35, 0.905 / 0.810 | +0.40 (-0.80 to +1.50) |" in table
    assert "| baseline | 67.00 |  |  |  | 0.35, 0.905 / 0.810 |  |" in table
    assert "| [0.0, 0.3) (106) | [0.9, 1.0] (500) |" in table and "| avg | 14.00 | 71.00 |" in table


def test_a_folder_without_candidates_is_one_line_and_exit_2(tmp_path: Path, capsys) -> None:
    assert main([str(tmp_path)]) == 2
    assert main([str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("candidates: no ") for line in err)


def _run_script(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    recorder = tmp_path / "record.sh"
    recorder.write_text(f'#!/usr/bin/env bash\necho "$*" >> {tmp_path / "calls.txt"}\n')
    recorder.chmod(0o755)
    data = tmp_path / "data"
    for split in ("val_synt", "val_synt_wide", "val_synt_occ"):
        (data / split).mkdir(parents=True, exist_ok=True)
    env = {
        **os.environ,
        "YCB_MODELS": "/scans",
        "DATA": str(data),
        "TINYPOSE": str(recorder),
        "PYTHON": "true",
    }
    return subprocess.run(["bash", str(SCRIPT), *args], env=env, capture_output=True, text=True, timeout=60)


def test_the_script_exports_averages_and_scores_each_candidate_on_the_three_splits(tmp_path: Path) -> None:
    run = tmp_path / "runs" / "tuned"
    run.mkdir(parents=True)
    for file in (run / "last.pt", tmp_path / "start.pt", tmp_path / "base.onnx"):
        file.write_bytes(b"x")
    result = _run_script(tmp_path, str(run), str(tmp_path / "start.pt"), str(tmp_path / "base.onnx"))
    assert result.returncode == 0, result.stderr
    calls = (tmp_path / "calls.txt").read_text().splitlines()
    out = run / "candidates"
    assert calls[0] == (  # the engine exported from end.pt as written: the one that would ship
        f"export --weights {run}/last.pt --ema --output {out}/end.onnx --fp16-weights "
        f"--save-inference-checkpoint {out}/end.pt"
    )
    assert calls[1] == f"average {tmp_path}/start.pt {out}/end.pt --output {out}/avg.pt"
    assert calls[2] == f"export --weights {out}/avg.pt --output {out}/avg.onnx --fp16-weights"
    evals = [call.split() for call in calls[3:]]
    assert len(evals) == 9 and (out / "baseline.onnx").read_bytes() == b"x"
    for argv in evals:
        name = Path(argv[argv.index("--onnx") + 1]).stem
        split = argv[argv.index("--split") + 1]
        assert argv[argv.index("--json") + 1] == f"{out}/{name}.{split}.json"
        assert argv[argv.index("--models") + 1] == "/scans"
        if split == "val_synt":
            assert "--calibrate" in argv and ("--baseline" in argv) == (name != "baseline")
        if split == "val_synt_occ":
            assert "--served" in argv and "--error-budget" in argv


def test_the_script_names_a_missing_input_and_runs_nothing(tmp_path: Path) -> None:
    (tmp_path / "start.pt").write_bytes(b"x")
    (tmp_path / "base.onnx").write_bytes(b"x")
    result = _run_script(
        tmp_path, str(tmp_path / "run"), str(tmp_path / "start.pt"), str(tmp_path / "base.onnx")
    )
    assert result.returncode == 2
    assert result.stderr.strip() == f"score_candidates: no file {tmp_path}/run/last.pt"
    assert not (tmp_path / "calls.txt").exists()
    assert _run_script(tmp_path, "only-one").returncode == 2
