"""Drawing a pose onto an image: the projected 3D box of an object and its axes (x red, y green, z blue).

One drawer for the service's `/predict/visualize`, the evaluation report's images and `check-dataset`'s
overlays. numpy and OpenCV only (OpenCV imported when drawing), so the torch-free service uses it too.
Points are camera-frame metres projected with K; pixels follow BOP's continuous convention
(`model/camera.py`), so the pixel that contains x is floor(x), OpenCV's integer pixel.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from model import camera

# The 12 edges of a box whose corners come from `camera.box_corners` (corners that differ in one bit).
BOX_EDGES: tuple[tuple[int, int], ...] = (
    (0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7),
)  # fmt: skip
# x red, y green, z blue, for a BGR image; reverse each for an RGB one.
AXIS_COLOURS_BGR: tuple[tuple[int, int, int], ...] = ((0, 0, 255), (0, 255, 0), (255, 0, 0))
_MIN_DEPTH_M = 1e-6


def pixel(xy: Sequence[float] | np.ndarray) -> tuple[int, int]:
    """The OpenCV pixel (column, row) that contains the continuous point xy, clamped to stay drawable."""
    x, y = xy
    return int(np.clip(np.floor(x), -32768, 32767)), int(np.clip(np.floor(y), -32768, 32767))


def project_posed(points_m: np.ndarray, R: np.ndarray, t_m: np.ndarray, K: np.ndarray) -> np.ndarray | None:
    """Model-frame points (N, 3) posed by R, t and projected with K to (N, 2) pixels; None when a point lies
    behind the camera."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t_m, dtype=np.float64).reshape(1, 3)
    points_cam = np.asarray(points_m, dtype=np.float64) @ R.T + t
    if not (points_cam[:, 2] > _MIN_DEPTH_M).all():
        return None
    return camera.project(points_cam, K)


def draw_box_and_axes(
    image: np.ndarray,
    R: np.ndarray,
    t_m: np.ndarray,
    K: np.ndarray,
    corners_m: np.ndarray | None,
    box_colour: Sequence[int] = (0, 255, 255),
    axis_length_m: float | None = None,
    thickness: int = 1,
    axis_thickness: int | None = None,
    axis_colours: Sequence[Sequence[int]] = AXIS_COLOURS_BGR,
) -> tuple[int, int] | None:
    """Draw, in place, the box with model-frame `corners_m` (8, 3) and, given `axis_length_m`, the model's
    axes from its origin, both posed by R, t_m (metres) and projected with K.

    Either part is left out when a point of it lies behind the camera. Colours are in the image's channel
    order; `axis_thickness` defaults to `thickness`. Returns the projected origin's pixel, None when it is
    not drawable.
    """
    import cv2

    if corners_m is not None:
        corners = project_posed(corners_m, R, t_m, K)
        if corners is not None:
            colour = tuple(box_colour)
            for a, b in BOX_EDGES:
                cv2.line(image, pixel(corners[a]), pixel(corners[b]), colour, thickness, cv2.LINE_AA)
    origin = project_posed(np.zeros((1, 3)), R, t_m, K)
    if axis_length_m is not None:
        axes = project_posed(np.vstack([np.zeros(3), np.eye(3) * axis_length_m]), R, t_m, K)
        if axes is not None:
            width = thickness if axis_thickness is None else axis_thickness
            for axis, colour in enumerate(axis_colours):
                cv2.line(image, pixel(axes[0]), pixel(axes[axis + 1]), tuple(colour), width, cv2.LINE_AA)
    return None if origin is None else pixel(origin[0])
