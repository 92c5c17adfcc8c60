"""The ONNX engine's contract: its input and output names, the `tinypose.*` metadata keys and their reader.

`tinypose export` (model/export.py) writes the metadata, the service (service/engine.py) and the evaluation's
ONNX predictors read it through `parse_metadata`; docs/architecture.md states the contract. This module needs
numpy only: no torch, no onnxruntime.

A missing, malformed or foreign entry becomes one `CheckpointError` naming the file and the key.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.camera import box_corners
from model.errors import CheckpointError

INPUT_NAMES: tuple[str, ...] = ("images", "intrinsics")
OUTPUT_NAMES: tuple[str, ...] = ("scores", "labels", "boxes", "rotations", "translations")

METADATA_PREFIX = "tinypose."
FORMAT_VERSION = "1"
FORMAT_VERSION_KEY = "tinypose.format_version"
# Checkpoint metadata carried into the ONNX file when present: the BOP object id of each class and each
# object's model box in metres (min corner and size), so the service can draw true 3D boxes and name objects.
OBJECT_METADATA_KEYS: tuple[str, ...] = ("obj_ids", "object_box_min_m", "object_box_size_m", "diameters_m")
# The engine's default score threshold: what the service applies to a request that names none.
SCORE_THRESHOLD_KEY = "tinypose.score_threshold"
# The score threshold of a request that names none, for an engine without `tinypose.score_threshold`.
DEFAULT_SCORE_THRESHOLD = 0.5
# The arithmetic of the engine's heavy layers: float32, or int8 (static QDQ quantisation, model/quantize.py).
# An engine without the key is float32 (engines exported before the key existed).
PRECISION_KEY = "tinypose.precision"
PRECISION_FLOAT32 = "float32"
PRECISION_INT8 = "int8"
PRECISIONS: tuple[str, ...] = (PRECISION_FLOAT32, PRECISION_INT8)
# What the encoder attention of the graph is: "fused" (onnxruntime's com.microsoft.MultiHeadAttention, which
# TensorRT cannot build) or "standard" (plain ONNX ops). None for engines exported before the key existed.
ATTENTION_KEY = "tinypose.attention"
ATTENTION_FUSED = "fused"
ATTENTION_STANDARD = "standard"
ATTENTIONS: tuple[str, ...] = (ATTENTION_FUSED, ATTENTION_STANDARD)


def metadata_key(name: str) -> str:
    """The full metadata_props key of a contract field: `class_names` -> `tinypose.class_names`."""
    return METADATA_PREFIX + name


def require_tinypose_engine(keys: Mapping[str, object], path: object) -> None:
    """A CheckpointError unless the metadata keys mark a TinyDETR-Pose engine (any format version)."""
    if FORMAT_VERSION_KEY not in keys:
        raise CheckpointError(path, f"not a TinyDETR-Pose engine (no {FORMAT_VERSION_KEY} metadata)")


@dataclass(frozen=True)
class ObjectBox:
    """An object model's axis-aligned box in its own model frame, metres: min corner and edge lengths."""

    min_m: tuple[float, float, float]
    size_m: tuple[float, float, float]

    def corners_m(self) -> np.ndarray:
        """The 8 corners (8, 3) in the model frame, in `model.camera.box_corners`' order."""
        return box_corners(self.min_m, self.size_m)


@dataclass(frozen=True)
class EngineMetadata:
    """What `tinypose export` writes into the ONNX metadata_props (docs/architecture.md).

    The object fields are None for an engine exported without object metadata (e.g. random init); when
    present they hold one entry per class index. `score_threshold` is the engine's default: what a request
    that names no threshold gets (`tinypose.score_threshold`, else DEFAULT_SCORE_THRESHOLD). `precision` is
    `tinypose.precision` (float32 or int8; float32 where absent); `attention` is `tinypose.attention`
    (fused or standard; None where absent).
    """

    model_name: str
    model_version: str
    class_names: tuple[str, ...]
    input_hw: tuple[int, int]
    image_mean: tuple[float, float, float]
    image_std: tuple[float, float, float]
    num_select: int
    pad_rgb: tuple[int, int, int]
    config: dict
    obj_ids: tuple[int, ...] | None = None
    object_boxes: tuple[ObjectBox, ...] | None = None
    diameters_m: tuple[float, ...] | None = None
    score_threshold: float = DEFAULT_SCORE_THRESHOLD
    precision: str = PRECISION_FLOAT32
    attention: str | None = None

    def obj_id(self, class_id: int) -> int | None:
        """The BOP object id of a class index, or None when the engine does not know it."""
        return None if self.obj_ids is None else self.obj_ids[class_id]

    def object_box(self, class_id: int) -> ObjectBox | None:
        return None if self.object_boxes is None else self.object_boxes[class_id]


def parse_metadata(props: dict[str, str], path: object) -> EngineMetadata:
    """Validate and decode the `tinypose.*` metadata; anything missing means a foreign model."""
    require_tinypose_engine(props, path)
    if props[FORMAT_VERSION_KEY] != FORMAT_VERSION:
        raise CheckpointError(
            path, f"engine format_version {props[FORMAT_VERSION_KEY]!r}, expected {FORMAT_VERSION!r}"
        )

    def field(key: str) -> str:
        full = metadata_key(key)
        if full not in props:
            raise CheckpointError(path, f"metadata {full} is missing")
        return props[full]

    def json_field(key: str) -> object:
        try:
            return json.loads(field(key))
        except json.JSONDecodeError as err:
            raise CheckpointError(path, f"metadata {metadata_key(key)} is not JSON: {err}") from None

    try:
        class_names = tuple(str(name) for name in json_field("class_names"))
        mean = tuple(float(v) for v in json_field("image_mean"))
        std = tuple(float(v) for v in json_field("image_std"))
        pad = tuple(int(v) for v in json_field("pad_rgb"))
        input_hw = (int(field("input_height")), int(field("input_width")))
        num_select = int(field("num_select"))
    except (TypeError, ValueError) as err:
        raise CheckpointError(path, f"malformed tinypose metadata: {err}") from None
    if len(mean) != 3 or len(std) != 3 or len(pad) != 3 or min(std) <= 0:
        raise CheckpointError(path, "metadata image_mean / image_std / pad_rgb must be 3 values (std > 0)")
    if not class_names or min(input_hw) <= 0 or num_select <= 0:
        raise CheckpointError(path, "metadata class_names, input size and num_select must be non-empty")
    config_text = props.get(metadata_key("config"), "{}")
    try:
        config = json.loads(config_text)
    except json.JSONDecodeError:
        config = {}
    obj_ids, object_boxes, diameters = parse_object_metadata(props, len(class_names), path)
    score_threshold = DEFAULT_SCORE_THRESHOLD
    if SCORE_THRESHOLD_KEY in props:
        try:
            score_threshold = float(props[SCORE_THRESHOLD_KEY])
        except ValueError:
            score_threshold = math.nan
        if not 0.0 <= score_threshold <= 1.0:
            raise CheckpointError(path, f"metadata {SCORE_THRESHOLD_KEY} must be a number in [0, 1]")
    precision = props.get(PRECISION_KEY, PRECISION_FLOAT32)
    if precision not in PRECISIONS:
        raise CheckpointError(
            path, f"metadata {PRECISION_KEY} is {precision!r}, expected one of {', '.join(PRECISIONS)}"
        )
    attention = props.get(ATTENTION_KEY)
    if attention is not None and attention not in ATTENTIONS:
        raise CheckpointError(
            path, f"metadata {ATTENTION_KEY} is {attention!r}, expected one of {', '.join(ATTENTIONS)}"
        )
    return EngineMetadata(
        model_name=props.get(metadata_key("model_name"), Path(str(path)).stem),
        model_version=props.get(metadata_key("model_version"), "0"),
        class_names=class_names,
        input_hw=input_hw,
        image_mean=mean,  # type: ignore[arg-type]
        image_std=std,  # type: ignore[arg-type]
        num_select=num_select,
        pad_rgb=pad,  # type: ignore[arg-type]
        config=config if isinstance(config, dict) else {},
        obj_ids=obj_ids,
        object_boxes=object_boxes,
        diameters_m=diameters,
        score_threshold=score_threshold,
        precision=precision,
        attention=attention,
    )


def parse_object_metadata(
    props: dict[str, str], num_classes: int, path: object
) -> tuple[tuple[int, ...] | None, tuple[ObjectBox, ...] | None, tuple[float, ...] | None]:
    """The optional per-class object keys (obj_ids, box min/size, diameters); each absent key is None.

    A present key must be a JSON list with one valid entry per class, else a CheckpointError naming it.
    """

    def per_class(key: str) -> list | None:
        full = metadata_key(key)
        if full not in props:
            return None
        try:
            values = json.loads(props[full])
        except json.JSONDecodeError as err:
            raise CheckpointError(path, f"metadata {full} is not JSON: {err}") from None
        if not isinstance(values, list) or len(values) != num_classes:
            count = len(values) if isinstance(values, list) else type(values).__name__
            raise CheckpointError(path, f"metadata {full} must list {num_classes} entries (one per class), "
                                        f"got {count}")  # fmt: skip
        return values

    def bad(key: str, expected: str) -> CheckpointError:
        return CheckpointError(path, f"metadata {metadata_key(key)} must hold {expected} per class")

    def vector3(key: str, value: object, positive: bool) -> tuple[float, float, float]:
        if not isinstance(value, list) or len(value) != 3 or not all(_is_number(v) for v in value):
            raise bad(key, "3 finite numbers (metres)")
        if positive and min(value) <= 0:
            raise bad(key, "3 positive numbers (metres)")
        return (float(value[0]), float(value[1]), float(value[2]))

    obj_ids = None
    raw_ids = per_class("obj_ids")
    if raw_ids is not None:
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in raw_ids):
            raise bad("obj_ids", "one integer")
        if len(set(raw_ids)) != len(raw_ids):
            raise CheckpointError(path, f"metadata {metadata_key('obj_ids')} repeats an object id")
        obj_ids = tuple(raw_ids)

    raw_min, raw_size = per_class("object_box_min_m"), per_class("object_box_size_m")
    if (raw_min is None) != (raw_size is None):
        missing = "object_box_size_m" if raw_size is None else "object_box_min_m"
        raise CheckpointError(
            path, f"metadata {metadata_key(missing)} is missing (the box needs min and size)"
        )
    object_boxes = None
    if raw_min is not None and raw_size is not None:
        object_boxes = tuple(
            ObjectBox(vector3("object_box_min_m", lo, False), vector3("object_box_size_m", size, True))
            for lo, size in zip(raw_min, raw_size, strict=True)
        )

    diameters = None
    raw_diameters = per_class("diameters_m")
    if raw_diameters is not None:
        if not all(_is_number(v) and v > 0 for v in raw_diameters):
            raise bad("diameters_m", "one positive number (metres)")
        diameters = tuple(float(v) for v in raw_diameters)
    return obj_ids, object_boxes, diameters


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
