"""Turn the network's per-query outputs into detections: top-k over queries x classes, no NMS (LW-DETR).

A query may appear several times with different labels. Boxes come out as xyxy in network-input pixels;
the caller maps them to the original image with the letterbox transform (`model.camera.Letterboxed`).
This runs inside the exported ONNX graph too, so it uses only TopK, Gather and elementwise ops.
"""

from __future__ import annotations

import torch
from torch import nn

from model.onnx_contract import OUTPUT_NAMES


def box_cxcywh_to_xyxy(boxes: torch.Tensor) -> torch.Tensor:
    cx, cy, w, h = boxes.unbind(-1)
    return torch.stack([cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h], dim=-1)


def postprocess(outputs: dict, input_hw: tuple[int, int], num_select: int) -> dict[str, torch.Tensor]:
    """outputs: the network's dict (eval mode). Returns `scores` (B, k), `labels` (B, k) int64 class index,
    `boxes` (B, k, 4) xyxy pixels, `rotations` (B, k, 3, 3) and `translations` (B, k, 3) metres."""
    logits = outputs["pred_logits"]
    num_queries, num_classes = int(logits.shape[1]), int(logits.shape[2])
    k = min(num_select, num_queries * num_classes)
    scores, index = torch.topk(logits.sigmoid().flatten(1), k, dim=1)
    labels = index % num_classes
    query = torch.div(index - labels, num_classes, rounding_mode="trunc")  # exact: plain integer Div in ONNX
    height, width = input_hw
    scale = torch.tensor([width, height, width, height], dtype=logits.dtype, device=logits.device)
    boxes = box_cxcywh_to_xyxy(outputs["pred_boxes"]) * scale
    return {
        "scores": scores,
        "labels": labels,
        "boxes": _gather_queries(boxes, query),
        "rotations": _gather_queries(outputs["pred_rotations"].flatten(2), query).unflatten(-1, (3, 3)),
        "translations": _gather_queries(outputs["pred_translations"], query),
    }


def _gather_queries(values: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
    """values (B, Q, D), query (B, k) -> (B, k, D)."""
    return torch.gather(values, 1, query[..., None].expand(-1, -1, values.shape[-1]))


class DetectionModel(nn.Module):
    """Network + decoding in one module: what the ONNX graph holds (eval mode only)."""

    def __init__(self, network: nn.Module, num_select: int) -> None:
        super().__init__()
        self.network = network
        self.num_select = num_select

    def forward(self, images: torch.Tensor, intrinsics: torch.Tensor) -> tuple[torch.Tensor, ...]:
        outputs = self.network(images, intrinsics)
        hw = (int(images.shape[-2]), int(images.shape[-1]))
        result = postprocess(outputs, hw, self.num_select)
        return tuple(result[name] for name in OUTPUT_NAMES)
