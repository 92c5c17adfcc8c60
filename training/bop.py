"""Reader for datasets in the BOP layout (YCB-V, LM-O, T-LESS, or one of your own).

BOP files are in millimetres; this module converts to metres at the boundary, and every field that carries a
unit says so in its name (`t_m`, `diameter_m`, `vertices_mm`). Malformed input raises
`model.errors.DatasetError` naming the file and the field, so a broken dataset fails with one clear line.

Layout (docs/bop_datasets_format.md of bop_toolkit):

    ROOT/models[_eval]/models_info.json, obj_OOOOOO.ply      (mm)
    ROOT/SPLIT/SSSSSS/rgb|gray/IIIIII.png|jpg, depth/IIIIII.png, mask[_visib]/IIIIII_GGGGGG.png
    ROOT/SPLIT/SSSSSS/scene_gt.json, scene_camera.json, scene_gt_info.json
    ROOT/test_targets_bop19.json
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from model.camera import box_corners
from model.errors import DatasetError
from training.mesh_geometry import sample_surface_points

MM_PER_M = 1000.0
DEFAULT_NUM_POINTS = 512
IMAGE_FOLDERS = ("rgb", "gray")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif")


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
# JSON helpers that name the file and the field


def load_json(path: Path) -> Any:
    """Read a JSON file; missing or malformed files raise DatasetError naming the file."""
    if not path.is_file():
        raise DatasetError(path, "file not found")
    try:
        with open(path, encoding="utf-8") as handle:
            return json.load(handle)
    except json.JSONDecodeError as err:
        raise DatasetError(path, f"invalid JSON (line {err.lineno}, column {err.colno}): {err.msg}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise DatasetError(path, f"cannot read: {err}") from None


def _require_dict(value: Any, path: Path, field_name: str | None) -> dict:
    if not isinstance(value, dict):
        raise DatasetError(path, f"expected an object, got {type(value).__name__}", field_name)
    return value


def _int_key(key: str, path: Path) -> int:
    try:
        return int(key)
    except (TypeError, ValueError):
        raise DatasetError(path, "keys must be integer ids", str(key)) from None


def _numbers(value: Any, count: int, path: Path, field_name: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise DatasetError(path, f"expected {count} numbers", field_name) from None
    if array.size != count:
        raise DatasetError(path, f"expected {count} numbers, got {array.size}", field_name)
    if not np.all(np.isfinite(array)):
        raise DatasetError(path, "contains NaN or inf", field_name)
    return array


def _get(entry: dict, key: str, path: Path, field_prefix: str) -> Any:
    if key not in entry:
        raise DatasetError(path, "missing field", f"{field_prefix}.{key}")
    return entry[key]


def _number(entry: dict, key: str, path: Path, field_prefix: str) -> float:
    value = _get(entry, key, path, field_prefix)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise DatasetError(path, f"expected a finite number, got {value!r}", f"{field_prefix}.{key}")
    return float(value)


def _box(entry: dict, key: str, path: Path, field_prefix: str) -> tuple[int, int, int, int]:
    values = _numbers(_get(entry, key, path, field_prefix), 4, path, f"{field_prefix}.{key}")
    return tuple(int(round(v)) for v in values)  # type: ignore[return-value]


# ----------------------------------------------------------------------------------------------------------
# Object models


def load_models_info(path: Path) -> dict[int, dict[str, Any]]:
    """models_info.json -> {obj_id: entry}; checks each entry has a positive diameter."""
    data = _require_dict(load_json(path), path, None)
    info: dict[int, dict[str, Any]] = {}
    for key, entry in data.items():
        obj_id = _int_key(key, path)
        entry = _require_dict(entry, path, key)
        if _number(entry, "diameter", path, key) <= 0:
            raise DatasetError(path, "diameter must be > 0", f"{key}.diameter")
        info[obj_id] = entry
    if not info:
        raise DatasetError(path, "no objects listed")
    return info


def load_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V,3) float64, faces (F,3) int64) of a PLY/OBJ/STL file, as stored (no processing)."""
    import trimesh

    if not path.is_file():
        raise DatasetError(path, "model file not found")
    try:
        mesh = trimesh.load(str(path), process=False, force="mesh")
    except Exception as err:  # trimesh raises many types for corrupt files
        raise DatasetError(path, f"cannot read mesh: {err}") from None
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(vertices) == 0 or len(faces) == 0:
        raise DatasetError(path, "mesh has no vertices or faces")
    return vertices, faces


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
        scene_gt = _require_dict(load_json(gt_path), gt_path, None)
        scene_camera = _require_dict(load_json(camera_path), camera_path, None)
        scene_info = _require_dict(load_json(info_path), info_path, None)
        _check_same_images(gt_path, scene_gt, camera_path, scene_camera)
        _check_same_images(gt_path, scene_gt, info_path, scene_info)

        image_files = _index_images(scene)
        depth_files = _index_folder(scene / "depth")
        size_cache: dict[str, tuple[int, int]] = {}
        records = []
        for key in sorted(scene_gt, key=lambda k: _int_key(k, gt_path)):
            im_id = _int_key(key, gt_path)
            if im_ids is not None and im_id not in im_ids:
                continue
            rgb_path = image_files.get(im_id)
            if rgb_path is None:
                raise DatasetError(
                    scene / "rgb" / f"{im_id:06d}.png", "image file not found", f"im_id {im_id}"
                )
            camera = _require_dict(scene_camera[key], camera_path, key)
            K = _numbers(_get(camera, "cam_K", camera_path, key), 9, camera_path, f"{key}.cam_K").reshape(
                3, 3
            )
            if K[0, 0] <= 0 or K[1, 1] <= 0:
                raise DatasetError(camera_path, "focal lengths must be > 0", f"{key}.cam_K")
            depth_scale = _number(camera, "depth_scale", camera_path, key) if "depth_scale" in camera else 1.0
            if depth_scale <= 0:
                raise DatasetError(camera_path, "depth_scale must be > 0", f"{key}.depth_scale")
            suffix = rgb_path.suffix
            if suffix not in size_cache:  # one header read per scene and format
                size_cache[suffix] = _image_size(rgb_path)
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
            gt = _require_dict(gt, gt_path, where)
            info = _require_dict(info, info_path, where)
            obj_value = _get(gt, "obj_id", gt_path, where)
            if isinstance(obj_value, bool) or not isinstance(obj_value, int):
                raise DatasetError(
                    gt_path, f"obj_id must be an integer, got {obj_value!r}", f"{where}.obj_id"
                )
            if obj_value not in self.models_info:
                raise DatasetError(
                    gt_path,
                    f"unknown object id {obj_value} (models_info.json lists {_id_range(self.obj_ids)})",
                    f"{where}.obj_id",
                )
            R = _numbers(_get(gt, "cam_R_m2c", gt_path, where), 9, gt_path, f"{where}.cam_R_m2c").reshape(
                3, 3
            )
            t_mm = _numbers(_get(gt, "cam_t_m2c", gt_path, where), 3, gt_path, f"{where}.cam_t_m2c")
            # Pixel counts are optional (hand-made ground truth may give boxes and visib_fract only): -1.
            px_all = int(_number(info, "px_count_all", info_path, where)) if "px_count_all" in info else -1
            px_visib = (
                int(_number(info, "px_count_visib", info_path, where)) if "px_count_visib" in info else -1
            )
            px_valid = int(info.get("px_count_valid", px_all))
            visib = _number(info, "visib_fract", info_path, where)
            name = f"{im_id:06d}_{gt_id:06d}.png"
            instances.append(
                Instance(
                    gt_id=gt_id,
                    obj_id=obj_value,
                    R=R,
                    t_m=t_mm / MM_PER_M,
                    bbox_obj=_box(info, "bbox_obj", info_path, where),
                    bbox_visib=_box(info, "bbox_visib", info_path, where),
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
        entry = _require_dict(entry, path, f"[{index}]")
        values = [int(_number(entry, k, path, f"[{index}]")) for k in ("scene_id", "im_id", "obj_id")]
        count = int(_number(entry, "inst_count", path, f"[{index}]")) if "inst_count" in entry else 1
        targets.append(Target(*values, inst_count=count))
    return targets


def _check_same_images(ref_path: Path, ref: dict, other_path: Path, other: dict) -> None:
    missing = sorted(set(ref) - set(other), key=lambda k: _int_key(k, ref_path))
    extra = sorted(set(other) - set(ref), key=lambda k: _int_key(k, other_path))
    if missing or extra:
        detail = []
        if missing:
            detail.append(f"lacks images {_id_list(missing)} of {ref_path.name}")
        if extra:
            detail.append(f"has images {_id_list(extra)} that {ref_path.name} lacks")
        raise DatasetError(
            other_path,
            f"{len(other)} images but {ref_path.name} has {len(ref)}: " + "; ".join(detail),
            "image ids",
        )


def _id_list(keys: Sequence[str], limit: int = 5) -> str:
    shown = ", ".join(keys[:limit])
    return shown + (f" ... ({len(keys)} in all)" if len(keys) > limit else "")


def _id_range(ids: Sequence[int]) -> str:
    return ", ".join(str(i) for i in ids) if len(ids) <= 8 else f"{ids[0]}..{ids[-1]} ({len(ids)} ids)"


def _index_folder(folder: Path) -> dict[int, Path]:
    """{image id: file} of a folder of IIIIII.ext images (one listdir, no per-file stat)."""
    if not folder.is_dir():
        return {}
    files = {}
    for path in folder.iterdir():
        if path.suffix.lower() in IMAGE_SUFFIXES and path.stem.isdigit():
            files[int(path.stem)] = path
    return files


def _index_images(scene: Path) -> dict[int, Path]:
    for name in IMAGE_FOLDERS:
        if (scene / name).is_dir():
            return _index_folder(scene / name)
    raise DatasetError(scene, "no rgb/ (or gray/) image folder")


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) from the image header only."""
    from PIL import Image

    try:
        with Image.open(path) as image:
            return image.size
    except Exception as err:  # PIL raises several types for unreadable files
        raise DatasetError(path, f"cannot read image: {err}") from None


# ----------------------------------------------------------------------------------------------------------
# YCB-V presets


@dataclass(frozen=True)
class YcbvPreset:
    """Which split folder, scenes and images a YCB-V training or test set uses."""

    split: str
    scenes: tuple[int, ...] | None
    images: str | None  # "keyframes", "bop19" or None for all images
    min_visib_fract: float


YCBV_TRAIN_REAL_SCENES = tuple(range(0, 48)) + tuple(range(60, 92))
YCBV_TEST_SCENES = tuple(range(48, 60))
# Training targets below 10% visibility are dropped, like BOP's own target definition (visib_fract >= 0.1);
# test presets keep every GT instance, and the evaluation decides which ones count.
YCBV_PRESETS: dict[str, YcbvPreset] = {
    "train_real": YcbvPreset("train_real", YCBV_TRAIN_REAL_SCENES, None, 0.1),
    "train_synt": YcbvPreset("train_synt", None, None, 0.1),
    "train_pbr": YcbvPreset("train_pbr", None, None, 0.1),
    "test_keyframe": YcbvPreset("test", YCBV_TEST_SCENES, "keyframes", -1.0),
    "test_bop19": YcbvPreset("test", YCBV_TEST_SCENES, "bop19", -1.0),
}


# PoseCNN's keyframe list is not part of BOP's YCB-V download: it comes with YCB_Video_toolbox, and the
# `test_keyframe` preset reads it from the dataset root unless given another path.
YCBV_KEYFRAMES_FILE = "keyframe.txt"
YCBV_KEYFRAMES_SOURCE = "https://github.com/yuxng/YCB_Video_toolbox (keyframe.txt)"


def ycbv_keyframes(path: str | Path) -> list[tuple[int, int]]:
    """The 2,949 PoseCNN test keyframes as (scene_id, im_id), from YCB_Video_toolbox's `keyframe.txt`."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(
            path,
            f"PoseCNN's keyframe list not found: get it from {YCBV_KEYFRAMES_SOURCE} and put it there, "
            "or give its path",
        )
    pairs = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line:
            continue
        try:
            scene, frame = line.split("/")
            pairs.append((int(scene), int(frame)))
        except ValueError:
            raise DatasetError(path, f"expected SSSS/FFFFFF, got {line!r}", f"line {number}") from None
    return pairs


def ycbv_records(
    dataset: BopDataset,
    preset: str,
    min_visib_fract: float | None = None,
    targets_path: Path | None = None,
    keyframes_path: str | Path | None = None,
) -> list[BopImage]:
    """Records of a YCB-V preset: train_real, train_synt, train_pbr, test_keyframe or test_bop19.

    `test_keyframe` reads PoseCNN's keyframe list from `keyframes_path`, by default `ROOT/keyframe.txt`.
    """
    if preset not in YCBV_PRESETS:
        raise DatasetError(
            dataset.root, f"unknown YCB-V preset {preset!r}; choose from {', '.join(YCBV_PRESETS)}"
        )
    spec = YCBV_PRESETS[preset]
    images: list[tuple[int, int]] | None = None
    if spec.images == "keyframes":
        images = ycbv_keyframes(keyframes_path or dataset.root / YCBV_KEYFRAMES_FILE)
    elif spec.images == "bop19":
        images = sorted({(t.scene_id, t.im_id) for t in dataset.targets_bop19(targets_path)})
    available = set(dataset.scene_ids(spec.split))
    scenes = [s for s in spec.scenes if s in available] if spec.scenes is not None else None
    visib = spec.min_visib_fract if min_visib_fract is None else min_visib_fract
    return dataset.records(spec.split, scenes=scenes, images=images, min_visib_fract=visib)
