"""Multi-scale deformable attention (Deformable DETR) in pure PyTorch, with box-relative sampling offsets.

Sampling is bilinear `grid_sample` (zero padding, align_corners=False), which exports to ONNX GridSample and
runs on TensorRT >= 8.5, so no compiled extension is needed. Spatial shapes are Python ints throughout:
tensors holding shapes break `torch.export` and add shape arithmetic to the ONNX graph.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class MSDeformAttn(nn.Module):
    """Keys: `sampling_offsets`, `attention_weights`, `value_proj`, `output_proj` (as LW-DETR)."""

    def __init__(self, dim: int = 256, num_levels: int = 1, num_heads: int = 16, num_points: int = 2) -> None:
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"dim {dim} is not divisible by {num_heads} heads")
        self.dim, self.num_levels, self.num_heads, self.num_points = dim, num_levels, num_heads, num_points
        self.sampling_offsets = nn.Linear(dim, num_heads * num_levels * num_points * 2)
        self.attention_weights = nn.Linear(dim, num_heads * num_levels * num_points)
        self.value_proj = nn.Linear(dim, dim)
        self.output_proj = nn.Linear(dim, dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Offsets start on a ring of 16 directions, point p at radius p + 1; attention is uniform."""
        nn.init.zeros_(self.sampling_offsets.weight)
        angles = torch.arange(self.num_heads, dtype=torch.float32) * (2.0 * math.pi / self.num_heads)
        grid = torch.stack([angles.cos(), angles.sin()], -1)
        grid = grid / grid.abs().max(-1, keepdim=True)[0]
        grid = grid.view(self.num_heads, 1, 1, 2).repeat(1, self.num_levels, self.num_points, 1)
        grid = grid * torch.arange(1, self.num_points + 1, dtype=torch.float32).view(1, 1, -1, 1)
        with torch.no_grad():
            self.sampling_offsets.bias.copy_(grid.flatten())
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        for proj in (self.value_proj, self.output_proj):
            nn.init.xavier_uniform_(proj.weight)
            nn.init.zeros_(proj.bias)

    def forward(
        self,
        query: torch.Tensor,
        reference_boxes: torch.Tensor,
        value: torch.Tensor,
        spatial_shapes: list[tuple[int, int]],
    ) -> torch.Tensor:
        """query (B, Q, C); reference_boxes (B, Q, L, 4) cxcywh in [0, 1]; value (B, sum h*w, C)."""
        batch, num_queries, _ = query.shape
        heads, levels, points = self.num_heads, self.num_levels, self.num_points
        head_dim = self.dim // heads
        value = self.value_proj(value).view(batch, -1, heads, head_dim)
        offsets = self.sampling_offsets(query).view(batch, num_queries, heads, levels, points, 2)
        weights = self.attention_weights(query).view(batch, num_queries, heads, levels * points)
        weights = weights.softmax(-1).view(batch, num_queries, heads, levels, points)
        centre = reference_boxes[:, :, None, :, None, :2]
        size = reference_boxes[:, :, None, :, None, 2:]
        locations = centre + offsets / points * size * 0.5
        out = deformable_sample(value, spatial_shapes, locations, weights)
        return self.output_proj(out)


def deformable_sample(
    value: torch.Tensor,
    spatial_shapes: list[tuple[int, int]],
    locations: torch.Tensor,
    weights: torch.Tensor,
) -> torch.Tensor:
    """The grid_sample core: value (B, S, heads, d), locations (B, Q, heads, L, P, 2) in [0, 1],
    weights (B, Q, heads, L, P) -> (B, Q, heads * d)."""
    batch, _, heads, head_dim = value.shape
    _, num_queries, _, levels, points, _ = locations.shape
    grids = 2.0 * locations - 1.0
    sampled = []
    start = 0
    for level, (h, w) in enumerate(spatial_shapes):
        level_value = (
            value[:, start : start + h * w].permute(0, 2, 3, 1).reshape(batch * heads, head_dim, h, w)
        )
        start += h * w
        grid = grids[:, :, :, level].permute(0, 2, 1, 3, 4).reshape(batch * heads, num_queries, points, 2)
        sampled.append(
            F.grid_sample(level_value, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        )  # (B * heads, d, Q, P)
    stacked = torch.stack(sampled, dim=-2).flatten(-2)  # (B * heads, d, Q, L * P)
    weights = weights.permute(0, 2, 1, 3, 4).reshape(batch * heads, 1, num_queries, levels * points)
    out = (stacked * weights).sum(-1).view(batch, heads * head_dim, num_queries)
    return out.transpose(1, 2)
