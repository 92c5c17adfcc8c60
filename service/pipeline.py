"""Engine outputs -> the response's detections, and the whole request pipeline for in-process use.

The app runs the same stage functions, with the engine call going through the scheduler; `LocalPredictor`
chains them directly for `tinypose predict --model` and for the raw-vs-service benchmarks.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
import uuid
from dataclasses import dataclass

import numpy as np

from model import camera
from service.engine import Engine, EngineMetadata, EngineOutputs
from service.errors import RequestError
from service.geometry import box_overlaps, quaternions_xyzw
from service.preprocessing import PreparedFrame, decode_and_prepare, parse_integer, parse_number
from service.schemas import Detection, ImageSize, PredictResponse, Timings

# The duplicate rule's defaults (service/settings.py may change them).
DUPLICATE_IOU = 0.5
DUPLICATE_CENTRE_FRACTION = 0.25


@dataclass(frozen=True)
class PredictOptions:
    # None: the engine's default threshold (`EngineMetadata.score_threshold`).
    score_threshold: float | None = None
    max_detections: int | None = None
    classes: frozenset[int] | None = None
    # False: each detected object once, under its best class. True: every (query, class) pair of the
    # network's top-k above the threshold, as DETR evaluation uses them (one object may then appear under
    # several labels when the classifier is unsure); implies no duplicate suppression.
    all_labels: bool = False
    # Drop a detection that repeats a higher-scoring one of its class (`distinct_detections`).
    suppress_duplicates: bool = True
    duplicate_iou: float = DUPLICATE_IOU
    duplicate_centre_fraction: float = DUPLICATE_CENTRE_FRACTION


def parse_options(
    score_threshold: object,
    max_detections: object,
    classes: object,
    class_names: tuple[str, ...],
    all_labels: object = None,
    suppress_duplicates: object = None,
    defaults: PredictOptions = PredictOptions(),
) -> PredictOptions:
    """Validate the optional filters; a bad one is a 422 naming the field. What a request leaves out comes
    from `defaults` (the server's settings)."""
    given: dict[str, object] = {}
    if score_threshold is not None:
        threshold = parse_number(score_threshold, "score_threshold")
        if not 0.0 <= threshold <= 1.0:
            raise RequestError(422, "must be a number in [0, 1]", field="score_threshold")
        given["score_threshold"] = threshold
    if max_detections is not None:
        limit = parse_integer(max_detections, "max_detections")
        if limit < 1:
            raise RequestError(422, "must be a positive integer", field="max_detections")
        given["max_detections"] = limit
    if classes not in (None, "", []):
        given["classes"] = _parse_classes(classes, class_names)
    if all_labels is not None:
        given["all_labels"] = _parse_flag(all_labels, "all_labels")
    if suppress_duplicates is not None:
        given["suppress_duplicates"] = _parse_flag(suppress_duplicates, "suppress_duplicates")
    return dataclasses.replace(defaults, **given)


def _parse_flag(value: object, field: str) -> bool:
    """A boolean option from JSON (true/false) or a form field ('true' or 'false')."""
    if isinstance(value, bool):
        return value
    if value in ("true", "false"):
        return value == "true"
    raise RequestError(422, "must be true or false", field=field)


def _parse_classes(classes: object, class_names: tuple[str, ...]) -> frozenset[int]:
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


@functools.lru_cache(maxsize=8)
def _ranked_pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Every pair (i, j) of n ranks with i < j, ordered by i then j (the engine's k is fixed: cached)."""
    above, below = np.triu_indices(n, k=1)
    above.flags.writeable = below.flags.writeable = False
    return above, below


def distinct_detections(
    labels: np.ndarray,
    boxes: np.ndarray,
    translations: np.ndarray,
    diameters_m: tuple[float, ...] | None,
    iou_threshold: float = DUPLICATE_IOU,
    centre_fraction: float = DUPLICATE_CENTRE_FRACTION,
) -> np.ndarray:
    """Mask (n,) of the detections that repeat no higher-ranked one; the inputs are in decreasing score order.

    Greedy, per class: a detection is dropped when an already kept detection of its class overlaps its box
    (xyxy) with IoU above `iou_threshold`, or has its 3D centre (translation, metres) closer than
    `centre_fraction` of the class's diameter; without diameters the box rule alone decides. Each decision
    depends on higher-ranked detections only, so suppressing and then keeping the scores >= t gives what
    keeping the scores >= t and then suppressing gives.
    """
    keep = np.ones(len(labels), dtype=bool)
    # The candidate pairs: same class, i ranked above j, i never decreasing.
    above, below = _ranked_pairs(len(labels))
    same_class = labels[above] == labels[below]
    i, j = above[same_class], below[same_class]
    if not i.size:
        return keep
    repeats = box_overlaps(boxes, i, j, iou_threshold)
    if diameters_m is not None:
        reach = centre_fraction * np.asarray(diameters_m, dtype=np.float64)[labels[i]]
        squared = np.zeros(len(i))
        for coordinate in np.ascontiguousarray(np.asarray(translations, dtype=np.float64).T):
            squared += (coordinate[i] - coordinate[j]) ** 2
        repeats |= squared < reach * reach
    i, j = i[repeats], j[repeats]
    if not i.size:
        return keep
    bounds = (np.flatnonzero(i[1:] != i[:-1]) + 1).tolist()  # where each row's run of pairs starts
    for row, start, stop in zip(i[[0, *bounds]].tolist(), [0, *bounds], [*bounds, len(i)], strict=True):
        if keep[row]:  # final: every row above it has been applied
            keep[j[start:stop]] = False
    return keep


def build_detections(
    outputs: EngineOutputs,
    frame: PreparedFrame,
    K_original: np.ndarray,
    image_hw: tuple[int, int],
    options: PredictOptions,
    meta: EngineMetadata,
) -> list[Detection]:
    """One image's engine outputs as the answer's detections, best first: per query its best label (unless
    `all_labels`), the score threshold (the engine's default unless the options name one), the class filter,
    boxes mapped back to original pixels, duplicate suppression, `max_detections`; the engine metadata's
    `obj_ids` name each detection's BOP object when known."""
    class_names = meta.class_names
    threshold = meta.score_threshold if options.score_threshold is None else options.score_threshold
    scores, labels = outputs.scores[0], outputs.labels[0]
    keep = scores.astype(np.float64) >= threshold  # as the answer's (float64) score compares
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
    order = np.argsort(-scores, kind="stable")
    order = order[keep[order]]
    height, width = image_hw
    boxes = frame.letterboxed.boxes_to_original(outputs.boxes[0][order])
    boxes = np.clip(boxes, 0.0, [width, height, width, height])
    if options.suppress_duplicates and not options.all_labels:
        distinct = distinct_detections(
            labels[order], boxes, translations[order], meta.diameters_m,
            options.duplicate_iou, options.duplicate_centre_fraction,
        )  # fmt: skip
        order, boxes = order[distinct], boxes[distinct]
    if options.max_detections is not None:
        order, boxes = order[: options.max_detections], boxes[: options.max_detections]
    if not len(order):
        return []
    rotations = outputs.rotations[0][order].astype(np.float64)
    rows = zip(
        labels[order].tolist(), scores[order].tolist(), boxes.tolist(), rotations.tolist(),
        quaternions_xyzw(rotations).tolist(), translations[order].tolist(), all_centres[order].tolist(),
        strict=True,
    )  # fmt: skip
    return [
        Detection(
            class_id=label,
            label=class_names[label],
            obj_id=meta.obj_id(label),
            score=score,
            box_xyxy=box,
            rotation=R,
            quaternion_xyzw=quaternion,
            translation_m=t,
            center_px=centre,
            depth_m=t[2],
        )
        for label, score, box, R, quaternion, t, centre in rows
    ]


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
        detections = build_detections(outputs, frame, K, (header.height, header.width), options, meta)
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
