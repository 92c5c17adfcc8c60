"""Score pose predictions against a BOP dataset's ground truth: PoseCNN AUC and BOP19 average recall.

Assignment of predictions to ground-truth instances (the AUC protocol)
---------------------------------------------------------------------
Per image and object, predictions are taken in decreasing score order and each one is assigned to the
still unassigned GT instance of that object with the smallest ADD-S (no threshold; the same greedy rule as
bop_toolkit's `match_poses`, with ADD-S as the error). With one instance per object and image, as in YCB-V's
PoseCNN protocol, this is exactly "the best-scoring prediction of that object"; further predictions of the
object are ignored. A GT instance left without a prediction is a miss: its distances are +inf, so it stays in
the denominator of the AUC. Every GT instance is evaluated, with no visibility filter (PoseCNN keyframes),
unless a targets file restricts the (scene, image, object) triples.

ADD(-S) uses ADD-S for the symmetric set and ADD otherwise; YCB-V's set is PoseCNN's {13, 16, 19, 20, 21}
(not BOP's symmetric list). Distances use the model's mesh vertices (BOP: models_eval), in metres.

BOP19 follows `training.metrics.bop19` (targets, top-k per target, valid GTs, matching, pooled recall); VSD
needs depth images and the project's renderer and is left out (AR_VSD and AR None) when either is missing.
"""

from __future__ import annotations

import logging
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from training.evaluation.results_csv import Prediction
from training.metrics import bop19
from training.metrics.auc import MAX_DISTANCE_M, vocap_auc

LOG = logging.getLogger(__name__)
MM_PER_M = 1000.0
YCBV_POSECNN_SYMMETRIC: frozenset[int] = frozenset({13, 16, 19, 20, 21})


@dataclass(frozen=True)
class EvaluationConfig:
    """How to score. `symmetric_obj_ids` None = every object with symmetries in models_info."""

    symmetric_obj_ids: frozenset[int] | None = YCBV_POSECNN_SYMMETRIC
    max_distance_m: float = MAX_DISTANCE_M
    bop: bool = True  # compute BOP19 AR (MSSD, MSPD and, with depth + renderer, VSD)
    vsd: bool = True
    points: str = "vertices"  # "vertices" (official) or "samples" (the model's surface samples, faster)


@dataclass(frozen=True)
class InstanceResult:
    """The distances of one GT instance (metres, inf = missed)."""

    scene_id: int
    im_id: int
    gt_id: int
    obj_id: int
    visib_fract: float
    add_m: float
    adds_m: float
    add_or_adds_m: float
    score: float | None  # of the assigned prediction
    prediction: Prediction | None = field(default=None, repr=False)


@dataclass(frozen=True)
class AucSummary:
    """AUC (percent) as the mean of per-object AUCs and pooled over all instances."""

    mean: float
    pooled: float
    per_object: dict[int, float]

    def to_dict(self) -> dict[str, Any]:
        return {
            "mean": self.mean,
            "pooled": self.pooled,
            "per_object": {str(k): v for k, v in sorted(self.per_object.items())},
        }


@dataclass(frozen=True)
class EvaluationResult:
    instances: list[InstanceResult]
    auc_adds: AucSummary
    auc_add_s: AucSummary
    bop: bop19.Bop19Scores | None

    def detection_recall(self, score_threshold: float = 0.5) -> float:
        """Percent of GT instances whose assigned prediction (same object) scores at least the threshold.

        Every instance gets some prediction from the top-k without a threshold, so recall is only
        meaningful at a score at which a user would accept a detection.
        """
        if not self.instances:
            return 0.0
        hits = sum(1 for r in self.instances if r.score is not None and r.score >= score_threshold)
        return 100.0 * hits / len(self.instances)

    def to_json_dict(self) -> dict[str, Any]:
        """{"auc_adds": {...}, "auc_add_s": {...}, "bop": {"ar", "ar_vsd", "ar_mssd", "ar_mspd"}}."""
        bop = self.bop
        return {
            "auc_adds": self.auc_adds.to_dict(),
            "auc_add_s": self.auc_add_s.to_dict(),
            "bop": {
                "ar": bop.ar if bop else None,
                "ar_vsd": bop.ar_vsd if bop else None,
                "ar_mssd": bop.ar_mssd if bop else None,
                "ar_mspd": bop.ar_mspd if bop else None,
            },
        }


# --------------------------------------------------------------------------------------------------------
# Distances and assignment


def _camera_points(points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    return points @ np.asarray(R, dtype=np.float64).T + np.asarray(t, dtype=np.float64).reshape(1, 3)


def add_distance(points: np.ndarray, R_est, t_est, R_gt, t_gt) -> float:
    """ADD in the units of points and t."""
    diff = _camera_points(points, R_est, t_est) - _camera_points(points, R_gt, t_gt)
    return float(np.linalg.norm(diff, axis=1).mean())


def adds_distance(points: np.ndarray, R_est, t_est, R_gt, t_gt) -> float:
    """ADD-S: mean over GT points of the distance to the nearest estimated point."""
    from scipy.spatial import cKDTree

    distances, _ = cKDTree(_camera_points(points, R_est, t_est)).query(_camera_points(points, R_gt, t_gt))
    return float(distances.mean())


def assign_predictions(
    gt_poses: Sequence[tuple[np.ndarray, np.ndarray]], predictions: Sequence[Prediction], points_m: np.ndarray
) -> dict[int, int]:
    """{gt index: prediction index} for one image and object, by the greedy score-ordered ADD-S rule."""
    order = sorted(range(len(predictions)), key=lambda i: predictions[i].score, reverse=True)
    if len(gt_poses) == 1:
        return {0: order[0]} if order else {}
    assigned: dict[int, int] = {}
    for pred_index in order:
        free = [g for g in range(len(gt_poses)) if g not in assigned]
        if not free:
            break
        pred = predictions[pred_index]
        errors = [adds_distance(points_m, pred.R, pred.t_m, *gt_poses[g]) for g in free]
        assigned[free[int(np.argmin(errors))]] = pred_index
    return assigned


def per_object_auc(distances_by_object: Mapping[int, Sequence[float]], cap: float) -> dict[int, float]:
    """Each object's VOCap AUC in percent (0 where none of its instances is within the cap)."""
    return {obj: 100.0 * vocap_auc(d, cap, undefined=0.0) for obj, d in sorted(distances_by_object.items())}


def mean_over_objects(per_object: Mapping[int, float]) -> float:
    """The summary figure: the mean of the per-object AUCs, so that each object counts once (0 for none)."""
    return float(np.mean(list(per_object.values()))) if per_object else 0.0


def _summarise(instances: Sequence[InstanceResult], key: Callable[[InstanceResult], float], cap: float):
    by_object: dict[int, list[float]] = defaultdict(list)
    for inst in instances:
        by_object[inst.obj_id].append(key(inst))
    per_object = per_object_auc(by_object, cap)
    pooled = 100.0 * vocap_auc([key(i) for i in instances], cap, undefined=0.0) if instances else 0.0
    return AucSummary(mean=mean_over_objects(per_object), pooled=pooled, per_object=per_object)


# --------------------------------------------------------------------------------------------------------
# The evaluation


def _model_points_m(model: Any, config: EvaluationConfig) -> np.ndarray:
    if config.points == "samples":
        return np.asarray(model.points_m, dtype=np.float64)
    return np.asarray(model.vertices_mm, dtype=np.float64) / MM_PER_M


def _symmetric_ids(models: Mapping[int, Any], config: EvaluationConfig) -> frozenset[int]:
    if config.symmetric_obj_ids is not None:
        return config.symmetric_obj_ids
    return frozenset(obj for obj, m in models.items() if m.is_symmetric)


def _group_predictions(predictions: Iterable[Prediction]) -> dict[tuple[int, int], list[Prediction]]:
    grouped: dict[tuple[int, int], list[Prediction]] = defaultdict(list)
    for p in predictions:
        grouped[(int(p.scene_id), int(p.im_id))].append(p)
    return grouped


def evaluate_predictions(
    records: Sequence[Any],
    models: Mapping[int, Any],
    predictions: Iterable[Prediction],
    config: EvaluationConfig = EvaluationConfig(),
    targets: Sequence[Any] | None = None,
    load_depth: Callable[[Any], np.ndarray | None] | None = None,
    renderer_factory: Callable[[int, int], Any] | None = None,
    bop_targets: Sequence[Any] | None = None,
) -> EvaluationResult:
    """Score `predictions` on the GT of `records` (training.bop.BopImage, with all instances).

    `targets` (training.bop.Target) restricts the evaluated (scene, image, object) triples. BOP19 uses
    `bop_targets`, else `targets`, else enumerates them like bop_toolkit (instances with visib_fract >= 0.1).
    `load_depth(record)` gives depth in mm and `renderer_factory(width, height)` a
    `training.synthesis.renderer.Renderer` (made once; `use_size` follows each image); both are needed for
    VSD. The training loop calls this with `EvaluationConfig(bop=False)` for the validation ADD-S AUC.
    """
    grouped = _group_predictions(predictions)
    symmetric = _symmetric_ids(models, config)
    target_triples = None if targets is None else {(t.scene_id, t.im_id, t.obj_id) for t in targets}
    points = {obj: _model_points_m(m, config) for obj, m in models.items()}

    instances: list[InstanceResult] = []
    for record in records:
        image_predictions = grouped.get((record.scene_id, record.im_id), [])
        by_object: dict[int, list] = defaultdict(list)
        for inst in record.instances:
            if target_triples is None or (record.scene_id, record.im_id, inst.obj_id) in target_triples:
                by_object[inst.obj_id].append(inst)
        for obj_id, gts in sorted(by_object.items()):
            candidates = [p for p in image_predictions if p.obj_id == obj_id]
            gt_poses = [(g.R, g.t_m) for g in gts]
            assigned = assign_predictions(gt_poses, candidates, points[obj_id]) if candidates else {}
            for index, gt in enumerate(gts):
                pred = candidates[assigned[index]] if index in assigned else None
                if pred is None:
                    add_m = adds_m = float("inf")
                else:
                    add_m = add_distance(points[obj_id], pred.R, pred.t_m, gt.R, gt.t_m)
                    adds_m = adds_distance(points[obj_id], pred.R, pred.t_m, gt.R, gt.t_m)
                instances.append(
                    InstanceResult(
                        scene_id=record.scene_id, im_id=record.im_id, gt_id=gt.gt_id, obj_id=obj_id,
                        visib_fract=float(gt.visib_fract), add_m=add_m, adds_m=adds_m,
                        add_or_adds_m=adds_m if obj_id in symmetric else add_m,
                        score=None if pred is None else float(pred.score), prediction=pred,
                    )
                )  # fmt: skip

    cap = config.max_distance_m
    auc_adds = _summarise(instances, lambda i: i.adds_m, cap)
    auc_add_s = _summarise(instances, lambda i: i.add_or_adds_m, cap)
    bop = None
    if config.bop:
        all_predictions = [p for plist in grouped.values() for p in plist]
        chosen = bop_targets if bop_targets is not None else targets
        bop = bop19_scores(records, models, all_predictions, chosen, config, load_depth, renderer_factory)
    return EvaluationResult(instances=instances, auc_adds=auc_adds, auc_add_s=auc_add_s, bop=bop)


def enumerate_targets(records: Sequence[Any], min_visib_fract: float = 0.1) -> list[bop19.Target]:
    """bop_toolkit's enumerate_test_targets: one target per (image, object) with a visible-enough instance."""
    targets = []
    for record in records:
        counts: dict[int, int] = defaultdict(int)
        for inst in record.instances:
            if inst.visib_fract >= min_visib_fract:
                counts[inst.obj_id] += 1
        targets += [bop19.Target(record.scene_id, record.im_id, obj, n) for obj, n in sorted(counts.items())]
    return targets


def bop19_scores(
    records: Sequence[Any],
    models: Mapping[int, Any],
    predictions: Sequence[Prediction],
    targets: Sequence[Any] | None,
    config: EvaluationConfig = EvaluationConfig(),
    load_depth: Callable[[Any], np.ndarray | None] | None = None,
    renderer_factory: Callable[[int, int], Any] | None = None,
) -> bop19.Bop19Scores:
    """BOP19 AR of predictions on `records` (errors in mm against the models' mesh vertices)."""
    from training.metrics.symmetry import symmetry_transformations

    by_image = {(r.scene_id, r.im_id): r for r in records}
    if targets is None:
        targets = enumerate_targets(records)
    targets = [
        bop19.Target(int(t.scene_id), int(t.im_id), int(t.obj_id), int(t.inst_count))
        for t in targets
        if (t.scene_id, t.im_id) in by_image
    ]
    estimates = [
        {"scene_id": p.scene_id, "im_id": p.im_id, "obj_id": p.obj_id, "score": p.score, "prediction": p}
        for p in predictions
    ]
    kept = bop19.select_top_estimates(estimates, targets)
    symmetries = {obj: symmetry_transformations(m.info, 0.01) for obj, m in models.items()}
    vertices = {obj: np.asarray(m.vertices_mm, dtype=np.float64) for obj, m in models.items()}

    with_vsd = config.vsd and load_depth is not None and renderer_factory is not None
    depth_renders = _DepthRenders(renderer_factory) if with_vsd else None
    depth_cache: dict[tuple[int, int], np.ndarray | None] = {}
    errors: list[bop19.EstimateErrors] = []
    for est_id, est in enumerate(kept):
        pred: Prediction = est["prediction"]
        record = by_image[(pred.scene_id, pred.im_id)]
        model = models[pred.obj_id]
        diameter_mm = float(model.info["diameter"])
        render = depth = None
        if with_vsd:
            key = (record.scene_id, record.im_id)
            if key not in depth_cache:
                depth_cache[key] = load_depth(record)
            depth = depth_cache[key]
            if depth is None:
                with_vsd = False
                LOG.warning("no depth for scene %s image %s: AR_VSD is left out", *key)
            else:
                render = depth_renders.for_record(record, model)
        entry = bop19.EstimateErrors(pred.scene_id, pred.im_id, pred.obj_id, float(pred.score), est_id)
        t_est_mm = np.asarray(pred.t_m, dtype=np.float64) * MM_PER_M
        for gt_id, gt in enumerate(record.instances):
            if gt.obj_id != pred.obj_id:
                continue
            mssd, mspd, vsd = bop19.estimate_errors(
                pred.R, t_est_mm, gt.R, np.asarray(gt.t_m) * MM_PER_M, vertices[pred.obj_id],
                symmetries[pred.obj_id], diameter_mm, record.K, depth if with_vsd else None, render,
            )  # fmt: skip
            entry.mssd[gt_id], entry.mspd[gt_id] = mssd, mspd
            if vsd is not None:
                entry.vsd[gt_id] = vsd
        errors.append(entry)

    gts = {
        (r.scene_id, r.im_id): [bop19.GtInstance(g.obj_id, float(g.visib_fract)) for g in r.instances]
        for r in records
    }
    diameters = {obj: float(m.info["diameter"]) for obj, m in models.items()}
    widths = {(r.scene_id, r.im_id): float(r.width) for r in records}
    return bop19.average_recall(gts, targets, errors, diameters, widths, with_vsd=with_vsd)


class _DepthRenders:
    """One depth renderer for every image size (`use_size` switches its framebuffers), made on first use
    and given each object's mesh once."""

    def __init__(self, factory: Callable[[int, int], Any]) -> None:
        self.factory = factory
        self.renderer: Any = None
        self.meshes: set[int] = set()

    def for_record(self, record: Any, model: Any) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        size = (int(record.width), int(record.height))
        if self.renderer is None:
            self.renderer = self.factory(*size)
        if model.obj_id not in self.meshes:
            self.renderer.add_mesh(model.obj_id, np.asarray(model.vertices_mm), np.asarray(model.faces))
            self.meshes.add(model.obj_id)
        renderer, K = self.renderer, record.K

        def render_depth(R: np.ndarray, t_mm: np.ndarray) -> np.ndarray:
            renderer.use_size(*size)
            depth = renderer.render_depth(model.obj_id, R, np.asarray(t_mm).reshape(3), K)
            return np.asarray(depth, np.float64)

        return render_depth
