"""Our checkpoint format: plain tensors and JSON-like data only, so `torch.load(weights_only=True)` reads it.

    {"format": "tinydetr-pose", "format_version": 1, "model": state_dict,
     "config": ModelConfig.to_dict(), "class_names": [...], "metadata": {...}}

Training checkpoints add their own keys (optimiser, EMA, ...); `load_checkpoint` ignores them. Here too:
what of a checkpoint carries over to a network of another config (`load_for_fine_tuning`) and the deployable
form (`inference_checkpoint`), both by LW-DETR's key names.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from model.config import ModelConfig
from model.errors import CheckpointError, ConfigError

FORMAT_NAME = "tinydetr-pose"
FORMAT_VERSION = 1


@dataclass
class Checkpoint:
    """A loaded checkpoint: the state dict, the config it was built with and free-form metadata."""

    state_dict: dict[str, torch.Tensor]
    config: ModelConfig
    metadata: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def class_names(self) -> tuple[str, ...]:
        return self.config.class_names


def checkpoint_dict(
    model: torch.nn.Module, config: ModelConfig, metadata: dict[str, Any] | None = None
) -> dict:
    """The dict that `save_checkpoint` writes (training adds its own keys to it)."""
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "config": config.to_dict(),
        "class_names": list(config.class_names),
        "metadata": dict(metadata or {}),
    }


def save_checkpoint(
    path: str | os.PathLike,
    model: torch.nn.Module,
    config: ModelConfig,
    metadata: dict[str, Any] | None = None,
) -> Path:
    """Write atomically (temp file + rename), so an interrupted save never leaves a truncated file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(checkpoint_dict(model, config, metadata), tmp)
    os.replace(tmp, path)
    return path


def read_checkpoint(path: str | os.PathLike, ema: bool = False) -> Checkpoint:
    """Read and validate a checkpoint file without building the network.

    With `ema`, the weights are the exponential moving average a training checkpoint (`runs/NAME/last.pt`)
    carries: `best.pt` holds them only at epoch ends, this reads them at any saved step.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(path, "no such file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # corrupt file or foreign pickled objects
        if "argparse" in str(err) or "Namespace" in str(err):
            raise CheckpointError(
                path, "an LW-DETR checkpoint? convert it with `tinypose import-lwdetr`"
            ) from err
        raise CheckpointError(
            path, f"not a readable tinydetr-pose checkpoint ({type(err).__name__}: {err})"
        ) from err
    if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
        hint = (
            " (an LW-DETR checkpoint? convert it with `tinypose import-lwdetr`)"
            if _looks_like_lwdetr(data)
            else ""
        )
        raise CheckpointError(path, f"not a {FORMAT_NAME} checkpoint{hint}")
    if data.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(path, f"unsupported format_version {data.get('format_version')!r}")
    for key in ("model", "config"):
        if not isinstance(data.get(key), dict):
            raise CheckpointError(path, f"missing or malformed {key!r}")
    try:
        config = ModelConfig.from_dict(data["config"])
    except ConfigError as err:
        raise CheckpointError(path, f"bad config: {err}") from err
    known = {"format", "format_version", "model", "config", "class_names", "metadata"}
    state_dict, metadata = data["model"], dict(data.get("metadata") or {})
    if ema:
        averaged = data.get("ema")
        if not isinstance(averaged, dict) or not isinstance(averaged.get("module"), dict):
            raise CheckpointError(
                path, "no EMA weights (read a training run's last.pt, of a run with ema.enabled)"
            )
        state_dict = averaged["module"]
        metadata["weights"] = "ema"
        step = (data.get("train_state") or {}).get("step")
        if step is not None:
            metadata["step"] = int(step)
    return Checkpoint(
        state_dict=state_dict,
        config=config,
        metadata=metadata,
        extra={k: v for k, v in data.items() if k not in known},
    )


def load_model(path: str | os.PathLike, ema: bool = False) -> tuple[torch.nn.Module, Checkpoint]:
    """Build the network from a checkpoint's config and load its weights (strict), the EMA ones with `ema`.
    Returns it in eval mode."""
    from model.tinydetr_pose import build_model

    checkpoint = read_checkpoint(path, ema=ema)
    model = build_model(checkpoint.config)
    missing, unexpected = _compare_keys(model.state_dict(), checkpoint.state_dict)
    if missing or unexpected:
        raise CheckpointError(
            path, f"state dict does not match its config: missing {missing[:3]}, unexpected {unexpected[:3]}"
        )
    try:
        model.load_state_dict(checkpoint.state_dict, strict=True)
    except RuntimeError as err:
        raise CheckpointError(path, f"state dict does not match its config: {err}") from err
    return model.eval(), checkpoint


def _compare_keys(expected: dict, found: dict) -> tuple[list[str], list[str]]:
    return sorted(set(expected) - set(found)), sorted(set(found) - set(expected))


def _looks_like_lwdetr(data: Any) -> bool:
    return isinstance(data, dict) and "model" in data and "args" in data


def inference_checkpoint(checkpoint: Checkpoint, half: bool = True) -> dict:
    """The checkpoint a deployment needs: group 0 only (the training-only query groups dropped) and,
    with `half`, float16 storage (weights are cast back to float32 when loaded into the network).

    The result loads with `load_model` like any other checkpoint; LW-DETR's key names are kept.
    """
    from model.tinydetr_pose import build_model

    config = checkpoint.config.replace(group_detr=1)
    expected = build_model(config).state_dict()
    state = {}
    for key, reference in expected.items():
        if key not in checkpoint.state_dict:
            raise CheckpointError("<checkpoint>", f"cannot make an inference checkpoint: {key} is missing")
        value = (
            checkpoint.state_dict[key][: reference.shape[0]]
            if reference.dim()
            else checkpoint.state_dict[key]
        )
        if value.shape != reference.shape:
            raise CheckpointError(
                "<checkpoint>", f"{key} has shape {tuple(value.shape)}, not {tuple(reference.shape)}"
            )
        state[key] = value.half() if half and value.is_floating_point() else value.clone()
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "model": state,
        "config": config.to_dict(),
        "class_names": list(config.class_names),
        "metadata": {**checkpoint.metadata, "storage": "float16" if half else "float32"},
    }


def average_checkpoints(first: Checkpoint, second: Checkpoint, fraction: float = 0.5) -> Checkpoint:
    """The weights `(1 - fraction) * first + fraction * second` of two checkpoints of one network.

    Averaging a fine-tuned checkpoint with the one it started from (weight-space ensembling, as in
    WiSE-FT) keeps much of what the start knew while taking most of what fine-tuning learnt, and often
    beats both on data unlike the fine-tuning set. Both must share the config and every key and shape;
    float tensors are mixed in float32, other tensors (batch-norm counters) are the second's. The metadata
    (object ids, boxes, step) is the second's: pass the start first and the fine-tuned one second.
    """
    if not 0.0 <= fraction <= 1.0:
        raise ConfigError(f"the averaging fraction must lie in [0, 1], got {fraction:g}")
    if first.config.to_dict() != second.config.to_dict():
        raise CheckpointError("<checkpoint>", "cannot average checkpoints of different model configs")
    missing, unexpected = _compare_keys(first.state_dict, second.state_dict)
    if differing := missing + unexpected:
        raise CheckpointError(
            "<checkpoint>", f"cannot average: {len(differing)} keys differ, first {differing[0]}"
        )
    state = {}
    for key, a in first.state_dict.items():
        b = second.state_dict[key]
        if a.shape != b.shape:
            raise CheckpointError(
                "<checkpoint>", f"cannot average: {key} has shapes {tuple(a.shape)} and {tuple(b.shape)}"
            )
        if a.is_floating_point():
            state[key] = ((1.0 - fraction) * a.float() + fraction * b.float()).to(b.dtype)
        else:  # batch-norm counters: the newer count
            state[key] = b.clone()
    return Checkpoint(state_dict=state, config=second.config, metadata=dict(second.metadata))


def load_for_fine_tuning(model: torch.nn.Module, checkpoint: Checkpoint, source: object) -> str:
    """Load into `model` every tensor of `checkpoint` that means the same in `model.config`; returns a
    one-line report naming `source`.

    Tensors of another shape keep their fresh initialisation (another class count, ...), and so do those whose
    output changed meaning (`reinterpreted_keys`); the query embeddings carry over group by group
    (`group_query_tensors`) when the query count per group is the same.
    """
    from model.tinydetr_pose import QUERY_TABLES

    config = model.config
    target = model.state_dict()
    reinitialised = reinterpreted_keys(checkpoint.config, config, target)
    state = dict(checkpoint.state_dict)
    if checkpoint.config.num_queries == config.num_queries:
        shared_groups = min(checkpoint.config.group_detr, config.group_detr)
        state.update(group_query_tensors(state, target, shared_groups * config.num_queries))
    usable = {
        k: v
        for k, v in state.items()
        if k in target and v.shape == target[k].shape and k not in reinitialised
    }
    model.load_state_dict(usable, strict=False)
    report = f"fine-tuning from {source}: loaded {len(usable)} of {len(target)} tensors"
    if config.group_detr > checkpoint.config.group_detr and all(k in usable for k in QUERY_TABLES):
        first, last = checkpoint.config.group_detr, config.group_detr - 1
        groups = f"group {first} starts" if first == last else f"groups {first}-{last} start"
        report += f" (query {groups} fresh: the checkpoint has {checkpoint.config.group_detr})"
    if reinitialised:
        report += f" (kept fresh: {', '.join(sorted(reinitialised))}: the depth parametrisation changed)"
    return report


def group_query_tensors(
    source: dict[str, torch.Tensor], target: dict[str, torch.Tensor], shared_rows: int
) -> dict[str, torch.Tensor]:
    """The source's query embeddings resized to the target's group count.

    An inference checkpoint keeps only query group 0 (all that inference runs), a training one all of its
    groups. Fine-tuning across group counts keeps the groups both have, so group 0, the one that is
    exported, starts as trained; groups the source lacks keep their fresh initialisation, as in group DETR
    (copies of group 0 would stay identical to it: nothing in training tells the groups apart).
    """
    from model.tinydetr_pose import QUERY_TABLES

    resized = {}
    for key in QUERY_TABLES:
        if key not in source or source[key].shape[1:] != target[key].shape[1:]:
            continue
        tensor = target[key].clone()
        tensor[:shared_rows] = source[key][:shared_rows]
        resized[key] = tensor
    return resized


def reinterpreted_keys(source: ModelConfig, target: ModelConfig, state_dict: dict) -> set[str]:
    """Tensors of the source whose output means something else in the target, so they are not loaded.

    Switching `pose.depth_from_box` changes what the depth head's last layer predicts (log depth or log
    size): its weights would be wrong by the log of the box size, so that layer starts afresh while the
    rest of the depth head (its features) is kept.
    """
    if source.pose.depth_from_box == target.pose.depth_from_box:
        return set()
    prefix = "pose_heads.depth_embed.layers."
    last = max(int(k[len(prefix) :].split(".")[0]) for k in state_dict if k.startswith(prefix))
    return {k for k in state_dict if k.startswith(f"{prefix}{last}.")}
