"""BOP19 localisation scoring: top-k selection, valid ground truths, greedy matching, recall and AR.

Mirrors bop_toolkit's eval_bop19_pose.py pipeline (eval_calc_errors -> eval_calc_scores ->
pose_matching.match_poses_scene -> score.calc_localization_scores) with its default parameters:

* Only (scene, image, object) triples listed in the targets file are evaluated. Per triple, the
  `inst_count` highest-scored estimates are kept (n_top = -1); the rest are ignored, not penalised.
* Valid ground truths (visib_gt_min = -1): in each target image the GTs are sorted by visible fraction and,
  per target object, the first `inst_count` are valid; GTs of non-target objects are invalid.
* Matching, per threshold: estimates in decreasing score order take the valid, still unmatched GT of the same
  object with the smallest error strictly below the threshold.
* Recall = matched valid GTs / valid GTs, pooled over the whole dataset. AR_VSD averages 10 taus x 10
  thresholds, AR_MSSD and AR_MSPD 10 thresholds each; AR is their mean.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from training.bop import Target  # one line of test_targets_bop19.json
from training.metrics import pose_errors

VSD_DELTA_MM = 15.0  # every BOP dataset except itodd (5 mm)
VSD_TAUS = tuple(float(v) for v in np.arange(0.05, 0.51, 0.05))  # x diameter
VSD_THRESHOLDS = tuple(float(v) for v in np.arange(0.05, 0.51, 0.05))
MSSD_THRESHOLDS = tuple(float(v) for v in np.arange(0.05, 0.51, 0.05))  # x diameter
MSPD_THRESHOLDS = tuple(float(v) for v in np.arange(5, 51, 5))  # px x 640 / image width
MSPD_REFERENCE_WIDTH = 640.0


@dataclass(frozen=True)
class GtInstance:
    """What scoring needs of a ground-truth instance; its gt_id is its index in the image's list."""

    obj_id: int
    visib_fract: float


@dataclass
class EstimateErrors:
    """One kept estimate with its errors against every GT of the same object in its image.

    `mssd` in mm, `mspd` in px, `vsd` a list over `VSD_TAUS`; each keyed by gt_id.
    """

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    est_id: int
    mssd: dict[int, float] = field(default_factory=dict)
    mspd: dict[int, float] = field(default_factory=dict)
    vsd: dict[int, Sequence[float]] = field(default_factory=dict)


@dataclass(frozen=True)
class Bop19Scores:
    ar: float | None
    ar_vsd: float | None
    ar_mssd: float
    ar_mspd: float
    recall_vsd: tuple[tuple[float, ...], ...]  # [tau][threshold]
    recall_mssd: tuple[float, ...]
    recall_mspd: tuple[float, ...]
    target_count: int


ImageKey = tuple[int, int]  # (scene_id, im_id)


def select_top_estimates(estimates: Sequence[dict], targets: Iterable[Target]) -> list[dict]:
    """Keep, per target (scene, image, object), the `inst_count` highest-scored estimates.

    `estimates` are dicts with at least scene_id, im_id, obj_id and score. Ties keep the input order (a stable
    sort, like bop_toolkit's). Estimates of non-target triples are dropped.
    """
    by_triple: dict[tuple[int, int, int], list[dict]] = defaultdict(list)
    for est in estimates:
        by_triple[(int(est["scene_id"]), int(est["im_id"]), int(est["obj_id"]))].append(est)
    kept = []
    for target in targets:
        candidates = by_triple.get((target.scene_id, target.im_id, target.obj_id), [])
        ranked = sorted(candidates, key=lambda est: est["score"], reverse=True)
        kept.extend(ranked[: target.inst_count])
    return kept


def valid_gt_mask(
    gts: Sequence[GtInstance], inst_counts: Mapping[int, int], visib_gt_min: float = -1.0
) -> list[bool]:
    """Which GTs of one target image count, given {obj_id: inst_count} of its targets."""
    if visib_gt_min >= 0:
        return [gt.obj_id in inst_counts and gt.visib_fract >= visib_gt_min for gt in gts]
    valid = [False] * len(gts)
    remaining = dict(inst_counts)
    for gt_id in sorted(range(len(gts)), key=lambda i: gts[i].visib_fract, reverse=True):
        obj_id = gts[gt_id].obj_id
        if remaining.get(obj_id, 0) > 0:
            valid[gt_id] = True
            remaining[obj_id] -= 1
    return valid


def match_poses(
    candidates: Sequence[tuple[float, int, Mapping[int, float]]], threshold: float, gt_valid: Sequence[bool]
) -> dict[int, int]:
    """Greedy matching of one image and object: {gt_id: est_id}.

    `candidates` are (score, est_id, {gt_id: error}); an estimate takes the valid unmatched GT with the
    smallest error strictly below `threshold` (the first such GT on ties).
    """
    matched: dict[int, int] = {}
    for _score, est_id, errors in sorted(candidates, key=lambda c: c[0], reverse=True):
        best_gt, best_error = -1, threshold
        for gt_id, error in errors.items():
            if gt_valid[gt_id] and gt_id not in matched and error < best_error:
                best_gt, best_error = gt_id, error
        if best_gt >= 0:
            matched[best_gt] = est_id
    return matched


def localization_recall(
    gts: Mapping[ImageKey, Sequence[GtInstance]],
    valid: Mapping[ImageKey, Sequence[bool]],
    estimates: Sequence[EstimateErrors],
    errors_of: Callable[[EstimateErrors], Mapping[int, float]],
    threshold: float,
) -> float:
    """Recall of valid GTs over all target images for one error (`errors_of(est)`: {gt_id: error})."""
    grouped: dict[tuple[int, int, int], list] = defaultdict(list)
    for est in estimates:
        grouped[(est.scene_id, est.im_id, est.obj_id)].append((est.score, est.est_id, errors_of(est)))
    true_positives = 0
    target_count = 0
    for image_key, image_gts in gts.items():
        image_valid = valid[image_key]
        target_count += sum(image_valid)
        for obj_id in {gt.obj_id for gt in image_gts}:
            candidates = grouped.get((*image_key, obj_id))
            if candidates:
                matched = match_poses(candidates, threshold, image_valid)
                true_positives += sum(1 for gt_id in matched if image_valid[gt_id])
    return true_positives / target_count if target_count else 0.0


def average_recall(
    gts: Mapping[ImageKey, Sequence[GtInstance]],
    targets: Sequence[Target],
    estimates: Sequence[EstimateErrors],
    diameters: Mapping[int, float],
    image_widths: Mapping[ImageKey, float] | None = None,
    with_vsd: bool = True,
) -> Bop19Scores:
    """AR_VSD, AR_MSSD, AR_MSPD and AR from errors of the estimates kept by `select_top_estimates`.

    `gts` must hold the GTs of every target image; `image_widths` defaults to 640 px. Without VSD errors
    (`with_vsd=False`, no renderer) AR_VSD and AR are None.
    """
    inst_counts: dict[ImageKey, dict[int, int]] = defaultdict(dict)
    for target in targets:
        inst_counts[(target.scene_id, target.im_id)][target.obj_id] = target.inst_count
    target_gts = {key: gts[key] for key in inst_counts}
    valid = {key: valid_gt_mask(target_gts[key], inst_counts[key]) for key in target_gts}
    widths = image_widths or {}

    def mssd_of(est: EstimateErrors) -> dict[int, float]:
        return {gt_id: error / diameters[est.obj_id] for gt_id, error in est.mssd.items()}

    def mspd_of(est: EstimateErrors) -> dict[int, float]:
        factor = MSPD_REFERENCE_WIDTH / widths.get((est.scene_id, est.im_id), MSPD_REFERENCE_WIDTH)
        return {gt_id: error * factor for gt_id, error in est.mspd.items()}

    def vsd_of(tau_index: int) -> Callable[[EstimateErrors], dict[int, float]]:
        return lambda est: {gt_id: errors[tau_index] for gt_id, errors in est.vsd.items()}

    recall_mssd = tuple(
        localization_recall(target_gts, valid, estimates, mssd_of, th) for th in MSSD_THRESHOLDS
    )
    recall_mspd = tuple(
        localization_recall(target_gts, valid, estimates, mspd_of, th) for th in MSPD_THRESHOLDS
    )
    ar_mssd = float(np.mean(recall_mssd))
    ar_mspd = float(np.mean(recall_mspd))
    if with_vsd:
        recall_vsd = tuple(
            tuple(localization_recall(target_gts, valid, estimates, vsd_of(tau), th) for th in VSD_THRESHOLDS)
            for tau in range(len(VSD_TAUS))
        )
        ar_vsd = float(np.mean(recall_vsd))
        ar = float(np.mean([ar_vsd, ar_mssd, ar_mspd]))
    else:
        recall_vsd, ar_vsd, ar = (), None, None
    return Bop19Scores(
        ar=ar,
        ar_vsd=ar_vsd,
        ar_mssd=ar_mssd,
        ar_mspd=ar_mspd,
        recall_vsd=recall_vsd,
        recall_mssd=recall_mssd,
        recall_mspd=recall_mspd,
        target_count=sum(sum(v) for v in valid.values()),
    )


def estimate_errors(
    R_est: np.ndarray,
    t_est: np.ndarray,
    R_gt: np.ndarray,
    t_gt: np.ndarray,
    points: np.ndarray,
    symmetries: Sequence[dict],
    diameter: float,
    K: np.ndarray,
    depth_test: np.ndarray | None,
    render_depth: pose_errors.DepthRenderer | None,
) -> tuple[float, float, list[float] | None]:
    """(mssd mm, mspd px, vsd per tau) as eval_calc_errors writes them, gates included.

    MSSD is +inf when the translation error reaches the diameter; VSD is 1 for every tau when the bounding
    spheres' projections cannot overlap; MSPD is never gated. VSD is None without depth or renderer.
    """
    if not pose_errors.spheres_overlap(t_est, t_gt, diameter):
        mssd_value = float("inf")
    else:
        mssd_value = pose_errors.mssd(R_est, t_est, R_gt, t_gt, points, symmetries)
    mspd_value = pose_errors.mspd(R_est, t_est, R_gt, t_gt, K, points, symmetries)
    if depth_test is None or render_depth is None:
        return mssd_value, mspd_value, None
    if not pose_errors.sphere_projections_overlap(t_est, t_gt, 0.5 * diameter):
        return mssd_value, mspd_value, [1.0] * len(VSD_TAUS)
    vsd_value = pose_errors.vsd(
        R_est, t_est, R_gt, t_gt, depth_test, K, VSD_DELTA_MM, VSD_TAUS, True, diameter, render_depth,
    )  # fmt: skip
    return mssd_value, mspd_value, vsd_value
