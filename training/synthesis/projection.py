"""From an OpenCV camera (K, R, t in mm) to what the rasteriser needs: GL's clip matrix and pixel boxes.

Pixels follow BOP: pixel (i, j) covers [i, i+1) x [j, j+1) and is rasterised when its centre (i + 0.5,
j + 0.5) is inside a triangle. The clip matrix maps image row v to GL row v, so a framebuffer read needs no
flip; the image is mirrored against GL's convention, which turns a triangle that is counter-clockwise seen
from outside into a clockwise one on screen (`FRONT_FACE`).
"""

from __future__ import annotations

import numpy as np

NEAR_MM = 10.0
FAR_MM = 20000.0
FRONT_FACE = "cw"  # GL winding of a face seen from the side its (counter-clockwise) normal points to


def projection_from_intrinsics(
    K: np.ndarray, width: int, height: int, pixel_offset: float = 0.0
) -> np.ndarray:
    """GL clip matrix (row-major) that maps camera points to window coordinates equal to K's pixels.

    Window x = u + pixel_offset: with 0 the BOP convention holds (pixel centres at i + 0.5 in K's
    coordinates); 0.5 gives OpenCV's (centres at integers).
    """
    fx, s, cx = K[0, 0], K[0, 1], K[0, 2] + pixel_offset
    fy, cy = K[1, 1], K[1, 2] + pixel_offset
    a = (FAR_MM + NEAR_MM) / (FAR_MM - NEAR_MM)
    b = -2.0 * FAR_MM * NEAR_MM / (FAR_MM - NEAR_MM)
    return np.array(
        [
            [2.0 * fx / width, 2.0 * s / width, 2.0 * cx / width - 1.0, 0.0],
            [0.0, 2.0 * fy / height, 2.0 * cy / height - 1.0, 0.0],
            [0.0, 0.0, a, b],
            [0.0, 0.0, 1.0, 0.0],
        ],
        dtype=np.float64,
    )


def projected_box(
    vertices: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    pixel_offset: float = 0.0,
) -> tuple[int, int, int, int] | None:
    """Integer pixel box [x0, x1) x [y0, y1) that surely contains the rasterised mesh, clipped to the canvas;
    None when it is empty or the mesh reaches behind the near plane."""
    cam = vertices @ np.asarray(R, dtype=np.float64).T + np.asarray(t, dtype=np.float64).reshape(1, 3)
    z = cam[:, 2]
    if np.any(z <= NEAR_MM):
        return (0, 0, width, height) if np.any(z > NEAR_MM) else None
    uv = cam[:, :2] / z[:, None]
    u = K[0, 0] * uv[:, 0] + K[0, 1] * uv[:, 1] + K[0, 2] + pixel_offset
    v = K[1, 1] * uv[:, 1] + K[1, 2] + pixel_offset
    x0 = max(int(np.floor(u.min())) - 1, 0)
    y0 = max(int(np.floor(v.min())) - 1, 0)
    x1 = min(int(np.ceil(u.max())) + 1, width)
    y1 = min(int(np.ceil(v.max())) + 1, height)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def column_major(m: np.ndarray) -> bytes:
    """A matrix as the float32 column-major bytes a GLSL mat uniform expects."""
    return np.ascontiguousarray(np.asarray(m, dtype=np.float32).T).tobytes()
