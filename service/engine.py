"""The onnxruntime session behind the service: loads an exported engine, reads its metadata, warms it up.

A missing, corrupt or foreign file becomes one `CheckpointError` naming the file, so start-up fails with a
single clear line instead of an onnxruntime traceback.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.errors import CheckpointError

FORMAT_VERSION = "1"
INPUT_NAMES = ("images", "intrinsics")
OUTPUT_NAMES = ("scores", "labels", "boxes", "rotations", "translations")
# The score threshold of a request that names none, for an engine without `tinypose.score_threshold`.
DEFAULT_SCORE_THRESHOLD = 0.5


@dataclass(frozen=True)
class ObjectBox:
    """An object model's axis-aligned box in its own model frame, metres: min corner and edge lengths."""

    min_m: tuple[float, float, float]
    size_m: tuple[float, float, float]

    def corners_m(self) -> np.ndarray:
        """The 8 corners (8, 3) in the model frame; corner i takes max x if i & 4, max y if i & 2, max z
        if i & 1."""
        lo = np.asarray(self.min_m, dtype=np.float64)
        hi = lo + np.asarray(self.size_m, dtype=np.float64)
        takes_max = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], dtype=bool)
        return np.where(takes_max, hi, lo)


@dataclass(frozen=True)
class EngineMetadata:
    """What `tinypose export` writes into the ONNX metadata_props (docs/architecture.md).

    The object fields are None for an engine exported without object metadata (e.g. random init); when
    present they hold one entry per class index. `score_threshold` is the engine's default: what a request
    that names no threshold gets (`tinypose.score_threshold`, else DEFAULT_SCORE_THRESHOLD).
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

    def obj_id(self, class_id: int) -> int | None:
        """The BOP object id of a class index, or None when the engine does not know it."""
        return None if self.obj_ids is None else self.obj_ids[class_id]

    def object_box(self, class_id: int) -> ObjectBox | None:
        return None if self.object_boxes is None else self.object_boxes[class_id]


@dataclass(frozen=True)
class EngineOutputs:
    """One engine call's outputs, batch first: scores (N, k), labels (N, k), boxes (N, k, 4) xyxy in
    network-input pixels, rotations (N, k, 3, 3), translations (N, k, 3) metres."""

    scores: np.ndarray
    labels: np.ndarray
    boxes: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray

    def item(self, index: int) -> EngineOutputs:
        return EngineOutputs(*(array[index : index + 1] for array in self.as_tuple()))

    def as_tuple(self) -> tuple[np.ndarray, ...]:
        return (self.scores, self.labels, self.boxes, self.rotations, self.translations)


def parse_metadata(props: dict[str, str], path: object) -> EngineMetadata:
    """Validate and decode the `tinypose.*` metadata; anything missing means a foreign model."""
    if "tinypose.format_version" not in props:
        raise CheckpointError(path, "not a TinyDETR-Pose engine (no tinypose.format_version metadata)")
    if props["tinypose.format_version"] != FORMAT_VERSION:
        raise CheckpointError(
            path, f"engine format_version {props['tinypose.format_version']!r}, expected {FORMAT_VERSION!r}"
        )

    def field(key: str) -> str:
        full = f"tinypose.{key}"
        if full not in props:
            raise CheckpointError(path, f"metadata {full} is missing")
        return props[full]

    def json_field(key: str) -> object:
        try:
            return json.loads(field(key))
        except json.JSONDecodeError as err:
            raise CheckpointError(path, f"metadata tinypose.{key} is not JSON: {err}") from None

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
    config_text = props.get("tinypose.config", "{}")
    try:
        config = json.loads(config_text)
    except json.JSONDecodeError:
        config = {}
    obj_ids, object_boxes, diameters = parse_object_metadata(props, len(class_names), path)
    score_threshold = DEFAULT_SCORE_THRESHOLD
    if "tinypose.score_threshold" in props:
        try:
            score_threshold = float(props["tinypose.score_threshold"])
        except ValueError:
            score_threshold = math.nan
        if not 0.0 <= score_threshold <= 1.0:
            raise CheckpointError(path, "metadata tinypose.score_threshold must be a number in [0, 1]")
    return EngineMetadata(
        model_name=props.get("tinypose.model_name", Path(str(path)).stem),
        model_version=props.get("tinypose.model_version", "0"),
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
    )


def parse_object_metadata(
    props: dict[str, str], num_classes: int, path: object
) -> tuple[tuple[int, ...] | None, tuple[ObjectBox, ...] | None, tuple[float, ...] | None]:
    """The optional per-class object keys (obj_ids, box min/size, diameters); each absent key is None.

    A present key must be a JSON list with one valid entry per class, else a CheckpointError naming it.
    """

    def per_class(key: str) -> list | None:
        full = f"tinypose.{key}"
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
        return CheckpointError(path, f"metadata tinypose.{key} must hold {expected} per class")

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
            raise CheckpointError(path, "metadata tinypose.obj_ids repeats an object id")
        obj_ids = tuple(raw_ids)

    raw_min, raw_size = per_class("object_box_min_m"), per_class("object_box_size_m")
    if (raw_min is None) != (raw_size is None):
        missing = "object_box_size_m" if raw_size is None else "object_box_min_m"
        raise CheckpointError(path, f"metadata tinypose.{missing} is missing (the box needs min and size)")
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


class Engine:
    """An onnxruntime session and the engine's metadata; `run` is thread-safe and releases the GIL."""

    def __init__(
        self, path: Path | str, providers: list[str], intra_op_threads: int = 0, spin: bool = True
    ) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise CheckpointError(self.path, "model file not found")
        started = time.perf_counter()
        options = ort.SessionOptions()
        options.intra_op_num_threads = int(intra_op_threads)
        options.log_severity_level = 3
        # Spinning keeps idle intra-op threads busy-waiting for the next operator: the fastest choice when the
        # engine owns the cores, but on a small CPU it takes them from the HTTP work between engine calls.
        options.add_session_config_entry("session.intra_op.allow_spinning", "1" if spin else "0")
        try:
            self.session = ort.InferenceSession(str(self.path), sess_options=options, providers=providers)
        except Exception as err:  # onnxruntime raises several private exception types for a bad file
            first_line = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise CheckpointError(self.path, f"cannot load ONNX model: {first_line[:300]}") from None
        self.metadata = parse_metadata(self.session.get_modelmeta().custom_metadata_map, self.path)
        self._check_io()
        self.providers: list[str] = self.session.get_providers()
        self.load_seconds = time.perf_counter() - started
        self.onnxruntime_version: str = ort.__version__

    def _check_io(self) -> None:
        inputs = {item.name for item in self.session.get_inputs()}
        outputs = {item.name for item in self.session.get_outputs()}
        if inputs != set(INPUT_NAMES):
            raise CheckpointError(self.path, f"engine inputs {sorted(inputs)}, expected {list(INPUT_NAMES)}")
        missing = set(OUTPUT_NAMES) - outputs
        if missing:
            raise CheckpointError(self.path, f"engine outputs lack {sorted(missing)}")

    def run(self, images: np.ndarray, intrinsics: np.ndarray) -> EngineOutputs:
        """images (N, 3, H, W) float32 normalised, intrinsics (N, 3, 3) in network-input pixels."""
        feeds = {
            "images": np.ascontiguousarray(images, dtype=np.float32),
            "intrinsics": np.ascontiguousarray(intrinsics, dtype=np.float32),
        }
        scores, labels, boxes, rotations, translations = self.session.run(list(OUTPUT_NAMES), feeds)
        return EngineOutputs(scores, labels.astype(np.int64), boxes, rotations, translations)

    def dummy_inputs(self, batch: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """A mid-grey frame with a plausible K: what warm-up and the raw-engine benchmarks feed."""
        height, width = self.metadata.input_hw
        images = np.zeros((batch, 3, height, width), dtype=np.float32)
        focal = float(max(height, width))
        K = np.array([[focal, 0.0, width / 2], [0.0, focal, height / 2], [0.0, 0.0, 1.0]], dtype=np.float32)
        return images, np.repeat(K[None], batch, axis=0)

    def warm_up(self, runs: int = 2, max_batch: int = 1) -> float:
        """Run the engine `runs` times at batch 1, then once at `max_batch`, so that neither the first
        request nor the first full micro-batch pays onnxruntime's allocations; returns seconds."""
        started = time.perf_counter()
        images, intrinsics = self.dummy_inputs()
        for _ in range(runs):
            self.run(images, intrinsics)
        if runs and max_batch > 1:
            self.run(*self.dummy_inputs(max_batch))
        return time.perf_counter() - started


def load_engine(
    path: Path | str, providers: list[str], intra_op_threads: int = 0, spin: bool = True
) -> Engine:
    """Open an engine with the available subset of `providers` (see settings.resolve_providers)."""
    import onnxruntime as ort

    from service.settings import resolve_providers

    available = ort.get_available_providers()
    return Engine(path, resolve_providers(providers, available), intra_op_threads, spin)
