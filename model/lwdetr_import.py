"""Import official LW-DETR checkpoints (and CAEv2 encoder-only ones) into a TinyDETR-Pose network.

Rules, per tensor of the target network:
* same key and shape in the file: taken over unchanged ("loaded");
* class heads (`class_embed`, `transformer.enc_out_class_embed.{g}`) with another class count: rows remapped
  when an id map is given (our class i <- the file's row id_map[i], -1 keeps the fresh init), otherwise
  left at their fresh init ("re-initialised");
* query rows (`refpoint_embed`, `query_feat`): group-wise slices when the target has fewer groups or queries;
* encoder heads of groups the target lacks, and everything else only in the file: "dropped";
* the pose heads, or anything missing from the file, keep their fresh init ("re-initialised").

An LW-DETR file is `{'model': state_dict, 'args': argparse.Namespace, ...}`. It is read with
`weights_only=True` and `argparse.Namespace` allow-listed; only if that fails (other pickled objects in
`args`) does it fall back to a full unpickle, which executes code from the file: import only files you trust.
"""

from __future__ import annotations

import argparse
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from model.errors import CheckpointError

CLASS_HEAD_KEY = re.compile(r"^(class_embed|transformer\.enc_out_class_embed\.\d+)\.(weight|bias)$")
GROUP_HEAD_KEY = re.compile(r"^transformer\.enc_(output|output_norm|out_class_embed|out_bbox_embed)\.(\d+)\.")
QUERY_KEYS = ("refpoint_embed.weight", "query_feat.weight")
ENCODER_PREFIX = "backbone.0.encoder."


@dataclass
class ImportReport:
    """What happened to each tensor; `summary()` is the line the CLI prints."""

    loaded: list[str] = field(default_factory=list)
    sliced: list[str] = field(default_factory=list)
    remapped: list[str] = field(default_factory=list)
    reinitialised: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)
    source_kind: str = "lwdetr"

    def summary(self) -> str:
        return (
            f"{self.source_kind}: loaded {len(self.loaded)} tensors ({len(self.sliced)} group-sliced, "
            f"{len(self.remapped)} class-remapped), re-initialised {len(self.reinitialised)}, "
            f"dropped {len(self.dropped)}"
        )


def read_source_state_dict(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], str, dict[str, Any]]:
    """The state dict of an LW-DETR or CAEv2 file, its kind ("lwdetr" or "caev2") and its args (if any)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(path, "no such file")
    try:
        with torch.serialization.safe_globals([argparse.Namespace]):
            data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:
        try:
            data = torch.load(path, map_location="cpu", weights_only=False)
        except Exception as err:
            raise CheckpointError(path, f"cannot read checkpoint ({type(err).__name__}: {err})") from err
    state = _find_state_dict(data)
    if state is None:
        raise CheckpointError(path, "no state dict found (expected a 'model' or 'state_dict' entry)")
    state = {_strip_prefix(k): v for k, v in state.items() if isinstance(v, torch.Tensor)}
    args = (
        vars(data["args"])
        if isinstance(data, dict) and isinstance(data.get("args"), argparse.Namespace)
        else {}
    )
    if any(k.startswith(ENCODER_PREFIX) or k.startswith("transformer.") for k in state):
        return state, "lwdetr", args
    if any(k.startswith("encoder.") for k in state):
        encoder = {
            ENCODER_PREFIX + k[len("encoder.") :]: v for k, v in state.items() if k.startswith("encoder.")
        }
        others = {k: v for k, v in state.items() if not k.startswith("encoder.")}
        return {**encoder, **others}, "caev2", args
    raise CheckpointError(
        path, "neither LW-DETR keys (backbone.0.*, transformer.*) nor CAEv2 keys (encoder.*)"
    )


def _find_state_dict(data: Any) -> dict | None:
    if isinstance(data, dict):
        for key in ("model", "state_dict"):
            if isinstance(data.get(key), dict):
                return data[key]
        if data and all(isinstance(v, torch.Tensor) for v in data.values()):
            return data
    return None


def _strip_prefix(key: str) -> str:
    return key[len("module.") :] if key.startswith("module.") else key


def transfer_weights(
    model: torch.nn.Module,
    source: dict[str, torch.Tensor],
    id_map: list[int] | None = None,
    source_kind: str = "lwdetr",
) -> ImportReport:
    """Copy `source` into `model` by the rules of the module docstring (in place)."""
    config = model.config
    target = model.state_dict()
    report = ImportReport(source_kind=source_kind)
    if id_map is not None and len(id_map) != config.num_classes:
        raise CheckpointError(
            "--id-map", f"has {len(id_map)} entries, the model has {config.num_classes} classes"
        )
    source_groups = _source_group_count(source, config.num_queries)
    new_state: dict[str, torch.Tensor] = {}
    for key, fresh in target.items():
        value = source.get(key)
        if value is None:
            report.reinitialised.append(key)
            continue
        if CLASS_HEAD_KEY.match(key) and id_map is not None:
            new_state[key] = _remap_rows(fresh, value, id_map)
            report.loaded.append(key)
            report.remapped.append(key)
        elif value.shape == fresh.shape:
            new_state[key] = value.to(fresh.dtype)
            report.loaded.append(key)
        elif key in QUERY_KEYS and value.dim() == 2 and value.shape[1] == fresh.shape[1] and source_groups:
            new_state[key] = _slice_query_rows(fresh, value, config.num_queries, source_groups)
            report.loaded.append(key)
            report.sliced.append(key)
        else:
            report.reinitialised.append(key)
    report.dropped = sorted(set(source) - set(target))
    model.load_state_dict({**target, **new_state}, strict=True)
    return report


def _source_group_count(source: dict[str, torch.Tensor], num_queries: int) -> int:
    rows = source.get("query_feat.weight")
    groups = {int(m.group(2)) for k in source if (m := GROUP_HEAD_KEY.match(k))}
    if groups:
        return max(groups) + 1
    return rows.shape[0] // num_queries if rows is not None and rows.shape[0] % num_queries == 0 else 0


def _slice_query_rows(
    fresh: torch.Tensor, value: torch.Tensor, num_queries: int, source_groups: int
) -> torch.Tensor:
    """Group g of the target takes the first rows of the file's group g; extra groups keep their init."""
    result = fresh.clone()
    source_queries = value.shape[0] // source_groups
    rows = min(num_queries, source_queries)
    for group in range(min(fresh.shape[0] // num_queries, source_groups)):
        dst, src = group * num_queries, group * source_queries
        result[dst : dst + rows] = value[src : src + rows]
    return result


def _remap_rows(fresh: torch.Tensor, value: torch.Tensor, id_map: list[int]) -> torch.Tensor:
    result = fresh.clone()
    for row, source_row in enumerate(id_map):
        if source_row < 0:
            continue
        if source_row >= value.shape[0]:
            raise CheckpointError(
                "--id-map", f"row {source_row} is outside the file's {value.shape[0]} classes"
            )
        result[row] = value[source_row]
    return result


def import_checkpoint(
    path: str | os.PathLike, model: torch.nn.Module, id_map: list[int] | None = None
) -> ImportReport:
    """Read an LW-DETR or CAEv2 file and transfer its weights into `model`."""
    source, kind, _ = read_source_state_dict(path)
    if kind == "lwdetr":
        _check_compatible(path, model, source)
    return transfer_weights(model, source, id_map, kind)


def _check_compatible(
    path: str | os.PathLike, model: torch.nn.Module, source: dict[str, torch.Tensor]
) -> None:
    """Refuse a file of another architecture (e.g. an LW-DETR-small into tiny), rather than half-load it."""
    target = model.state_dict()
    for key in ("backbone.0.encoder.blocks.0.attn.qkv.weight", "transformer.decoder.layers.0.linear1.weight"):
        if key in source and key in target and source[key].shape != target[key].shape:
            raise CheckpointError(
                path,
                f"{key} has shape {tuple(source[key].shape)}, the model needs {tuple(target[key].shape)}",
            )
    depth = {int(m.group(1)) for k in source if (m := re.match(r"^backbone\.0\.encoder\.blocks\.(\d+)\.", k))}
    if depth and max(depth) + 1 != model.config.encoder.depth:
        raise CheckpointError(
            path, f"the file's ViT has {max(depth) + 1} blocks, the model config {model.config.encoder.depth}"
        )
