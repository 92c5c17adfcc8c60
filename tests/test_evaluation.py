"""`tinypose eval`: result CSV round trip and errors, AUC on a fabricated dataset, assignment, --json."""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh

from model.errors import DatasetError
from tests.bop_fixtures import make_bop_dataset, render_scene
from training.evaluation import command
from training.evaluation.data import load_depth_mm, load_evaluation_data
from training.evaluation.evaluate import EvaluationConfig, assign_predictions, evaluate_predictions
from training.evaluation.results_csv import (
    HEADER,
    Prediction,
    parse_result_filename,
    read_results,
    result_filename,
    write_results,
)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("bop") / "toy"
    make_bop_dataset(root, split="test", scene_ids=(1,), images_per_scene=3, separated=True, seed=3)
    return load_evaluation_data(root, "test")


def perfect_predictions(data) -> list[Prediction]:
    return [
        Prediction(r.scene_id, r.im_id, g.obj_id, 0.9, g.R.copy(), g.t_m.copy(), 0.01)
        for r in data.records
        for g in r.instances
    ]


class PainterRenderer:
    """Depth renderer for VSD built on the fixtures' exact rasteriser (0 where the object is absent)."""

    def __init__(self, width: int, height: int) -> None:
        self.hw = (height, width)
        self.meshes: dict = {}

    def use_size(self, width: int, height: int) -> None:
        self.hw = (height, width)

    def add_mesh(self, key, vertices_mm, faces) -> None:
        self.meshes[key] = (trimesh.Trimesh(vertices=vertices_mm, faces=faces, process=False), {})

    def render_depth(self, key, R, t_mm, K) -> np.ndarray:
        scene = render_scene(self.meshes, [(key, R, t_mm)], K, self.hw, np.random.default_rng(0))
        return np.where(scene.masks_visib[0], scene.depth_mm, 0.0).astype(np.float32)


def vocap_closed_form(distances: list[float], cap: float = 0.1) -> float:
    """metrics.md's closed form: (1/cap) [sum_k (d_k - d_{k-1}) k/n + (cap - d_m) m/n], ties at first k."""
    n = len(distances)
    finite = sorted(d for d in distances if d <= cap)
    area, previous = 0.0, 0.0
    for k, d in enumerate(finite, start=1):
        if d != previous or k == 1:
            area += (d - previous) * k / n
        previous = d
    return 100.0 * (area + (cap - finite[-1]) * len(finite) / n) / cap if finite else 0.0


# ----------------------------------------------------------------------------------------------------------
# Result CSV


def test_csv_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    predictions = [
        Prediction(48, 1, 1, 0.9, R, np.array([0.0105, -0.00325, 0.812]), 0.0421),
        Prediction(48, 1, 5, 0.25, np.eye(3), np.array([0.1, 0.2, 1.3]), 0.0421),
        Prediction(49, 7, 2, -3.0, R.T, np.array([-0.5, 0.0, 2.0]), -1.0),
    ]
    path = write_results(tmp_path / result_filename("tinydetrpose", "ycbv", "test"), predictions)
    assert path.name == "tinydetrpose_ycbv-test.csv"
    assert path.read_text().splitlines()[0] == HEADER
    loaded = read_results(path)
    assert len(loaded) == len(predictions)
    for ours, theirs in zip(loaded, predictions, strict=True):
        assert (ours.scene_id, ours.im_id, ours.obj_id, ours.score, ours.time_s) == (
            theirs.scene_id, theirs.im_id, theirs.obj_id, theirs.score, theirs.time_s,
        )  # fmt: skip
        np.testing.assert_allclose(ours.R, theirs.R, rtol=0, atol=1e-15)
        np.testing.assert_allclose(ours.t_m, theirs.t_m, rtol=1e-15, atol=1e-18)


def test_csv_reads_the_reference_line_in_mm(tmp_path: Path) -> None:
    path = tmp_path / "x_ycbv-test.csv"
    path.write_text("48,1,1,0.9,1.0 0.0 0.0 0.0 1.0 0.0 0.0 0.0 1.0,10.5 -3.25 812.0,0.0421\n")  # no header
    (p,) = read_results(path)
    assert (p.scene_id, p.im_id, p.obj_id, p.score, p.time_s) == (48, 1, 1, 0.9, 0.0421)
    np.testing.assert_allclose(p.t_m, [0.0105, -0.00325, 0.812])
    np.testing.assert_array_equal(p.R, np.eye(3))


def test_result_file_names() -> None:
    name = parse_result_filename("/x/cnos-fastsammegapose_ycbv-test_8fe0af14-16e3.csv")
    assert (name.method, name.dataset, name.split) == ("cnos-fastsammegapose", "ycbv", "test")
    with pytest.raises(ValueError, match="without '_'"):
        result_filename("tiny_pose", "ycbv", "test")
    with pytest.raises(DatasetError, match="METHOD_DATASET-SPLIT"):
        parse_result_filename("results.csv")


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("48,1,1,0.9,1 0 0 0 1 0 0 0 1,10 -3 812", "expected 7 comma-separated fields"),
        ("48,1,1,0.9,1 0 0 0 1 0 0 0,10 -3 812,0.1", "R needs 9 numbers"),
        ("48,1,1,0.9,1 0 0 0 1 0 0 0 1,10 x 812,0.1", "t is not numeric"),
        ("48,one,1,0.9,1 0 0 0 1 0 0 0 1,10 -3 812,0.1", "must be integers"),
        ("48,1,1,nan,1 0 0 0 1 0 0 0 1,10 -3 812,0.1", "must be finite"),
        ("48,1,1,0.9,1 0 0 0 1 0 0 0 1,10 -3 inf,0.1", "NaN or inf"),
    ],
)
def test_malformed_csv_names_file_and_line(tmp_path: Path, line: str, message: str) -> None:
    path = tmp_path / "bad_ycbv-test.csv"
    good = "48,1,2,0.5,1 0 0 0 1 0 0 0 1,0 0 500,0.1"
    path.write_text(f"{HEADER}\n{good}\n{line}\n")
    with pytest.raises(DatasetError, match=message) as info:
        read_results(path)
    assert "bad_ycbv-test.csv" in str(info.value) and "line 3" in str(info.value)


def test_inconsistent_image_times_are_rejected(tmp_path: Path) -> None:
    path = tmp_path / "m_ycbv-test.csv"
    path.write_text("48,1,1,0.9,1 0 0 0 1 0 0 0 1,0 0 500,0.1\n48,1,2,0.9,1 0 0 0 1 0 0 0 1,0 0 500,0.3\n")
    with pytest.raises(DatasetError, match="different times"):
        read_results(path)


# ----------------------------------------------------------------------------------------------------------
# Assignment


def test_assignment_takes_best_scoring_prediction_for_a_single_instance() -> None:
    points = np.random.default_rng(1).normal(size=(50, 3)) * 0.05
    gt = (np.eye(3), np.array([0.0, 0.0, 1.0]))
    close = Prediction(0, 0, 1, 0.2, np.eye(3), np.array([0.0, 0.0, 1.0]))
    far = Prediction(0, 0, 1, 0.8, np.eye(3), np.array([0.05, 0.0, 1.0]))
    assert assign_predictions([gt], [close, far], points) == {0: 1}


def test_assignment_is_greedy_by_score_and_adds_for_several_instances() -> None:
    points = np.random.default_rng(2).normal(size=(50, 3)) * 0.02
    gts = [(np.eye(3), np.array([0.0, 0.0, 1.0])), (np.eye(3), np.array([0.2, 0.0, 1.0]))]
    near_second = Prediction(0, 0, 1, 0.9, np.eye(3), np.array([0.19, 0.0, 1.0]))
    near_second_too = Prediction(0, 0, 1, 0.5, np.eye(3), np.array([0.2, 0.0, 1.0]))
    extra = Prediction(0, 0, 1, 0.1, np.eye(3), np.array([0.0, 0.0, 1.0]))
    # The best-scoring prediction takes its nearest GT (1) even though the next one is closer to it.
    assert assign_predictions(gts, [near_second_too, near_second, extra], points) == {1: 1, 0: 0}
    assert assign_predictions(gts, [], points) == {}


# ----------------------------------------------------------------------------------------------------------
# Evaluation on a fabricated dataset


def test_perfect_predictions_give_auc_100_and_ar_1(dataset) -> None:
    result = evaluate_predictions(
        dataset.records, dataset.models, perfect_predictions(dataset), EvaluationConfig(),
        load_depth=load_depth_mm, renderer_factory=PainterRenderer, bop_targets=dataset.bop_targets,
    )  # fmt: skip
    instance_count = sum(len(r.instances) for r in dataset.records)
    assert len(result.instances) == instance_count == 9
    for summary in (result.auc_adds, result.auc_add_s):
        assert summary.mean == pytest.approx(100.0) and summary.pooled == pytest.approx(100.0)
        assert set(summary.per_object) == {1, 2, 3}
    assert result.bop.ar_mssd == pytest.approx(1.0) and result.bop.ar_mspd == pytest.approx(1.0)
    assert result.bop.ar_vsd == pytest.approx(1.0) and result.bop.ar == pytest.approx(1.0)
    assert result.bop.target_count == sum(t.inst_count for t in dataset.bop_targets)


def test_a_missed_instance_counts_as_failure(dataset) -> None:
    predictions = perfect_predictions(dataset)
    missed = predictions.pop(0)
    result = evaluate_predictions(
        dataset.records, dataset.models, predictions, EvaluationConfig(bop=True, vsd=False)
    )
    counts = {obj: sum(i.obj_id == obj for i in result.instances) for obj in (1, 2, 3)}
    total = sum(counts.values())
    for obj, n in counts.items():
        expected = 100.0 * (n - 1) / n if obj == missed.obj_id else 100.0
        assert result.auc_adds.per_object[obj] == pytest.approx(expected)
    assert result.auc_adds.pooled == pytest.approx(100.0 * (total - 1) / total)
    assert result.auc_adds.mean == pytest.approx(np.mean([result.auc_adds.per_object[o] for o in counts]))
    assert result.bop.ar_vsd is None and result.bop.ar is None
    valid = sum(t.inst_count for t in dataset.bop_targets)
    assert result.bop.ar_mssd == pytest.approx((valid - 1) / valid)


def test_known_translation_offsets_give_the_vocap_auc(dataset) -> None:
    predictions = []
    offsets = {}
    for index, p in enumerate(perfect_predictions(dataset)):
        shift = 0.004 * (index + 1) if index != 4 else 0.15  # one instance beyond the 0.1 m cap
        offsets[(p.scene_id, p.im_id, p.obj_id)] = shift
        predictions.append(Prediction(p.scene_id, p.im_id, p.obj_id, p.score, p.R, p.t_m + [shift, 0, 0]))
    config = EvaluationConfig(symmetric_obj_ids=frozenset(), bop=False)
    result = evaluate_predictions(dataset.records, dataset.models, predictions, config)
    for inst in result.instances:  # a pure translation moves every point by the same vector
        assert inst.add_m == pytest.approx(offsets[(inst.scene_id, inst.im_id, inst.obj_id)], abs=1e-12)
        assert inst.adds_m <= inst.add_m + 1e-12
    for obj in (1, 2, 3):
        dists = [i.add_m for i in result.instances if i.obj_id == obj]
        assert result.auc_add_s.per_object[obj] == pytest.approx(vocap_closed_form(dists), abs=1e-9)
    pooled = vocap_closed_form([i.add_m for i in result.instances])
    assert result.auc_add_s.pooled == pytest.approx(pooled, abs=1e-9)
    # ADD(-S) with every object symmetric equals ADD-S.
    config = EvaluationConfig(symmetric_obj_ids=frozenset({1, 2, 3}), bop=False)
    symmetric = evaluate_predictions(dataset.records, dataset.models, predictions, config)
    assert symmetric.auc_add_s.per_object == symmetric.auc_adds.per_object


def test_targets_restrict_the_evaluated_instances(dataset) -> None:
    first = dataset.records[0]
    targets = [type(dataset.bop_targets[0])(first.scene_id, first.im_id, first.instances[0].obj_id, 1)]
    result = evaluate_predictions(
        dataset.records, dataset.models, [], EvaluationConfig(bop=False), targets=targets
    )
    assert len(result.instances) == 1 and result.auc_adds.pooled == 0.0


# ----------------------------------------------------------------------------------------------------------
# The command


def run_eval(argv: list[str]) -> int:
    """`tinypose eval ...` through this module's own sub-parser, with tinypose.main's error handling."""
    import argparse

    from model.errors import TinyPoseError

    parser = argparse.ArgumentParser(prog="tinypose")
    command.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except TinyPoseError as err:
        print(f"tinypose {args.command}: error: {err}", file=sys.stderr)
        return 2


def test_eval_command_json_schema_and_report(dataset, tmp_path: Path) -> None:
    csv_path = write_results(tmp_path / "perfect_toy-test.csv", perfect_predictions(dataset))
    out = tmp_path / "metrics.json"
    report = tmp_path / "report"
    argv = ["eval", "--results", str(csv_path), "--data", str(dataset.dataset.root), "--split", "test",
            "--json", str(out), "--report", str(report), "--no-vsd", "--draw", "2"]  # fmt: skip
    assert run_eval(argv) == 0
    summary = json.loads(out.read_text())
    assert set(summary) == {"auc_adds", "auc_add_s", "bop"}
    for key in ("auc_adds", "auc_add_s"):
        assert set(summary[key]) == {"mean", "pooled", "per_object"}
        assert summary[key]["per_object"] == {"1": 100.0, "2": 100.0, "3": 100.0}
        assert summary[key]["mean"] == pytest.approx(100.0)
    assert set(summary["bop"]) == {"ar", "ar_vsd", "ar_mssd", "ar_mspd"}
    assert summary["bop"]["ar_mssd"] == pytest.approx(1.0) and summary["bop"]["ar"] is None
    for name in ("table.md", "table.csv", "curves.png", "metrics.json"):
        assert (report / name).is_file()
    assert len(list((report / "images").glob("*.png"))) == 2
    assert "obj_000001" in (report / "table.md").read_text()


def test_eval_command_reports_a_malformed_csv_in_one_line(dataset, tmp_path: Path, capsys) -> None:
    path = tmp_path / "broken_toy-test.csv"
    path.write_text(f"{HEADER}\n1,0,1,0.5,1 0 0,0 0 500,0.1\n")
    argv = ["eval", "--results", str(path), "--data", str(dataset.dataset.root), "--split", "test"]
    assert run_eval(argv) == 2
    message = capsys.readouterr().err.strip()
    assert "broken_toy-test.csv" in message and "line 2" in message and "\n" not in message


def test_eval_command_ema_needs_a_checkpoint(tmp_path: Path, capsys) -> None:
    """`--ema` with an engine is refused in one line before any data is read (the data path is not there)."""
    engine, missing = tmp_path / "x.onnx", tmp_path / "none"
    argv = ["eval", "--onnx", str(engine), "--ema", "--data", str(missing), "--split", "t"]
    assert run_eval(argv) == 2
    message = capsys.readouterr().err.strip()
    assert "--ema" in message and "--weights" in message and "\n" not in message


def test_symmetric_flag() -> None:
    assert command.parse_symmetric("13, 16,19") == frozenset({13, 16, 19})
    assert command.parse_symmetric("models") is None


# ----------------------------------------------------------------------------------------------------------
# Predictors: checkpoint (torch) and exported engine (onnxruntime) on the same images


@pytest.mark.slow
def test_torch_and_onnx_predictors_agree_and_validate(tmp_path: Path) -> None:
    import torch

    from model.checkpoint import save_checkpoint
    from model.config import ModelConfig
    from model.errors import CheckpointError
    from model.export import export_onnx
    from model.tinydetr_pose import build_model
    from training.evaluation import predictors

    make_bop_dataset(tmp_path / "toy", split="test", images_per_scene=2, separated=True)
    data = load_evaluation_data(tmp_path / "toy", "test")
    config = ModelConfig(
        input_height=128, input_width=128, num_classes=3, class_names=("a", "b", "c"), num_queries=30,
        group_detr=1, num_select=10,
    )  # fmt: skip
    torch.manual_seed(0)
    network = build_model(config).eval()
    weights = save_checkpoint(tmp_path / "w.pt", network, config, {"obj_ids": [1, 2, 3]})
    engine = export_onnx(network, tmp_path / "m.onnx")

    from_torch = predictors.predict_records(predictors.TorchPredictor(weights), data.records)
    from_onnx = predictors.predict_records(predictors.OnnxPredictor(engine, [1, 2, 3]), data.records)
    assert len(from_torch) == len(from_onnx) == 10 * len(data.records)
    for a, b in zip(from_torch, from_onnx, strict=True):
        assert (a.scene_id, a.im_id, a.obj_id) == (b.scene_id, b.im_id, b.obj_id) and a.obj_id in (1, 2, 3)
        assert a.score == pytest.approx(b.score, abs=1e-4)
        np.testing.assert_allclose(a.R, b.R, atol=1e-4)
        np.testing.assert_allclose(a.t_m, b.t_m, atol=1e-4)
        np.testing.assert_allclose(a.R @ a.R.T, np.eye(3), atol=1e-5)

    scores = command.validate_onnx_against_torch(engine, weights, tmp_path / "toy", "test")
    assert scores["drop"] == pytest.approx(scores["torch"] - scores["onnx"]) and abs(scores["drop"]) <= 0.5
    with pytest.raises(CheckpointError, match="below PyTorch"):
        command.validate_onnx_against_torch(engine, weights, tmp_path / "toy", "test", max_drop=-1.0)


@pytest.mark.slow
def test_export_validate_command_scores_engine_and_checkpoint(tmp_path: Path, capsys) -> None:
    import torch

    import tinypose
    from model.checkpoint import save_checkpoint
    from model.config import ModelConfig
    from model.tinydetr_pose import build_model

    make_bop_dataset(tmp_path / "toy", split="test", images_per_scene=2, separated=True)
    config = ModelConfig(
        input_height=128, input_width=128, num_classes=3, class_names=("a", "b", "c"), num_queries=30,
        group_detr=1, num_select=10,
    )  # fmt: skip
    torch.manual_seed(0)
    weights = save_checkpoint(tmp_path / "w.pt", build_model(config).eval(), config, {"obj_ids": [1, 2, 3]})
    argv = ["export", "--weights", str(weights), "--output", str(tmp_path / "m.onnx"), "--validate"]
    assert tinypose.main([*argv, str(tmp_path / "toy")]) == 0
    out = capsys.readouterr().out
    assert "wrote" in out and f"validated on {tmp_path / 'toy'}/test: ADD-S AUC torch" in out
    assert tinypose.main([*argv, str(tmp_path / "toy"), "--max-auc-drop", "-1"]) == 2
    assert "below PyTorch" in capsys.readouterr().err


def test_reads_bop_toolkits_sample_result_file(bop19_result_csv: Path) -> None:
    csv_path = bop19_result_csv  # a real BOP19 result file (CNOS + FastSAM + MegaPose on YCB-V)
    predictions = read_results(csv_path)
    assert len(predictions) == 4914
    first = predictions[0]
    assert (first.scene_id, first.im_id, first.obj_id, first.score) == (59, 1034, 18, 1.0)
    np.testing.assert_allclose(first.t_m, [-0.13480609130859375, 0.10062644958496094, 0.7923268432617188])
    assert parse_result_filename(csv_path).dataset == "ycbv"


# ----------------------------------------------------------------------------------------------------------
# Error budget: which head limits the accuracy


def _rotation_about_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_error_budget_isolates_each_head(dataset) -> None:
    from training.evaluation.error_budget import error_budget, format_error_budget

    predictions = [
        # depth 8 % too far along the true ray, and rotated 0.4 rad about the camera's z axis
        Prediction(p.scene_id, p.im_id, p.obj_id, p.score, _rotation_about_z(0.4) @ p.R, p.t_m * 1.08)
        for p in perfect_predictions(dataset)
    ]
    config = EvaluationConfig(bop=False)
    result = evaluate_predictions(dataset.records, dataset.models, predictions, config)
    budget = error_budget(dataset.records, dataset.models, result, config)
    auc = budget.auc_adds_mean
    assert auc["as predicted"] == pytest.approx(result.auc_adds.mean)
    assert auc["true translation"] > auc["as predicted"] and auc["true rotation"] > auc["as predicted"]
    # The centre is already on the true ray: its oracle changes nothing, the depth oracle equals the
    # translation oracle, and with both translation and rotation true nothing is left.
    assert auc["true centre"] == pytest.approx(auc["as predicted"])
    assert auc["true depth"] == pytest.approx(auc["true translation"])
    assert budget.median_relative_depth_error == pytest.approx(0.08)
    assert budget.depth_bias == pytest.approx(0.08) and budget.depth_slope == pytest.approx(1.0)
    assert budget.median_lateral_error_m == pytest.approx(0.0, abs=1e-12)
    assert budget.misses == 0 and budget.instances == len(result.instances)
    assert "true depth" in format_error_budget(budget)


def test_error_budget_measures_depth_regressing_to_the_mean(dataset) -> None:
    from training.evaluation.error_budget import error_budget

    perfect = perfect_predictions(dataset)
    typical = float(np.exp(np.mean([np.log(p.t_m[2]) for p in perfect])))
    # Each depth halfway (in log) between the truth and one typical depth: near objects too far, far ones
    # too near, no bias at the typical depth; the slope of log t_z on the true log t_z is then 0.5.
    predictions = [
        Prediction(p.scene_id, p.im_id, p.obj_id, p.score, p.R, p.t_m * np.sqrt(typical / p.t_m[2]))
        for p in perfect
    ]
    assert len({round(float(p.t_m[2]), 6) for p in perfect}) > 1, "the fixture needs several depths"
    config = EvaluationConfig(bop=False)
    result = evaluate_predictions(dataset.records, dataset.models, predictions, config)
    budget = error_budget(dataset.records, dataset.models, result, config)
    assert budget.depth_slope == pytest.approx(0.5)
    assert budget.median_lateral_error_m == pytest.approx(0.0, abs=1e-12)


def test_error_budget_splits_the_depth_error_by_visibility(dataset) -> None:
    from training.evaluation.error_budget import error_budget, format_error_budget

    perfect = perfect_predictions(dataset)
    occluded = {(p.scene_id, p.im_id, p.obj_id) for p in perfect[::2]}  # these become 25 % visible
    predictions = [  # the occluded ones 20 % too far along their true ray, the rest exact
        replace(p, t_m=p.t_m * 1.2) if (p.scene_id, p.im_id, p.obj_id) in occluded else p for p in perfect
    ]
    config = EvaluationConfig(bop=False)
    result = evaluate_predictions(dataset.records, dataset.models, predictions, config)
    instances = [
        replace(inst, visib_fract=0.25 if (inst.scene_id, inst.im_id, inst.obj_id) in occluded else 1.0)
        for inst in result.instances
    ]
    budget = error_budget(dataset.records, dataset.models, replace(result, instances=instances), config)
    low, full = budget.by_visibility  # the empty middle strata are left out
    assert (low.low, low.high, low.instances, low.misses) == (0.0, 0.3, len(occluded), 0)
    assert (full.low, full.high, full.instances) == (0.9, 1.0, len(perfect) - len(occluded))
    assert low.median_relative_depth_error == pytest.approx(0.2) and low.depth_slope == pytest.approx(1.0)
    assert full.median_relative_depth_error == pytest.approx(0.0, abs=1e-12)
    assert full.auc_adds_pooled == pytest.approx(100.0) and low.auc_adds_pooled < 100.0
    assert low.auc_adds_pooled_true_depth == pytest.approx(100.0)  # the error was depth alone
    assert "[0.9, 1.0]" in format_error_budget(budget)


def test_error_budget_keeps_misses_as_misses(dataset) -> None:
    from training.evaluation.error_budget import ORACLES, error_budget

    predictions = perfect_predictions(dataset)
    predictions.pop(0)
    config = EvaluationConfig(bop=False)
    result = evaluate_predictions(dataset.records, dataset.models, predictions, config)
    budget = error_budget(dataset.records, dataset.models, result, config)
    assert budget.misses == 1
    assert list(budget.auc_adds_mean.values()) == [pytest.approx(result.auc_adds.mean)] * (1 + len(ORACLES))
    assert result.auc_adds.mean < 100.0


def test_eval_command_error_budget_flag(dataset, tmp_path: Path, capsys) -> None:
    csv_path = write_results(tmp_path / "perfect_toy-test.csv", perfect_predictions(dataset))
    out = tmp_path / "metrics.json"
    argv = ["eval", "--results", str(csv_path), "--data", str(dataset.dataset.root), "--split", "test",
            "--json", str(out), "--no-bop", "--error-budget"]  # fmt: skip
    assert run_eval(argv) == 0
    budget = json.loads(out.read_text())["error_budget"]
    assert budget["auc_adds_mean"] == {name: pytest.approx(100.0) for name in budget["auc_adds_mean"]}
    assert "true rotation" in capsys.readouterr().out
