"""Reading the files of a BOP dataset: each malformed value raises `model.errors.DatasetError` naming the
file and the field, so a broken dataset fails with one clear line (`training/bop.py` builds the records).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from model.errors import DatasetError

IMAGE_FOLDERS = ("rgb", "gray")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif")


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


def require_dict(value: Any, path: Path, field_name: str | None) -> dict:
    if not isinstance(value, dict):
        raise DatasetError(path, f"expected an object, got {type(value).__name__}", field_name)
    return value


def int_key(key: str, path: Path) -> int:
    try:
        return int(key)
    except (TypeError, ValueError):
        raise DatasetError(path, "keys must be integer ids", str(key)) from None


def numbers(value: Any, count: int, path: Path, field_name: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise DatasetError(path, f"expected {count} numbers", field_name) from None
    if array.size != count:
        raise DatasetError(path, f"expected {count} numbers, got {array.size}", field_name)
    if not np.all(np.isfinite(array)):
        raise DatasetError(path, "contains NaN or inf", field_name)
    return array


def get_field(entry: dict, key: str, path: Path, field_prefix: str) -> Any:
    if key not in entry:
        raise DatasetError(path, "missing field", f"{field_prefix}.{key}")
    return entry[key]


def number(entry: dict, key: str, path: Path, field_prefix: str) -> float:
    value = get_field(entry, key, path, field_prefix)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise DatasetError(path, f"expected a finite number, got {value!r}", f"{field_prefix}.{key}")
    return float(value)


def int_box(entry: dict, key: str, path: Path, field_prefix: str) -> tuple[int, int, int, int]:
    values = numbers(get_field(entry, key, path, field_prefix), 4, path, f"{field_prefix}.{key}")
    return tuple(int(round(v)) for v in values)  # type: ignore[return-value]


def load_models_info(path: Path) -> dict[int, dict[str, Any]]:
    """models_info.json -> {obj_id: entry}; checks each entry has a positive diameter."""
    data = require_dict(load_json(path), path, None)
    info: dict[int, dict[str, Any]] = {}
    for key, entry in data.items():
        obj_id = int_key(key, path)
        entry = require_dict(entry, path, key)
        if number(entry, "diameter", path, key) <= 0:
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


def check_same_images(ref_path: Path, ref: dict, other_path: Path, other: dict) -> None:
    missing = sorted(set(ref) - set(other), key=lambda k: int_key(k, ref_path))
    extra = sorted(set(other) - set(ref), key=lambda k: int_key(k, other_path))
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


def id_range(ids: Sequence[int]) -> str:
    return ", ".join(str(i) for i in ids) if len(ids) <= 8 else f"{ids[0]}..{ids[-1]} ({len(ids)} ids)"


def index_folder(folder: Path) -> dict[int, Path]:
    """{image id: file} of a folder of IIIIII.ext images (one listdir, no per-file stat)."""
    if not folder.is_dir():
        return {}
    files = {}
    for path in folder.iterdir():
        if path.suffix.lower() in IMAGE_SUFFIXES and path.stem.isdigit():
            files[int(path.stem)] = path
    return files


def index_images(scene: Path) -> dict[int, Path]:
    for name in IMAGE_FOLDERS:
        if (scene / name).is_dir():
            return index_folder(scene / name)
    raise DatasetError(scene, "no rgb/ (or gray/) image folder")


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) from the image header only."""
    from PIL import Image

    try:
        with Image.open(path) as image:
            return image.size
    except Exception as err:  # PIL raises several types for unreadable files
        raise DatasetError(path, f"cannot read image: {err}") from None
