"""Geometry of an object mesh (vertices (V, 3) in any one unit, faces (F, 3) vertex indices): its diameter
and points sampled on its surface. Used by the BOP reader, the dataset checks and data generation."""

from __future__ import annotations

import contextlib

import numpy as np


def mesh_diameter(vertices: np.ndarray) -> float:
    """The largest distance between two vertices, exactly (it is reached on the convex hull's vertices)."""
    from scipy.spatial import ConvexHull, QhullError

    points = np.asarray(vertices, dtype=np.float64)
    with contextlib.suppress(QhullError, ValueError):  # flat or degenerate: every vertex is a candidate
        points = points[ConvexHull(points).vertices]
    best = 0.0
    for start in range(0, len(points), 512):
        chunk = points[start : start + 512]
        best = max(best, float(np.linalg.norm(chunk[:, None] - points[None], axis=-1).max()))
    return best


def sample_surface_points(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """Exactly `count` points uniformly on the surface (area-weighted), reproducible for a seed."""
    import trimesh

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    points, _ = trimesh.sample.sample_surface(mesh, int(count), seed=int(seed))
    return np.asarray(points, dtype=np.float64)
