"""Engine outputs -> the response's detections, and the whole request pipeline for in-process use.

The app runs the same stage functions, with the engine call going through the scheduler; `LocalPredictor`
chains them directly for `tinypose predict --model` and for the raw-vs-service benchmarks.
"""

from __future__ import annotations

import json
import time
import uuid
from dataclasses import dataclass

import numpy as np

from model import camera
from service.engine import Engine, EngineOutputs
from service.errors import RequestError
from service.preprocessing import PreparedFrame, decode_and_prepare, parse_integer, parse_number
from service.schemas import Detection, ImageSize, PredictResponse, Timings

DEFAULT_SCORE_THRESHOLD = 0.5


@dataclass(frozen=True)
class PredictOptions:
    score_threshold: float = DEFAULT_SCORE_THRESHOLD
    max_detections: int | None = None
    classes: frozenset[int] | None = None
    # False: each detected object once, under its best class. True: every (query, class) pair of the
    # network's top-k above the threshold, as DETR evaluation uses them (one object may then appear under
    # several labels when the classifier is unsure).
    all_labels: bool = False


def parse_options(
    score_threshold: object,
    max_detections: object,
    classes: object,
    class_names: tuple[str, ...],
    all_labels: object = None,
) -> PredictOptions:
    """Validate the optional filters; a bad one is a 422 naming the field."""
    threshold = DEFAULT_SCORE_THRESHOLD
    if score_threshold is not None:
        threshold = parse_number(score_threshold, "score_threshold")
        if not 0.0 <= threshold <= 1.0:
            raise RequestError(422, "must be a number in [0, 1]", field="score_threshold")
    limit = None
    if max_detections is not None:
        limit = parse_integer(max_detections, "max_detections")
        if limit < 1:
            raise RequestError(422, "must be a positive integer", field="max_detections")
    return PredictOptions(
        threshold, limit, _parse_classes(classes, class_names), _parse_flag(all_labels, "all_labels")
    )


def _parse_flag(value: object, field: str) -> bool:
    """A boolean option from JSON (true/false) or a form field ('true' or 'false'); absent is False."""
    if value is None:
        return False
    if isinstance(value, bool):
        return value
    if value in ("true", "false"):
        return value == "true"
    raise RequestError(422, "must be true or false", field=field)


def _parse_classes(classes: object, class_names: tuple[str, ...]) -> frozenset[int] | None:
    if classes in (None, "", []):
        return None
    if isinstance(classes, str):
        text = classes.strip()
        if text.startswith("["):
            try:
                classes = json.loads(text)
            except (ValueError, RecursionError):  # not JSON, an integer of too many digits, nesting too deep
                raise RequestError(
                    422, "must be a JSON list or comma-separated names/ids", "classes"
                ) from None
        else:
            classes = [part.strip() for part in text.split(",") if part.strip()]
    if not isinstance(classes, list):
        raise RequestError(422, "must be a list of class names or ids", field="classes")
    index = {name: i for i, name in enumerate(class_names)}
    chosen: set[int] = set()
    for item in classes:
        if isinstance(item, int) and not isinstance(item, bool) and 0 <= item < len(class_names):
            chosen.add(item)
        elif isinstance(item, str) and item in index:
            chosen.add(index[item])
        elif isinstance(item, str) and item.isascii() and item.isdigit() and _small(item) < len(class_names):
            chosen.add(_small(item))
        else:
            raise RequestError(422, f"unknown class {str(item)[:40]!r}", field="classes")
    return frozenset(chosen)


def _small(digits: str) -> int:
    """The value of an ASCII digit string, or a number larger than any class count when it is too long."""
    significant = digits.lstrip("0") or "0"
    return int(significant) if len(significant) <= 9 else 10**9


def rotation_to_quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (Shepperd's method, numerically stable)."""
    R = np.asarray(R, dtype=np.float64)
    trace = R[0, 0] + R[1, 1] + R[2, 2]
    candidates = np.array([trace, R[0, 0], R[1, 1], R[2, 2]])
    best = int(np.argmax(candidates))
    if best == 0:
        w = np.sqrt(max(1.0 + trace, 0.0)) / 2
        x, y, z = (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)
    elif best == 1:
        x = np.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 0.0)) / 2
        w, y, z = (R[2, 1] - R[1, 2]) / (4 * x), (R[0, 1] + R[1, 0]) / (4 * x), (R[0, 2] + R[2, 0]) / (4 * x)
    elif best == 2:
        y = np.sqrt(max(1.0 - R[0, 0] + R[1, 1] - R[2, 2], 0.0)) / 2
        w, x, z = (R[0, 2] - R[2, 0]) / (4 * y), (R[0, 1] + R[1, 0]) / (4 * y), (R[1, 2] + R[2, 1]) / (4 * y)
    else:
        z = np.sqrt(max(1.0 - R[0, 0] - R[1, 1] + R[2, 2], 0.0)) / 2
        w, x, y = (R[1, 0] - R[0, 1]) / (4 * z), (R[0, 2] + R[2, 0]) / (4 * z), (R[1, 2] + R[2, 1]) / (4 * z)
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def best_label_per_query(boxes: np.ndarray, translations: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """Mask (k,) of the entries that are their query's highest-scoring label.

    The engine's top-k runs over (query, class) pairs and gathers each entry's box and pose from its query,
    so the entries of one query carry bit-identical boxes and translations: that is the query's identity.
    Applied before the score and class filters, so that a `classes` filter never turns an object's second
    label into its answer.
    """
    order = np.argsort(-scores, kind="stable")
    rows = np.ascontiguousarray(np.concatenate([boxes, translations], axis=1)[order])
    identities = rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()
    _, first = np.unique(identities, return_index=True)  # first = best-scoring entry of each query
    best = np.zeros(scores.shape[0], dtype=bool)
    best[order[first]] = True
    return best


def build_detections(
    outputs: EngineOutputs,
    frame: PreparedFrame,
    K_original: np.ndarray,
    image_hw: tuple[int, int],
    options: PredictOptions,
    class_names: tuple[str, ...],
    obj_ids: tuple[int, ...] | None = None,
) -> list[Detection]:
    """Threshold, filter and map one image's engine outputs back to original pixels; `obj_ids` (per class
    index, from the engine metadata) names each detection's BOP object when known."""
    scores, labels = outputs.scores[0], outputs.labels[0]
    keep = scores >= options.score_threshold
    if not options.all_labels:
        keep &= best_label_per_query(outputs.boxes[0], outputs.translations[0], scores)
    if options.classes is not None:
        keep &= np.isin(labels, list(options.classes))
    keep &= (labels >= 0) & (labels < len(class_names))
    translations = outputs.translations[0].astype(np.float64)
    keep &= np.isfinite(translations).all(axis=1) & (translations[:, 2] > 0)
    keep &= np.isfinite(outputs.rotations[0]).all(axis=(1, 2)) & np.isfinite(outputs.boxes[0]).all(axis=1)
    with np.errstate(all="ignore"):  # extreme (finite) intrinsics may overflow the centre: such are dropped
        all_centres = camera.project(translations, K_original)
    keep &= np.isfinite(all_centres).all(axis=1)
    order = [i for i in np.argsort(-scores, kind="stable") if keep[i]]
    if options.max_detections is not None:
        order = order[: options.max_detections]
    if not order:
        return []
    height, width = image_hw
    boxes = frame.letterboxed.boxes_to_original(outputs.boxes[0][order])
    boxes = np.clip(boxes, 0.0, [width, height, width, height])
    centres = all_centres[order]
    detections = []
    for row, i in enumerate(order):
        R = outputs.rotations[0][i].astype(np.float64)
        detections.append(
            Detection(
                class_id=int(labels[i]),
                label=class_names[int(labels[i])],
                obj_id=None if obj_ids is None else int(obj_ids[int(labels[i])]),
                score=float(scores[i]),
                box_xyxy=[float(v) for v in boxes[row]],
                rotation=[[float(v) for v in r] for r in R],
                quaternion_xyzw=[float(v) for v in rotation_to_quaternion_xyzw(R)],
                translation_m=[float(v) for v in translations[i]],
                center_px=[float(v) for v in centres[row]],
                depth_m=float(translations[i, 2]),
            )
        )
    return detections


class LocalPredictor:
    """The service pipeline in-process (no HTTP): decode, preprocess, engine, postprocess."""

    def __init__(self, engine: Engine, max_pixels: int = 40_000_000, fast_jpeg_decode: bool = True) -> None:
        self.engine = engine
        self.max_pixels = max_pixels
        self.fast_jpeg_decode = fast_jpeg_decode

    def predict(
        self, image_bytes: bytes, K: np.ndarray, options: PredictOptions | None = None
    ) -> PredictResponse:
        options = options or PredictOptions()
        meta = self.engine.metadata
        t0 = time.perf_counter()
        decoded = decode_and_prepare(
            image_bytes, K, False, meta.input_hw, meta.image_mean, meta.image_std, self.max_pixels,
            self.fast_jpeg_decode,
        )  # fmt: skip
        header, frame = decoded.header, decoded.frame
        t2 = time.perf_counter()
        outputs = self.engine.run(frame.tensor, frame.intrinsics)
        t3 = time.perf_counter()
        detections = build_detections(
            outputs, frame, K, (header.height, header.width), options, meta.class_names, meta.obj_ids
        )
        t4 = time.perf_counter()
        return PredictResponse(
            request_id=uuid.uuid4().hex,
            model_name=meta.model_name,
            model_version=meta.model_version,
            image=ImageSize(width=header.width, height=header.height),
            timings=Timings(
                decode_ms=decoded.decode_ms,
                preprocess_ms=decoded.preprocess_ms,
                queue_ms=0.0,
                inference_ms=(t3 - t2) * 1e3,
                postprocess_ms=(t4 - t3) * 1e3,
                total_ms=(t4 - t0) * 1e3,
            ),
            detections=detections,
        )
