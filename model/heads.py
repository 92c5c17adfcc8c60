"""Per-query prediction heads: LW-DETR's class and box heads and the three pose heads.

Box and centre heads are re-parametrised on the query's reference box r = (cx, cy, w, h):
box = (r_xy + d_xy * r_wh, exp(d_wh) * r_wh) and projected centre c = r_xy + d_c * r_wh. The centre of an
object's projected origin lies near its box centre and scales with the box, so expressing it in box units
gives the head a target of order 1 at every object size, and its zero-initialised last layer starts at the
box centre (the same reasoning as LW-DETR's box re-parametrisation).

Rotation: 6 numbers = the first two columns of R (r11, r21, r31, r12, r22, r32), orthonormalised by
Gram-Schmidt (`model.geometry.rot6d_to_matrix`). Depth: the log of the canonical depth (model/camera.py),
regressed directly or, with `pose.depth_from_box`, through the object's size across its predicted box.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from model.config import ModelConfig


class MLP(nn.Module):
    """Linear layers with ReLU in between (not after the last); keys `layers.{i}` as in LW-DETR."""

    def __init__(self, in_dim: int, hidden_dim: int, out_dim: int, num_layers: int) -> None:
        super().__init__()
        dims = [in_dim] + [hidden_dim] * (num_layers - 1)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims, dims[1:] + [out_dim], strict=True))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for index, layer in enumerate(self.layers):
            x = layer(x)
            if index < len(self.layers) - 1:
                x = torch.relu(x)
        return x

    def zero_last_layer(self) -> None:
        nn.init.zeros_(self.layers[-1].weight)
        nn.init.zeros_(self.layers[-1].bias)


class _MatchedRowsBackward(torch.autograd.Function):
    """y = module(x) for a row-wise module, whose backward runs on the rows with a non-zero gradient only.

    The box and pose losses read the matched queries only (one per object and group: 52 of 1300 queries
    for an image with 4 objects and 13 groups), so the gradient reaching these heads is zero on every other
    row; a plain backward would still multiply all of them. Forward runs without a graph; backward
    recomputes the module on the non-zero rows and differentiates there: the same gradients (zero rows add
    exactly nothing), at a fraction of the cost.
    """

    @staticmethod
    def forward(ctx, module: nn.Module, x: torch.Tensor, *parameters: torch.Tensor) -> torch.Tensor:
        ctx.module = module
        ctx.save_for_backward(x, *parameters)
        with torch.no_grad():
            return module(x)

    @staticmethod
    def backward(ctx, grad_output: torch.Tensor):
        x, *parameters = ctx.saved_tensors
        flat_grad = grad_output.reshape(-1, grad_output.shape[-1])
        rows = flat_grad.ne(0).any(-1).nonzero().squeeze(1)
        flat_x = x.reshape(-1, x.shape[-1])
        inputs = flat_x[rows].detach().requires_grad_(True)
        with torch.enable_grad():
            output = ctx.module(inputs)
        grads = torch.autograd.grad(output, [inputs, *parameters], flat_grad[rows], allow_unused=True)
        grad_x = torch.zeros_like(flat_x).index_copy_(0, rows, grads[0]).view_as(x)
        return (None, grad_x, *grads[1:])


def matched_rows_head(module: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """module(x) for a head whose loss reads few rows (box, pose); see `_MatchedRowsBackward`.

    Only in CPU training outside tracing and autocast: the row search would sync a GPU, and inference,
    tracing and export keep the plain call.
    """
    if (
        x.device.type != "cpu"
        or not torch.is_grad_enabled()
        or torch.is_autocast_enabled("cpu")
        or torch.jit.is_tracing()
        or torch.jit.is_scripting()
        or torch.onnx.is_in_onnx_export()
    ):
        return module(x)
    parameters = [p for p in module.parameters() if p.requires_grad]
    if not parameters and not x.requires_grad:
        return module(x)
    return _MatchedRowsBackward.apply(module, x, *parameters)


PRIOR_PROBABILITY = 0.01


def make_class_head(hidden_dim: int, num_classes: int) -> nn.Linear:
    """Linear(hidden, C) with the focal-loss prior bias -log((1 - p) / p) = -4.595."""
    head = nn.Linear(hidden_dim, num_classes)
    nn.init.constant_(head.bias, -math.log((1.0 - PRIOR_PROBABILITY) / PRIOR_PROBABILITY))
    return head


def make_box_head(hidden_dim: int) -> MLP:
    """MLP(hidden, hidden, 4, 3) whose zero last layer starts every box at its reference."""
    head = MLP(hidden_dim, hidden_dim, 4, 3)
    head.zero_last_layer()
    return head


def reparam_boxes(delta: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """LW-DETR's box re-parametrisation: no sigmoid, no clamp."""
    return torch.cat(
        [delta[..., :2] * reference[..., 2:] + reference[..., :2], delta[..., 2:].exp() * reference[..., 2:]],
        -1,
    )


INITIAL_LOG_BOX_SIZE = math.log(0.13)


class PoseHeads(nn.Module):
    """Rotation (6D), projected centre (2, box-relative) and log canonical depth (1) for each query."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        hidden = config.decoder.hidden_dim
        layers = config.pose.hidden_layers + 1
        self.rotation_embed = MLP(hidden, hidden, 6, layers)
        self.center_embed = MLP(hidden, hidden, 2, layers)
        self.depth_embed = MLP(hidden, hidden, 1, layers)
        # Start at the identity rotation (relative to the viewing ray), the box centre, and canonical depth
        # 1 m or, box-relative, an object 13 cm across its box (the median of YCB-V objects' visible boxes).
        for head in (self.rotation_embed, self.center_embed, self.depth_embed):
            head.zero_last_layer()
        with torch.no_grad():
            self.rotation_embed.layers[-1].bias.copy_(torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]))
            if config.pose.depth_from_box:
                self.depth_embed.layers[-1].bias.fill_(INITIAL_LOG_BOX_SIZE)

    def forward(
        self, hs: torch.Tensor, reference: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """hs (..., Q, C), references (..., Q, 4) -> rot6d (..., Q, 6), centre (..., Q, 2), depth (..., Q).

        The depth output is the log canonical depth, or with `pose.depth_from_box` the log size that
        `model.geometry.log_depth_from_box` turns into it.
        """
        rot6d = matched_rows_head(self.rotation_embed, hs)
        centers = reference[..., :2] + matched_rows_head(self.center_embed, hs) * reference[..., 2:]
        log_depth = matched_rows_head(self.depth_embed, hs).squeeze(-1)
        return rot6d, centers, log_depth
