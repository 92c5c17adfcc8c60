"""RGB uint8 frame -> the network's normalised planar float tensor: the one implementation.

Training, evaluation and the service all feed the network through `to_network_tensor`, so a frame is
normalised identically everywhere. It is numpy-only (the service never imports torch) and works one colour
plane at a time: broadcasting a 3-vector over the last axis of an (H, W, 3) array is about 9x slower in
numpy than three contiguous plane operations.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def to_network_tensor(
    image_rgb: np.ndarray, mean: Sequence[float], std: Sequence[float], out: np.ndarray | None = None
) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (3, H, W) float32 `(pixel / 255 - mean) / std`; written into `out` if given."""
    if image_rgb.ndim != 3 or image_rgb.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) RGB image, got shape {image_rgb.shape}")
    height, width = image_rgb.shape[:2]
    if out is None:
        out = np.empty((3, height, width), dtype=np.float32)
    elif out.shape != (3, height, width) or out.dtype != np.float32:
        raise ValueError(f"out must be float32 (3, {height}, {width}), got {out.dtype} {out.shape}")
    for channel in range(3):
        scale = np.float32(1.0 / (255.0 * float(std[channel])))
        shift = np.float32(float(mean[channel]) / float(std[channel]))
        plane = out[channel]
        np.multiply(image_rgb[:, :, channel], scale, out=plane, dtype=np.float32)
        plane -= shift
    return out
