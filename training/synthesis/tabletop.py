"""Tabletop scenes: a camera looking down at a table, objects resting on it in their stable poses.

Real test scenes (YCB-V, LM-O, T-LESS) are objects standing on a support plane seen from a robot's or a
person's height, so the generator draws most images that way. The table frame has z up and its origin where
the camera's optical axis meets the table top; `TableView` maps table coordinates (mm) to the OpenCV camera
frame. Objects rest on z = 0 in one of their stable poses (trimesh's quasi-static analysis of the convex
hull), turned by a random yaw, and do not overlap in their footprints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TableView:
    """Rigid map from table coordinates (mm, z up) to camera coordinates: x_cam = R x_table + t."""

    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,) mm
    distance_mm: float

    def to_camera(self, R_table: np.ndarray, t_table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.R @ R_table, self.R @ t_table + self.t


@dataclass(frozen=True)
class StablePoses:
    """Rest poses of one model on the plane z = 0: transforms (N, 4, 4) of BOP model coordinates, their
    probabilities, and each pose's footprint radius (mm, about the vertical through the origin)."""

    transforms: np.ndarray
    probabilities: np.ndarray
    footprint_mm: np.ndarray

    def sample(self, rng: np.random.Generator) -> int:
        return int(rng.choice(len(self.probabilities), p=self.probabilities))


def look_at_table(azimuth: float, elevation: float, distance_mm: float, roll: float = 0.0) -> TableView:
    """The camera on a sphere about the table origin, looking at it, `elevation` above the table plane."""
    c = distance_mm * np.array(
        [
            math.cos(elevation) * math.cos(azimuth),
            math.cos(elevation) * math.sin(azimuth),
            math.sin(elevation),
        ]
    )
    forward = -c / np.linalg.norm(c)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward])  # rows: camera axes in table coordinates
    if roll:
        cr, sr = math.cos(roll), math.sin(roll)
        R = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]]) @ R
    return TableView(R=R, t=-R @ c, distance_mm=float(distance_mm))


def sample_view(
    rng: np.random.Generator,
    elevation_deg: tuple[float, float],
    distance_mm: tuple[float, float],
    max_roll_deg: float = 8.0,
) -> TableView:
    return look_at_table(
        azimuth=rng.uniform(0.0, 2.0 * math.pi),
        elevation=math.radians(rng.uniform(*elevation_deg)),
        distance_mm=rng.uniform(*distance_mm),
        roll=math.radians(rng.uniform(-max_roll_deg, max_roll_deg)),
    )


def stable_poses(vertices: np.ndarray, faces: np.ndarray, min_probability: float = 0.02) -> StablePoses:
    """The model's rest poses on z = 0, from its convex hull (the hull's centroid as centre of mass)."""
    import trimesh

    hull = trimesh.Trimesh(vertices, faces, process=False).convex_hull
    transforms, probabilities = trimesh.poses.compute_stable_poses(hull, center_mass=hull.centroid)
    keep = probabilities >= min_probability
    if not np.any(keep):
        keep = probabilities == probabilities.max()
    transforms, probabilities = transforms[keep], probabilities[keep]
    hv = np.asarray(hull.vertices)
    footprints, placed = [], []
    for T in transforms:
        p = hv @ T[:3, :3].T + T[:3, 3]
        T = T.copy()
        T[2, 3] -= p[:, 2].min()  # exactly on the plane
        placed.append(T)
        footprints.append(float(np.linalg.norm(p[:, :2], axis=1).max()))
    return StablePoses(np.stack(placed), probabilities / probabilities.sum(), np.asarray(footprints))


def yaw(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def place_objects(
    rng: np.random.Generator,
    poses: list[StablePoses],
    view: TableView,
    K: np.ndarray,
    width: int,
    height: int,
    margin: float = 0.05,
    tries: int = 40,
    behind_probability: float = 0.0,
) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """Camera-frame (R, t mm) for each model resting on the table, footprints disjoint, centres inside the
    image `margin` away from its edges; None for a model that found no free place.

    With `behind_probability` a model's place is drawn, that often, just behind one already placed as seen
    from the camera, so that the front one hides part of it: the heavy occlusion of cluttered real scenes,
    which uniform places rarely make."""
    spread = view.distance_mm * 0.5 * width / K[0, 0]  # half the visible table width at the look-at point
    camera_xy = (-view.R.T @ view.t)[:2]
    taken: list[tuple[np.ndarray, float]] = []
    out: list[tuple[np.ndarray, np.ndarray] | None] = []
    for model_poses in poses:
        result = None
        for _ in range(tries):
            k = model_poses.sample(rng)
            radius = float(model_poses.footprint_mm[k])
            if behind_probability > 0 and taken and rng.random() < behind_probability:
                xy = _behind(rng, taken[int(rng.integers(len(taken)))], radius, camera_xy)
            else:
                xy = rng.uniform(-1.0, 1.0, size=2) * spread
            if any(np.linalg.norm(xy - c) < 0.9 * (radius + r) for c, r in taken):
                continue
            T = model_poses.transforms[k]
            Rz = yaw(rng.uniform(0.0, 2.0 * math.pi))
            R_table = Rz @ T[:3, :3]
            t_table = Rz @ T[:3, 3] + np.array([xy[0], xy[1], 0.0])
            R, t = view.to_camera(R_table, t_table)
            if t[2] <= 100.0:
                continue
            u, v = (K @ (t / t[2]))[:2]
            if not (
                margin * width <= u <= (1 - margin) * width and margin * height <= v <= (1 - margin) * height
            ):
                continue
            taken.append((xy, radius))
            result = (R, t)
            break
        out.append(result)
    return out


def _behind(
    rng: np.random.Generator, front: tuple[np.ndarray, float], radius: float, camera_xy: np.ndarray
) -> np.ndarray:
    """A table place (mm) for a footprint of `radius` just beyond `front` on the line from the camera,
    shifted sideways by up to 0.4 of the front footprint so that it is partly, not wholly, hidden."""
    centre, front_radius = front
    away = centre - camera_xy
    away /= max(float(np.linalg.norm(away)), 1e-9)
    side = np.array([-away[1], away[0]])
    gap = (front_radius + radius) * rng.uniform(0.9, 1.1)
    return centre + gap * away + rng.uniform(-0.4, 0.4) * front_radius * side


def plane_pose(
    view: TableView, normal: str, offset_mm: float = 0.0, angle: float = 0.0, lift_mm: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame pose of a quad in its own xy plane: the table top (`normal="up"`), or a wall standing
    `offset_mm` behind the table origin as seen from the camera, turned by `angle`, its centre `lift_mm`
    above the table."""
    if normal == "up":
        return view.to_camera(yaw(angle), np.zeros(3))
    # The wall faces the camera: its normal is the horizontal direction from the table origin to the camera.
    camera_in_table = -view.R.T @ view.t
    heading = math.atan2(camera_in_table[1], camera_in_table[0]) + angle
    n = np.array([math.cos(heading), math.sin(heading), 0.0])
    x_axis = np.array([-n[1], n[0], 0.0])
    R_table = np.stack([x_axis, np.array([0.0, 0.0, 1.0]), n], axis=1)  # quad x, y (= up), z (= normal)
    return view.to_camera(R_table, -offset_mm * n + np.array([0.0, 0.0, lift_mm]))
