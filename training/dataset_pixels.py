"""`tinypose check-dataset`'s pixel checks of sampled images: image sizes, the masks against scene_gt_info's
counts and boxes, and the depth images (times depth_scale) against the poses."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from training.bop import BopImage, BopObject
    from training.check_dataset import Report


def check_pixels(records: list[BopImage], models: dict[int, BopObject], report: Report) -> None:
    """Image sizes, masks against gt_info, and depth (times depth_scale) against the poses."""
    import cv2

    depth_ratios: dict[Path, list[float]] = {}
    for record in records:
        image = cv2.imread(str(record.rgb_path), cv2.IMREAD_UNCHANGED)
        if image is None:
            report.problem(record.rgb_path, "cannot read image")
            continue
        if image.shape[:2] != (record.height, record.width):
            report.problem(
                record.rgb_path,
                f"image is {image.shape[1]}x{image.shape[0]}, other images of its scene are "
                f"{record.width}x{record.height}",
            )
            continue
        depth = None
        if record.depth_path is not None:
            raw = cv2.imread(str(record.depth_path), cv2.IMREAD_UNCHANGED)
            if raw is None or raw.shape[:2] != image.shape[:2]:
                report.problem(record.depth_path, "depth image unreadable or of another size than the RGB")
            elif raw.dtype != np.uint16:
                report.problem(record.depth_path, f"depth must be 16-bit PNG, got {raw.dtype}")
            else:
                depth = raw.astype(np.float64) * record.depth_scale
        info_path = record.rgb_path.parent.parent / "scene_gt_info.json"
        for inst in record.instances:
            where = f"[{record.im_id}[{inst.gt_id}]"
            mask = cv2.imread(str(inst.mask_path), cv2.IMREAD_GRAYSCALE)
            visib = cv2.imread(str(inst.mask_visib_path), cv2.IMREAD_GRAYSCALE)
            if mask is None or visib is None:
                continue  # missing files are reported by _check_scene_files
            if mask.shape != image.shape[:2] or visib.shape != image.shape[:2]:
                report.problem(inst.mask_visib_path, "mask size differs from the image size")
                continue
            mask, visib = mask > 0, visib > 0
            n_visib, n_all = int(visib.sum()), int(mask.sum())
            tolerance = max(2, int(0.01 * max(n_visib, inst.px_count_visib)))
            if abs(n_visib - inst.px_count_visib) > tolerance:
                report.problem(
                    info_path,
                    f"{where}.px_count_visib] is {inst.px_count_visib} but mask_visib has {n_visib} px",
                )
            x, y, w, h = inst.bbox_obj
            fully_inside = x >= 0 and y >= 0 and x + w <= record.width and y + h <= record.height
            if fully_inside and abs(n_all - inst.px_count_all) > max(2, int(0.01 * n_all)):
                report.problem(
                    info_path, f"{where}.px_count_all] is {inst.px_count_all} but mask has {n_all} px"
                )
            if n_visib and (visib & ~mask).sum() > 0.01 * n_visib:
                report.problem(inst.mask_visib_path, "visible mask extends outside the full mask")
            if n_visib:
                ys, xs = np.nonzero(visib)
                box = (
                    int(xs.min()),
                    int(ys.min()),
                    int(xs.max() - xs.min() + 1),
                    int(ys.max() - ys.min() + 1),
                )
                if max(abs(a - b) for a, b in zip(box, inst.bbox_visib, strict=True)) > 1:
                    report.problem(
                        info_path,
                        f"{where}.bbox_visib] is {list(inst.bbox_visib)}, mask_visib gives {list(box)}",
                    )
            model = models.get(inst.obj_id)
            if depth is not None and model is not None and n_visib >= 20:
                values = depth[visib & (depth > 0)]
                if len(values) >= 10:
                    camera_path = record.rgb_path.parent.parent / "scene_camera.json"
                    depth_ratios.setdefault(camera_path, []).append(
                        float(np.median(values)) / (inst.t_m[2] * 1000)
                    )
    for camera_path, ratios in depth_ratios.items():
        median = float(np.median(ratios))
        if not 0.8 < median < 1.25:
            factor = 1.0 / median
            report.problem(
                camera_path,
                f"depth png x depth_scale puts the objects at {median:.3g} x their pose depth: depth_scale "
                f"looks off by a factor of about {factor:.3g}",
            )
