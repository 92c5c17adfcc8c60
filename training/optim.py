"""AdamW with LW-DETR's parameter groups, and the learning-rate schedule as a pure function of the step.

Groups (LW-DETR `get_param_dicts` + ViT `get_vit_lr_decay_rate`):
* ViT encoder (`backbone.0.encoder.*`): lr_encoder * layer_decay^(depth + 1 - layer_id) * component_decay^2,
  layer_id 0 for the patch and position embeddings, i + 1 for block i; no weight decay on norms, biases,
  layer-scale gammas and the position embedding.
* decoder (`transformer.decoder.*`): lr * decoder_lr_factor.
* everything else (projector, heads, queries): lr, weight decay everywhere (as LW-DETR).
Because the schedule is a function of the optimiser step only, a resumed run follows the very same curve.
"""

from __future__ import annotations

import math
import re

import torch

from training.config import OptimConfig

ENCODER_PREFIX = "backbone.0.encoder."
DECODER_PREFIX = "transformer.decoder."
NO_DECAY_ENCODER_PARTS = ("gamma", "pos_embed", "rel_pos", "bias", "norm")


def encoder_layer_id(name: str, depth: int) -> int:
    """0 for the embeddings, i + 1 for block i, depth + 1 for anything after the blocks."""
    match = re.search(r"\.blocks\.(\d+)\.", name)
    if match:
        return int(match.group(1)) + 1
    if "patch_embed" in name or "pos_embed" in name:
        return 0
    return depth + 1


def parameter_groups(model: torch.nn.Module, config: OptimConfig, encoder_depth: int) -> list[dict]:
    """One AdamW group per distinct (lr, weight decay); each keeps its `base_lr` for the schedule."""
    groups: dict[tuple[float, float], dict] = {}
    for name, parameter in model.named_parameters():
        if not parameter.requires_grad:
            continue
        weight_decay = config.weight_decay
        if name.startswith(ENCODER_PREFIX):
            layer = encoder_layer_id(name, encoder_depth)
            lr = (
                config.lr_encoder
                * config.layer_decay ** (encoder_depth + 1 - layer)
                * config.component_decay**2
            )
            if any(part in name for part in NO_DECAY_ENCODER_PARTS):
                weight_decay = 0.0
        elif name.startswith(DECODER_PREFIX):
            lr = config.lr * config.decoder_lr_factor
        else:
            lr = config.lr
        group = groups.setdefault((lr, weight_decay), {"params": [], "names": [], "lr": lr, "base_lr": lr})
        group["weight_decay"] = weight_decay
        group["params"].append(parameter)
        group["names"].append(name)
    return list(groups.values())


FUSED_DEVICES = ("cpu", "cuda")


def build_optimizer(model: torch.nn.Module, config: OptimConfig, encoder_depth: int) -> torch.optim.AdamW:
    """AdamW over `parameter_groups`; the fused kernel (one pass per tensor, the same update rule) where the
    parameters allow it: on the 2-core CPU the per-tensor op chain of the default path costs 3x more."""
    groups = parameter_groups(model, config, encoder_depth)
    for group in groups:
        group.pop("names")
    parameters = [p for group in groups for p in group["params"]]
    fused = bool(parameters) and all(
        p.device.type in FUSED_DEVICES and p.dtype.is_floating_point for p in parameters
    )
    return torch.optim.AdamW(
        groups, lr=config.lr, betas=config.betas, weight_decay=config.weight_decay, fused=fused or None
    )


def lr_factor(step: int, total_steps: int, config: OptimConfig) -> float:
    """Multiplier of every group's base lr at optimiser step `step` (0-based)."""
    drop = config.lr_drop_factor if 0 < config.lr_drop_step <= step else 1.0
    if config.warmup_steps > 0 and step < config.warmup_steps:
        return drop * (step + 1) / config.warmup_steps
    if config.schedule == "constant":
        return drop
    span = max(1, total_steps - config.warmup_steps)
    progress = min(1.0, (step - config.warmup_steps) / span)
    return drop * (config.min_lr_ratio + (1 - config.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress)))


def set_lr(optimizer: torch.optim.Optimizer, factor: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = group["base_lr"] * factor
