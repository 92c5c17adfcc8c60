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
from model.onnx_contract import ObjectBox
from service.schemas import Detection

# Corner i of ObjectBox.corners_m takes the max x if i & 4, max y if i & 2, max z if i & 1.
_BOX_EDGES = ((0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7))
_AXIS_COLOURS_BGR = ((0, 0, 255), (0, 255, 0), (255, 0, 0))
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


def projected_box_corners(detection: Detection, K: np.ndarray, box: ObjectBox | None) -> np.ndarray | None:
    """The box corners (8, 2) in original-image pixels, or None when a corner lies behind the camera."""
    R = np.asarray(detection.rotation, dtype=np.float64)
    t = np.asarray(detection.translation_m, dtype=np.float64)
    corners_model, _ = box_corners_model(detection, K, box)
    corners_cam = corners_model @ R.T + t
    if not (corners_cam[:, 2] > 1e-6).all():
        return None
    return camera.project(corners_cam, K)


def draw_detection(
    image_bgr: np.ndarray, detection: Detection, K: np.ndarray, box: ObjectBox | None = None
) -> None:
    """Draw one detection in place: 3D box (true when `box` is given, else estimated), axes, 2D box, label."""
    import cv2

    R = np.asarray(detection.rotation, dtype=np.float64)
    t = np.asarray(detection.translation_m, dtype=np.float64)
    _, axis_length = box_corners_model(detection, K, box)
    axes_cam = np.vstack([t, (np.eye(3) * axis_length) @ R.T + t])
    thickness = max(1, round(max(image_bgr.shape[:2]) / 400))
    corners = projected_box_corners(detection, K, box)
    if corners is not None:
        colour = _TRUE_BOX_BGR if box is not None else _ESTIMATED_BOX_BGR
        for a, b in _BOX_EDGES:
            cv2.line(image_bgr, _pt(corners[a]), _pt(corners[b]), colour, thickness, cv2.LINE_AA)
    if (axes_cam[:, 2] > 1e-6).all():
        axes = camera.project(axes_cam, K)
        for axis, colour in enumerate(_AXIS_COLOURS_BGR):
            cv2.line(image_bgr, _pt(axes[0]), _pt(axes[axis + 1]), colour, thickness + 1, cv2.LINE_AA)
    x0, y0, x1, y1 = detection.box_xyxy
    cv2.rectangle(image_bgr, _pt((x0, y0)), _pt((x1, y1)), (200, 200, 200), 1)
    text = f"{detection.label} {detection.score:.2f} z={detection.depth_m:.2f}m"
    cv2.putText(
        image_bgr, text, _pt((x0, max(12.0, y0 - 4))), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1
    )


def _pt(xy: object) -> tuple[int, int]:
    x, y = xy  # type: ignore[misc]
    # Continuous pixel coordinates -> OpenCV's integer pixel centres, clamped to stay drawable.
    return int(np.clip(np.floor(x), -32768, 32767)), int(np.clip(np.floor(y), -32768, 32767))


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
