"""Where the pose error comes from: the ADD-S AUC again, with one part of every assigned prediction replaced
by the truth.

The network answers t through two heads, the projected centre (u, v) and the depth t_z, and R through a
third; a single AUC does not say which one to improve. Each oracle keeps the evaluation's assignment (which
prediction answers which ground-truth instance) and swaps in the true value of one part:

- `true depth`: t slid along its own viewing ray to the true t_z (a perfect depth head),
- `true centre`: t moved onto the true viewing ray, keeping its t_z (a perfect centre head),
- `true translation`: both, so only the rotation is predicted,
- `true rotation`: R = R_gt, so only the translation is predicted.

The AUC gained by an oracle is what perfecting that head would be worth on this split. A missed instance
(no prediction of its object) stays a miss in every row, so `misses` bounds all of them.

The same statistics per visibility stratum (BOP's visib_fract) say whether an error is the head's or the
occlusion's: a depth head that reads apparent size follows the true depth on unoccluded objects and loses
it as the visible part shrinks.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from training.evaluation.evaluate import (
    EvaluationConfig,
    EvaluationResult,
    _model_points_m,
    _summarise,
    adds_distance,
)
from training.metrics.auc import vocap_auc

Pose = tuple[np.ndarray, np.ndarray]  # (R 3x3, t metres)
Oracle = Callable[[Pose, Pose], Pose]  # (predicted, true) -> the pose to score


def _true_depth(pred: Pose, gt: Pose) -> Pose:
    R, t = pred
    return R, t * (gt[1][2] / t[2])


def _true_centre(pred: Pose, gt: Pose) -> Pose:
    R, t = pred
    return R, gt[1] * (t[2] / gt[1][2])


# Rows after "as predicted", which is the evaluation's own ADD-S (`InstanceResult.adds_m`), not recomputed.
ORACLES: dict[str, Oracle] = {
    "true depth": _true_depth,
    "true centre": _true_centre,
    "true translation": lambda pred, gt: (pred[0], gt[1]),
    "true rotation": lambda pred, gt: (gt[0], pred[1]),
}


VISIBILITY_EDGES = (0.0, 0.3, 0.6, 0.9)  # strata [0, 0.3), [0.3, 0.6), [0.6, 0.9), [0.9, 1]


@dataclass(frozen=True)
class VisibilityStratum:
    """The instances whose visible fraction lies in [low, high) (the last stratum includes 1)."""

    low: float
    high: float
    instances: int
    misses: int
    auc_adds_pooled: float  # as predicted, pooled over the stratum's instances (few per object)
    auc_adds_pooled_true_depth: float
    median_relative_depth_error: float
    depth_slope: float


@dataclass(frozen=True)
class ErrorBudget:
    """ADD-S AUC (mean over objects, percent) per oracle, and the assigned predictions' error statistics."""

    auc_adds_mean: dict[str, float]  # "as predicted", then one row per ORACLES entry
    instances: int
    misses: int
    median_depth_error_m: float  # |t_z - t_z,gt|
    median_relative_depth_error: float  # |t_z / t_z,gt - 1|
    median_lateral_error_m: float  # distance between the viewing rays at the true depth
    # How the depth errs, not only how much: the signed median of t_z / t_z,gt - 1 (a calibration or scale
    # bug shows here), and the least-squares slope of log t_z against log t_z,gt (1: the head follows the
    # true depth; towards 0: it answers the dataset's typical depth whatever the object's apparent size).
    depth_bias: float
    depth_slope: float
    by_visibility: list[VisibilityStratum]


def error_budget(
    records: Sequence[Any],
    models: Mapping[int, Any],
    result: EvaluationResult,
    config: EvaluationConfig = EvaluationConfig(),
) -> ErrorBudget:
    """The oracles over `result`'s instances (from `evaluate_predictions` on the same records and models)."""
    truth = {
        (record.scene_id, record.im_id, gt.gt_id): (np.asarray(gt.R, float), np.asarray(gt.t_m, float))
        for record in records
        for gt in record.instances
    }
    points = {obj: _model_points_m(model, config) for obj, model in models.items()}
    distances: dict[str, list[float]] = {name: [] for name in ORACLES}
    depth, relative, lateral = [], [], []
    log_depths: list[tuple[float, float] | None] = []  # (log t_z,gt, log t_z) per instance, None: a miss
    for inst in result.instances:
        pred = inst.prediction
        if pred is None:
            for values in distances.values():
                values.append(float("inf"))
            log_depths.append(None)
            continue
        gt = truth[(inst.scene_id, inst.im_id, inst.gt_id)]
        predicted = (np.asarray(pred.R, float), np.asarray(pred.t_m, float))
        for name, oracle in ORACLES.items():
            R, t = oracle(predicted, gt)
            distances[name].append(adds_distance(points[inst.obj_id], R, t, *gt))
        depth.append(abs(predicted[1][2] - gt[1][2]))
        relative.append(predicted[1][2] / gt[1][2] - 1.0)
        log_depths.append((np.log(gt[1][2]), np.log(max(predicted[1][2], 1e-6))))
        lateral.append(float(np.linalg.norm(_true_depth(predicted, gt)[1] - gt[1])))
    cap = config.max_distance_m
    auc = {"as predicted": result.auc_adds.mean}
    for name, values in distances.items():
        scored = [replace(inst, adds_m=d) for inst, d in zip(result.instances, values, strict=True)]
        auc[name] = _summarise(scored, lambda s: s.adds_m, cap).mean
    return ErrorBudget(
        auc_adds_mean=auc,
        instances=len(result.instances),
        misses=sum(inst.prediction is None for inst in result.instances),
        median_depth_error_m=_median(depth),
        median_relative_depth_error=_median([abs(r) for r in relative]),
        median_lateral_error_m=_median(lateral),
        depth_bias=_median(relative),
        depth_slope=_slope([pair for pair in log_depths if pair is not None]),
        by_visibility=_visibility_strata(result.instances, distances["true depth"], log_depths, cap),
    )


def _visibility_strata(
    instances: Sequence[Any],
    true_depth_adds_m: list[float],
    log_depths: list[tuple[float, float] | None],
    cap: float,
) -> list[VisibilityStratum]:
    """The budget's depth statistics per visibility stratum; empty strata are left out."""
    highs = (*VISIBILITY_EDGES[1:], float("inf"))
    strata = []
    for low, high in zip(VISIBILITY_EDGES, highs, strict=True):
        rows = [i for i, inst in enumerate(instances) if low <= inst.visib_fract < high]
        if not rows:
            continue
        pairs = [log_depths[i] for i in rows if log_depths[i] is not None]
        strata.append(
            VisibilityStratum(
                low=low,
                high=min(high, 1.0),
                instances=len(rows),
                misses=len(rows) - len(pairs),
                auc_adds_pooled=100.0 * vocap_auc([instances[i].adds_m for i in rows], cap, undefined=0.0),
                auc_adds_pooled_true_depth=100.0
                * vocap_auc([true_depth_adds_m[i] for i in rows], cap, undefined=0.0),
                median_relative_depth_error=_median([abs(np.expm1(y - x)) for x, y in pairs]),
                depth_slope=_slope(pairs),
            )
        )
    return strata


def _slope(pairs: list[tuple[float, float]]) -> float:
    """Least-squares slope of y on x; nan when x does not vary."""
    if len(pairs) < 2:
        return float("nan")
    x, y = np.asarray(pairs).T
    spread = float(np.sum((x - x.mean()) ** 2))
    return float(np.sum((x - x.mean()) * (y - y.mean())) / spread) if spread > 1e-12 else float("nan")


def _median(values: list[float]) -> float:
    return float(np.median(values)) if values else float("nan")


def error_budget_json(budget: ErrorBudget) -> dict[str, Any]:
    return asdict(budget)


def visibility_label(low: float, high: float) -> str:
    """A stratum's interval as printed: half-open, closed at 1 (the last stratum includes fully visible)."""
    return f"[{low:.1f}, {high:.1f}{']' if high >= 1.0 else ')'}"


def format_error_budget(budget: ErrorBudget) -> str:
    """The terminal table of `tinypose eval --error-budget`."""
    base = budget.auc_adds_mean["as predicted"]
    lines = ["error budget          ADD-S AUC   gain", "-" * 38]
    for name, auc in budget.auc_adds_mean.items():
        gain = "" if name == "as predicted" else f"{auc - base:+7.2f}"
        lines.append(f"{name:20s} {auc:10.2f} {gain}")
    lines += [
        "-" * 38,
        f"instances {budget.instances}, misses {budget.misses}",
        f"median |t_z error| {budget.median_depth_error_m * 1000:.1f} mm "
        f"({budget.median_relative_depth_error:.1%} of t_z), "
        f"median lateral error {budget.median_lateral_error_m * 1000:.1f} mm",
        f"depth bias (median t_z / t_z,gt - 1) {budget.depth_bias:+.1%}, "
        f"slope of log t_z on log t_z,gt {budget.depth_slope:.2f} (1 = follows the true depth)",
        "",
        "visible fraction  instances  ADD-S AUC  (true depth)  median |t_z error|  depth slope",
    ]
    for stratum in budget.by_visibility:
        lines.append(
            f"{visibility_label(stratum.low, stratum.high)}      {stratum.instances:9d}  "
            f"{stratum.auc_adds_pooled:9.2f}  {stratum.auc_adds_pooled_true_depth:12.2f}  "
            f"{stratum.median_relative_depth_error:18.1%}  {stratum.depth_slope:11.2f}"
        )
    lines.append("(ADD-S AUC pooled over each stratum's instances)")
    return "\n".join(lines)
