"""The training objective: LW-DETR's detection losses plus the pose losses, on every decoder layer.

For each output set (final layer, each auxiliary decoder layer, the two-stage encoder proposals) the queries
are matched to the ground truth per Group-DETR group (`training.matcher`), then:

* `class`  IA-BCE (LW-DETR): the target of a matched query is t = p^alpha IoU^(1-alpha), detached and
  clamped at 0.01, and the loss is the BCE against t; unmatched queries get the focal-style negative weight
  p^gamma. Written with log-sigmoid so large logits cannot overflow.
* `box`    L1 of the cxcywh boxes; `giou` 1 - GIoU.
* `center` 1 - OKS of the projected object centre (pose layers only, see `LossConfig.center_sigma`).
* `depth`  smooth-L1 (beta 0.01) of the log canonical depth.
* `adds`   ADD-S over the object's model points, in metres (see `LossConfig.adds_weight`).

Every sum is divided by `num_boxes` = (#ground-truth objects in the batch) x group_detr, averaged over the
distributed processes, as LW-DETR does; so the per-group losses are averaged, not summed. The encoder
proposals have no pose heads and get the detection terms only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F

from training.box_ops import cxcywh_to_xyxy, paired_generalized_iou, paired_iou
from training.matcher import Assignment, HungarianMatcher

DETECTION_TERMS = ("class", "box", "giou")
POSE_TERMS = ("center", "depth", "adds")


@dataclass(frozen=True)
class LossConfig:
    """Loss weights and shapes. A weight of 0 removes the term (and skips its computation)."""

    class_weight: float = 1.0
    box_weight: float = 5.0
    giou_weight: float = 2.0
    center_weight: float = 2.5
    depth_weight: float = 15.0
    # ADD-S is measured in metres. Typical errors during training are 0.005 - 0.1 m, so weight 30 puts the
    # term at 0.15 - 3, the same order as the weighted box terms (5 x L1 of ~0.01 - 0.1 plus 2 x (1 - GIoU)),
    # and the evaluation threshold 0.1 m (AUC) corresponds to a contribution of 3. In millimetres the term
    # would dominate everything by 1000x; relative to the object diameter it would hide that a 1 cm error
    # matters as much on a small object as on a large one, which is what ADD-S AUC measures.
    adds_weight: float = 30.0
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    # OKS spread of the centre "keypoint", as a fraction of s = sqrt(w h) of the ground-truth box:
    # loss = 1 - exp(-d^2 / (2 sigma^2 s^2)), d the centre error in pixels. COCO's keypoint spreads
    # (k = 2 sigma_COCO) range 0.05 - 0.21; the object centre is a larger, less well-localised point than a
    # joint, so we take the widest, 0.2: a centre error of 0.2 s costs 0.39, the gradient peaks there and
    # stays useful up to ~0.6 s, beyond which the L1 centre term of the matcher keeps queries on target.
    center_sigma: float = 0.2
    depth_beta: float = 0.01
    aux_loss: bool = True
    enc_loss: bool = True

    def weight(self, term: str) -> float:
        return float(getattr(self, f"{term}_weight"))


@dataclass
class LossResult:
    """The weighted total to back-propagate and the unweighted terms (`class`, `box_0`, `giou_enc`, ...)."""

    total: torch.Tensor
    terms: dict[str, torch.Tensor]


def ia_bce_loss(
    logits: torch.Tensor,
    positive_index: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    positive_iou: torch.Tensor,
    alpha: float,
    gamma: float,
) -> torch.Tensor:
    """Sum of LW-DETR's IoU-aware BCE over all (image, query, class) logits.

    positive_index = (image, query, class) of the matched pairs; positive_iou their IoU (detached).
    """
    prob = logits.sigmoid()
    pos_weight = torch.zeros_like(logits)
    neg_weight = prob.pow(gamma)
    target = (prob[positive_index].detach().pow(alpha) * positive_iou.pow(1 - alpha)).clamp(min=0.01).detach()
    pos_weight[positive_index] = target.to(pos_weight.dtype)
    neg_weight[positive_index] = (1 - target).to(neg_weight.dtype)
    # -w_pos log(p) - w_neg log(1 - p), with log(1 - p) = logsigmoid(x) - x.
    loss = neg_weight * logits - F.logsigmoid(logits) * (pos_weight + neg_weight)
    return loss.sum()


def oks_center_loss(
    pred_centers: torch.Tensor,
    tgt_centers: torch.Tensor,
    tgt_boxes: torch.Tensor,
    sigma: float,
    input_hw: tuple[int, int] | None,
) -> torch.Tensor:
    """Sum of 1 - OKS over matched pairs (normalised centres/boxes; distances in pixels if input_hw given)."""
    scale = tgt_centers.new_tensor([1.0, 1.0] if input_hw is None else [input_hw[1], input_hw[0]])
    d2 = ((pred_centers - tgt_centers) * scale).pow(2).sum(-1)
    area = (tgt_boxes[:, 2] * scale[0]) * (tgt_boxes[:, 3] * scale[1])
    return (1 - torch.exp(-d2 / (2 * sigma**2 * area.clamp(min=1e-12)))).sum()


# Instances per nearest-neighbour block: 8 x (512 x 512) float32 distances = 8 MiB stay in the cache
# between the matrix product and the argmin; one (n, P, P) block for all n is 2.5x slower (memory-bound).
NEAREST_CHUNK = 8
# Queries beyond this many metres from the model are clipped before the k-d tree search (a diverged
# prediction's NaN or infinity has no nearest point; its distance, computed with gradient, stays non-finite).
FAR_QUERY_M = 1e6


def nearest_neighbour_index(queries: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
    """(n, P, 3), (n, M, 3) -> (n, P): index of each query's nearest candidate, without gradient.

    argmin_j |q - c_j|^2 = argmin_j (|c_j|^2 - 2 q.c_j): one fused baddbmm per block, no |q|^2, clamp or
    sqrt (monotonic, so the argmin is the one of the distance).
    """
    with torch.no_grad():
        queries, candidates = queries.detach(), candidates.detach()
        norms = candidates.pow(2).sum(-1)[:, None, :]
        transposed = candidates.transpose(1, 2)
        nearest = torch.empty(queries.shape[:2], dtype=torch.int64, device=queries.device)
        for start in range(0, queries.shape[0], NEAREST_CHUNK):
            block = slice(start, start + NEAREST_CHUNK)
            scores = torch.baddbmm(norms[block], queries[block], transposed[block], alpha=-2.0)
            torch.argmin(scores, -1, out=nearest[block])
        return nearest


def nearest_model_point(
    queries: torch.Tensor, model_points: torch.Tensor, instance: torch.Tensor
) -> torch.Tensor:
    """(n, P, 3) queries, (m, M, 3) model points, (n,) instance of each query set -> (n, P) nearest index.

    Query set i is searched among the points of instance `instance[i]`. On the CPU one k-d tree per
    instance serves all of its query sets (every group and decoder layer matched to it): O(P log M) per set
    instead of the P x M distance matrix, exact (float64 distances). Elsewhere the blocked matrix product.
    """
    if queries.device.type != "cpu":
        return nearest_neighbour_index(queries, model_points[instance])
    from scipy.spatial import cKDTree

    with torch.no_grad():
        found = np.asarray(queries.detach().to(torch.float64).numpy())
        found = np.clip(np.nan_to_num(found, nan=0.0), -FAR_QUERY_M, FAR_QUERY_M)
        points = model_points.detach().to(torch.float64).numpy()
        instances = instance.numpy()
        nearest = np.empty(queries.shape[:2], dtype=np.int64)
        workers = max(1, torch.get_num_threads())
        for index in np.unique(instances):
            rows = np.flatnonzero(instances == index)
            _, hits = cKDTree(points[index]).query(found[rows].reshape(-1, 3), k=1, workers=workers)
            nearest[rows] = hits.reshape(len(rows), -1)
        return torch.from_numpy(np.minimum(nearest, model_points.shape[1] - 1))


def adds_distance(
    pred_R: torch.Tensor,
    pred_t: torch.Tensor,
    gt_R: torch.Tensor,
    gt_t: torch.Tensor,
    points: torch.Tensor,
    instance: torch.Tensor | None = None,
) -> torch.Tensor:
    """ADD-S per pair (n,): for each ground-truth model point, the distance to the nearest predicted one.

    R (n, 3, 3), t (n, 3) in metres; points (n, P, 3) in the model frame, or (m, P, 3) with `instance` (n,)
    naming each pair's row (pairs of one object then share one search structure). The nearest neighbour is
    searched without gradient, in the model frame of the prediction (|R y + t - x| = |y - R^T (x - t)|
    for a rotation R), and the gradient flows through the chosen pairs only: the gradient of the min, at
    P x 3 memory instead of P x P.
    """
    if instance is None:
        instance = torch.arange(points.shape[0], device=points.device)
    pair_points = points[instance]
    gt_points = pair_points @ gt_R.transpose(-1, -2) + gt_t[:, None, :]
    with torch.no_grad():
        queries = (gt_points - pred_t[:, None, :]) @ pred_R
    nearest = nearest_model_point(queries, points, instance)
    chosen = torch.gather(pair_points, 1, nearest[..., None].expand(-1, -1, 3))
    matched = chosen @ pred_R.transpose(-1, -2) + pred_t[:, None, :]
    return (matched - gt_points).norm(dim=-1).mean(-1)


class SetCriterion(torch.nn.Module):
    """`criterion(outputs, targets)` -> `LossResult`; outputs as documented in docs/architecture.md."""

    def __init__(self, config: LossConfig, matcher: HungarianMatcher, num_queries: int) -> None:
        super().__init__()
        self.config = config
        self.matcher = matcher
        self.num_queries = num_queries

    def forward(
        self,
        outputs: dict,
        targets: list[dict[str, torch.Tensor]],
        input_hw: tuple[int, int] | None = None,
    ) -> LossResult:
        num_total = outputs["pred_logits"].shape[1]
        group_detr = max(1, num_total // self.num_queries)
        num_boxes = self._num_boxes(targets, group_detr, outputs["pred_logits"].device)
        terms: dict[str, torch.Tensor] = {}
        sets: list[tuple[str, dict, bool]] = [("", outputs, True)]
        if self.config.aux_loss:
            sets += [(f"_{i}", aux, True) for i, aux in enumerate(outputs.get("aux_outputs", []))]
        if self.config.enc_loss and "enc_outputs" in outputs:
            sets.append(("_enc", outputs["enc_outputs"], False))
        per_set: list[dict[str, torch.Tensor]] = []
        adds_inputs: list[tuple[torch.Tensor, ...]] = []
        for _, out, with_pose in sets:
            assignment = self.matcher(out, targets, group_detr)
            per_set.append(self._set_losses(out, targets, assignment, num_boxes, with_pose, input_hw))
            if with_pose and self.config.adds_weight:
                adds_inputs.append(self._adds_inputs(out, targets, assignment))
        if adds_inputs:
            # One batched ADD-S for all pose layers: each object's search structure serves every layer.
            model_points = torch.cat([t["points"] for t in targets]).to(outputs["pred_logits"].device).float()
            columns = [torch.cat(column) for column in zip(*adds_inputs, strict=True)]
            distances = adds_distance(*columns[:4], model_points, instance=columns[4])
            sums = distances.split([len(inputs[4]) for inputs in adds_inputs])
            pose_sets = [losses for losses, (_, _, pose) in zip(per_set, sets, strict=True) if pose]
            for losses, part in zip(pose_sets, sums, strict=True):
                losses["adds"] = part.sum() / num_boxes
        for (suffix, _, _), losses in zip(sets, per_set, strict=True):
            terms.update({name + suffix: value for name, value in losses.items()})
        total = sum(self.config.weight(name.split("_")[0]) * value for name, value in terms.items())
        return LossResult(total=total, terms=terms)

    @staticmethod
    def _num_boxes(targets: list[dict], group_detr: int, device: torch.device) -> float:
        count = torch.tensor(float(sum(len(t["labels"]) for t in targets) * group_detr), device=device)
        if dist.is_available() and dist.is_initialized():
            dist.all_reduce(count)
            count = count / dist.get_world_size()
        return max(float(count), 1.0)

    def _set_losses(
        self,
        out: dict,
        targets: list[dict[str, torch.Tensor]],
        assignment: list[Assignment],
        num_boxes: float,
        with_pose: bool,
        input_hw: tuple[int, int] | None,
    ) -> dict[str, torch.Tensor]:
        cfg = self.config
        logits = out["pred_logits"].float()
        device = logits.device
        image_idx = torch.cat([torch.full_like(q, i) for i, (q, _) in enumerate(assignment)]).to(device)
        query_idx = torch.cat([q for q, _ in assignment]).to(device)

        def gather_targets(key: str) -> torch.Tensor:
            pairs = zip(targets, assignment, strict=True)
            return torch.cat([t[key][tgt.to(t[key].device)] for t, (_, tgt) in pairs])

        tgt_boxes = gather_targets("boxes").to(device).float()
        pred_boxes = out["pred_boxes"][image_idx, query_idx].float()
        losses: dict[str, torch.Tensor] = {}
        if cfg.class_weight:
            labels = gather_targets("labels").to(device)
            iou, _ = paired_iou(cxcywh_to_xyxy(pred_boxes.detach()), cxcywh_to_xyxy(tgt_boxes))
            loss = ia_bce_loss(logits, (image_idx, query_idx, labels), iou, cfg.focal_alpha, cfg.focal_gamma)
            losses["class"] = loss / num_boxes
        if cfg.box_weight:
            losses["box"] = F.l1_loss(pred_boxes, tgt_boxes, reduction="sum") / num_boxes
        if cfg.giou_weight:
            giou = paired_generalized_iou(cxcywh_to_xyxy(pred_boxes), cxcywh_to_xyxy(tgt_boxes))
            losses["giou"] = (1 - giou).sum() / num_boxes
        if not with_pose:
            return losses
        if cfg.center_weight:
            pred_centers = out["pred_centers"][image_idx, query_idx].float()
            tgt_centers = gather_targets("centers").to(device).float()
            loss = oks_center_loss(pred_centers, tgt_centers, tgt_boxes, cfg.center_sigma, input_hw)
            losses["center"] = loss / num_boxes
        if cfg.depth_weight:
            pred_depth = out["pred_log_depth"][image_idx, query_idx].float()
            tgt_depth = gather_targets("log_depth").to(device).float()
            loss = F.smooth_l1_loss(pred_depth, tgt_depth, beta=cfg.depth_beta, reduction="sum")
            losses["depth"] = loss / num_boxes
        return losses

    @staticmethod
    def _adds_inputs(
        out: dict, targets: list[dict[str, torch.Tensor]], assignment: list[Assignment]
    ) -> tuple[torch.Tensor, ...]:
        """Per matched pair: predicted R and t, ground-truth R and t, and the object's row in the batch."""
        device = out["pred_rotations"].device
        image_idx = torch.cat([torch.full_like(q, i) for i, (q, _) in enumerate(assignment)]).to(device)
        query_idx = torch.cat([q for q, _ in assignment]).to(device)
        offsets = [0]
        for target in targets[:-1]:
            offsets.append(offsets[-1] + len(target["points"]))
        instance = torch.cat([tgt + offset for (_, tgt), offset in zip(assignment, offsets, strict=True)])
        pairs = list(zip(targets, assignment, strict=True))
        gt_R = torch.cat([t["rotations"][tgt.to(t["rotations"].device)] for t, (_, tgt) in pairs])
        gt_t = torch.cat([t["translations"][tgt.to(t["translations"].device)] for t, (_, tgt) in pairs])
        return (
            out["pred_rotations"][image_idx, query_idx].float(),
            out["pred_translations"][image_idx, query_idx].float(),
            gt_R.to(device).float(),
            gt_t.to(device).float(),
            instance.to(device),
        )
