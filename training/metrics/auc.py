"""The PoseCNN / YCB-Video area under the accuracy-threshold curve (VOCap), up to 0.1 m.

Port of YCB_Video_toolbox's `plot_accuracy_keyframe.m` + `VOCap`: distances above the cap become failures,
the accuracy at the k-th smallest distance is k/n, a forward running max is taken and the area is summed over
the change points, then divided by the cap. Misses (inf) stay in n. In closed form, with the sorted finite
distances d_1 <= ... <= d_m <= cap and d_0 = 0:

    AUC = (1 / cap) * [ sum_k (d_k - d_{k-1}) * k / n + (cap - d_m) * m / n ]

(tied distances count once, with the first k). This is the official number; it exceeds the exact area under
the empirical accuracy curve by up to 1/n.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

MAX_DISTANCE_M = 0.1


def vocap_auc(
    distances: Iterable[float], max_distance: float = MAX_DISTANCE_M, undefined: float = float("nan")
) -> float:
    """AUC in [0, 1] of per-instance distances (metres; inf = missed instance).

    With no distance at or below `max_distance` the official code is undefined (MATLAB fails, cosypose
    returns NaN); `undefined` is returned then. The evaluator passes 0.0: every instance failed.
    """
    dists = np.sort(np.asarray(list(distances), dtype=np.float64))
    count = dists.size
    if count == 0:
        return undefined
    dists[dists > max_distance] = np.inf
    accuracy = np.arange(1, count + 1, dtype=np.float64) / count
    finite = np.isfinite(dists)
    if not finite.any():
        return undefined
    recall_points = np.concatenate([[0.0], dists[finite], [max_distance]])
    precision = np.concatenate([[0.0], accuracy[finite], [accuracy[finite][-1]]])
    precision = np.maximum.accumulate(precision)
    changes = np.nonzero(recall_points[1:] != recall_points[:-1])[0] + 1
    area = np.sum((recall_points[changes] - recall_points[changes - 1]) * precision[changes])
    return float(area / max_distance)


def accuracy_curve(
    distances: Iterable[float], thresholds: np.ndarray | None = None, max_distance: float = MAX_DISTANCE_M
) -> tuple[np.ndarray, np.ndarray]:
    """(thresholds, fraction of instances with distance <= threshold) for plotting."""
    dists = np.asarray(list(distances), dtype=np.float64)
    if thresholds is None:
        thresholds = np.linspace(0.0, max_distance, 201)
    if dists.size == 0:
        return thresholds, np.zeros_like(thresholds)
    return thresholds, (dists[None, :] <= thresholds[:, None]).mean(axis=1)
