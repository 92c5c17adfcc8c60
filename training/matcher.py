"""Hungarian matching of queries to ground-truth objects, one assignment per Group-DETR query group.

LW-DETR trains with `group_detr` independent groups of `num_queries` queries; each group is matched to all
ground-truth objects on its own, so every object gets one positive query per group. The cost is LW-DETR's
(focal class cost, L1 and -GIoU on the boxes) plus an L1 term between the predicted and ground-truth
projected object centres, which ties the assignment to the pose heads. Rotation and depth stay out of the
cost: they are only meaningful once the query is on the right object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from training.box_ops import cxcywh_to_xyxy, generalized_box_iou

# One assignment per image: (query indices into Q, target indices into n), both int64 and of equal length.
Assignment = tuple[torch.Tensor, torch.Tensor]


@dataclass(frozen=True)
class MatcherConfig:
    """Weights of the matching cost (LW-DETR's class 2, box 5, GIoU 2; our centre term 5)."""

    cost_class: float = 2.0
    cost_box: float = 5.0
    cost_giou: float = 2.0
    cost_center: float = 5.0
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0


def focal_class_cost(logits: torch.Tensor, labels: torch.Tensor, alpha: float, gamma: float) -> torch.Tensor:
    """(Q, C) logits, (n,) labels -> (Q, n): the focal loss of calling the query positive minus negative.

    Computed on the n target columns only (the same numbers as on all C columns, then indexed)."""
    prob = logits[:, labels].sigmoid()
    neg_cost = (1 - alpha) * prob.pow(gamma) * -(1 - prob + 1e-8).log()
    pos_cost = alpha * (1 - prob).pow(gamma) * -(prob + 1e-8).log()
    return pos_cost - neg_cost


class HungarianMatcher:
    """Callable: `matcher(outputs, targets, group_detr)` -> one `Assignment` per image.

    `outputs` holds `pred_logits` (B, Q, C) and `pred_boxes` (B, Q, 4), optionally `pred_centers` (B, Q, 2)
    (the two-stage encoder outputs have none, so their cost has no centre term). `targets` is the list of
    target dicts of `training.data.collate`. Query indices run over all Q = group_detr x num_queries.
    """

    def __init__(self, config: MatcherConfig | None = None) -> None:
        self.config = config or MatcherConfig()

    def cost_matrix(
        self, outputs: dict[str, torch.Tensor], target: dict[str, torch.Tensor], image: int
    ) -> torch.Tensor:
        """The (Q, n) matching cost of one image."""
        cfg = self.config
        logits = outputs["pred_logits"][image].float()
        boxes = outputs["pred_boxes"][image].float()
        tgt_boxes = target["boxes"].float()
        cost = cfg.cost_class * focal_class_cost(logits, target["labels"], cfg.focal_alpha, cfg.focal_gamma)
        cost = cost + cfg.cost_box * torch.cdist(boxes, tgt_boxes, p=1)
        cost = cost - cfg.cost_giou * generalized_box_iou(cxcywh_to_xyxy(boxes), cxcywh_to_xyxy(tgt_boxes))
        if cfg.cost_center and "pred_centers" in outputs:
            centers = outputs["pred_centers"][image].float()
            cost = cost + cfg.cost_center * torch.cdist(centers, target["centers"].float(), p=1)
        return cost

    @torch.no_grad()
    def __call__(
        self, outputs: dict[str, torch.Tensor], targets: list[dict[str, torch.Tensor]], group_detr: int = 1
    ) -> list[Assignment]:
        num_total = outputs["pred_logits"].shape[1]
        if num_total % group_detr:
            raise ValueError(f"{num_total} queries do not split into {group_detr} groups")
        group_size = num_total // group_detr
        assignments: list[Assignment] = []
        for image, target in enumerate(targets):
            n = int(target["labels"].numel())
            if n == 0:
                empty = torch.empty(0, dtype=torch.int64)
                assignments.append((empty, empty.clone()))
                continue
            cost = self.cost_matrix(outputs, target, image)
            # Non-finite costs (a diverged prediction) would make scipy refuse; make them just expensive.
            cost = torch.nan_to_num(cost, nan=1e8, posinf=1e8, neginf=-1e8).cpu().numpy()
            query_parts, target_parts = [], []
            for group in range(group_detr):
                rows, cols = linear_sum_assignment(cost[group * group_size : (group + 1) * group_size])
                query_parts.append(rows + group * group_size)
                target_parts.append(cols)
            assignments.append(
                (
                    torch.as_tensor(np.concatenate(query_parts), dtype=torch.int64),
                    torch.as_tensor(np.concatenate(target_parts), dtype=torch.int64),
                )
            )
        return assignments
