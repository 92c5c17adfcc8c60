"""Scoring the service's answers as a user sees them: precision, recall, the per-instance report, the
choice of the threshold to serve, and the duplicate suppression applied after serving."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from training.evaluation.served import (
    ServedAnswers,
    ServedDetection,
    ThresholdPoint,
    box_iou,
    choose_threshold,
    error_breakdown,
    load_served_engine,
    score_answers,
    serve_records,
    threshold_sweep,
    without_duplicates,
    xywh_to_xyxy,
)

ROOT = Path(__file__).resolve().parents[1]


def _instance(obj_id: int, box: tuple[int, int, int, int], z: float = 1.0):
    return SimpleNamespace(
        obj_id=obj_id, bbox_visib=box, visib_fract=1.0, R=np.eye(3), t_m=np.array([0, 0, z])
    )


def _detection(
    obj_id: int, score: float, box: tuple[float, float, float, float], z: float = 1.0, x: float = 0.0
):
    """A detection of object `obj_id` (class obj_id - 1, as the engines of these tests know objects 1, 2)."""
    return ServedDetection(obj_id - 1, obj_id, score, np.array(box, float), np.eye(3), np.array([x, 0.0, z]))


MODELS = {
    1: SimpleNamespace(points_m=np.array([[0.05, 0, 0], [-0.05, 0, 0]]), diameter_m=0.1),
    2: SimpleNamespace(points_m=np.array([[0, 0.05, 0], [0, -0.05, 0]]), diameter_m=0.1),
}
RECORDS = [
    SimpleNamespace(
        scene_id=0, im_id=0, instances=[_instance(1, (10, 10, 39, 39)), _instance(2, (100, 10, 39, 19))]
    ),
    SimpleNamespace(
        scene_id=0, im_id=1, instances=[_instance(1, (50, 50, 19, 19)), _instance(3, (0, 0, 9, 9))]
    ),
]


def test_box_helpers() -> None:
    assert box_iou(np.array([0, 0, 10, 10.0]), np.array([5, 0, 15, 10.0])) == pytest.approx(1 / 3)
    np.testing.assert_array_equal(xywh_to_xyxy((10, 20, 9, 4)), [10, 20, 20, 25])  # BOP's w = xmax - xmin


def test_precision_recall_and_the_per_instance_report() -> None:
    answers = [
        [
            _detection(1, 0.9, (10, 10, 50, 50)),  # right
            _detection(1, 0.8, (12, 10, 50, 50)),  # duplicate of the same object: a false positive
            _detection(2, 0.3, (100, 10, 140, 30), z=1.02),  # right, low score
        ],
        [_detection(2, 0.7, (50, 50, 70, 70))],  # wrong class at object 1's place
    ]
    served = ServedAnswers(answers, obj_ids=(1, 2), default_threshold=0.5)  # object 3 is not the engine's
    scores = score_answers(RECORDS, MODELS, served)  # at 0.5: 3 detections, 1 right; 3 known instances
    assert (scores.detections, scores.true_positives, scores.instances) == (3, 1, 3)
    assert scores.precision == pytest.approx(1 / 3) and scores.recall == pytest.approx(1 / 3)
    low = score_answers(RECORDS, MODELS, served, threshold=0.2)
    assert low.true_positives == 2 and low.recall == pytest.approx(2 / 3)
    by_object = {(r.im_id, r.obj_id): r for r in scores.per_instance}
    assert set(by_object) == {(0, 1), (0, 2), (1, 1)}
    assert by_object[(0, 1)].found and by_object[(0, 1)].score == 0.9
    assert by_object[(0, 2)].score == 0.3 and by_object[(0, 2)].adds_m == pytest.approx(0.02)
    assert by_object[(0, 2)].adds_over_diameter == pytest.approx(0.2)
    assert by_object[(1, 1)].score is None and not by_object[(1, 1)].found  # no detection of that object


def test_the_wrong_detections_and_the_misses_are_sorted_by_cause() -> None:
    mostly_hidden = SimpleNamespace(
        obj_id=1, bbox_visib=(50, 50, 19, 19), visib_fract=0.3, R=np.eye(3), t_m=np.array([0, 0, 1.0])
    )
    unknown = _instance(3, (0, 0, 9, 9))  # annotated, but not one of the engine's objects
    records = [RECORDS[0], SimpleNamespace(scene_id=0, im_id=1, instances=[mostly_hidden, unknown])]
    answers = [
        [
            _detection(1, 0.9, (10, 10, 50, 50)),  # right
            _detection(1, 0.8, (12, 10, 50, 50)),  # the same object again
            _detection(1, 0.7, (10, 10, 30, 30)),  # its object with a poor box (IoU 0.25)
            _detection(1, 0.6, (100, 10, 140, 30)),  # object 2's box under object 1's label
            _detection(2, 0.6, (300, 300, 340, 340)),  # on nothing annotated
            _detection(2, 0.3, (100, 10, 140, 30)),  # object 2's right box, under the threshold
        ],
        [
            _detection(2, 0.7, (60, 50, 80, 70)),  # a third of the hidden object 1 (IoU 0.33)
            _detection(1, 0.6, (0, 0, 10, 10)),  # on object 3, which the engine does not know
        ],
    ]
    served = ServedAnswers(answers, obj_ids=(1, 2), default_threshold=0.5)
    errors = error_breakdown(records, served)
    assert errors.wrong == {
        "repeat": 1, "poor_box": 1, "wrong_object": 1, "unknown_object": 1, "part_of_another": 1,
        "background": 1,
    }  # fmt: skip
    assert (errors.misses, errors.missed_under_threshold, errors.missed_mostly_visible) == (2, 1, 1)
    scores = score_answers(records, MODELS, served)  # the same count of what is wrong and what is missed
    assert sum(errors.wrong.values()) == scores.detections - scores.true_positives
    assert errors.misses == scores.instances - scores.true_positives
    assert "6 wrong detections" in errors.format() and "unknown object 1" in errors.format()
    assert "2 misses" in errors.format()
    low = error_breakdown(records, served, threshold=0.2)  # object 2 is found at 0.2
    assert (low.misses, low.missed_under_threshold) == (1, 0)


def test_the_threshold_to_serve() -> None:
    sweep = [ThresholdPoint(0.1, 0.6, 0.95), ThresholdPoint(0.3, 0.92, 0.85), ThresholdPoint(0.5, 0.97, 0.6),
             ThresholdPoint(0.9, 1.0, 0.0)]  # fmt: skip
    assert choose_threshold(sweep).threshold == 0.3  # the best F1: 0.88 at 0.3, against 0.74 at 0.1
    assert choose_threshold(sweep[:1] + sweep[2:]).threshold == 0.5  # 0.741 at 0.5 against 0.735 at 0.1
    assert choose_threshold(sweep, min_precision=0.95).threshold == 0.5  # highest recall at precision >= 0.95
    # A near-tie (F1 0.8255 at 0.25, 0.8249 at 0.3) goes to the higher threshold, unless no tie is allowed.
    ties = [ThresholdPoint(0.25, 0.798, 0.855), ThresholdPoint(0.3, 0.847, 0.804),
            ThresholdPoint(0.4, 0.9, 0.72)]  # fmt: skip
    assert choose_threshold(ties).threshold == 0.3
    assert choose_threshold(ties, f1_tie=0.0).threshold == 0.25
    weak = [ThresholdPoint(0.1, 0.002, 0.5), ThresholdPoint(0.9, 1.0, 0.0)]  # F1 0.004 and 0: not empty
    assert choose_threshold(weak).threshold == 0.1
    # None qualifies (the empty answer at 0.9 does not count): the best F1 again.
    assert choose_threshold(sweep, min_precision=0.99).threshold == 0.3
    served = ServedAnswers([[_detection(1, 0.9, (10, 10, 50, 50))], []], (1, 2), 0.5)
    points = threshold_sweep(RECORDS, served, thresholds=(0.5, 0.95))
    assert [(p.precision, p.recall) for p in points] == [(1.0, pytest.approx(1 / 3)), (1.0, 0.0)]
    fine = threshold_sweep(RECORDS, served)  # by default 0.05 to 0.95 in steps of 0.01
    assert len(fine) == 91 and [p.threshold for p in fine[:2] + fine[-1:]] == [0.05, 0.06, 0.95]
    at_half = next(p for p in fine if p.threshold == 0.5)
    full = score_answers(RECORDS, MODELS, served, 0.5)  # the served figures at one threshold, counted alike
    assert (at_half.precision, at_half.recall) == (full.precision, full.recall)


def test_duplicates_are_suppressed_after_serving_by_the_service_rule() -> None:
    answer = [
        _detection(1, 0.9, (10, 10, 50, 50)),
        _detection(1, 0.8, (12, 10, 52, 50), x=0.5),  # box IoU 0.9 with the first: a duplicate
        _detection(1, 0.7, (100, 100, 140, 140), x=0.01),  # its centre 1 cm from the first's: a duplicate
        _detection(2, 0.6, (10, 10, 50, 50)),  # another class at the same place stays
        _detection(1, 0.5, (200, 200, 240, 240), x=0.5),  # elsewhere, stays
    ]
    served = ServedAnswers([answer, []], obj_ids=(1, 2), default_threshold=0.5, diameters_m=(0.1, 0.1))
    kept = without_duplicates(served)
    assert [d.score for d in kept.answers[0]] == [0.9, 0.6, 0.5] and kept.answers[1] == []
    no_diameters = without_duplicates(ServedAnswers([answer], (1, 2), 0.5))  # the box rule alone
    assert [d.score for d in no_diameters.answers[0]] == [0.9, 0.7, 0.6, 0.5]


def test_suppressing_after_serving_gives_the_served_answer_exactly() -> None:
    """One engine pass serves both figures of the evaluation: the bundled engine on the sample frame (and on
    it under another camera) served without suppression, then suppressed, equals the served default."""
    pytest.importorskip("onnxruntime")
    K = np.asarray(json.loads((ROOT / "examples" / "sample_frame.json").read_text())["K"])
    image = ROOT / "examples" / "sample_frame.jpg"
    records = [
        SimpleNamespace(rgb_path=image, K=K),
        SimpleNamespace(rgb_path=image, K=K * [[1.3], [1.3], [1]]),
    ]
    local = load_served_engine(ROOT / "model" / "weights" / "tinydetr_pose_synth_ycbv.onnx")
    raw = serve_records(local, records, suppress_duplicates=False)
    served = serve_records(local, records)
    after = without_duplicates(raw)
    for unsuppressed, expected, got in zip(raw.answers, served.answers, after.answers, strict=True):
        assert len(unsuppressed) > len(expected) > 0  # there were duplicates to drop
        assert len(got) == len(expected)
        for a, b in zip(got, expected, strict=True):
            assert (a.class_id, a.obj_id, a.score) == (b.class_id, b.obj_id, b.score)
            for name in ("box_xyxy", "R", "t_m"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
