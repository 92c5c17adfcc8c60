"""Rotation matrices in numpy, shared by training, evaluation and data generation (no torch).

Conventions as in docs/architecture.md: right-handed, angles in radians, R maps model to camera coordinates.
The rotations tied to the camera (the viewing ray, allocentric poses) are in `model.camera`.
"""

from __future__ import annotations

import math

import numpy as np


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by `angle` radians about the unit direction of `axis` (Rodrigues' formula), computed as
    bop_toolkit's `transform.rotation_matrix` does: cos I + (1 - cos) d d^T + sin [d]x."""
    direction = np.asarray(axis, dtype=np.float64)
    direction = direction / np.linalg.norm(direction)
    sin, cos = math.sin(angle), math.cos(angle)
    cross = np.array(
        [
            [0.0, -direction[2], direction[1]],
            [direction[2], 0.0, -direction[0]],
            [-direction[1], direction[0], 0.0],
        ]
    )
    return np.diag([cos, cos, cos]) + np.outer(direction, direction) * (1.0 - cos) + cross * sin


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A rotation drawn uniformly (Haar measure), from a normalised Gaussian quaternion (w, x, y, z)."""
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
