"""Where a training step's time goes, by part of the network: forward, backward and optimiser apart.

torch.profiler records every op; module hooks open a named range around each part's forward, so a forward
op belongs to the innermost part around it. A backward op belongs to the part whose forward op created its
autograd node (the profiler gives both the same sequence number), so the backward of, say, the ViT's
attention is counted there and not in one anonymous "backward" line. Self CPU time only: a part's time is
its ops' own time, never counted twice.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import torch
from torch import nn
from torch.profiler import ProfilerActivity, profile, record_function

BACKWARD_NODE = "autograd::engine::evaluate_function: "
SAMPLING_OPS = ("aten::grid_sampler_2d", "aten::grid_sampler_2d_backward")
SAMPLING = "deformable decoder: grid_sample"
MATCHER = "Hungarian matcher (scipy)"
ADDS = "loss: ADD-S (nearest neighbours)"
OPTIMISER = "optimiser: clip + AdamW + zero_grad"
ACCUMULATE = "backward: gradient accumulation"
UNLABELLED = "other (outside the parts)"


def part_of(name: str) -> str | None:
    """The part a module (by qualified name in `TinyDETRPose`) belongs to; None: its parent's part."""
    if name.startswith("backbone.0.encoder"):
        if ".attn" in name:
            return "ViT encoder: attention"
        if ".mlp" in name:
            return "ViT encoder: MLP"
        return "ViT encoder: norms, residuals, embedding" if name == "backbone.0.encoder" else None
    if name == "backbone.0.projector":
        return "projector (C2f + LayerNorm)"
    if name.startswith("transformer.decoder"):
        if name.endswith(".self_attn"):
            return "deformable decoder: self-attention"
        if name.endswith(".cross_attn"):
            return "deformable decoder: cross-attention projections"
        if name.endswith((".linear1", ".linear2")):
            return "deformable decoder: FFN"
        return "deformable decoder: norms, residuals, query pos" if name == "transformer.decoder" else None
    if name == "transformer":
        return "two-stage selection"
    if name in ("", "class_embed", "bbox_embed", "pose_heads"):
        return "heads and pose decoding"
    return None


@contextmanager
def labelled_parts(model: nn.Module, criterion: nn.Module) -> Iterator[None]:
    """Named profiler ranges around each part's forward, the matcher and ADD-S, while inside."""
    import training.losses as losses_module

    def opener(label: str) -> Callable:
        def pre_hook(module: nn.Module, args: object) -> None:
            ranges.append(record_function(label).__enter__())

        return pre_hook

    def closer(module: nn.Module, args: object, output: object) -> None:
        ranges.pop().__exit__(None, None, None)

    def labelled(label: str, fn: Callable) -> Callable:
        def call(*args: object, **kwargs: object) -> object:
            with record_function(label):
                return fn(*args, **kwargs)

        return call

    ranges: list = []
    handles = []
    for name, module in model.named_modules():
        label = part_of(name)
        if label is not None:
            handles += [module.register_forward_pre_hook(opener(label)), module.register_forward_hook(closer)]
    matcher, adds = criterion.matcher, losses_module.adds_distance
    criterion.matcher = labelled(MATCHER, matcher)
    losses_module.adds_distance = labelled(ADDS, adds)
    handles.append(criterion.register_forward_pre_hook(opener("loss: other terms")))
    handles.append(criterion.register_forward_hook(closer))
    try:
        yield
    finally:
        for handle in handles:
            handle.remove()
        criterion.matcher, losses_module.adds_distance = matcher, adds


def _label(event, labels: set[str], seq_label: dict[int, str]) -> tuple[str, bool]:  # noqa: ANN001
    """(part, is_backward) of one profiler event: the innermost backward node or named range around it."""
    node = event
    while node is not None:
        if node.name.startswith(BACKWARD_NODE):
            if node.sequence_nr < 0:
                return ACCUMULATE, True
            return seq_label.get(node.sequence_nr, UNLABELLED), True
        if node.name in labels:
            return node.name, False
        node = node.cpu_parent
    return UNLABELLED, False


def attribute(events, labels: set[str], by_op: bool = False) -> dict[str, dict[str, float]]:  # noqa: ANN001
    """Self CPU seconds per part: {"part": {"forward": s, "backward": s}} (by_op: per "part / op")."""
    seq_label: dict[int, str] = {}
    table: dict[str, dict[str, float]] = defaultdict(lambda: {"forward": 0.0, "backward": 0.0})
    for event in sorted(events, key=lambda e: e.time_range.start):
        label, backward = _label(event, labels, seq_label)
        is_node = event.name.startswith(BACKWARD_NODE) or (
            event.cpu_parent is not None and event.cpu_parent.name.startswith(BACKWARD_NODE)
        )
        if event.sequence_nr >= 0 and not is_node:
            seq_label[event.sequence_nr] = label  # the last op of a number is the one that made the node
        if event.name in SAMPLING_OPS:
            label = SAMPLING
        if by_op:
            label = f"{label} / {event.name}"
        table[label]["backward" if backward else "forward"] += event.self_cpu_time_total / 1e6
    return dict(table)


def profile_by_part(
    model: nn.Module,
    criterion: nn.Module,
    optimizer: torch.optim.Optimizer,
    images: torch.Tensor,
    intrinsics: torch.Tensor,
    targets: list[dict[str, torch.Tensor]],
    input_hw: tuple[int, int],
    by_op: bool = False,
) -> dict[str, dict[str, float]]:
    """One warmed-up training step under the profiler, its self CPU time attributed to the parts."""

    def step() -> None:
        loss = criterion(model(images, intrinsics), targets, input_hw).total
        loss.backward()
        with record_function(OPTIMISER):
            torch.nn.utils.clip_grad_norm_(model.parameters(), 0.1)
            optimizer.step()
            optimizer.zero_grad(set_to_none=True)

    step()  # warm-up (and the optimiser's state)
    with labelled_parts(model, criterion):
        labels = {part_of(name) for name, _ in model.named_modules()} - {None}
        labels |= {MATCHER, ADDS, OPTIMISER, "loss: other terms"}
        with profile(activities=[ProfilerActivity.CPU]) as result:
            step()
    return attribute(result.events(), labels, by_op)


def print_table(table: dict[str, dict[str, float]], rows: int | None = None) -> None:
    """A markdown table, largest part first (the first `rows` parts if given)."""
    total = sum(row["forward"] + row["backward"] for row in table.values())
    print("| part | forward s | backward s | total s | share |\n|---|---:|---:|---:|---:|")
    ranked = sorted(table.items(), key=lambda item: -(item[1]["forward"] + item[1]["backward"]))
    for label, row in ranked[:rows]:
        both = row["forward"] + row["backward"]
        print(f"| {label} | {row['forward']:.3f} | {row['backward']:.3f} | {both:.3f} | {both / total:.1%} |")
    forward = sum(row["forward"] for row in table.values())
    print(f"| all | {forward:.3f} | {total - forward:.3f} | {total:.3f} | 100% |")
