"""Geometry of an object mesh (vertices (V, 3) in any one unit, faces (F, 3) vertex indices): its diameter
and points sampled on its surface. Used by the BOP reader, the dataset checks and data generation."""

from __future__ import annotations

import contextlib

import numpy as np


def mesh_diameter(vertices: np.ndarray) -> float:
    """The largest distance between two vertices, exactly (it is reached on the convex hull's vertices)."""
    from scipy.spatial import ConvexHull, QhullError
    from scipy.spatial.distance import cdist

    points = np.asarray(vertices, dtype=np.float64)
    with contextlib.suppress(QhullError, ValueError):  # flat or degenerate: every vertex is a candidate
        points = points[ConvexHull(points).vertices]
    best = 0.0
    for start in range(0, len(points), 1024):  # rows of the distance matrix, a block at a time
        best = max(best, float(cdist(points[start : start + 1024], points).max()))
    return best


def sample_surface_points(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """Exactly `count` points uniformly on the surface (area-weighted), reproducible for a seed."""
    import trimesh

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    points, _ = trimesh.sample.sample_surface(mesh, int(count), seed=int(seed))
    return np.asarray(points, dtype=np.float64)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (unit length; zero-area neighbourhoods get +z)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    corners = f.T.reshape(-1)  # each face's first corners, then its second ones, then its third ones
    normals = np.stack(
        [np.bincount(corners, np.tile(face_n[:, c], 3), minlength=len(v)) for c in range(3)], axis=1
    )
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(length > 1e-12, normals / np.maximum(length, 1e-12), np.array([0.0, 0.0, 1.0]))
    return normals.astype(np.float32)


def is_closed_outward(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """Whether the surface is closed and consistently wound with counter-clockwise normals pointing out.

    Then, seen from outside, the nearest surface at every pixel faces the camera (unless the surface passes
    through itself) and a rasteriser may skip back faces without changing the image. Vertices at the same
    position count as one (scans split them along texture seams); faces that this merging collapses have no
    area, and a face paired with its own reverse (a two-sided fin) shows the same pixels through its front
    copy, so both are left out. Closed and consistent: every directed edge occurs once and its reverse once;
    outward: positive signed volume.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if len(v) < 4 or len(f) < 4:
        return False
    points, index = _merge_equal_rows(v)
    f = index[f]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    first = np.argmin(f, axis=1)  # each face starting at its smallest index, winding kept
    rows = np.arange(len(f))
    canonical = np.stack([f[rows, (first + k) % 3] for k in range(3)], axis=1)
    _, code = _merge_equal_rows(np.concatenate([canonical, canonical[:, [0, 2, 1]]]))
    f = f[~np.isin(code[len(f) :], code[: len(f)])]
    if len(f) < 4:
        return False
    n = np.int64(len(points))
    tails = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    heads = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    edges = np.sort(tails * n + heads)
    if np.any(edges[1:] == edges[:-1]):
        return False
    reverse = heads * n + tails
    at = np.minimum(np.searchsorted(edges, reverse), len(edges) - 1)
    if not np.array_equal(edges[at], reverse):
        return False
    tri = points[f]
    volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    return bool(volume > 0.0)


def _merge_equal_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct rows of an (N, 3) array and, per row, the index of its distinct row (a lexicographic
    sort: several times faster than np.unique along an axis)."""
    order = np.lexsort((rows[:, 2], rows[:, 1], rows[:, 0]))
    ordered = rows[order]
    new = np.ones(len(rows), dtype=bool)
    new[1:] = np.any(ordered[1:] != ordered[:-1], axis=1)
    index = np.empty(len(rows), dtype=np.int64)
    index[order] = np.cumsum(new) - 1
    return ordered[new], index
