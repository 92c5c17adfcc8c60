"""CAE-style ViT encoder of LW-DETR (ViT-T: 192 dims, 12 heads, 6 blocks) with 4 x 4 windows.

The tokens are kept window-major for the whole encoder: (B, h, w, C) is cut once into the fixed 4 x 4 grid of
windows, (B * 16, h/4 * w/4, C). A window block attends within each window; a global block views the same
memory as (B, h * w, C). Global attention has no positional bias, so attending over window-major tokens is
exactly the same as over row-major ones; only the feature taps are put back into spatial order.

Attention goes through `F.scaled_dot_product_attention` (measured 2x faster than the naive softmax(QK^T)V on
CPU, numerically the same). The state-dict keys are those of LW-DETR's `backbone.0.encoder`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from model.config import EncoderConfig

LAYER_NORM_EPS = 1e-6


# Up to this many tokens the explicit softmax(q k^T) v trains faster on the CPU than SDPA's flash kernel,
# whose backward recomputes the probabilities block by block (forward + backward, 2 threads: 4 x 4 windows
# of 100 tokens 1.3x, the decoder's 100-query groups 1.25x); global attention over 400 - 1600 tokens is
# 1.15 - 1.7x faster through SDPA.
EXPLICIT_ATTENTION_MAX_TOKENS = 128


def scaled_dot_product_attention(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, scale: float
) -> torch.Tensor:
    """softmax(q k^T * scale) v over (..., tokens, head_dim): SDPA, or the same product written out for
    short sequences in CPU training (inference, tracing and export always take SDPA)."""
    explicit = (
        q.device.type == "cpu"
        and q.shape[-2] <= EXPLICIT_ATTENTION_MAX_TOKENS
        and k.shape[-2] <= EXPLICIT_ATTENTION_MAX_TOKENS
        and torch.is_grad_enabled()
        and not torch.jit.is_tracing()
        and not torch.jit.is_scripting()
        and not torch.onnx.is_in_onnx_export()
    )
    if explicit:
        return torch.matmul(q * scale, k.transpose(-1, -2)).softmax(-1).matmul(v)
    return F.scaled_dot_product_attention(q, k, v, scale=scale)


class CAEAttention(nn.Module):
    """Multi-head self-attention with CAE biases: q and v have a bias, k has none."""

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.scale = (dim // num_heads) ** -0.5
        self.qkv = nn.Linear(dim, dim * 3, bias=False)
        self.q_bias = nn.Parameter(torch.zeros(dim))
        self.v_bias = nn.Parameter(torch.zeros(dim))
        self.proj = nn.Linear(dim, dim)
        self.fused_export = (
            False  # export the core as onnxruntime's MultiHeadAttention (model.fused_attention)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch, tokens, dim = x.shape
        bias = torch.cat([self.q_bias, torch.zeros_like(self.q_bias), self.v_bias])
        qkv = F.linear(x, self.qkv.weight, bias)
        if self.fused_export and torch.onnx.is_in_onnx_export():
            from model.fused_attention import FusedAttention

            q, k, v = qkv[..., :dim], qkv[..., dim : 2 * dim], qkv[..., 2 * dim :]
            return self.proj(FusedAttention.apply(q, k, v, self.num_heads, self.scale))
        qkv = qkv.reshape(batch, tokens, 3, self.num_heads, dim // self.num_heads).permute(2, 0, 3, 1, 4)
        # unbind, not qkv[i]: the backward of three selects fills three zero tensors of the whole qkv and
        # adds them; unbind's backward stacks once. An explicit scale keeps the exported graph from
        # computing 1/sqrt(d) from runtime shapes.
        q, k, v = qkv.unbind(0) if torch.is_grad_enabled() else (qkv[0], qkv[1], qkv[2])
        out = scaled_dot_product_attention(q, k, v, self.scale)
        return self.proj(out.transpose(1, 2).reshape(batch, tokens, dim))


def eager_cpu_inference(x: torch.Tensor) -> bool:
    """Float32 CPU inference outside tracing: where a cache may replace recomputation.

    A cache would be baked into a trace, so training, tracing and export keep recomputing.
    """
    return (
        x.device.type == "cpu"
        and x.dtype == torch.float32
        and not torch.is_grad_enabled()
        and not torch.jit.is_tracing()
        and not torch.jit.is_scripting()
        and not torch.onnx.is_in_onnx_export()
    )


class Mlp(nn.Module):
    """fc1 -> GELU -> fc2 (timm's `Mlp` keys)."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Block(nn.Module):
    """Pre-norm transformer block with layer scale; `window` blocks attend inside each window only."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float, layer_scale: float, window: bool) -> None:
        super().__init__()
        self.window = window
        self.norm1 = nn.LayerNorm(dim, eps=LAYER_NORM_EPS)
        self.attn = CAEAttention(dim, num_heads)
        self.norm2 = nn.LayerNorm(dim, eps=LAYER_NORM_EPS)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))
        self.gamma_1 = nn.Parameter(torch.full((dim,), layer_scale))
        self.gamma_2 = nn.Parameter(torch.full((dim,), layer_scale))

    def forward(self, x: torch.Tensor, num_windows: int) -> torch.Tensor:
        """x: (B * num_windows, tokens per window, C), window-major."""
        if self.window:
            x = x + self.gamma_1 * self.attn(self.norm1(x))
        else:
            windows, per_window, dim = x.shape
            flat = x.reshape(windows // num_windows, num_windows * per_window, dim)
            x = x + self.gamma_1 * self.attn(self.norm1(flat)).reshape(windows, per_window, dim)
        return x + self.gamma_2 * self.mlp(self.norm2(x))


class PatchEmbed(nn.Module):
    def __init__(self, patch_size: int, dim: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).permute(0, 2, 3, 1)  # (B, h, w, C)


class ViTEncoder(nn.Module):
    """Returns the raw outputs of the configured blocks as (B, C, H/16, W/16) maps (no final norm), stored
    channels-last (`torch.channels_last`)."""

    def __init__(self, config: EncoderConfig) -> None:
        super().__init__()
        self.config = config
        dim = config.embed_dim
        self.patch_embed = PatchEmbed(config.patch_size, dim)
        grid = config.pretrain_img_size // config.patch_size
        self.pos_embed = nn.Parameter(torch.zeros(1, grid * grid + 1, dim))  # + the CAE cls slot
        self.blocks = nn.ModuleList(
            Block(
                dim,
                config.num_heads,
                config.mlp_ratio,
                config.layer_scale_init,
                i in config.window_block_indexes,
            )
            for i in range(config.depth)
        )
        # Set by `freeze_position_embedding` for export: a fixed-size graph needs no bicubic Resize op.
        self.register_buffer("frozen_pos_embed", None, persistent=False)
        self._pos_embed_cache: tuple[tuple[int, int, int, int], torch.Tensor] | None = None
        self._init_weights()

    def _init_weights(self) -> None:
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.trunc_normal_(module.weight, std=0.02)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
            elif isinstance(module, nn.LayerNorm):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)

    def position_embedding(self, h: int, w: int) -> torch.Tensor:
        """The 14 x 14 pretraining grid (cls slot dropped) resized bicubically to (1, h, w, C)."""
        if self.frozen_pos_embed is not None and tuple(self.frozen_pos_embed.shape[1:3]) == (h, w):
            return self.frozen_pos_embed
        # In inference the resize (2.5 ms at 640x640) is cached per grid size; the parameter's version
        # counter and storage invalidate it when weights are loaded or changed in place.
        cacheable = eager_cpu_inference(self.pos_embed)
        key = (h, w, self.pos_embed._version, self.pos_embed.data_ptr())
        if cacheable and self._pos_embed_cache is not None and self._pos_embed_cache[0] == key:
            return self._pos_embed_cache[1]
        grid = int(round((self.pos_embed.shape[1] - 1) ** 0.5))
        pos = self.pos_embed[:, 1:].reshape(1, grid, grid, -1).permute(0, 3, 1, 2)
        if (h, w) != (grid, grid):
            pos = F.interpolate(pos, size=(h, w), mode="bicubic", align_corners=False)
        pos = pos.permute(0, 2, 3, 1)
        if cacheable:
            self._pos_embed_cache = (key, pos)
        return pos

    def freeze_position_embedding(self, h: int, w: int) -> None:
        """Precompute the resized embedding for one token grid (used by the exporter)."""
        self.frozen_pos_embed = None
        with torch.no_grad():
            self.frozen_pos_embed = self.position_embedding(h, w).detach().clone()

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        side = self.config.num_windows_side
        x = self.patch_embed(images)
        batch, h, w, dim = x.shape
        h, w = int(h), int(w)
        if h % side or w % side:
            raise ValueError(f"token grid {h}x{w} is not divisible into {side}x{side} windows")
        x = x + self.position_embedding(h, w)
        wh, ww = h // side, w // side
        x = x.reshape(batch, side, wh, side, ww, dim).permute(0, 1, 3, 2, 4, 5)
        x = x.reshape(batch * side * side, wh * ww, dim)
        features = []
        for index, block in enumerate(self.blocks):
            x = block(x, side * side)
            if index in self.config.out_feature_indexes:
                # Un-partition into a (B, h, w, C) buffer and hand it on as a channels-last (B, C, h, w)
                # view: the projector's convolutions run channels-last and need no layout reorder.
                spatial = x.reshape(batch, side, side, wh, ww, dim).permute(0, 1, 3, 2, 4, 5)
                features.append(spatial.reshape(batch, h, w, dim).permute(0, 3, 1, 2))
        return features
