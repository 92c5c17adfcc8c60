"""Object models that carry their own appearance: BOP models folders and folders of textured scans.

`tinypose synth --models DIR` reads one of three layouts:
- a BOP models folder (`models_info.json` + `obj_NNNNNN.ply`, millimetres, BOP frame), each PLY with texture
  coordinates and a `comment TextureFile obj_NNNNNN.png` (YCB-V's `ycbv_models`) or with per-vertex colours
  (LM-O, T-LESS); the symmetries come from `models_info.json`;
- one folder per object holding a scan (`textured.obj` + `.mtl` + image, as the YCB Google-16k scans, also
  under `google_16k/`; or a single OBJ/PLY/GLB): folder names of the YCB-V objects (`025_mug`) get their
  YCB-V id, others `obj_NNNNNN` ids or 1..N in name order; each scan is moved into BOP's frame (minus its
  axis-aligned box centre, scaled to mm);
- a flat folder of mesh files (see `objects.load_mesh_folder`).
Textures are kept at most `texture_size` pixels on their longer side: the objects cover 50-300 px in the
images, so a 1024 map keeps every detail the camera resolves and costs a sixteenth of a 4096 map.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from model.errors import DatasetError
from training.synthesis.objects import (
    MESH_SUFFIXES,
    UNIT_SCALES,
    YCBV_NAMES,
    YCBV_SYMMETRIC_IDS,
    ObjectModel,
    _read_symmetries,
    derive_symmetry,
    detect_units,
    load_mesh_folder,
)

SCAN_FILES = ("textured.obj", "google_16k/textured.obj", "textured.glb", "textured.ply")
_YCBV_IDS = {name: obj_id for obj_id, name in YCBV_NAMES.items()}


def load_model_folder(
    folder: str | Path, units: str = "auto", texture_size: int = 1024, only: set[int] | None = None
) -> list[ObjectModel]:
    """Every object model in `folder` (any of the three layouts), in BOP's frame, with its appearance;
    `only` keeps those object ids (BOP folders and YCB-V scan folders are filtered before loading)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(folder, "models folder does not exist", field="--models")
    if (folder / "models_info.json").is_file():
        return load_bop_models(folder, texture_size, only)
    scan_dirs = sorted(d for d in folder.iterdir() if d.is_dir() and _scan_file(d) is not None)
    if scan_dirs:
        if only is not None and all(d.name in _YCBV_IDS for d in scan_dirs):
            scan_dirs = [d for d in scan_dirs if _YCBV_IDS[d.name] in only]
        models = load_scan_folders(scan_dirs, units, texture_size)
    else:
        models = load_mesh_folder(folder, units=units, texture_size=texture_size)
    return [m for m in models if only is None or m.obj_id in only]


def load_bop_models(
    folder: Path, texture_size: int = 1024, only: set[int] | None = None
) -> list[ObjectModel]:
    """A BOP models folder: mm, BOP frame already; symmetries from models_info.json."""
    info_path = folder / "models_info.json"
    try:
        info = json.loads(info_path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise DatasetError(info_path, f"cannot read models_info.json: {err}") from err
    symmetries = _read_symmetries(info_path)
    models = []
    for key in sorted(info, key=int):
        obj_id = int(key)
        if only is not None and obj_id not in only:
            continue
        path = folder / f"obj_{obj_id:06d}.ply"
        mesh = _load(path)
        model = ObjectModel(
            obj_id, YCBV_NAMES.get(obj_id, path.stem), _vertices(mesh), np.asarray(mesh.faces, np.int64)
        )
        take_appearance(model, mesh, path, texture_size)
        model.symmetry = symmetries.get(obj_id, model.symmetry)
        models.append(model)
    return models


def load_scan_folders(
    scan_dirs: list[Path], units: str = "auto", texture_size: int = 1024
) -> list[ObjectModel]:
    """One scan per folder, re-centred into BOP's frame and scaled to mm."""
    meshes = [(d, _scan_file(d)) for d in scan_dirs]
    loaded = [(d, path, _load(path)) for d, path in meshes]
    unit = detect_units([float(np.max(m.extents)) for _, _, m in loaded]) if units == "auto" else units
    if unit not in UNIT_SCALES:
        raise DatasetError(scan_dirs[0].parent, f"unknown mesh unit {unit!r}", field="--mesh-units")
    ids = _scan_ids([d.name for d in scan_dirs])
    models = []
    for (d, path, mesh), obj_id in zip(loaded, ids, strict=True):
        vertices = _vertices(mesh) * UNIT_SCALES[unit]
        vertices -= 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
        model = ObjectModel(obj_id, d.name, vertices, np.asarray(mesh.faces, np.int64))
        take_appearance(model, mesh, path, texture_size)
        if d.name in _YCBV_IDS and obj_id in YCBV_SYMMETRIC_IDS:
            model.symmetry = derive_symmetry(model.vertices, model.faces)
        models.append(model)
    return models


def take_appearance(model: ObjectModel, mesh: object, path: Path, texture_size: int = 1024) -> None:
    """Copy a trimesh mesh's texture (uv + image) or per-vertex colours onto `model`, if it has any."""
    visual = getattr(mesh, "visual", None)
    kind = getattr(visual, "kind", None)
    if (
        kind == "texture"
        and getattr(visual, "uv", None) is not None
        and len(visual.uv) == len(model.vertices)
    ):
        image = _texture_image(visual, path)
        if image is not None:
            model.uv = np.asarray(visual.uv, dtype=np.float32)
            model.texture = resize_texture(image, texture_size)
            model.colors = np.full((len(model.vertices), 3), 255, dtype=np.uint8)
            return
    if kind == "vertex":
        colors = np.asarray(visual.vertex_colors)[:, :3].astype(np.uint8)
        if len(colors) == len(model.vertices) and np.ptp(colors) > 0:  # trimesh fills a uniform default
            model.colors = colors


def _texture_image(visual: object, path: Path) -> np.ndarray | None:
    """The texture as (H, W, 3) uint8 RGB: trimesh's material image, else PLY's `comment TextureFile`."""
    material = getattr(visual, "material", None)
    image = getattr(material, "image", None) if material is not None else None
    if image is None:
        image = getattr(material, "baseColorTexture", None) if material is not None else None
    if image is not None:
        return np.asarray(image.convert("RGB"))
    name = _ply_texture_file(path) if path.suffix.lower() == ".ply" else None
    if name is None:
        return None
    import cv2

    texture_path = path.parent / name
    bgr = cv2.imread(str(texture_path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DatasetError(texture_path, "texture named by the PLY's TextureFile comment cannot be read")
    return np.ascontiguousarray(bgr[:, :, ::-1])


def _ply_texture_file(path: Path) -> str | None:
    with open(path, "rb") as f:
        for _ in range(64):
            line = f.readline().decode("ascii", errors="replace").strip()
            if line == "end_header" or not line:
                return None
            match = re.match(r"comment\s+TextureFile\s+(\S+)", line)
            if match:
                return match.group(1)
    return None


def resize_texture(image: np.ndarray, texture_size: int) -> np.ndarray:
    """Shrink (area filter) so the longer side is at most `texture_size`; never enlarges."""
    import cv2

    h, w = image.shape[:2]
    scale = texture_size / max(h, w)
    if scale >= 1.0:
        return np.ascontiguousarray(image, dtype=np.uint8)
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return np.ascontiguousarray(cv2.resize(image, size, interpolation=cv2.INTER_AREA), dtype=np.uint8)


def _scan_file(folder: Path) -> Path | None:
    for name in SCAN_FILES:
        if (folder / name).is_file():
            return folder / name
    files = [p for p in folder.iterdir() if p.suffix.lower() in (*MESH_SUFFIXES, ".glb")]
    return files[0] if len(files) == 1 else None


def _scan_ids(names: list[str]) -> list[int]:
    if all(n in _YCBV_IDS for n in names):
        return [_YCBV_IDS[n] for n in names]
    parsed = [int(n[4:]) for n in names if n.startswith("obj_") and n[4:].isdigit()]
    if len(parsed) == len(names) and len(set(parsed)) == len(parsed) and min(parsed) > 0:
        return parsed
    return list(range(1, len(names) + 1))


def _load(path: Path) -> object:
    import trimesh

    if not path.is_file():
        raise DatasetError(path, "model file not found")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as err:  # trimesh raises many types for broken files
        raise DatasetError(path, f"cannot read mesh: {err}") from err
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise DatasetError(path, "file holds no triangles")
    return mesh


def _vertices(mesh: object) -> np.ndarray:
    return np.asarray(mesh.vertices, dtype=np.float64)


# The converted models of a scan or mesh folder are cached under a key of everything they follow from: the
# source files (path, size, modification time), the ids kept, the converting code and its libraries.
CACHE_ENV = "TINYPOSE_CACHE_DIR"
_CACHE_ENTRIES_KEPT = 8
_CONVERTER_MODULES = (
    "training.synthesis.model_folders", "training.synthesis.objects", "training.synthesis.writer",
    "training.mesh_geometry", "model.rotations",
)  # fmt: skip
_CONVERTER_LIBRARIES = (
    "numpy",
    "scipy",
    "trimesh",
)  # by their installed version (no import: trimesh's is slow)


@contextlib.contextmanager
def bop_models_folder(models: Path | None, only: set[int] | None = None) -> Iterator[Path | None]:
    """A BOP models folder for a `--models` option: the folder itself when it is one, else the models it
    holds (textured scans, meshes; `only` these ids) written as BOP models; None without one.

    Converting textured scans takes seconds per object, so the result is kept in a cache folder
    (`$TINYPOSE_CACHE_DIR`, else `$XDG_CACHE_HOME/tinypose` or `~/.cache/tinypose`; the 8 last used sets)
    and reused while the source files, `only` and the converting code stay the same. Where no cache folder
    can be written, a temporary folder holds them for the duration of the `with` block. Read it, never
    write into it."""
    if models is None or (Path(models) / "models_info.json").is_file():
        yield models
        return
    models = Path(models)
    cache = _models_cache()
    if cache is None:
        with tempfile.TemporaryDirectory(prefix="tinypose-models-") as tmp:
            _write_bop_models(Path(tmp), models, only)
            yield Path(tmp)
        return
    yield _cached_bop_models(cache, models, only)


def _write_bop_models(out: Path, models: Path, only: set[int] | None) -> None:
    from training.synthesis.writer import write_models

    write_models(out, load_model_folder(models, only=only))


def _models_cache() -> Path | None:
    base = (
        os.environ.get(CACHE_ENV)
        or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "tinypose"
    )
    cache = Path(base) / "bop-models"
    try:
        cache.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    return cache if os.access(cache, os.W_OK | os.X_OK) else None


def _cached_bop_models(cache: Path, models: Path, only: set[int] | None) -> Path:
    """The cache entry of `models`, converted first where it is missing: written beside the entries and
    renamed into place, so a reader never sees a half-written one (of two writers at once, one wins)."""
    entry = cache / _models_key(models, only)
    if not entry.is_dir():
        partial = Path(tempfile.mkdtemp(prefix=".partial-", dir=cache))
        try:
            _write_bop_models(partial, models, only)
            try:
                partial.rename(entry)
            except OSError:
                if not entry.is_dir():
                    raise
        finally:
            shutil.rmtree(partial, ignore_errors=True)
    os.utime(entry)  # the last used come last to be evicted
    _evict(cache, entry)
    return entry


def _models_key(models: Path, only: set[int] | None) -> str:
    import importlib.metadata
    import importlib.util

    import cv2

    root = models.resolve()
    digest = hashlib.sha256(json.dumps([str(root), None if only is None else sorted(only)]).encode())
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        stat = path.stat()
        digest.update(f"{path.relative_to(root)}\0{stat.st_size}\0{stat.st_mtime_ns}\n".encode())
    for name in _CONVERTER_MODULES:
        digest.update(Path(importlib.util.find_spec(name).origin).read_bytes())
    for name in _CONVERTER_LIBRARIES:
        digest.update(f"{name}={importlib.metadata.version(name)}\n".encode())
    digest.update(f"opencv={cv2.__version__}\n".encode())
    return digest.hexdigest()[:32]


def _evict(cache: Path, current: Path) -> None:
    """Remove all but the last used entries, and what writers that died left half-written a day ago; best
    effort, as another process may be evicting too."""
    try:
        entries = sorted(
            (p for p in cache.iterdir() if p.is_dir() and not p.name.startswith(".")),
            key=lambda p: p.stat().st_mtime,
            reverse=True,
        )
        stale = [p for p in entries[_CACHE_ENTRIES_KEPT:] if p != current]
        stale += [p for p in cache.glob(".partial-*") if time.time() - p.stat().st_mtime > 86400]
    except OSError:
        return
    for path in stale:
        shutil.rmtree(path, ignore_errors=True)
