"""Engine outputs -> the response: per query its best label, the score threshold and class filter, boxes
back in original pixels, duplicate suppression, then the `Detection` models and the `PredictResponse` with
its stage timings. The app and `LocalPredictor` both answer through `predict_response`.
"""

from __future__ import annotations

import functools

import numpy as np
from pydantic import TypeAdapter

from model import camera
from model.onnx_contract import EngineMetadata
from service.engine import EngineOutputs
from service.geometry import box_overlaps, quaternions_xyzw
from service.inputs import DUPLICATE_CENTRE_FRACTION, DUPLICATE_IOU, PredictOptions
from service.preprocessing import DecodedFrame, PreparedFrame
from service.schemas import Detection, ImageSize, PredictResponse, Timings

# One validation call for a frame's detections (a third cheaper than one model at a time).
_DETECTIONS = TypeAdapter(list[Detection])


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
    return _DETECTIONS.validate_python([
        {"class_id": label, "label": class_names[label], "obj_id": meta.obj_id(label), "score": score,
         "box_xyxy": box, "rotation": R, "quaternion_xyzw": quaternion, "translation_m": t,
         "center_px": centre, "depth_m": t[2]}
        for label, score, box, R, quaternion, t, centre in rows
    ])  # fmt: skip


def predict_response(
    request_id: str,
    meta: EngineMetadata,
    decoded: DecodedFrame,
    detections: list[Detection],
    queue_ms: float,
    inference_ms: float,
    postprocess_ms: float,
    total_ms: float,
) -> PredictResponse:
    """The answer to one request: the engine's name and version, the image's size, the stage timings."""
    return PredictResponse(
        request_id=request_id,
        model_name=meta.model_name,
        model_version=meta.model_version,
        image=ImageSize(width=decoded.header.width, height=decoded.header.height),
        timings=Timings(
            decode_ms=decoded.decode_ms,
            preprocess_ms=decoded.preprocess_ms,
            queue_ms=queue_ms,
            inference_ms=inference_ms,
            postprocess_ms=postprocess_ms,
            total_ms=total_ms,
        ),
        detections=detections,
    )
