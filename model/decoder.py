"""LW-DETR's decoder: post-norm layers of group-separated self-attention, deformable cross-attention and FFN.

With lite reference refinement the reference boxes and their query position embedding are computed once,
before the first layer, and shared by all layers; every layer's output goes through the shared final
LayerNorm and feeds the (shared) heads. Keys follow `transformer.decoder` of LW-DETR.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from model.config import DecoderConfig
from model.deformable_attention import MSDeformAttn
from model.heads import MLP
from model.vit import scaled_dot_product_attention


class PackedSelfAttention(nn.Module):
    """Multi-head attention with `nn.MultiheadAttention`'s packed keys, run through SDPA.

    Written out (not `nn.MultiheadAttention`) so that eval, tracing and export all take the same path.
    """

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.in_proj_weight = nn.Parameter(torch.empty(3 * dim, dim))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * dim))
        self.out_proj = nn.Linear(dim, dim)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.out_proj.bias)

    def forward(self, query_key: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
        """query_key: the input of q and k (B, Q, C); value: (B, Q, C)."""
        batch, tokens, dim = value.shape
        w_qk, w_v = self.in_proj_weight.split([2 * dim, dim])
        b_qk, b_v = self.in_proj_bias.split([2 * dim, dim])
        head_dim = dim // self.num_heads
        qk = F.linear(query_key, w_qk, b_qk).view(batch, tokens, 2, self.num_heads, head_dim)
        qk = qk.permute(2, 0, 3, 1, 4)
        v = F.linear(value, w_v, b_v).view(batch, tokens, self.num_heads, head_dim).transpose(1, 2)
        q, k = qk.unbind(0) if torch.is_grad_enabled() else (qk[0], qk[1])  # see model.vit.CAEAttention
        out = scaled_dot_product_attention(q, k, v, head_dim**-0.5)
        return self.out_proj(out.transpose(1, 2).reshape(batch, tokens, dim))


class DecoderLayer(nn.Module):
    def __init__(self, config: DecoderConfig) -> None:
        super().__init__()
        dim = config.hidden_dim
        self.self_attn = PackedSelfAttention(dim, config.self_attn_heads)
        self.norm1 = nn.LayerNorm(dim)
        self.cross_attn = MSDeformAttn(dim, config.num_levels, config.cross_attn_heads, config.num_points)
        self.norm2 = nn.LayerNorm(dim)
        self.linear1 = nn.Linear(dim, config.ffn_dim)
        self.linear2 = nn.Linear(config.ffn_dim, dim)
        self.norm3 = nn.LayerNorm(dim)

    def forward(
        self,
        tgt: torch.Tensor,
        query_pos: torch.Tensor,
        reference_boxes: torch.Tensor,
        memory: torch.Tensor,
        spatial_shapes: list[tuple[int, int]],
        num_groups: int,
    ) -> torch.Tensor:
        """num_groups > 1 splits the queries into groups that attend only among themselves (Group DETR)."""
        query_key = tgt + query_pos
        if num_groups > 1:
            # Each (image, group) is its own attention batch entry. The queries are group-major within an
            # image, so (B, G * k, C) is viewed as (B * G, k, C): no copy in, out or in the backward pass.
            batch, total, dim = tgt.shape
            grouped = (batch * num_groups, total // num_groups, dim)
            attn = self.self_attn(query_key.reshape(grouped), tgt.reshape(grouped)).reshape(batch, total, dim)
        else:
            attn = self.self_attn(query_key, tgt)
        tgt = self.norm1(tgt + attn)
        tgt = self.norm2(tgt + self.cross_attn(tgt + query_pos, reference_boxes, memory, spatial_shapes))
        return self.norm3(tgt + self.linear2(F.relu(self.linear1(tgt))))


def sine_embedding(boxes: torch.Tensor, dim_per_coord: int) -> torch.Tensor:
    """(..., 4) cxcywh -> (..., 4 * dim_per_coord): sin/cos interleaved per coordinate, order (y, x, w, h)."""
    scale = 2.0 * math.pi
    index = torch.arange(dim_per_coord, dtype=torch.float32, device=boxes.device)
    dim_t = 10000.0 ** (2.0 * torch.div(index, 2, rounding_mode="floor") / dim_per_coord)
    embeds = []
    for coord in (1, 0, 2, 3):
        pos = boxes[..., coord, None] * scale / dim_t
        embeds.append(torch.stack([pos[..., 0::2].sin(), pos[..., 1::2].cos()], dim=-1).flatten(-2))
    return torch.cat(embeds, dim=-1)


class Decoder(nn.Module):
    """Returns the normed output of every layer: L tensors (B, Q, C), each read by its own heads (a list, not
    a stacked tensor, so the backward pass adds no stack and per-layer slice copies)."""

    def __init__(self, config: DecoderConfig) -> None:
        super().__init__()
        self.config = config
        dim = config.hidden_dim
        self.layers = nn.ModuleList(DecoderLayer(config) for _ in range(config.num_layers))
        self.norm = nn.LayerNorm(dim)
        self.ref_point_head = MLP(2 * dim, dim, dim, 2)

    def forward(
        self,
        tgt: torch.Tensor,
        reference_boxes: torch.Tensor,
        memory: torch.Tensor,
        spatial_shapes: list[tuple[int, int]],
        num_groups: int,
    ) -> list[torch.Tensor]:
        """tgt (B, Q, C) content queries; reference_boxes (B, Q, 4) cxcywh, fixed for all layers (lite)."""
        query_pos = self.ref_point_head(sine_embedding(reference_boxes, self.config.hidden_dim // 2))
        level_boxes = reference_boxes[:, :, None].expand(-1, -1, self.config.num_levels, -1)
        outputs = []
        for layer in self.layers:
            tgt = layer(tgt, query_pos, level_boxes, memory, spatial_shapes, num_groups)
            outputs.append(self.norm(tgt))
        return outputs
