"""Fabricate a small but complete BOP dataset on disk from trimesh primitives, for tests.

Everything a real BOP dataset has is written: models/ (PLY, mm) with models_info.json (diameter, extents,
symmetries), rgb/, depth/ (uint16 with depth_scale), mask/, mask_visib/, scene_gt.json, scene_camera.json,
scene_gt_info.json, camera.json and test_targets_bop19.json. The images are rasterised with a painter's
algorithm over the projected triangles (cv2.fillConvexPoly with sub-pixel vertices, BOP's pixel-centre
convention), depth is exact per pixel (ray/triangle-plane intersection), and gt_info is computed from the
masks, so the files agree with each other the way bop_toolkit's do.

Public API: `primitive_meshes()`, `write_models(root, meshes)`, `render_scene(meshes, poses, K, hw)`,
`make_bop_dataset(root, ...) -> FixtureDataset`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import trimesh

from model.rotations import random_rotation

SUBPIXEL_BITS = 4


def _rot(axis: str, degrees: float) -> np.ndarray:
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    return {
        "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def _sym_matrix(R: np.ndarray) -> list[float]:
    M = np.eye(4)
    M[:3, :3] = np.round(R, 12)
    return [float(v) for v in M.reshape(-1)]


def primitive_meshes() -> dict[int, tuple[trimesh.Trimesh, dict]]:
    """{obj_id: (mesh in mm centred on its bbox, symmetry fields of models_info)} for three objects:
    1 a box (three discrete 180 degree symmetries), 2 a cylinder (continuous about z plus a flip about x),
    3 an L-shaped block (no symmetry)."""
    box = trimesh.creation.box(extents=(60.0, 40.0, 30.0))
    cylinder = trimesh.creation.cylinder(radius=20.0, height=70.0, sections=32)
    block = trimesh.util.concatenate(
        [
            trimesh.creation.box(extents=(50.0, 30.0, 20.0)),
            trimesh.creation.box(
                extents=(20.0, 20.0, 20.0), transform=trimesh.transformations.translation_matrix((15, 25, 0))
            ),
        ]
    )
    meshes = {
        1: (box, {"symmetries_discrete": [_sym_matrix(_rot(a, 180)) for a in "xyz"]}),
        2: (
            cylinder,
            {
                "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}],
                "symmetries_discrete": [_sym_matrix(_rot("x", 180))],
            },
        ),
        3: (block, {}),
    }
    for mesh, _ in meshes.values():
        lo, hi = mesh.bounds
        mesh.apply_translation(-(lo + hi) / 2.0)
    return meshes


def models_info_entry(mesh: trimesh.Trimesh, symmetries: dict) -> dict:
    """The models_info.json entry of a mesh (mm): diameter = largest vertex distance, bbox, symmetries."""
    vertices = np.asarray(mesh.vertices)
    distances = np.linalg.norm(vertices[:, None] - vertices[None], axis=-1)
    lo, size = vertices.min(axis=0), np.ptp(vertices, axis=0)
    entry = {"diameter": float(distances.max())}
    entry.update({f"min_{a}": float(v) for a, v in zip("xyz", lo, strict=True)})
    entry.update({f"size_{a}": float(v) for a, v in zip("xyz", size, strict=True)})
    entry.update(symmetries)
    return entry


def write_models(root: Path, meshes: dict[int, tuple[trimesh.Trimesh, dict]], folder: str = "models") -> Path:
    """Write obj_OOOOOO.ply files and models_info.json under ROOT/folder."""
    models = Path(root) / folder
    models.mkdir(parents=True, exist_ok=True)
    info = {}
    for obj_id, (mesh, symmetries) in meshes.items():
        mesh.export(models / f"obj_{obj_id:06d}.ply")
        info[str(obj_id)] = models_info_entry(mesh, symmetries)
    (models / "models_info.json").write_text(json.dumps(info, indent=1))
    return models


@dataclass
class RenderedScene:
    """One rendered image: RGB, depth in mm, and per instance the full and visible masks (bool)."""

    rgb: np.ndarray
    depth_mm: np.ndarray
    masks: list[np.ndarray]
    masks_visib: list[np.ndarray]


def _raster_triangles(uv: np.ndarray, faces: np.ndarray, buffer: np.ndarray, values: np.ndarray) -> None:
    """Fill each triangle (in the given order) with its value; uv in BOP's continuous pixel convention."""
    scale = 1 << SUBPIXEL_BITS
    fixed = np.round((uv - 0.5) * scale).astype(np.int32)  # OpenCV puts pixel centres at integers
    for face, value in zip(faces, values, strict=True):
        cv2.fillConvexPoly(buffer, fixed[face], int(value), lineType=cv2.LINE_8, shift=SUBPIXEL_BITS)


def render_scene(
    meshes: dict[int, tuple[trimesh.Trimesh, dict]],
    poses: list[tuple[int, np.ndarray, np.ndarray]],
    K: np.ndarray,
    hw: tuple[int, int],
    rng: np.random.Generator,
    background_mm: float = 1000.0,
) -> RenderedScene:
    """Render instances (obj_id, R, t_mm) with a painter's algorithm: far triangles first."""
    height, width = hw
    all_cam, all_faces, all_owner, all_colour = [], [], [], []
    offset = 0
    for index, (obj_id, R, t_mm) in enumerate(poses):
        mesh = meshes[obj_id][0]
        cam = np.asarray(mesh.vertices) @ np.asarray(R).T + np.asarray(t_mm).reshape(3)
        normals = np.asarray(mesh.face_normals) @ np.asarray(R).T
        shade = 0.35 + 0.65 * np.clip(-normals[:, 2], 0.0, 1.0)
        base = np.array([[200, 60, 40], [40, 160, 220], [90, 200, 70]][(obj_id - 1) % 3], dtype=np.float64)
        all_colour.append(np.clip(shade[:, None] * base, 0, 255))
        all_cam.append(cam)
        all_faces.append(np.asarray(mesh.faces) + offset)
        all_owner.append(np.full(len(mesh.faces), index))
        offset += len(cam)
    cam = np.concatenate(all_cam)
    faces = np.concatenate(all_faces)
    owner = np.concatenate(all_owner)
    colour = np.concatenate(all_colour)
    uvw = cam @ K.T
    uv = uvw[:, :2] / uvw[:, 2:3]

    masks = []
    for index in range(len(poses)):
        mask = np.zeros((height, width), np.uint8)
        own = np.flatnonzero(owner == index)
        _raster_triangles(uv, faces[own], mask, np.ones(len(own)))
        masks.append(mask > 0)

    order = np.argsort(-cam[faces].mean(axis=1)[:, 2], kind="stable")
    triangle = np.zeros((height, width), np.int32)  # 0 = background, else face index + 1
    _raster_triangles(uv, faces[order], triangle, order + 1)
    hit = triangle > 0
    face_of = triangle - 1

    v0, v1, v2 = cam[faces[:, 0]], cam[faces[:, 1]], cam[faces[:, 2]]
    normal = np.cross(v1 - v0, v2 - v0)
    plane_c = np.einsum("ij,ij->i", normal, v0)
    cols, rows = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    rays = np.stack([cols, rows, np.ones_like(cols)], -1) @ np.linalg.inv(K).T
    depth = np.full((height, width), background_mm)
    f = face_of[hit]
    denom = np.einsum("ij,ij->i", normal[f], rays[hit])
    with np.errstate(divide="ignore", invalid="ignore"):
        z = plane_c[f] / denom
    z_lo, z_hi = cam[faces[f]][:, :, 2].min(axis=1), cam[faces[f]][:, :, 2].max(axis=1)
    depth[hit] = np.clip(np.nan_to_num(z, nan=z_lo), z_lo, z_hi)

    masks_visib = [hit & (owner[np.maximum(face_of, 0)] == index) for index in range(len(poses))]

    gradient = np.linspace(60, 160, width)[None, :, None] + np.linspace(0, 40, height)[:, None, None]
    rgb = gradient + rng.normal(0, 6, (height, width, 3))
    rgb[hit] = colour[f]
    return RenderedScene(
        rgb=np.clip(rgb, 0, 255).astype(np.uint8), depth_mm=depth, masks=masks, masks_visib=masks_visib
    )


def bbox_xywh(mask: np.ndarray) -> list[int]:
    """BOP's [x, y, w, h] of a mask, [-1, -1, -1, -1] when empty."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]


@dataclass
class FixtureDataset:
    """What `make_bop_dataset` wrote, for tests to compare against."""

    root: Path
    split: str
    K: np.ndarray
    image_hw: tuple[int, int]
    scene_ids: list[int]
    images_per_scene: int
    meshes: dict[int, tuple[trimesh.Trimesh, dict]] = field(repr=False)


def make_bop_dataset(
    root: str | Path,
    split: str = "train",
    scene_ids: tuple[int, ...] = (0,),
    images_per_scene: int = 2,
    objects_per_image: int = 3,
    image_hw: tuple[int, int] = (120, 160),
    seed: int = 0,
    depth_scale: float = 0.1,
    rgb_suffix: str = ".png",
    separated: bool = False,
    z_range_mm: tuple[float, float] = (400.0, 600.0),
) -> FixtureDataset:
    """Write a complete BOP dataset (models + one split) under root; call again to add another split.

    With `separated` the objects of an image sit in distinct image columns and never occlude each other.
    """
    root = Path(root)
    rng = np.random.default_rng(seed)
    meshes = primitive_meshes()
    write_models(root, meshes)
    height, width = image_hw
    K = np.array([[260.0, 0.0, width / 2 + 1.3], [0.0, 262.0, height / 2 - 0.7], [0.0, 0.0, 1.0]])
    camera = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": width, "height": height}
    (root / "camera.json").write_text(json.dumps({**camera, "depth_scale": depth_scale}))
    obj_ids = sorted(meshes)
    targets = []
    for scene_id in scene_ids:
        scene = root / split / f"{scene_id:06d}"
        for name in ("rgb", "depth", "mask", "mask_visib"):
            (scene / name).mkdir(parents=True, exist_ok=True)
        scene_gt, scene_camera, scene_info = {}, {}, {}
        for im_id in range(images_per_scene):
            poses = []
            columns = (np.arange(objects_per_image) + 0.5) / objects_per_image * width
            for k in range(objects_per_image):
                obj_id = obj_ids[(k + im_id) % len(obj_ids)]
                z = rng.uniform(*z_range_mm)
                if separated:
                    u = columns[k] + rng.uniform(-3, 3)
                    v = height / 2 + rng.uniform(-8, 8)
                else:
                    u = rng.uniform(0.3, 0.7) * width
                    v = rng.uniform(0.3, 0.7) * height
                t = z * np.linalg.inv(K) @ np.array([u, v, 1.0])
                poses.append((obj_id, random_rotation(rng), t))
            scene_out = render_scene(meshes, poses, K, image_hw, rng)
            cv2.imwrite(str(scene / "rgb" / f"{im_id:06d}{rgb_suffix}"), scene_out.rgb[:, :, ::-1])
            depth_png = np.round(scene_out.depth_mm / depth_scale).astype(np.uint16)
            cv2.imwrite(str(scene / "depth" / f"{im_id:06d}.png"), depth_png)
            gts, infos = [], []
            for gt_id, ((obj_id, R, t), mask, visib) in enumerate(
                zip(poses, scene_out.masks, scene_out.masks_visib, strict=True)
            ):
                name = f"{im_id:06d}_{gt_id:06d}.png"
                cv2.imwrite(str(scene / "mask" / name), mask.astype(np.uint8) * 255)
                cv2.imwrite(str(scene / "mask_visib" / name), visib.astype(np.uint8) * 255)
                gts.append(
                    {
                        "cam_R_m2c": [float(v) for v in R.reshape(-1)],
                        "cam_t_m2c": [float(v) for v in t],
                        "obj_id": obj_id,
                    }
                )
                px_all, px_visib = int(mask.sum()), int(visib.sum())
                visib_fract = px_visib / px_all if px_all else 0.0
                infos.append(
                    {
                        "bbox_obj": bbox_xywh(mask),
                        "bbox_visib": bbox_xywh(visib),
                        "px_count_all": px_all,
                        "px_count_valid": int((mask & (depth_png > 0)).sum()),
                        "px_count_visib": px_visib,
                        "visib_fract": visib_fract,
                    }
                )
            scene_gt[str(im_id)] = gts
            scene_info[str(im_id)] = infos
            scene_camera[str(im_id)] = {
                "cam_K": [float(v) for v in K.reshape(-1)],
                "depth_scale": depth_scale,
            }
            counts: dict[int, int] = {}
            for (obj_id, _, _), info in zip(poses, infos, strict=True):
                if info["visib_fract"] >= 0.1:
                    counts[obj_id] = counts.get(obj_id, 0) + 1
            targets += [
                {"im_id": im_id, "inst_count": n, "obj_id": o, "scene_id": scene_id}
                for o, n in sorted(counts.items())
            ]
        (scene / "scene_gt.json").write_text(json.dumps(scene_gt))
        (scene / "scene_camera.json").write_text(json.dumps(scene_camera))
        (scene / "scene_gt_info.json").write_text(json.dumps(scene_info))
    if split.startswith("test"):
        (root / "test_targets_bop19.json").write_text(json.dumps(targets))
    return FixtureDataset(
        root=root,
        split=split,
        K=K,
        image_hw=image_hw,
        scene_ids=list(scene_ids),
        images_per_scene=images_per_scene,
        meshes=meshes,
    )
