"""`tinypose eval --baseline`: the paired bootstrap of the ADD-S AUC difference between two methods."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from model.errors import ConfigError
from tests.bop_fixtures import make_bop_dataset
from tests.test_evaluation import perfect_predictions, run_eval
from training.evaluation.compare import paired_bootstrap
from training.evaluation.data import load_evaluation_data
from training.evaluation.evaluate import EvaluationConfig, InstanceResult, evaluate_predictions
from training.evaluation.results_csv import Prediction, write_results


def instances(distances_m: list[list[float]], obj_ids: tuple[int, ...] = (1, 2)) -> list[InstanceResult]:
    """One image per row, one instance of each object per image with the given ADD-S (inf: missed)."""
    out = []
    for im_id, row in enumerate(distances_m):
        for gt_id, (obj_id, d) in enumerate(zip(obj_ids, row, strict=True)):
            out.append(InstanceResult(0, im_id, gt_id, obj_id, 1.0, d, d, d, 0.9))
    return out


def test_a_method_against_itself_differs_by_exactly_zero() -> None:
    rng = np.random.default_rng(1)
    same = instances(rng.uniform(0.0, 0.12, size=(30, 2)).tolist())
    result = paired_bootstrap(same, same, resamples=200)
    assert result.difference == 0.0 and result.low == 0.0 and result.high == 0.0
    assert result.better_fraction == 0.0 and result.images == 30


def test_a_method_better_on_every_image_has_an_interval_above_zero() -> None:
    rng = np.random.default_rng(2)
    base = rng.uniform(0.01, 0.09, size=(40, 2))
    result = paired_bootstrap(instances((base * 0.5).tolist()), instances(base.tolist()), resamples=300)
    assert result.difference > 0 and result.low > 0 and result.better_fraction == 1.0


def test_a_swap_on_half_of_the_images_is_no_evidence_either_way() -> None:
    """Each method wins on half of the images by the same margins: difference 0, interval across it."""
    good, bad = [0.01, 0.02], [0.06, 0.08]
    ours = instances([good, bad] * 20)
    theirs = instances([bad, good] * 20)
    result = paired_bootstrap(ours, theirs, resamples=500)
    assert result.difference == pytest.approx(0.0, abs=1e-9)
    assert result.low < 0 < result.high
    assert 0.2 < result.better_fraction < 0.8


def test_the_resamples_are_reproducible_and_keep_images_whole() -> None:
    rng = np.random.default_rng(3)
    ours = instances(rng.uniform(0.0, 0.1, size=(25, 2)).tolist())
    theirs = instances(rng.uniform(0.0, 0.1, size=(25, 2)).tolist())
    first, second = paired_bootstrap(ours, theirs, seed=7), paired_bootstrap(ours, theirs, seed=7)
    assert first == second
    assert paired_bootstrap(ours, theirs, seed=8).low != first.low


def test_different_instances_are_refused_in_one_line() -> None:
    with pytest.raises(ConfigError, match="other instances") as err:
        paired_bootstrap(instances([[0.01, 0.02]] * 3), instances([[0.01, 0.02]] * 4))
    assert "\n" not in str(err.value)
    with pytest.raises(ConfigError, match="no ground-truth"):
        paired_bootstrap([], [])


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("bop") / "toy"
    make_bop_dataset(root, split="test", scene_ids=(1,), images_per_scene=4, separated=True, seed=5)
    return load_evaluation_data(root, "test")


def shifted(predictions: list[Prediction], shift_m: float) -> list[Prediction]:
    return [
        Prediction(p.scene_id, p.im_id, p.obj_id, p.score, p.R, p.t_m + [shift_m, 0, 0]) for p in predictions
    ]


def test_the_full_sample_auc_is_the_evaluators(dataset) -> None:
    config = EvaluationConfig(bop=False)
    ours = evaluate_predictions(
        dataset.records, dataset.models, shifted(perfect_predictions(dataset), 0.01), config
    )
    theirs = evaluate_predictions(
        dataset.records, dataset.models, shifted(perfect_predictions(dataset), 0.03), config
    )
    result = paired_bootstrap(ours.instances, theirs.instances, resamples=100)
    assert result.auc == pytest.approx(ours.auc_adds.mean)
    assert result.baseline_auc == pytest.approx(theirs.auc_adds.mean)
    assert result.difference > 5.0 and result.low > 0  # 1 cm against 3 cm off, on every instance


def test_eval_command_compares_with_a_baseline_csv(dataset, tmp_path: Path, capsys) -> None:
    ours = write_results(tmp_path / "ours_toy-test.csv", shifted(perfect_predictions(dataset), 0.01))
    theirs = write_results(tmp_path / "theirs_toy-test.csv", shifted(perfect_predictions(dataset), 0.03))
    out = tmp_path / "metrics.json"
    argv = ["eval", "--results", str(ours), "--baseline", str(theirs), "--data", str(dataset.dataset.root),
            "--split", "test", "--no-bop", "--json", str(out)]  # fmt: skip
    assert run_eval(argv) == 0
    printed = capsys.readouterr().out
    summary = json.loads(out.read_text())
    baseline = summary["baseline"]
    assert baseline["auc_adds_mean"] == pytest.approx(summary["auc_adds"]["mean"])
    assert f"against the baseline: mean ADD-S AUC {baseline['auc_adds_mean']:.2f} vs " in printed
    assert baseline["path"] == str(theirs) and baseline["images"] == 4 and baseline["resamples"] == 2000
    assert baseline["difference"] > 5.0 and baseline["interval_95"][0] > 0


@pytest.mark.parametrize(("name", "message"), [("none.onnx", "no such file"), ("x.txt", "expected a .onnx")])
def test_eval_command_refuses_a_bad_baseline_before_reading_data(
    tmp_path: Path, capsys, name, message
) -> None:
    baseline = tmp_path / name
    if name.endswith(".txt"):
        baseline.write_text("x")
    argv = ["eval", "--onnx", str(tmp_path / "m.onnx"), "--baseline", str(baseline),
            "--data", str(tmp_path / "missing"), "--split", "t"]  # fmt: skip
    assert run_eval(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "--baseline" in err and message in err and "\n" not in err
