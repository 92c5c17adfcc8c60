"""`tinypose check-dataset DIR`: the dataset doctor for BOP folders.

It checks what makes training silently wrong rather than crash: the schema and ids of every JSON file, that
every referenced file exists, the units (model diameters against translation magnitudes, depth_scale against
the depth values, mesh extents against models_info), the masks against the gt_info pixel counts and boxes,
and K against the image size. Each problem is printed with its file; the exit code is 0 only when none was
found. With --overlays it draws the projected model points, 3D boxes and axes over some RGB images, so a
person sees at a glance whether the annotations sit on the objects.

The pixel checks are `training/dataset_pixels.py`, the overlays `training/dataset_overlays.py`, the renders
`training/dataset_renders.py`.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from training.bop import BopDataset, BopImage, BopObject

MAX_PRINTED = 200


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "check-dataset",
        help="check a BOP dataset folder (schema, files, units, masks) and draw annotation overlays",
        description=__doc__.split("\n\n")[1],
    )
    parser.add_argument(
        "dir", type=Path, help="dataset root (holds models/ or models_eval/ and split folders)"
    )
    parser.add_argument("--split", action="append", help="split folder to check (repeatable; default all)")
    parser.add_argument(
        "--overlays", type=Path, metavar="OUT", help="write annotation overlays to this folder"
    )
    parser.add_argument("--num-overlays", type=int, default=8, help="images to draw with --overlays")
    parser.add_argument(
        "--renders",
        type=Path,
        metavar="OUT",
        help="write each sampled image beside the render of its ground-truth objects (the models' own "
        "texture or colours at the ground-truth poses) and their blend, with the agreement per object",
    )
    parser.add_argument(
        "--models",
        type=Path,
        help="object models when DIR has none: a BOP models folder, or textured scans (one folder per "
        "object) converted into BOP models in a temporary folder",
    )
    parser.add_argument(
        "--sample", type=int, default=50, help="images per split whose pixels (masks, depth) are checked"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the image sample")
    parser.set_defaults(run=run)


@dataclass(frozen=True)
class CheckConfig:
    root: Path
    splits: tuple[str, ...] | None = None
    overlays_dir: Path | None = None
    renders_dir: Path | None = None
    models_dir: Path | None = None
    num_overlays: int = 8
    sample_images: int = 50
    seed: int = 0


@dataclass
class Report:
    """Problems (the dataset is not sound) and warnings (worth a look), each with its file."""

    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    overlays: list[Path] = field(default_factory=list)
    renders: list[str] = field(default_factory=list)  # one line per image: its file and agreement

    def problem(self, path: object, message: str) -> None:
        self.problems.append(f"{path}: {message}")

    def warning(self, path: object, message: str) -> None:
        self.warnings.append(f"{path}: {message}")

    def count(self, key: str, n: int = 1) -> None:
        self.counts[key] = self.counts.get(key, 0) + n

    @property
    def sound(self) -> bool:
        return not self.problems


def run(args: argparse.Namespace) -> int:
    from training.synthesis.model_folders import bop_models_folder

    with bop_models_folder(args.models) as models_dir:
        config = CheckConfig(
            root=args.dir,
            splits=tuple(args.split) if args.split else None,
            overlays_dir=args.overlays,
            renders_dir=args.renders,
            models_dir=models_dir,
            num_overlays=args.num_overlays,
            sample_images=args.sample,
            seed=args.seed,
        )
        report = check_dataset(config)
    for kind, lines in (("problem", report.problems), ("warning", report.warnings)):
        for line in lines[:MAX_PRINTED]:
            print(f"{kind}: {line}")
        if len(lines) > MAX_PRINTED:
            print(f"{kind}: ... and {len(lines) - MAX_PRINTED} more")
    summary = ", ".join(f"{v} {k}" for k, v in report.counts.items())
    print(f"checked {summary}; {len(report.problems)} problems, {len(report.warnings)} warnings")
    if report.overlays:
        print(f"wrote {len(report.overlays)} overlays to {config.overlays_dir}")
    for line in report.renders:
        print(line)
    print("dataset is sound" if report.sound else "dataset has problems")
    return 0 if report.sound else 1


def check_dataset(config: CheckConfig) -> Report:
    """Run every check; a folder that is not BOP at all raises DatasetError."""
    from model.errors import DatasetError
    from training.bop import BopDataset
    from training.dataset_overlays import draw_overlay
    from training.dataset_pixels import check_pixels

    report = Report()
    dataset = BopDataset(config.root, None if config.models_dir is None else str(config.models_dir))
    models = _check_models(dataset, report)
    gt_renderer = None
    if config.renders_dir is not None:
        from training.dataset_renders import GroundTruthRenderer
        from training.synthesis.model_folders import load_bop_models

        gt_renderer = GroundTruthRenderer(load_bop_models(dataset.models_path))
    splits = config.splits or tuple(dataset.splits())
    if not splits:
        report.problem(config.root, "no split folder with scenes (SPLIT/SSSSSS/scene_gt.json)")
    rng = np.random.default_rng(config.seed)
    overlay_budget = config.num_overlays if config.overlays_dir else 0
    for split in splits:
        try:
            scene_ids = dataset.scene_ids(split)
        except DatasetError as err:
            report.problems.append(str(err))
            continue
        records: list[BopImage] = []
        for scene_id in scene_ids:
            try:
                scene_records = dataset.scene_records(split, scene_id, min_visib_fract=-1.0)
            except DatasetError as err:
                report.problems.append(str(err))
                continue
            report.count("scenes")
            _check_scene_files(dataset, split, scene_id, scene_records, report)
            records += scene_records
        report.count("images", len(records))
        _check_annotations(records, models, report)
        if not records:
            continue
        sample = rng.choice(len(records), size=min(config.sample_images, len(records)), replace=False)
        sampled = [records[i] for i in sorted(sample)]
        report.count("images with pixels checked", len(sampled))
        check_pixels(sampled, models, report)
        if gt_renderer is not None:
            _write_renders(sampled[: config.num_overlays], gt_renderer, config.renders_dir, report)
        if overlay_budget > 0 and config.overlays_dir is not None:
            for record in sampled[:overlay_budget]:
                report.overlays.append(draw_overlay(record, models, config.overlays_dir))
            overlay_budget -= min(overlay_budget, len(sampled))
    return report


# ----------------------------------------------------------------------------------------------------------
# Models


def _check_models(dataset: BopDataset, report: Report) -> dict[int, BopObject]:
    from model.errors import DatasetError
    from training.mesh_geometry import mesh_diameter

    models: dict[int, BopObject] = {}
    info_path = dataset.models_path / "models_info.json"
    for obj_id in dataset.obj_ids:
        try:
            model = dataset.load_model(obj_id)
        except DatasetError as err:
            report.problems.append(str(err))
            continue
        report.count("models")
        models[obj_id] = model
        info = dataset.models_info[obj_id]
        hull_diameter = mesh_diameter(model.vertices_mm)
        ratio = hull_diameter / float(info["diameter"])
        if not 0.95 <= ratio <= 1.05:
            hint = ""
            if 500 < ratio < 2000:
                hint = " (models_info looks like metres: BOP wants mm)"
            elif 0.0005 < ratio < 0.002:
                hint = " (the mesh looks like metres: BOP wants mm)"
            report.problem(
                model.mesh_path,
                f"mesh diameter {hull_diameter:.3f} but models_info.json [{obj_id}.diameter] says "
                f"{info['diameter']:.3f}{hint}",
            )
        for axis_index, axis in enumerate("xyz"):
            key = f"size_{axis}"
            if key in info:
                extent = float(np.ptp(model.vertices_mm[:, axis_index]))
                if abs(extent - float(info[key])) > 1.0 + 0.02 * extent:
                    report.problem(
                        info_path, f"[{obj_id}.{key}] is {info[key]} but the mesh spans {extent:.3f} mm"
                    )
        _check_symmetries(obj_id, model, info_path, report)
    return models


def _check_symmetries(obj_id: int, model: BopObject, info_path: Path, report: Report) -> None:
    """Each declared symmetry must be a rigid motion that maps the model onto itself (approximately)."""
    from scipy.spatial import cKDTree

    info = model.info
    for index, entry in enumerate(info.get("symmetries_discrete", []) or []):
        where = f"[{obj_id}.symmetries_discrete[{index}]]"
        matrix = np.asarray(entry, dtype=np.float64).reshape(-1)
        if matrix.size != 16:
            report.problem(info_path, f"{where} needs 16 numbers (row-major 4x4), got {matrix.size}")
            return
        R = matrix.reshape(4, 4)[:3, :3]
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-3 or np.linalg.det(R) < 0:
            report.problem(info_path, f"{where} is not a rotation (a mirror or a scaled matrix)")
            return
    for index, entry in enumerate(info.get("symmetries_continuous", []) or []):
        where = f"[{obj_id}.symmetries_continuous[{index}]]"
        axis = np.asarray(entry.get("axis", []), dtype=np.float64) if isinstance(entry, dict) else np.zeros(0)
        offset = (
            np.asarray(entry.get("offset", [0, 0, 0]), dtype=np.float64) if isinstance(entry, dict) else None
        )
        if axis.size != 3 or np.linalg.norm(axis) == 0 or offset is None or offset.size != 3:
            report.problem(info_path, f"{where} needs a non-zero 3-vector 'axis' and a 3-vector 'offset'")
            return
    try:
        symmetries = model.symmetries
    except Exception as err:  # a malformed entry that passed the shape checks
        report.problem(info_path, f"[{obj_id}] symmetries cannot be built: {err}")
        return
    if len(symmetries) <= 1:
        return
    points = model.points_m.astype(np.float64)
    tree = cKDTree(points)
    step = max(1, len(symmetries) // 24)
    worst = 0.0
    for R, t in symmetries[::step]:
        gaps, _ = tree.query(points @ R.T + t)
        worst = max(worst, float(np.median(gaps)))
    # Surface samples are 512 random points: their spacing sets the floor of the gap.
    spacing = float(np.median(tree.query(points, k=2)[0][:, 1]))
    if worst > 2.0 * spacing + 0.02 * model.diameter_m:
        report.warning(
            info_path,
            f"[{obj_id}] a declared symmetry moves the surface by {worst * 1000:.1f} mm (median); "
            "is it really a symmetry of this mesh?",
        )


# ----------------------------------------------------------------------------------------------------------
# Files and annotations


def _check_scene_files(
    dataset: BopDataset, split: str, scene_id: int, records: list[BopImage], report: Report
) -> None:
    scene = dataset.scene_path(split, scene_id)
    listing = {name: _names(scene / name) for name in ("depth", "mask", "mask_visib")}
    for name in ("mask", "mask_visib"):
        if listing[name] is None:
            report.problem(scene / name, "folder not found")
    if listing["depth"] is None:
        report.warning(scene / "depth", "no depth folder (depth checks skipped)")
    for record in records:
        if listing["depth"] is not None and f"{record.im_id:06d}.png" not in listing["depth"]:
            report.problem(scene / "depth" / f"{record.im_id:06d}.png", "depth image not found")
        for inst in record.instances:
            for path, name in ((inst.mask_path, "mask"), (inst.mask_visib_path, "mask_visib")):
                if listing[name] is not None and path.name not in listing[name]:
                    report.problem(path, f"{name} file not found")


def _names(folder: Path) -> set[str] | None:
    return {p.name for p in folder.iterdir()} if folder.is_dir() else None


def _check_annotations(records: list[BopImage], models: dict[int, BopObject], report: Report) -> None:
    ratios: list[float] = []
    for record in records:
        camera_path = record.rgb_path.parent.parent / "scene_camera.json"
        gt_path = record.rgb_path.parent.parent / "scene_gt.json"
        info_path = record.rgb_path.parent.parent / "scene_gt_info.json"
        K, width, height = record.K, record.width, record.height
        if not (0 < K[0, 2] < width and 0 < K[1, 2] < height):
            report.problem(
                camera_path,
                f"[{record.im_id}.cam_K] principal point ({K[0, 2]:.1f}, {K[1, 2]:.1f}) lies outside the "
                f"{width}x{height} image (K for another resolution?)",
            )
        elif abs(K[0, 2] - width / 2) > 0.25 * width or abs(K[1, 2] - height / 2) > 0.25 * height:
            report.warning(camera_path, f"[{record.im_id}.cam_K] principal point far from the image centre")
        if not 0.2 * width < K[0, 0] < 20 * width or not 0.5 < K[1, 1] / K[0, 0] < 2.0:
            report.warning(
                camera_path, f"[{record.im_id}.cam_K] unusual focal lengths for a {width} px image"
            )
        for inst in record.instances:
            where = f"[{record.im_id}[{inst.gt_id}]"
            if np.abs(inst.R.T @ inst.R - np.eye(3)).max() > 1e-3 or np.linalg.det(inst.R) < 0:
                report.problem(gt_path, f"{where}.cam_R_m2c] is not a rotation matrix")
            if inst.t_m[2] <= 0:
                report.problem(gt_path, f"{where}.cam_t_m2c] object behind the camera (t_z <= 0)")
            if inst.px_count_visib > inst.px_count_all:
                report.problem(info_path, f"{where}] px_count_visib > px_count_all")
            if inst.px_count_all > 0:
                expected = inst.px_count_visib / inst.px_count_all
                if abs(inst.visib_fract - expected) > 1e-3:
                    report.problem(
                        info_path,
                        f"{where}.visib_fract] is {inst.visib_fract:.4f}, px counts give {expected:.4f}",
                    )
            model = models.get(inst.obj_id)
            if model is not None and inst.t_m[2] > 0:
                ratios.append(float(np.linalg.norm(inst.t_m)) / model.diameter_m)
    if ratios:
        median = float(np.median(ratios))
        split_path = records[0].rgb_path.parent.parent.parent
        if median < 0.5:
            report.problem(
                split_path,
                f"objects sit at a median {median:.3g} diameters from the camera: "
                "cam_t_m2c looks like metres (BOP wants mm) or the models are too large",
            )
        elif median > 500:
            report.problem(
                split_path,
                f"objects sit at a median {median:.3g} diameters from the camera: cam_t_m2c or the models "
                "use different units (BOP wants mm for both)",
            )


# ----------------------------------------------------------------------------------------------------------
# Renders


def _write_renders(records: list[BopImage], renderer: object, out_dir: Path, report: Report) -> None:
    from training.dataset_renders import write_render_view

    for record in records:
        path, agreements = write_render_view(record, renderer, out_dir)
        parts = [f"obj {a.obj_id}: NCC {a.ncc:.2f}, box {a.bbox_offset_px:.0f} px" for a in agreements]
        report.renders.append(f"render: {path}  " + "; ".join(parts))
