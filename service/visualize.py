"""Draw each detection's 3D box and axes onto the original frame, so a person can judge a pose at a glance.

When the engine knows the object's model box (`tinypose.object_box_min_m` / `object_box_size_m`), the true
box is drawn: its 8 corners in the model frame, posed by the detection's R, t and projected with the
request's original K, with axes (x red, y green, z blue) half the box's longest edge long. Only for engines
exported without object sizes does it fall back to an estimate: a cube whose edge would fill the 2D box at
the detection's depth (size ~ box_px * depth / f), with axes of that length.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from model import camera
from model.drawing import draw_box_and_axes, pixel
from model.onnx_contract import ObjectBox
from service.schemas import Detection

_TRUE_BOX_BGR = (0, 255, 255)
_ESTIMATED_BOX_BGR = (0, 165, 255)


def estimated_size_m(detection: Detection, K: np.ndarray) -> float:
    """Edge length of a cube that would roughly fill the detection's 2D box at its depth (the fallback)."""
    x0, y0, x1, y1 = detection.box_xyxy
    box_px = max(1.0, 0.5 * ((x1 - x0) + (y1 - y0)))
    return box_px * detection.depth_m / camera.focal_length(K)


def box_corners_model(detection: Detection, K: np.ndarray, box: ObjectBox | None) -> tuple[np.ndarray, float]:
    """The 8 box corners in the model frame (metres) and the axis length: the true box when known."""
    if box is not None:
        return box.corners_m(), 0.5 * max(box.size_m)
    size = estimated_size_m(detection, K)
    return ObjectBox((-size / 2,) * 3, (size,) * 3).corners_m(), size  # type: ignore[arg-type]


def draw_detection(
    image_bgr: np.ndarray, detection: Detection, K: np.ndarray, box: ObjectBox | None = None
) -> None:
    """Draw one detection in place: 3D box (true when `box` is given, else estimated), axes, 2D box, label."""
    import cv2

    corners, axis_length = box_corners_model(detection, K, box)
    thickness = max(1, round(max(image_bgr.shape[:2]) / 400))
    colour = _TRUE_BOX_BGR if box is not None else _ESTIMATED_BOX_BGR
    draw_box_and_axes(
        image_bgr, np.asarray(detection.rotation), np.asarray(detection.translation_m), K, corners, colour,
        axis_length, thickness, thickness + 1,
    )  # fmt: skip
    x0, y0, x1, y1 = detection.box_xyxy
    cv2.rectangle(image_bgr, pixel((x0, y0)), pixel((x1, y1)), (200, 200, 200), 1)
    text = f"{detection.label} {detection.score:.2f} z={detection.depth_m:.2f}m"
    cv2.putText(
        image_bgr, text, pixel((x0, max(12.0, y0 - 4))), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1
    )


def render_detections(
    image_rgb: np.ndarray,
    detections: list[Detection],
    K: np.ndarray,
    object_boxes: Sequence[ObjectBox] | None = None,
    quality: int = 90,
) -> bytes:
    """The annotated frame as JPEG bytes; `object_boxes` (per class index, `EngineMetadata.object_boxes`)
    gives the true boxes, None the estimated ones."""
    import cv2

    canvas = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR)
    for detection in detections:
        box = None if object_boxes is None else object_boxes[detection.class_id]
        draw_detection(canvas, detection, K, box)
    ok, encoded = cv2.imencode(".jpg", canvas, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV always encodes a valid uint8 BGR image
        raise RuntimeError("JPEG encoding failed")
    return encoded.tobytes()
