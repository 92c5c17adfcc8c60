"""Reader for datasets in the BOP layout (YCB-V, LM-O, T-LESS, or one of your own).

BOP files are in millimetres; this module converts to metres at the boundary, and every field that carries a
unit says so in its name (`t_m`, `diameter_m`, `vertices_mm`). Malformed input raises
`model.errors.DatasetError` naming the file and the field, so a broken dataset fails with one clear line
(the file and field readers are `training/bop_files.py`; YCB-V's protocol presets are `training/ycbv.py`).

Layout (docs/bop_datasets_format.md of bop_toolkit):

    ROOT/models[_eval]/models_info.json, obj_OOOOOO.ply      (mm)
    ROOT/SPLIT/SSSSSS/rgb|gray/IIIIII.png|jpg, depth/IIIIII.png, mask[_visib]/IIIIII_GGGGGG.png
    ROOT/SPLIT/SSSSSS/scene_gt.json, scene_camera.json, scene_gt_info.json
    ROOT/test_targets_bop19.json
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from model.camera import box_corners
from model.errors import DatasetError
from training.bop_files import (
    check_same_images,
    get_field,
    id_range,
    image_size,
    index_folder,
    index_images,
    int_box,
    int_key,
    load_json,
    load_mesh,
    load_models_info,
    number,
    numbers,
    require_dict,
)
from training.mesh_geometry import sample_surface_points

MM_PER_M = 1000.0
DEFAULT_NUM_POINTS = 512


# ----------------------------------------------------------------------------------------------------------
# Records


@dataclass(frozen=True)
class BopObject:
    """One object of a BOP dataset: its mesh (mm, as stored), its sampled surface points and symmetries
    (metres)."""

    obj_id: int
    vertices_mm: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64
    points_m: np.ndarray  # (N, 3) float32, area-weighted uniform surface samples, model frame
    diameter_m: float
    info: dict[str, Any] = field(repr=False)  # the models_info.json entry, untouched (mm)
    mesh_path: Path | None = None

    @property
    def bbox_min_m(self) -> np.ndarray:
        """Corner of the model's axis-aligned box (models_info min_x/y/z, or the mesh's own)."""
        if all(k in self.info for k in ("min_x", "min_y", "min_z")):
            return np.array([self.info["min_x"], self.info["min_y"], self.info["min_z"]]) / MM_PER_M
        return self.vertices_mm.min(axis=0) / MM_PER_M

    @property
    def bbox_size_m(self) -> np.ndarray:
        if all(k in self.info for k in ("size_x", "size_y", "size_z")):
            return np.array([self.info["size_x"], self.info["size_y"], self.info["size_z"]]) / MM_PER_M
        return np.ptp(self.vertices_mm, axis=0) / MM_PER_M

    def bbox_corners_m(self) -> np.ndarray:
        """The 8 corners (8, 3) of the model's 3D box in metres, model frame (`camera.box_corners` order)."""
        return box_corners(self.bbox_min_m, self.bbox_size_m)

    @cached_property
    def symmetries(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """[(R (3,3), t_m (3,))]: bop_toolkit's symmetry set (identity first), continuous axes discretised
        with max_sym_disc_step = 0.01 as BOP19 does. Computed on first use by training.metrics.symmetry."""
        from training.metrics.symmetry import symmetry_transformations

        return [
            (np.asarray(s["R"], dtype=np.float64), np.asarray(s["t"], dtype=np.float64).reshape(3) / MM_PER_M)
            for s in symmetry_transformations(self.info, max_sym_disc_step=0.01)
        ]

    @property
    def is_symmetric(self) -> bool:
        return bool(self.info.get("symmetries_discrete") or self.info.get("symmetries_continuous"))


@dataclass(frozen=True)
class Instance:
    """One annotated object instance of an image (BOP scene_gt + scene_gt_info entry)."""

    gt_id: int
    obj_id: int
    R: np.ndarray  # (3, 3) model -> camera
    t_m: np.ndarray  # (3,) metres, camera frame
    bbox_obj: tuple[int, int, int, int]  # x, y, w, h (pixels) of the full silhouette
    bbox_visib: tuple[int, int, int, int]  # x, y, w, h of the visible part
    visib_fract: float
    px_count_all: int  # the three counts are -1 where scene_gt_info.json leaves them out
    px_count_valid: int
    px_count_visib: int
    mask_path: Path
    mask_visib_path: Path


@dataclass(frozen=True)
class BopImage:
    """One image of a BOP split: its files, its camera and its (possibly filtered) instances."""

    split: str
    scene_id: int
    im_id: int
    rgb_path: Path
    depth_path: Path | None
    K: np.ndarray  # (3, 3) pixels
    depth_scale: float  # depth png value * depth_scale = millimetres
    width: int
    height: int
    instances: tuple[Instance, ...]


@dataclass(frozen=True)
class Target:
    """One localisation target (bop_toolkit `test_targets_bop19.json` entry)."""

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int


# ----------------------------------------------------------------------------------------------------------
# The dataset


class BopDataset:
    """A BOP dataset root: its object models, splits, scenes and images."""

    def __init__(self, root: str | Path, models_dir: str | None = None) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(self.root, "dataset folder not found")
        candidates = (
            [models_dir] if models_dir else ["models_eval", "models"]
        )  # relative to root, or absolute
        found = [self.root / name for name in candidates if (self.root / name / "models_info.json").is_file()]
        if not found:
            wanted = " or ".join(f"{name}/models_info.json" for name in candidates)
            raise DatasetError(self.root, f"not a BOP dataset: no {wanted}")
        self.models_path = found[0]
        self.models_info = load_models_info(self.models_path / "models_info.json")
        self._models: dict[tuple[int, int], dict[int, BopObject]] = {}

    # -- models ---------------------------------------------------------------------------------------------

    @property
    def obj_ids(self) -> list[int]:
        return sorted(self.models_info)

    def model_path(self, obj_id: int) -> Path:
        return self.models_path / f"obj_{obj_id:06d}.ply"

    def models(self, num_points: int = DEFAULT_NUM_POINTS, seed: int = 0) -> dict[int, BopObject]:
        """Every object of models_info.json, with `num_points` surface samples each (cached)."""
        key = (int(num_points), int(seed))
        if key not in self._models:
            self._models[key] = {obj_id: self.load_model(obj_id, num_points, seed) for obj_id in self.obj_ids}
        return self._models[key]

    def load_model(self, obj_id: int, num_points: int = DEFAULT_NUM_POINTS, seed: int = 0) -> BopObject:
        """One object (uncached); its points use the seed (seed, obj_id), so each object has its own draw."""
        if obj_id not in self.models_info:
            raise DatasetError(self.models_path / "models_info.json", f"no entry for object {obj_id}")
        info = self.models_info[obj_id]
        path = self.model_path(obj_id)
        vertices, faces = load_mesh(path)
        points = sample_surface_points(vertices, faces, num_points, seed * 100003 + obj_id) / MM_PER_M
        return BopObject(
            obj_id=obj_id,
            vertices_mm=vertices,
            faces=faces,
            points_m=points.astype(np.float32),
            diameter_m=float(info["diameter"]) / MM_PER_M,
            info=info,
            mesh_path=path,
        )

    # -- splits and scenes ----------------------------------------------------------------------------------

    def splits(self) -> list[str]:
        """Folders of ROOT that hold at least one scene (a sub-folder with scene_gt.json)."""
        return sorted(
            p.name
            for p in self.root.iterdir()
            if p.is_dir() and any((s / "scene_gt.json").is_file() for s in p.iterdir() if s.is_dir())
        )

    def scene_ids(self, split: str) -> list[int]:
        split_path = self.root / split
        if not split_path.is_dir():
            raise DatasetError(
                split_path, f"split folder not found (splits here: {', '.join(self.splits())})"
            )
        ids = []
        for path in split_path.iterdir():
            if path.is_dir() and path.name.isdigit():
                ids.append(int(path.name))
        if not ids:
            raise DatasetError(split_path, "no scene folders (SSSSSS/) in this split")
        return sorted(ids)

    def scene_path(self, split: str, scene_id: int) -> Path:
        return self.root / split / f"{scene_id:06d}"

    def records(
        self,
        split: str,
        scenes: Iterable[int] | None = None,
        images: Iterable[tuple[int, int]] | None = None,
        min_visib_fract: float = 0.0,
        keep_empty: bool = True,
    ) -> list[BopImage]:
        """The images of a split, optionally restricted to some scenes and to (scene_id, im_id) pairs.

        Instances with visib_fract < min_visib_fract are left out (a negative value keeps all); images left
        without instances are kept only with keep_empty.
        """
        wanted_images: dict[int, set[int]] | None = None
        if images is not None:
            wanted_images = {}
            for scene_id, im_id in images:
                wanted_images.setdefault(int(scene_id), set()).add(int(im_id))
        scene_list = sorted(set(scenes)) if scenes is not None else self.scene_ids(split)
        if wanted_images is not None:
            scene_list = [s for s in scene_list if s in wanted_images]
        records: list[BopImage] = []
        for scene_id in scene_list:
            selected = wanted_images.get(scene_id) if wanted_images is not None else None
            for record in self.scene_records(split, scene_id, selected, min_visib_fract):
                if keep_empty or record.instances:
                    records.append(record)
        return records

    def scene_records(
        self,
        split: str,
        scene_id: int,
        im_ids: set[int] | None = None,
        min_visib_fract: float = 0.0,
    ) -> list[BopImage]:
        """Parse one scene's three JSON files into image records (see `records`)."""
        scene = self.scene_path(split, scene_id)
        if not scene.is_dir():
            raise DatasetError(scene, "scene folder not found")
        gt_path, camera_path, info_path = (
            scene / "scene_gt.json",
            scene / "scene_camera.json",
            scene / "scene_gt_info.json",
        )
        scene_gt = require_dict(load_json(gt_path), gt_path, None)
        scene_camera = require_dict(load_json(camera_path), camera_path, None)
        scene_info = require_dict(load_json(info_path), info_path, None)
        check_same_images(gt_path, scene_gt, camera_path, scene_camera)
        check_same_images(gt_path, scene_gt, info_path, scene_info)

        image_files = index_images(scene)
        depth_files = index_folder(scene / "depth")
        size_cache: dict[str, tuple[int, int]] = {}
        records = []
        for key in sorted(scene_gt, key=lambda k: int_key(k, gt_path)):
            im_id = int_key(key, gt_path)
            if im_ids is not None and im_id not in im_ids:
                continue
            rgb_path = image_files.get(im_id)
            if rgb_path is None:
                raise DatasetError(
                    scene / "rgb" / f"{im_id:06d}.png", "image file not found", f"im_id {im_id}"
                )
            camera = require_dict(scene_camera[key], camera_path, key)
            K = numbers(get_field(camera, "cam_K", camera_path, key), 9, camera_path, f"{key}.cam_K").reshape(
                3, 3
            )
            if K[0, 0] <= 0 or K[1, 1] <= 0:
                raise DatasetError(camera_path, "focal lengths must be > 0", f"{key}.cam_K")
            depth_scale = number(camera, "depth_scale", camera_path, key) if "depth_scale" in camera else 1.0
            if depth_scale <= 0:
                raise DatasetError(camera_path, "depth_scale must be > 0", f"{key}.depth_scale")
            suffix = rgb_path.suffix
            if suffix not in size_cache:  # one header read per scene and format
                size_cache[suffix] = image_size(rgb_path)
            width, height = size_cache[suffix]
            instances = self._instances(scene, key, im_id, scene_gt, scene_info, gt_path, info_path)
            if min_visib_fract > 0:
                instances = [inst for inst in instances if inst.visib_fract >= min_visib_fract]
            records.append(
                BopImage(
                    split=split,
                    scene_id=scene_id,
                    im_id=im_id,
                    rgb_path=rgb_path,
                    depth_path=depth_files.get(im_id),
                    K=K,
                    depth_scale=depth_scale,
                    width=width,
                    height=height,
                    instances=tuple(instances),
                )
            )
        return records

    def _instances(
        self,
        scene: Path,
        key: str,
        im_id: int,
        scene_gt: dict,
        scene_info: dict,
        gt_path: Path,
        info_path: Path,
    ) -> list[Instance]:
        gts, infos = scene_gt[key], scene_info[key]
        if not isinstance(gts, list):
            raise DatasetError(gt_path, "expected a list of instances", key)
        if not isinstance(infos, list):
            raise DatasetError(info_path, "expected a list of instances", key)
        if len(gts) != len(infos):
            raise DatasetError(
                info_path,
                f"{len(infos)} entries but scene_gt.json has {len(gts)} for this image",
                key,
            )
        instances = []
        for gt_id, (gt, info) in enumerate(zip(gts, infos, strict=True)):
            where = f"{key}[{gt_id}]"
            gt = require_dict(gt, gt_path, where)
            info = require_dict(info, info_path, where)
            obj_value = get_field(gt, "obj_id", gt_path, where)
            if isinstance(obj_value, bool) or not isinstance(obj_value, int):
                raise DatasetError(
                    gt_path, f"obj_id must be an integer, got {obj_value!r}", f"{where}.obj_id"
                )
            if obj_value not in self.models_info:
                raise DatasetError(
                    gt_path,
                    f"unknown object id {obj_value} (models_info.json lists {id_range(self.obj_ids)})",
                    f"{where}.obj_id",
                )
            R = numbers(get_field(gt, "cam_R_m2c", gt_path, where), 9, gt_path, f"{where}.cam_R_m2c").reshape(
                3, 3
            )
            t_mm = numbers(get_field(gt, "cam_t_m2c", gt_path, where), 3, gt_path, f"{where}.cam_t_m2c")
            # Pixel counts are optional (hand-made ground truth may give boxes and visib_fract only): -1.
            px_all = int(number(info, "px_count_all", info_path, where)) if "px_count_all" in info else -1
            px_visib = (
                int(number(info, "px_count_visib", info_path, where)) if "px_count_visib" in info else -1
            )
            px_valid = int(info.get("px_count_valid", px_all))
            visib = number(info, "visib_fract", info_path, where)
            name = f"{im_id:06d}_{gt_id:06d}.png"
            instances.append(
                Instance(
                    gt_id=gt_id,
                    obj_id=obj_value,
                    R=R,
                    t_m=t_mm / MM_PER_M,
                    bbox_obj=int_box(info, "bbox_obj", info_path, where),
                    bbox_visib=int_box(info, "bbox_visib", info_path, where),
                    visib_fract=visib,
                    px_count_all=px_all,
                    px_count_valid=px_valid,
                    px_count_visib=px_visib,
                    mask_path=scene / "mask" / name,
                    mask_visib_path=scene / "mask_visib" / name,
                )
            )
        return instances

    # -- test targets ---------------------------------------------------------------------------------------

    def targets_bop19(self, path: str | Path | None = None) -> list[Target]:
        """The BOP19 localisation targets (default ROOT/test_targets_bop19.json)."""
        return load_targets(Path(path) if path else self.root / "test_targets_bop19.json")


def load_targets(path: Path) -> list[Target]:
    """A BOP targets file: a list of {scene_id, im_id, obj_id, inst_count}."""
    data = load_json(path)
    if not isinstance(data, list):
        raise DatasetError(path, "expected a list of targets")
    targets = []
    for index, entry in enumerate(data):
        entry = require_dict(entry, path, f"[{index}]")
        values = [int(number(entry, k, path, f"[{index}]")) for k in ("scene_id", "im_id", "obj_id")]
        count = int(number(entry, "inst_count", path, f"[{index}]")) if "inst_count" in entry else 1
        targets.append(Target(*values, inst_count=count))
    return targets
