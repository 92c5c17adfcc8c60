"""Encoder attention exported as onnxruntime's fused `com.microsoft.MultiHeadAttention`.

The standard export writes each attention core as MatMul, Mul, Softmax and MatMul over (B, heads, T, T)
scores; onnxruntime runs those one by one and materialises the scores. Its contrib op MultiHeadAttention
takes q, k and v as (B, T, heads x head_dim) and runs the core in one kernel (a flash-attention path on the
CPU), which is where most of the encoder's time goes at 640 x 640. TensorRT has no such op, so this graph
is for onnxruntime (CPU, CUDA): it is `tinypose export`'s default target, `onnxruntime`; `--target
tensorrt` writes the standard graph (`model.export`).

`fuse_encoder_attention(model)` marks a network's encoder attention modules; under `torch.onnx.export` a
marked module emits the fused op through `FusedAttention.symbolic`, and in eager mode it computes exactly
the same product as an unmarked one.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

ORT_DOMAIN = "com.microsoft"
ORT_DOMAIN_VERSION = 1


class FusedAttention(torch.autograd.Function):
    """softmax(q k^T * scale) v for q, k, v of shape (B, T, heads x head_dim), as one op in the export."""

    @staticmethod
    def forward(ctx, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, num_heads: int, scale: float):
        batch, tokens, dim = q.shape

        def heads(x: torch.Tensor) -> torch.Tensor:
            return x.reshape(batch, x.shape[1], num_heads, dim // num_heads).transpose(1, 2)

        out = F.scaled_dot_product_attention(heads(q), heads(k), heads(v), scale=scale)
        return out.transpose(1, 2).reshape(batch, tokens, dim)

    @staticmethod
    def symbolic(g, q, k, v, num_heads: int, scale: float):  # noqa: ANN001, ANN205 - the exporter's API
        out = g.op(f"{ORT_DOMAIN}::MultiHeadAttention", q, k, v, num_heads_i=num_heads, scale_f=scale)
        out.setType(q.type())
        return out


def fuse_encoder_attention(model: nn.Module) -> int:
    """Mark every CAE attention module of `model` for the fused export; returns how many were marked."""
    from model.vit import CAEAttention

    marked = 0
    for module in model.modules():
        if isinstance(module, CAEAttention):
            module.fused_export = True
            marked += 1
    return marked
