"""Training objective: IA-BCE, box, GIoU, OKS centre, log-depth and ADD-S terms and their normalisation."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from model.geometry import rot6d_to_matrix
from training.losses import (
    LossConfig,
    SetCriterion,
    adds_distance,
    ia_bce_loss,
    nearest_model_point,
    nearest_neighbour_index,
    oks_center_loss,
)
from training.matcher import HungarianMatcher

P = 64  # model points per object in these tests (512 in training)


def _rotation_z(angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _targets(num_objects=(2, 1), seed=0):
    g = torch.Generator().manual_seed(seed)
    targets = []
    for n in num_objects:
        boxes = torch.cat(
            [torch.rand(n, 2, generator=g) * 0.5 + 0.25, torch.rand(n, 2, generator=g) * 0.2 + 0.1], 1
        )
        targets.append(
            {
                "labels": torch.randint(0, 3, (n,), generator=g),
                "boxes": boxes,
                "centers": boxes[:, :2] + 0.01,
                "rotations": rot6d_to_matrix(torch.randn(n, 6, generator=g)),
                "translations": torch.cat([torch.rand(n, 2, generator=g) * 0.2, torch.rand(n, 1) + 0.5], 1),
                "log_depth": torch.rand(n, generator=g),
                "points": (torch.rand(n, P, 3, generator=g) - 0.5) * 0.1,
            }
        )
    return targets


def _perfect_outputs(targets, num_queries=4, group_detr=2, num_classes=3):
    """Outputs whose query g*num_queries + i reproduces target i exactly (logit 8), the rest far away."""
    B, Q = len(targets), num_queries * group_detr
    out = {
        "pred_logits": torch.full((B, Q, num_classes), -8.0),
        "pred_boxes": torch.tensor([0.05, 0.05, 0.02, 0.02]).repeat(B, Q, 1),
        "pred_centers": torch.full((B, Q, 2), 0.05),
        "pred_log_depth": torch.zeros(B, Q),
        "pred_rotations": torch.eye(3).repeat(B, Q, 1, 1),
        "pred_translations": torch.tensor([0.0, 0.0, 5.0]).repeat(B, Q, 1),
    }
    for b, t in enumerate(targets):
        for group in range(group_detr):
            for i in range(len(t["labels"])):
                q = group * num_queries + i
                out["pred_logits"][b, q, t["labels"][i]] = 8.0
                out["pred_boxes"][b, q] = t["boxes"][i]
                out["pred_centers"][b, q] = t["centers"][i]
                out["pred_log_depth"][b, q] = t["log_depth"][i]
                out["pred_rotations"][b, q] = t["rotations"][i]
                out["pred_translations"][b, q] = t["translations"][i]
    return out


def _criterion(num_queries=4, **weights):
    return SetCriterion(LossConfig(**weights), HungarianMatcher(), num_queries=num_queries)


def test_ia_bce_equals_the_naive_form_and_stays_finite():
    g = torch.Generator().manual_seed(1)
    logits = torch.randn(2, 5, 3, generator=g, dtype=torch.float64) * 3
    index = (torch.tensor([0, 1]), torch.tensor([2, 4]), torch.tensor([1, 0]))
    iou = torch.tensor([0.7, 0.2], dtype=torch.float64)
    p = logits.sigmoid()
    t = (p[index].pow(0.25) * iou.pow(0.75)).clamp(min=0.01)
    pos, neg = torch.zeros_like(p), p.pow(2)
    pos[index], neg[index] = t, 1 - t
    naive = (-pos * p.log() - neg * (1 - p).log()).sum()
    assert torch.allclose(ia_bce_loss(logits, index, iou, 0.25, 2.0), naive)
    huge = torch.tensor([[[200.0, -200.0]]])
    value = ia_bce_loss(
        huge, (torch.tensor([0]), torch.tensor([0]), torch.tensor([1])), torch.tensor([0.5]), 0.25, 2
    )
    assert torch.isfinite(value) and value > 100  # a confident wrong class is expensive, not NaN


def test_oks_centre_loss_in_pixels():
    tgt_boxes = torch.tensor([[0.5, 0.5, 0.1, 0.2]])
    tgt = torch.tensor([[0.5, 0.5]])
    assert oks_center_loss(tgt, tgt, tgt_boxes, 0.2, (100, 200)) == 0
    pred = torch.tensor([[0.51, 0.5]])  # 2 px off in x; s^2 = (0.1*200)(0.2*100) = 400
    expected = 1 - math.exp(-4 / (2 * 0.2**2 * 400))
    assert math.isclose(float(oks_center_loss(pred, tgt, tgt_boxes, 0.2, (100, 200))), expected, rel_tol=1e-5)


def test_adds_is_symmetry_aware_and_equals_brute_force():
    g = torch.Generator().manual_seed(2)
    half = (torch.rand(P // 2, 3, generator=g) - 0.5) * 0.1
    symmetric = torch.cat([half, half @ _rotation_z(math.pi).T])[None]  # invariant under a 180 deg z-turn
    R, t = torch.eye(3)[None], torch.tensor([[0.0, 0.0, 0.6]])
    assert adds_distance(R @ _rotation_z(math.pi), t, R, t, symmetric).item() < 1e-6
    add = ((symmetric @ _rotation_z(math.pi).T) - symmetric).norm(dim=-1).mean()
    assert add > 0.01  # ADD would punish the equivalent pose
    pred_R = rot6d_to_matrix(torch.randn(1, 6, generator=g))
    pred_t = torch.tensor([[0.01, -0.02, 0.62]], requires_grad=True)
    d = adds_distance(pred_R, pred_t, R, t, symmetric)
    brute = torch.cdist(symmetric @ R[0].T + t, symmetric @ pred_R[0].T + pred_t).min(-1).values.mean()
    assert torch.allclose(d[0], brute, atol=1e-6)
    d.sum().backward()
    assert pred_t.grad.abs().sum() > 0


def test_perfect_predictions_cost_nothing_but_the_class_term():
    targets = _targets()
    out = _perfect_outputs(targets)
    result = _criterion()(out, targets)
    for name in ("box", "giou", "center", "depth", "adds"):
        assert result.terms[name].abs() < 1e-5, name
    # With IoU 1 and p ~ 1 the IA-BCE target is ~1, so the class loss is tiny but positive.
    assert 0 < result.terms["class"] < 0.05


def test_losses_grow_with_errors_and_are_averaged_over_groups():
    targets = _targets()
    out = _perfect_outputs(targets)
    criterion = _criterion()
    for b in range(2):
        out["pred_log_depth"][b, [0, 4]] += 0.5  # target 0 of each image, both groups
    out["pred_translations"][0, [0, 4], 2] += 0.03
    result = criterion(out, targets)
    # smooth-L1 with beta 0.01 on an error 0.5 is 0.5 - 0.005; 4 wrong pairs over num_boxes = 3 objects x 2.
    assert torch.isclose(result.terms["depth"], torch.tensor(4 * 0.495 / 6))
    # ADD-S of a pure shift is positive and at most the shift (a nearer point may exist).
    assert 0.001 < result.terms["adds"] <= 2 * 0.03 / 6 + 1e-6
    one_group = _perfect_outputs(targets, group_detr=1)
    one_group["pred_log_depth"][:, 0] += 0.5
    assert torch.isclose(criterion(one_group, targets).terms["depth"], result.terms["depth"])


def test_total_is_the_weighted_sum_over_layers_and_encoder():
    targets = _targets()
    out = _perfect_outputs(targets)
    noisy = {k: v + 0.05 * torch.randn_like(v) if k != "pred_rotations" else v for k, v in out.items()}
    out["aux_outputs"] = [noisy, dict(noisy)]
    out["enc_outputs"] = {"pred_logits": noisy["pred_logits"], "pred_boxes": noisy["pred_boxes"]}
    result = _criterion()(out, targets)
    assert {"class_0", "adds_1", "giou_enc", "box_enc", "class_enc"} <= set(result.terms)
    assert not {"center_enc", "depth_enc", "adds_enc"} & set(result.terms)
    weights = {"class": 1, "box": 5, "giou": 2, "center": 2.5, "depth": 15, "adds": 30}
    expected = sum(weights[k.split("_")[0]] * v for k, v in result.terms.items())
    assert torch.isclose(result.total, expected)


@pytest.mark.parametrize("term", ["class", "box", "giou", "center", "depth", "adds"])
def test_each_term_can_be_zeroed(term):
    targets = _targets()
    out = _perfect_outputs(targets)
    result = _criterion(**{f"{term}_weight": 0.0})(out, targets)
    assert term not in result.terms and len(result.terms) == 5


def test_gradients_reach_every_pose_output():
    targets = _targets()
    out = {k: v.clone().requires_grad_(True) for k, v in _perfect_outputs(targets).items()}
    out["pred_log_depth"].data += 0.1
    out["pred_centers"].data += 0.01
    out["pred_translations"].data += 0.01
    out["pred_boxes"].data += 0.01
    _criterion()(out, targets).total.backward()
    for key in ("pred_logits", "pred_boxes", "pred_centers", "pred_log_depth", "pred_translations"):
        assert out[key].grad.abs().sum() > 0, key


def test_no_targets_gives_only_the_negative_class_loss():
    empty = {
        "labels": torch.zeros(0, dtype=torch.int64),
        "boxes": torch.zeros(0, 4),
        "centers": torch.zeros(0, 2),
        "rotations": torch.zeros(0, 3, 3),
        "translations": torch.zeros(0, 3),
        "log_depth": torch.zeros(0),
        "points": torch.zeros(0, P, 3),
    }
    out = _perfect_outputs([empty])
    out["pred_logits"] = torch.zeros_like(out["pred_logits"])
    result = _criterion()(out, [empty])
    expected = (0.5**2 * -F.logsigmoid(-torch.zeros(1))).item() * out["pred_logits"].numel()
    assert math.isclose(float(result.terms["class"]), expected, rel_tol=1e-5)
    assert all(float(v) == 0 for k, v in result.terms.items() if k != "class")


def _pose_outputs(targets, num_queries=4, group_detr=3, layers=3, seed=5):
    """Random differentiable pose outputs for `layers` decoder layers (the last one first, as the network)."""
    g = torch.Generator().manual_seed(seed)
    B, Q = len(targets), num_queries * group_detr
    leaves, sets = [], []
    for _ in range(layers):
        rot6d = torch.randn(B, Q, 6, generator=g, requires_grad=True)
        translations = (
            torch.rand(B, Q, 3, generator=g) * 0.1 + torch.tensor([0.0, 0.0, 0.6])
        ).requires_grad_()
        leaves += [rot6d, translations]
        sets.append(
            {
                "pred_logits": torch.randn(B, Q, 3, generator=g),
                "pred_boxes": torch.rand(B, Q, 4, generator=g) * 0.3 + 0.2,
                "pred_centers": torch.rand(B, Q, 2, generator=g),
                "pred_log_depth": torch.rand(B, Q, generator=g),
                "pred_rotations": rot6d_to_matrix(rot6d),
                "pred_translations": translations,
            }
        )
    outputs = dict(sets[0])
    outputs["aux_outputs"] = sets[1:]
    return outputs, sets, leaves


def test_batched_adds_equals_a_brute_force_reference_in_value_and_gradient():
    """The k-d tree search over all layers at once against cdist + min per pair, layer by layer, float64."""
    targets = _targets(num_objects=(3, 2), seed=4)
    outputs, sets, leaves = _pose_outputs(targets)
    weights = {f"{term}_weight": 0.0 for term in ("class", "box", "giou", "center", "depth")}
    result = _criterion(**weights)(outputs, targets)
    optimised = torch.autograd.grad(result.total, leaves, retain_graph=True)

    matcher, num_boxes, reference_terms = HungarianMatcher(), 5 * 3, []
    for out in sets:
        total = torch.zeros((), dtype=torch.float64)
        for b, (queries, objects) in enumerate(matcher(out, targets, 3)):
            for q, i in zip(queries.tolist(), objects.tolist(), strict=True):
                points = targets[b]["points"][i].double()
                gt = points @ targets[b]["rotations"][i].double().T + targets[b]["translations"][i].double()
                pred_R, pred_t = out["pred_rotations"][b, q].double(), out["pred_translations"][b, q].double()
                total = total + torch.cdist(gt, points @ pred_R.T + pred_t).min(-1).values.mean()
        reference_terms.append(total / num_boxes)
    reference = torch.autograd.grad(30.0 * sum(reference_terms), leaves)

    for name, expected in zip(("adds", "adds_0", "adds_1"), reference_terms, strict=True):
        assert torch.allclose(result.terms[name].double(), expected, rtol=1e-5, atol=1e-7), name
    for got, expected in zip(optimised, reference, strict=True):
        assert torch.allclose(got.double(), expected.double(), rtol=1e-4, atol=1e-6)


def test_kd_tree_search_finds_the_same_neighbours_as_the_matrix_product():
    g = torch.Generator().manual_seed(6)
    model_points = torch.rand(3, P, 3, generator=g) - 0.5
    instance = torch.tensor([2, 0, 2, 1, 0])
    queries = torch.rand(5, P, 3, generator=g) - 0.5
    tree = nearest_model_point(queries, model_points, instance)
    assert torch.equal(tree, nearest_neighbour_index(queries, model_points[instance]))
    brute = torch.cdist(queries.double(), model_points[instance].double()).argmin(-1)
    assert torch.equal(tree, brute)


def test_a_diverged_prediction_does_not_break_the_search():
    targets = _targets(num_objects=(1,))
    R = torch.eye(3)[None].repeat(2, 1, 1)
    t = torch.tensor([[float("nan"), 0.0, 0.6], [0.0, 0.0, float("inf")]])
    gt_R, gt_t = targets[0]["rotations"].repeat(2, 1, 1), targets[0]["translations"].repeat(2, 1)
    d = adds_distance(R, t, gt_R, gt_t, targets[0]["points"], instance=torch.tensor([0, 0]))
    assert d.shape == (2,) and not torch.isfinite(d).any()
