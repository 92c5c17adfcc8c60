"""Rotation and box maths of the service's answers: numpy only, vectorised over the detections of a frame."""

from __future__ import annotations

import numpy as np


def quaternions_xyzw(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (n, 4) in (x, y, z, w) order, w >= 0, of rotation matrices (n, 3, 3).

    Shepperd's method: the entries of R give every product 4 q_a q_b of two quaternion components; the row
    of the component of largest magnitude (largest 4 q_k^2 on the diagonal) is q scaled by 4 q_k, so it is
    normalised without dividing by anything small.
    """
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = np.asarray(R, dtype=np.float64).reshape(-1, 9).T
    xx, yy = 1.0 + m00 - m11 - m22, 1.0 - m00 + m11 - m22
    zz, ww = 1.0 - m00 - m11 + m22, 1.0 + m00 + m11 + m22
    xy, xz, yz = m01 + m10, m02 + m20, m12 + m21
    wx, wy, wz = m21 - m12, m02 - m20, m10 - m01
    products = np.stack(
        [[xx, xy, xz, wx], [xy, yy, yz, wy], [xz, yz, zz, wz], [wx, wy, wz, ww]], axis=0
    )  # (4, 4, n): products[a, b] = 4 q_a q_b, components in (x, y, z, w) order
    largest = np.argmax(np.stack([xx, yy, zz, ww]), axis=0)
    q = products[largest, :, np.arange(len(largest))]  # (n, 4)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(q[:, 3:] < 0, -q, q)


def box_overlaps(boxes: np.ndarray, i: np.ndarray, j: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Whether the IoU of boxes[i[m]] and boxes[j[m]] (xyxy) is above `iou_threshold`, for each pair m.

    Compared as intersection > threshold * union, with no division, so empty boxes never overlap."""
    x0, y0, x1, y1 = np.ascontiguousarray(np.asarray(boxes, dtype=np.float64).T)
    area = np.maximum(x1 - x0, 0.0) * np.maximum(y1 - y0, 0.0)
    width = np.minimum(x1[i], x1[j]) - np.maximum(x0[i], x0[j])
    height = np.minimum(y1[i], y1[j]) - np.maximum(y0[i], y0[j])
    intersection = np.maximum(width, 0.0) * np.maximum(height, 0.0)
    return intersection > iou_threshold * (area[i] + area[j] - intersection)
