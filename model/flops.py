"""Parameter counts (training and inference) and FLOPs of the network at its configured input size.

FLOPs are counted by `torch.utils.flop_counter.FlopCounterMode` as 2 x multiply-accumulates over matmul,
conv and attention ops (elementwise ops, norms, softmax and grid_sample are not counted). LW-DETR's README
"FLOPs" are multiply-accumulates (GMACs = GFLOPs / 2), so both are reported.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import torch
from torch import nn

from model.tinydetr_pose import QUERY_TABLES

GROUP_HEAD = re.compile(r"^transformer\.enc_(output|output_norm|out_class_embed|out_bbox_embed)\.(\d+)\.")


@dataclass(frozen=True)
class ParameterCounts:
    training: int  # every trainable parameter (all Group-DETR groups)
    inference: int  # those group 0 uses at inference
    pose_heads: int  # the pose heads alone (in both counts)

    @property
    def detection_training(self) -> int:
        return self.training - self.pose_heads

    @property
    def detection_inference(self) -> int:
        return self.inference - self.pose_heads


def count_parameters(model: nn.Module) -> ParameterCounts:
    """Count trainable parameters; inference excludes the query rows and encoder heads of groups 1..G-1."""
    num_queries = model.config.num_queries
    training = inference = pose = 0
    for name, parameter in model.named_parameters():
        if not parameter.requires_grad:
            continue
        size = parameter.numel()
        training += size
        if name.startswith("pose_heads."):
            pose += size
        match = GROUP_HEAD.match(name)
        if match and int(match.group(2)) > 0:
            continue
        if name in QUERY_TABLES:
            size = num_queries * parameter.shape[1]
        inference += size
    return ParameterCounts(training=training, inference=inference, pose_heads=pose)


@dataclass(frozen=True)
class FlopCount:
    flops: int  # 2 x MAC
    input_hw: tuple[int, int]
    by_op: dict[str, int]

    @property
    def gflops(self) -> float:
        return self.flops / 1e9

    @property
    def gmacs(self) -> float:
        return self.flops / 2e9


def count_flops(
    model: nn.Module, input_hw: tuple[int, int] | None = None, training: bool = False
) -> FlopCount:
    """FLOPs of one batch-1 forward (eval mode: group 0 only, decoding included; training: all groups)."""
    from torch.utils.flop_counter import FlopCounterMode

    from model.export import default_intrinsics

    config = model.config
    height, width = input_hw if input_hw is not None else (config.input_height, config.input_width)
    images = torch.zeros(1, 3, height, width)
    intrinsics = default_intrinsics(height, width)[None]
    was_training = model.training
    model.train(training)
    counter = FlopCounterMode(display=False, custom_mapping=cpu_attention_flop_mapping())
    try:
        # Grad mode stays on: FlopCounterMode's module tracker asserts on parameter views made under no_grad.
        with counter:
            model(images, intrinsics)
    finally:
        model.train(was_training)
    by_op = {
        str(op).split(".")[-1] if "." in str(op) else str(op): int(n)
        for op, n in counter.get_flop_counts()["Global"].items()
    }
    return FlopCount(flops=int(counter.get_total_flops()), input_hw=(height, width), by_op=by_op)


def cpu_attention_flop_mapping() -> dict:
    """`custom_mapping` for FlopCounterMode: the CPU flash-attention kernel that SDPA dispatches to is
    missing from torch's FLOP registry (without this its FLOPs count as 0); count it like the other SDPA
    kernels (the two batched matmuls QK^T and AV)."""
    from torch.utils.flop_counter import sdpa_flop_count

    def cpu_flash_attention_flops(query, key, value, *args, out_shape=None, **kwargs) -> int:
        return sdpa_flop_count(query, key, value)  # the counter passes shapes, not tensors

    op = getattr(torch.ops.aten, "_scaled_dot_product_flash_attention_for_cpu", None)
    return {op: cpu_flash_attention_flops} if op is not None else {}


def describe(model: nn.Module, input_hw: tuple[int, int] | None = None) -> str:
    """The report `tinypose info` prints."""
    counts = count_parameters(model)
    flops = count_flops(model, input_hw)
    config = model.config
    h, w = flops.input_hw
    lines = [
        f"model: {config.name}, {config.num_classes} classes,"
        f" {config.num_queries} queries x {config.group_detr} groups",
        f"parameters (training, all {config.group_detr} groups): {counts.training:,}"
        f"  (detection {counts.detection_training:,} + pose heads {counts.pose_heads:,})",
        f"parameters (inference, group 0):      {counts.inference:,}"
        f"  (detection {counts.detection_inference:,} + pose heads {counts.pose_heads:,})",
        f"compute at {h}x{w}, batch 1, eval: {flops.gflops:.2f} GFLOPs (= 2 x MAC) = {flops.gmacs:.2f} GMACs"
        " (LW-DETR's README 'FLOPs' are MACs)",
    ]
    return "\n".join(lines)
