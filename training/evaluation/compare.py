"""Is one method better than another on this split? A paired bootstrap over images of the ADD-S AUC.

Two evaluations of the same split share their ground-truth instances, so their difference is measured far
more precisely than either AUC alone: an image that is hard for one method is usually hard for the other.
The bootstrap resamples whole images (the instances of one image are not independent: they occlude each
other and share the camera and the lighting) with replacement, recomputes the mean-over-objects ADD-S AUC of
both methods on each resample, and reports the spread of the difference. With a validation split of 100
images this is what says whether a gain of a few tenths is a gain or the images' noise.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from model.errors import ConfigError
from training.evaluation.evaluate import mean_over_objects, per_object_auc
from training.metrics.auc import MAX_DISTANCE_M

DEFAULT_RESAMPLES = 2000


@dataclass(frozen=True)
class PairedComparison:
    """Mean ADD-S AUC (percent) of a method and of its baseline on the same instances; their difference."""

    auc: float
    baseline_auc: float
    low: float  # the 2.5th percentile of the resampled difference (method - baseline)
    high: float  # the 97.5th percentile
    better_fraction: float  # of the resamples on which the method's AUC is above the baseline's
    images: int
    resamples: int

    @property
    def difference(self) -> float:
        return self.auc - self.baseline_auc

    def to_dict(self) -> dict[str, Any]:
        return {
            "auc_adds_mean": self.auc,
            "baseline_auc_adds_mean": self.baseline_auc,
            "difference": self.difference,
            "interval_95": [self.low, self.high],
            "better_fraction": self.better_fraction,
            "images": self.images,
            "resamples": self.resamples,
        }

    def format(self) -> str:
        higher = 100.0 * self.better_fraction
        return (
            f"against the baseline: mean ADD-S AUC {self.auc:.2f} vs {self.baseline_auc:.2f}, difference "
            f"{self.difference:+.2f} (95 % interval {self.low:+.2f} to {self.high:+.2f}, paired bootstrap "
            f"over {self.images} images; higher in {higher:.0f} % of {self.resamples} resamples)"
        )


def _instance_key(instance: Any) -> tuple[int, int, int]:
    return (int(instance.scene_id), int(instance.im_id), int(instance.gt_id))


def paired_bootstrap(
    instances: Sequence[Any],
    baseline_instances: Sequence[Any],
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = 0,
    max_distance_m: float = MAX_DISTANCE_M,
) -> PairedComparison:
    """Compare two `EvaluationResult.instances` lists of the same split (matched by scene, image and GT id).

    Deterministic for a given `seed`. Raises ConfigError when the two do not cover the same instances, as
    when the baseline was scored on another split or with other targets.
    """
    ours = {_instance_key(i): i for i in instances}
    theirs = {_instance_key(i): i for i in baseline_instances}
    if set(ours) != set(theirs):
        only_ours, only_theirs = len(set(ours) - set(theirs)), len(set(theirs) - set(ours))
        raise ConfigError(
            f"the baseline was scored on other instances ({only_ours} only in ours, {only_theirs} only in "
            "the baseline's): compare evaluations of the same split and targets"
        )
    if not ours:
        raise ConfigError("no ground-truth instances to compare on")
    if resamples < 1:
        raise ConfigError(f"resamples must be >= 1, got {resamples}")

    by_image: dict[tuple[int, int], list[tuple[int, float, float]]] = defaultdict(list)
    for key, inst in ours.items():
        by_image[key[:2]].append((int(inst.obj_id), float(inst.adds_m), float(theirs[key].adds_m)))
    images = [by_image[k] for k in sorted(by_image)]

    def aucs(image_indices: np.ndarray) -> tuple[float, float]:
        mine: dict[int, list[float]] = defaultdict(list)
        base: dict[int, list[float]] = defaultdict(list)
        for index in image_indices:
            for obj_id, ours_m, theirs_m in images[index]:
                mine[obj_id].append(ours_m)
                base[obj_id].append(theirs_m)
        return (
            mean_over_objects(per_object_auc(mine, max_distance_m)),
            mean_over_objects(per_object_auc(base, max_distance_m)),
        )

    auc, baseline_auc = aucs(np.arange(len(images)))
    rng = np.random.default_rng(seed)
    differences = np.empty(resamples)
    for r in range(resamples):
        a, b = aucs(rng.integers(0, len(images), size=len(images)))
        differences[r] = a - b
    low, high = np.percentile(differences, [2.5, 97.5])
    return PairedComparison(
        auc=auc, baseline_auc=baseline_auc, low=float(low), high=float(high),
        better_fraction=float(np.mean(differences > 0)), images=len(images), resamples=resamples,
    )  # fmt: skip
