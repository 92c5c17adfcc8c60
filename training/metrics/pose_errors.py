"""BOP pose-error functions (millimetres, pixels, degrees), equal to bop_toolkit's `pose_error` module.

Poses are (R (3, 3) model->camera, t (3, 1) or (3,) mm); `points` are (n, 3) model points in mm (BOP
evaluates with the `models_eval` meshes). Symmetric errors take `symmetry.symmetry_transformations`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from scipy.spatial import cKDTree

# render_depth(R, t_mm) -> (H, W) depth in mm of the object in that pose (0 where the object is absent).
DepthRenderer = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _column(t: np.ndarray) -> np.ndarray:
    return np.asarray(t, dtype=np.float64).reshape(3, 1)


def transform_points(points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(R p + t) for each row p of `points`."""
    return (np.asarray(R, dtype=np.float64) @ np.asarray(points, dtype=np.float64).T + _column(t)).T


def project_points(points: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Pixels of the model points in pose (R, t): K [R | t] p divided by depth (no distortion)."""
    camera = np.asarray(K, dtype=np.float64) @ transform_points(points, R, t).T
    return (camera[:2] / camera[2]).T


def add(
    R_est: np.ndarray, t_est: np.ndarray, R_gt: np.ndarray, t_gt: np.ndarray, points: np.ndarray
) -> float:
    """Average Distance of corresponding model points (Hinterstoisser et al. 2012)."""
    diff = transform_points(points, R_est, t_est) - transform_points(points, R_gt, t_gt)
    return float(np.linalg.norm(diff, axis=1).mean())


def adi(
    R_est: np.ndarray, t_est: np.ndarray, R_gt: np.ndarray, t_gt: np.ndarray, points: np.ndarray
) -> float:
    """ADD-S / ADI: for each ground-truth point the distance to the nearest estimated point, averaged."""
    estimated = transform_points(points, R_est, t_est)
    truth = transform_points(points, R_gt, t_gt)
    distances, _ = cKDTree(estimated).query(truth, k=1)
    return float(distances.mean())


def _symmetric_gt_poses(R_gt: np.ndarray, t_gt: np.ndarray, symmetries: Sequence[dict]):
    R_gt = np.asarray(R_gt, dtype=np.float64)
    t_gt = _column(t_gt)
    for sym in symmetries:
        yield R_gt @ sym["R"], R_gt @ _column(sym["t"]) + t_gt


def mssd(
    R_est: np.ndarray,
    t_est: np.ndarray,
    R_gt: np.ndarray,
    t_gt: np.ndarray,
    points: np.ndarray,
    symmetries: Sequence[dict],
) -> float:
    """Maximum Symmetry-aware Surface Distance (mm): min over symmetries of the max point distance."""
    estimated = transform_points(points, R_est, t_est)
    return float(
        min(
            np.linalg.norm(estimated - transform_points(points, R_sym, t_sym), axis=1).max()
            for R_sym, t_sym in _symmetric_gt_poses(R_gt, t_gt, symmetries)
        )
    )


def mspd(
    R_est: np.ndarray,
    t_est: np.ndarray,
    R_gt: np.ndarray,
    t_gt: np.ndarray,
    K: np.ndarray,
    points: np.ndarray,
    symmetries: Sequence[dict],
) -> float:
    """Maximum Symmetry-aware Projection Distance (px)."""
    estimated = project_points(points, K, R_est, t_est)
    return float(
        min(
            np.linalg.norm(estimated - project_points(points, K, R_sym, t_sym), axis=1).max()
            for R_sym, t_sym in _symmetric_gt_poses(R_gt, t_gt, symmetries)
        )
    )


def re(R_est: np.ndarray, R_gt: np.ndarray) -> float:
    """Rotation error in degrees: the angle of R_est R_gt^-1 (bop_toolkit inverts with `inv`, as we do)."""
    cos_angle = 0.5 * (np.trace(np.asarray(R_est, dtype=np.float64) @ np.linalg.inv(R_gt)) - 1.0)
    return math.degrees(math.acos(min(1.0, max(-1.0, float(cos_angle)))))


def te(t_est: np.ndarray, t_gt: np.ndarray) -> float:
    """Translation error, in the units of t (mm)."""
    return float(np.linalg.norm(_column(t_gt) - _column(t_est)))


def proj(
    R_est: np.ndarray,
    t_est: np.ndarray,
    R_gt: np.ndarray,
    t_gt: np.ndarray,
    K: np.ndarray,
    points: np.ndarray,
) -> float:
    """Mean 2D distance (px) between the projections of corresponding points, with no symmetry handling."""
    diff = project_points(points, K, R_est, t_est) - project_points(points, K, R_gt, t_gt)
    return float(np.linalg.norm(diff, axis=1).mean())


def spheres_overlap(t_est: np.ndarray, t_gt: np.ndarray, diameter: float) -> bool:
    """Whether the bounding spheres (diameter mm) of the two poses overlap: ||t_est - t_gt|| < diameter.

    BOP's gate for ADD, ADI and MSSD (eval_calc_errors): when they do not, the error is written as +inf.
    """
    return bool(np.linalg.norm(_column(t_est) - _column(t_gt)) < diameter)


def sphere_projections_overlap(t_est: np.ndarray, t_gt: np.ndarray, radius: float) -> bool:
    """Whether the image projections of the bounding spheres (centred at t, `radius` mm) can overlap.

    BOP's cheap gate before VSD (misc.overlapping_sphere_projections): when they cannot, VSD is 1.
    """
    if _column(t_est)[2, 0] == 0 or _column(t_gt)[2, 0] == 0:
        return False
    p_est, p_gt = _column(t_est)[:, 0], _column(t_gt)[:, 0]
    centre_distance = np.linalg.norm(p_est[:2] / p_est[2] - p_gt[:2] / p_gt[2])
    return bool(centre_distance < radius * (1.0 / p_est[2] + 1.0 / p_gt[2]))


def depth_to_distance(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Depth (camera z) -> distance from the camera centre per pixel, with integer pixel coordinates."""
    depth = np.asarray(depth, dtype=np.float64)
    xs, ys = np.meshgrid(np.arange(depth.shape[1]), np.arange(depth.shape[0]))
    x = (xs - K[0, 2]) * depth * (1.0 / K[0, 0])
    y = (ys - K[1, 2]) * depth * (1.0 / K[1, 1])
    return np.sqrt(x**2 + y**2 + depth**2)


def visible_mask(dist_test: np.ndarray, dist_model: np.ndarray, delta: float) -> np.ndarray:
    """BOP19 visibility: the model surface is in front of the measured one (or depth is missing)."""
    diff = dist_model.astype(np.float32) - dist_test.astype(np.float32)
    return np.logical_and(np.logical_or(diff <= delta, dist_test == 0), dist_model > 0)


def vsd(
    R_est: np.ndarray,
    t_est: np.ndarray,
    R_gt: np.ndarray,
    t_gt: np.ndarray,
    depth_test: np.ndarray,
    K: np.ndarray,
    delta: float,
    taus: Sequence[float],
    normalized_by_diameter: bool,
    diameter: float,
    render_depth: DepthRenderer,
    cost_type: str = "step",
) -> list[float]:
    """Visible Surface Discrepancy, one value in [0, 1] per tolerance tau (step cost, BOP19 visibility)."""
    if cost_type != "step":
        raise ValueError(f"only the 'step' VSD cost is implemented, got {cost_type!r}")
    K = np.asarray(K, dtype=np.float64)
    dist_test = depth_to_distance(depth_test, K)
    dist_gt = depth_to_distance(render_depth(np.asarray(R_gt), _column(t_gt)), K)
    dist_est = depth_to_distance(render_depth(np.asarray(R_est), _column(t_est)), K)

    visib_gt = visible_mask(dist_test, dist_gt, delta)
    visib_est = np.logical_or(
        visible_mask(dist_test, dist_est, delta), np.logical_and(visib_gt, dist_est > 0)
    )
    inter = np.logical_and(visib_gt, visib_est)
    union_count = int(np.logical_or(visib_gt, visib_est).sum())
    if union_count == 0:
        return [1.0] * len(taus)
    outside_count = union_count - int(inter.sum())
    dists = np.abs(dist_gt[inter] - dist_est[inter])
    if normalized_by_diameter:
        dists = dists / diameter
    return [(int(np.sum(dists >= tau)) + outside_count) / float(union_count) for tau in taus]
