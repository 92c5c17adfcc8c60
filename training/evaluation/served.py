"""What a user of the service gets: the served answer of each image, scored as detections and as poses.

The pose metrics (`evaluate.py`) score every (query, class) pair the network ranks, as the AUC protocol
wants. A user sees something else: the service's answer at its default options, one detection per object,
above a score threshold. This module runs exactly that pipeline (`service.pipeline.LocalPredictor` on the
JPEG/PNG bytes) and reports
- precision and recall of the answer's detections at the served threshold (a detection is right when its
  box overlaps a not yet matched instance of the same object with IoU >= 0.5; greedy in score order), and
- per ground-truth instance: its best detection at any score (same object, largest IoU), that detection's
  score, IoU and ADD-S, also as a fraction of the object's diameter.
The answers are served once at threshold 0 and thresholded here: the service's per-query label choice and
its duplicate suppression decide each detection from higher-scoring ones only, so thresholding afterwards
gives exactly the answer served at that threshold. For the same reason the suppression may follow the
engine: `without_duplicates` applies the service's own rule (`service.response.distinct_detections`) to
answers served without it, so one engine pass gives the answer with and without duplicates.
Only objects the engine knows count as ground truth.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from training.evaluation.evaluate import adds_distance

if TYPE_CHECKING:
    from service.pipeline import LocalPredictor

IOU_MATCH = 0.5


@dataclass(frozen=True)
class ServedDetection:
    class_id: int  # the engine's class index
    obj_id: int
    score: float
    box_xyxy: np.ndarray  # original pixels
    R: np.ndarray
    t_m: np.ndarray


@dataclass(frozen=True)
class InstanceReport:
    """One ground-truth instance against the served answer."""

    scene_id: int
    im_id: int
    obj_id: int
    visib_fract: float
    score: float | None  # of its best detection (None: no detection of that object)
    iou: float
    adds_m: float  # inf without a detection
    diameter_m: float

    @property
    def found(self) -> bool:
        return self.score is not None and self.iou >= IOU_MATCH

    @property
    def adds_over_diameter(self) -> float:
        return self.adds_m / self.diameter_m


@dataclass(frozen=True)
class ServedScores:
    precision: float
    recall: float
    detections: int
    true_positives: int
    instances: int
    per_instance: list[InstanceReport]

    def to_dict(self) -> dict[str, Any]:
        return {
            "precision": self.precision,
            "recall": self.recall,
            "detections": self.detections,
            "true_positives": self.true_positives,
            "instances": self.instances,
        }


def box_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two xyxy boxes."""
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = w * h
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def xywh_to_xyxy(box: Sequence[int]) -> np.ndarray:
    """BOP's [x, y, w, h] (w = xmax - xmin) as a continuous xyxy box covering the pixels."""
    x, y, w, h = (float(v) for v in box)
    return np.array([x, y, x + w + 1.0, y + h + 1.0])


@dataclass(frozen=True)
class ServedAnswers:
    """Each record's answer at threshold 0 (detections best first), the engine's objects, its default
    threshold (what a request without score_threshold gets: `tinypose.score_threshold` in the engine
    metadata, else 0.5) and its objects' diameters (metres, per class; None where the engine has none)."""

    answers: list[list[ServedDetection]]
    obj_ids: tuple[int, ...]
    default_threshold: float
    diameters_m: tuple[float, ...] | None = None


def load_served_engine(engine_path: str | Path) -> LocalPredictor:
    """The service's pipeline on an engine, opened once to serve every split of an evaluation."""
    from model.errors import CheckpointError
    from service.engine import load_engine
    from service.pipeline import LocalPredictor

    local = LocalPredictor(load_engine(engine_path, ["CPUExecutionProvider"], spin=False))
    if local.engine.metadata.obj_ids is None:
        raise CheckpointError(engine_path, "the engine's metadata names no BOP object ids")
    return local


def serve_records(
    engine: str | Path | LocalPredictor,
    records: Sequence[Any],
    suppress_duplicates: bool = True,
    **options: Any,
) -> ServedAnswers:
    """The service's answer (default options, threshold 0 unless given) for each record's image file,
    through the service's own pipeline on `engine` (an engine file, or one opened by `load_served_engine`);
    `suppress_duplicates=False` turns the duplicate suppression off, other keywords are further
    `service.pipeline.PredictOptions` fields."""
    from service.pipeline import PredictOptions

    local = load_served_engine(engine) if isinstance(engine, str | Path) else engine
    meta = local.engine.metadata
    options = PredictOptions(
        **{"score_threshold": 0.0, "suppress_duplicates": suppress_duplicates, **options}
    )
    answers = []
    for record in records:
        response = local.predict(record.rgb_path.read_bytes(), record.K, options)
        answers.append([
            ServedDetection(int(d.class_id), int(d.obj_id), float(d.score),
                            np.asarray(d.box_xyxy, np.float64), np.asarray(d.rotation, np.float64),
                            np.asarray(d.translation_m))
            for d in response.detections
        ])  # fmt: skip
    return ServedAnswers(answers, tuple(meta.obj_ids), meta.score_threshold, meta.diameters_m)


def without_duplicates(served: ServedAnswers) -> ServedAnswers:
    """The answers as the service's duplicate suppression (at its default rule) leaves them: what
    `serve_records` gives with suppression, from answers it served without, exactly."""
    from service.inputs import DUPLICATE_CENTRE_FRACTION, DUPLICATE_IOU
    from service.response import distinct_detections

    kept = []
    for answer in served.answers:
        if not answer:
            kept.append([])
            continue
        distinct = distinct_detections(
            np.array([d.class_id for d in answer]), np.array([d.box_xyxy for d in answer]),
            np.array([d.t_m for d in answer]), served.diameters_m, DUPLICATE_IOU, DUPLICATE_CENTRE_FRACTION,
        )  # fmt: skip
        kept.append([d for d, keep in zip(answer, distinct, strict=True) if keep])
    return dataclasses.replace(served, answers=kept)


def _visible_truth(record: Any) -> list[tuple[Any, np.ndarray]]:
    """The record's instances with a visible box, each with that box as xyxy."""
    return [(i, xywh_to_xyxy(i.bbox_visib)) for i in record.instances if i.bbox_visib[2] >= 0]


def _known_truth(record: Any, known: set[int]) -> list[tuple[Any, np.ndarray]]:
    """The record's instances of the engine's objects with a visible box, each with that box as xyxy."""
    return [(i, box) for i, box in _visible_truth(record) if i.obj_id in known]


def _match_image(
    truth: Sequence[tuple[Any, np.ndarray]], kept: Sequence[ServedDetection]
) -> tuple[set[int], list[ServedDetection]]:
    """Greedy matching in score order: the indices of the matched instances, and the detections that
    matched none (each takes the not yet matched instance of its object it overlaps most, IoU >= 0.5)."""
    matched: set[int] = set()
    wrong = []
    for det in sorted(kept, key=lambda d: -d.score):
        candidates = [
            (box_iou(det.box_xyxy, box), k)
            for k, (inst, box) in enumerate(truth)
            if inst.obj_id == det.obj_id and k not in matched
        ]
        best = max(candidates, default=(0.0, -1))
        if best[0] >= IOU_MATCH:
            matched.add(best[1])
        else:
            wrong.append(det)
    return matched, wrong


def _count_matches(records: Sequence[Any], served: ServedAnswers, threshold: float) -> tuple[int, int, int]:
    """Right detections, detections and instances of the answers kept at `threshold`."""
    known = set(served.obj_ids)
    true_positives = detections = instances = 0
    for record, answer in zip(records, served.answers, strict=True):
        truth = _known_truth(record, known)
        instances += len(truth)
        kept = [d for d in answer if d.score >= threshold]
        detections += len(kept)
        matched, _ = _match_image(truth, kept)
        true_positives += len(matched)
    return true_positives, detections, instances


def _precision_recall(true_positives: int, detections: int, instances: int) -> tuple[float, float]:
    """Precision and recall; 1.0 for an empty answer or a split without instances."""
    precision = true_positives / detections if detections else 1.0
    return precision, true_positives / instances if instances else 1.0


def score_answers(
    records: Sequence[Any], models: dict[int, Any], served: ServedAnswers, threshold: float | None = None
) -> ServedScores:
    """Precision and recall at `threshold` (default: the served one) with IoU >= 0.5 against the visible
    box, and the per-instance report (best detection at any score)."""
    threshold = served.default_threshold if threshold is None else threshold
    true_positives, detections, instances = _count_matches(records, served, threshold)
    known = set(served.obj_ids)
    per_instance = []
    for record, answer in zip(records, served.answers, strict=True):
        for inst, box in _known_truth(record, known):
            model = models[inst.obj_id]
            mine = [(box_iou(d.box_xyxy, box), d) for d in answer if d.obj_id == inst.obj_id]
            iou, det = max(mine, key=lambda p: (p[0], p[1].score), default=(0.0, None))
            adds = (
                float("inf")
                if det is None
                else adds_distance(model.points_m, det.R, det.t_m, inst.R, inst.t_m)
            )
            per_instance.append(
                InstanceReport(record.scene_id, record.im_id, inst.obj_id, float(inst.visib_fract),
                               None if det is None else det.score, iou, adds, float(model.diameter_m))
            )  # fmt: skip
    precision, recall = _precision_recall(true_positives, detections, instances)
    return ServedScores(
        precision=precision,
        recall=recall,
        detections=detections,
        true_positives=true_positives,
        instances=instances,
        per_instance=per_instance,
    )


def format_instances(reports: Sequence[InstanceReport], names: dict[int, str]) -> str:
    """A table, one ground-truth instance a row."""
    lines = [
        f"{'image':>12}  {'object':<24} {'visible':>7} {'score':>6} {'IoU':>5} {'ADD-S mm':>9} "
        f"{'of diam.':>8}",
    ]
    for r in reports:
        score = "-" if r.score is None else f"{r.score:.3f}"
        adds = "-" if not np.isfinite(r.adds_m) else f"{r.adds_m * 1000:.1f}"
        frac = "-" if not np.isfinite(r.adds_m) else f"{r.adds_over_diameter:.1%}"
        lines.append(
            f"{r.scene_id:6d}/{r.im_id:<5d}  {names.get(r.obj_id, str(r.obj_id)):<24} {r.visib_fract:7.2f} "
            f"{score:>6} {r.iou:5.2f} {adds:>9} {frac:>8}"
        )
    return "\n".join(lines)


@dataclass(frozen=True)
class ThresholdPoint:
    threshold: float
    precision: float
    recall: float


# The thresholds a calibration tries: 0.05 to 0.95 in steps of 0.01. On the engines' precision-recall
# curves one step of 0.05 moves recall by 3-5 points, so a coarser grid, not the model, would decide the
# operating point.
CALIBRATION_THRESHOLDS = tuple(round(0.01 * k, 2) for k in range(5, 96))


def threshold_sweep(
    records: Sequence[Any],
    served: ServedAnswers,
    thresholds: Sequence[float] = CALIBRATION_THRESHOLDS,
) -> list[ThresholdPoint]:
    """Precision and recall of the served answer at each threshold (answers served once at 0)."""
    out = []
    for threshold in thresholds:
        precision, recall = _precision_recall(*_count_matches(records, served, threshold))
        out.append(ThresholdPoint(float(threshold), precision, recall))
    return out


# F1 differences this small are noise on a validation split of a few hundred instances (one detection
# more or less moves F1 by about 0.002); among such near-ties the threshold to serve is the highest, the
# answer with fewer wrong detections.
F1_TIE = 0.005


def _f1(point: ThresholdPoint) -> float:
    return 2 * point.precision * point.recall / max(point.precision + point.recall, 1e-9)


def choose_threshold(
    sweep: Sequence[ThresholdPoint], min_precision: float | None = None, f1_tie: float = F1_TIE
) -> ThresholdPoint:
    """The threshold to serve by default: the best F1 (a person wants the objects that are there and few
    others), the highest threshold among those within `f1_tie` of it; or with `min_precision` the highest
    recall among the thresholds that reach it (the lowest such threshold on ties; an empty answer does not
    count), falling back to the best F1. Calibrate on a validation split, not on the test."""
    if min_precision is not None:
        good = [p for p in sweep if p.precision >= min_precision and p.recall > 0]
        if good:
            return max(good, key=lambda p: (p.recall, -p.threshold))
    best = max(sweep, key=lambda p: (_f1(p), -p.threshold))
    near = [p for p in sweep if _f1(p) >= _f1(best) - f1_tie and p.recall > 0]  # never the empty answer
    return max(near, key=lambda p: p.threshold, default=best)


# What a wrong detection is, first match wins: it repeats an instance of its object that a higher-scoring
# detection already answered (box IoU >= 0.5), lies on one of its object's instances with a poor box (IoU
# >= 0.1), lies on an instance of another object the engine knows (IoU >= 0.5: the wrong label), on an
# annotated object the engine does not know (IoU >= 0.5: a BOP split annotates every object of its dataset,
# e.g. YCB-V's banana for an engine of six YCB objects), on part of another known object (IoU >= 0.1), or on
# none of the annotated instances (background, or one of the unannotated distractors of a synthetic split).
WRONG_KINDS = ("repeat", "poor_box", "wrong_object", "unknown_object", "part_of_another", "background")
TOUCH_IOU = 0.1
# Misses by visibility (BOP's visib_fract): mostly hidden objects are the hard ones.
VISIBLE_FRACTION = 0.5


@dataclass(frozen=True)
class ServedErrors:
    """Why the served answer at one threshold falls short: its wrong detections by kind (`WRONG_KINDS`) and
    its misses, split into those whose object the answer holds with the right box under the threshold
    (a score problem) and those it has no right box for (a detection problem), and by visibility."""

    threshold: float
    wrong: dict[str, int]
    misses: int
    missed_under_threshold: int
    missed_mostly_visible: int  # visib_fract >= VISIBLE_FRACTION

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def format(self) -> str:
        kinds = ", ".join(f"{kind.replace('_', ' ')} {n}" for kind, n in self.wrong.items())
        return (
            f"at score >= {self.threshold:g}: {sum(self.wrong.values())} wrong detections ({kinds}); "
            f"{self.misses} misses ({self.missed_under_threshold} with the right box under the threshold, "
            f"{self.missed_mostly_visible} of objects at least {VISIBLE_FRACTION:.0%} visible)"
        )


def error_breakdown(
    records: Sequence[Any], served: ServedAnswers, threshold: float | None = None
) -> ServedErrors:
    """Sort the wrong detections and the misses of the served answer at `threshold` (default: the served
    one) as `score_answers` counts them, so that a precision or recall short of its goal says what to
    fix: the threshold, the duplicate suppression, the boxes, the labels or the detector."""
    threshold = served.default_threshold if threshold is None else threshold
    known = set(served.obj_ids)
    wrong = dict.fromkeys(WRONG_KINDS, 0)
    misses = under_threshold = mostly_visible = 0
    for record, answer in zip(records, served.answers, strict=True):
        truth = _known_truth(record, known)
        unknown = [box for i, box in _visible_truth(record) if i.obj_id not in known]
        matched, unmatched = _match_image(truth, [d for d in answer if d.score >= threshold])
        for det in unmatched:
            wrong[_wrong_kind(det, truth, matched, unknown)] += 1
        for k, (inst, box) in enumerate(truth):
            if k in matched:
                continue
            misses += 1
            mostly_visible += float(inst.visib_fract) >= VISIBLE_FRACTION
            under_threshold += any(
                d.obj_id == inst.obj_id and d.score < threshold and box_iou(d.box_xyxy, box) >= IOU_MATCH
                for d in answer
            )
    return ServedErrors(threshold, wrong, misses, under_threshold, mostly_visible)


def _wrong_kind(
    det: ServedDetection,
    truth: Sequence[tuple[Any, np.ndarray]],
    matched: set[int],
    unknown: Sequence[np.ndarray],
) -> str:
    own = [(box_iou(det.box_xyxy, b), k) for k, (inst, b) in enumerate(truth) if inst.obj_id == det.obj_id]
    if any(iou >= IOU_MATCH and k in matched for iou, k in own):
        return "repeat"
    if any(iou >= TOUCH_IOU for iou, _ in own):
        return "poor_box"
    other = max((box_iou(det.box_xyxy, box) for inst, box in truth if inst.obj_id != det.obj_id), default=0.0)
    if other >= IOU_MATCH:
        return "wrong_object"
    if any(box_iou(det.box_xyxy, box) >= IOU_MATCH for box in unknown):
        return "unknown_object"
    return "part_of_another" if other >= TOUCH_IOU else "background"
