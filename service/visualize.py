"""Draw each detection's 3D box and axes onto the original frame, so a person can judge a pose at a glance.

The engine knows no object sizes, so the cube's edge is estimated from the 2D box and the depth
(size ~ box_px * depth / f); the axes (x red, y green, z blue, OpenCV camera frame) have that length too.
"""

from __future__ import annotations

import numpy as np

from model import camera
from service.schemas import Detection

_CUBE_EDGES = ((0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7))
_AXIS_COLOURS_BGR = ((0, 0, 255), (0, 255, 0), (255, 0, 0))


def estimated_size_m(detection: Detection, K: np.ndarray) -> float:
    """Edge length of a cube that would roughly fill the detection's 2D box at its depth."""
    x0, y0, x1, y1 = detection.box_xyxy
    box_px = max(1.0, 0.5 * ((x1 - x0) + (y1 - y0)))
    return box_px * detection.depth_m / camera.focal_length(K)


def draw_detection(image_bgr: np.ndarray, detection: Detection, K: np.ndarray) -> None:
    """Draw one detection in place: 3D box, axes, 2D box and a label."""
    import cv2

    R = np.asarray(detection.rotation, dtype=np.float64)
    t = np.asarray(detection.translation_m, dtype=np.float64)
    half = estimated_size_m(detection, K) / 2
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    corners_cam = (signs * half) @ R.T + t
    axes_cam = np.vstack([t, (np.eye(3) * 2 * half) @ R.T + t])
    thickness = max(1, round(max(image_bgr.shape[:2]) / 400))
    if (corners_cam[:, 2] > 1e-6).all():
        corners = camera.project(corners_cam, K)
        for a, b in _CUBE_EDGES:
            cv2.line(image_bgr, _pt(corners[a]), _pt(corners[b]), (0, 255, 255), thickness, cv2.LINE_AA)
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
    image_rgb: np.ndarray, detections: list[Detection], K: np.ndarray, quality: int = 90
) -> bytes:
    """The annotated frame as JPEG bytes."""
    import cv2

    canvas = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR)
    for detection in detections:
        draw_detection(canvas, detection, K)
    ok, encoded = cv2.imencode(".jpg", canvas, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV always encodes a valid uint8 BGR image
        raise RuntimeError("JPEG encoding failed")
    return encoded.tobytes()
