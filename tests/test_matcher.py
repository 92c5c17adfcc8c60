"""Hungarian matching per query group: recovers known assignments, respects groups, uses the centre cost."""

from __future__ import annotations

import itertools

import torch

from training.box_ops import (
    box_iou,
    cxcywh_to_xyxy,
    generalized_box_iou,
    paired_generalized_iou,
    xyxy_to_cxcywh,
)
from training.matcher import HungarianMatcher, MatcherConfig, focal_class_cost


def _target(labels, boxes, centers=None):
    boxes = torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4)
    centers = boxes[:, :2].clone() if centers is None else torch.tensor(centers, dtype=torch.float32)
    return {"labels": torch.tensor(labels, dtype=torch.int64), "boxes": boxes, "centers": centers}


def _outputs_from(target, order, num_queries, num_classes, group_detr):
    """Queries that reproduce the targets at the given query positions in every group; the rest are junk."""
    g = torch.Generator().manual_seed(0)
    Q = num_queries * group_detr
    logits = torch.full((1, Q, num_classes), -6.0)
    boxes = torch.rand(1, Q, 4, generator=g) * 0.1 + torch.tensor([0.05, 0.05, 0.02, 0.02])
    centers = boxes[..., :2].clone()
    for group in range(group_detr):
        for tgt, query in enumerate(order[group]):
            q = group * num_queries + query
            logits[0, q, target["labels"][tgt]] = 6.0
            boxes[0, q] = target["boxes"][tgt]
            centers[0, q] = target["centers"][tgt]
    return {"pred_logits": logits, "pred_boxes": boxes, "pred_centers": centers}


def test_box_conversions_and_overlaps():
    boxes = torch.tensor([[0.5, 0.5, 0.2, 0.4], [0.3, 0.6, 0.1, 0.1]])
    assert torch.allclose(xyxy_to_cxcywh(cxcywh_to_xyxy(boxes)), boxes)
    a = torch.tensor([[0.0, 0.0, 2.0, 2.0]])
    b = torch.tensor([[1.0, 1.0, 3.0, 3.0], [4.0, 4.0, 5.0, 5.0]])
    iou, _ = box_iou(a, b)
    assert torch.allclose(iou, torch.tensor([[1 / 7, 0.0]]))
    giou = generalized_box_iou(a, b)
    # Disjoint boxes: IoU 0, enclosing box 25, union 5 -> GIoU = -(25 - 5) / 25.
    assert torch.allclose(giou, torch.tensor([[1 / 7 - (9 - 7) / 9, -20 / 25]]))
    assert torch.allclose(paired_generalized_iou(a.expand(2, 4), b), giou[0])


def test_focal_class_cost_matches_its_formula():
    logits = torch.tensor([[2.0, -1.0, 0.5]])
    p = logits.sigmoid()[0, 1]
    expected = 0.25 * (1 - p) ** 2 * -torch.log(p + 1e-8) - 0.75 * p**2 * -torch.log(1 - p + 1e-8)
    cost = focal_class_cost(logits, torch.tensor([1]), 0.25, 2.0)
    assert torch.allclose(cost[0, 0], expected)
    # A confident correct query must be cheaper than an unsure one.
    assert focal_class_cost(torch.tensor([[5.0], [0.0]]), torch.tensor([0]), 0.25, 2.0)[:, 0].argmin() == 0


def test_recovers_a_different_permutation_in_every_group():
    target = _target([0, 2, 1], [[0.3, 0.3, 0.2, 0.2], [0.7, 0.4, 0.3, 0.1], [0.5, 0.8, 0.1, 0.3]])
    order = [[4, 0, 7], [1, 9, 2], [8, 5, 3]]
    outputs = _outputs_from(target, order, num_queries=10, num_classes=3, group_detr=3)
    ((queries, targets_idx),) = HungarianMatcher()(outputs, [target], group_detr=3)
    assert len(queries) == 9
    for group in range(3):
        in_group = (queries >= group * 10) & (queries < (group + 1) * 10)
        assert in_group.sum() == 3
        pairs = zip(queries[in_group], targets_idx[in_group], strict=True)
        got = {int(t): int(q) - group * 10 for q, t in pairs}
        assert got == {0: order[group][0], 1: order[group][1], 2: order[group][2]}


def test_assignment_is_optimal_against_brute_force():
    g = torch.Generator().manual_seed(3)
    Q, n = 5, 3
    outputs = {
        "pred_logits": torch.randn(1, Q, 4, generator=g),
        "pred_boxes": torch.rand(1, Q, 4, generator=g) * 0.4 + 0.1,
        "pred_centers": torch.rand(1, Q, 2, generator=g),
    }
    target = _target([1, 3, 0], (torch.rand(n, 4, generator=g) * 0.4 + 0.1).tolist())
    target["centers"] = torch.rand(n, 2, generator=g)
    matcher = HungarianMatcher()
    cost = matcher.cost_matrix(outputs, target, 0)
    best = min(sum(cost[q, t] for t, q in enumerate(perm)) for perm in itertools.permutations(range(Q), n))
    ((queries, targets_idx),) = matcher(outputs, [target], group_detr=1)
    assert torch.isclose(cost[queries, targets_idx].sum(), best)


def test_centre_cost_breaks_a_tie_between_identical_boxes():
    target = _target([0], [[0.5, 0.5, 0.2, 0.2]], centers=[[0.55, 0.45]])
    outputs = _outputs_from(target, [[0]], num_queries=2, num_classes=1, group_detr=1)
    outputs["pred_logits"][0, 1] = outputs["pred_logits"][0, 0]
    outputs["pred_boxes"][0, 1] = outputs["pred_boxes"][0, 0]
    outputs["pred_centers"][0, 0] = torch.tensor([0.40, 0.60])  # same box, wrong centre
    outputs["pred_centers"][0, 1] = torch.tensor([0.55, 0.45])
    ((queries, _),) = HungarianMatcher()(outputs, [target])
    assert queries.tolist() == [1]
    ((queries, _),) = HungarianMatcher(MatcherConfig(cost_center=0.0))(outputs, [target])
    assert queries.tolist() == [0]  # without the centre term the tie goes to the first query


def test_empty_targets_and_missing_centres():
    target = _target([0], [[0.5, 0.5, 0.2, 0.2]])
    empty = _target([], [])
    outputs = _outputs_from(target, [[1], [0]], num_queries=3, num_classes=2, group_detr=2)
    outputs["pred_logits"] = outputs["pred_logits"].expand(2, -1, -1)
    outputs["pred_boxes"] = outputs["pred_boxes"].expand(2, -1, -1)
    del outputs["pred_centers"]  # the two-stage encoder outputs have no centres
    result = HungarianMatcher()(outputs, [target, empty], group_detr=2)
    assert result[0][0].tolist() == [1, 3] and result[0][1].tolist() == [0, 0]
    assert result[1][0].numel() == 0 and result[1][1].numel() == 0


def test_non_finite_predictions_do_not_crash_the_assignment():
    target = _target([0], [[0.5, 0.5, 0.2, 0.2]])
    outputs = _outputs_from(target, [[2]], num_queries=3, num_classes=1, group_detr=1)
    outputs["pred_boxes"][0, 0] = float("nan")
    ((queries, _),) = HungarianMatcher()(outputs, [target])
    assert queries.tolist() == [2]
