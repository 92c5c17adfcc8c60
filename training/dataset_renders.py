"""`tinypose check-dataset DIR --renders OUT`: each image beside the render of its ground truth.

For a user with their own objects the quickest test of a dataset is to look: the photo, the objects' models
rendered with their own appearance at the ground-truth poses through the image's K, and the two blended.
Models, poses, intrinsics and units that disagree show at once. `render_agreement` puts numbers on it: the
normalised cross-correlation of photo and render grey levels inside each object's rendered visible mask,
and the rendered full silhouette's box against scene_gt_info's `bbox_obj`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

MM_PER_M = 1000.0


@dataclass(frozen=True)
class GroundTruthRender:
    rgb: np.ndarray  # (H, W, 3) uint8, black where no object is
    instance: np.ndarray  # (H, W) uint16, 1 + index into record.instances, 0 = none
    bbox_obj: list[list[int]]  # per instance, BOP [x, y, w, h] of the full silhouette ([-1] * 4 when empty)


@dataclass(frozen=True)
class Agreement:
    """How well the render of one instance agrees with the photo."""

    obj_id: int
    visible_px: int
    ncc: float  # grey levels inside the rendered visible mask, in [-1, 1]; nan below 50 pixels
    bbox_offset_px: float  # largest difference of the rendered box's edges from bbox_obj


class GroundTruthRenderer:
    """The models with their own appearance on one renderer; `use_size` follows each record's image size."""

    def __init__(self, models: list[Any]) -> None:
        self.models = {m.obj_id: m for m in models}
        self._renderer_instance: Any = None

    def _renderer(self, width: int, height: int) -> Any:
        from training.synthesis.renderer import Renderer

        if self._renderer_instance is None:
            renderer = Renderer(width, height)
            for m in self.models.values():
                renderer.add_mesh(m.obj_id, m.vertices, m.faces, m.colors, m.normals, m.uv, m.texture)
            self._renderer_instance = renderer
        self._renderer_instance.use_size(width, height)
        return self._renderer_instance

    def render(self, record: Any) -> GroundTruthRender:
        """The record's instances at their ground-truth poses, lit by a head light (as from the camera)."""
        from training.synthesis.renderer import Light

        renderer = self._renderer(record.width, record.height)
        instances = [(i.obj_id, i.R, i.t_m * MM_PER_M) for i in record.instances if i.obj_id in self.models]
        index = [k for k, i in enumerate(record.instances) if i.obj_id in self.models]
        out = renderer.render(
            instances,
            record.K,
            instance_ids=[k + 1 for k in index],
            lights=[Light((0.0, 0.0, -1.0), (0.6, 0.6, 0.6))],
            ambient=(0.55, 0.55, 0.55),
            specular=0.05,
        )
        boxes = [[-1, -1, -1, -1] for _ in record.instances]
        for k, sil in zip(index, renderer.silhouettes(instances, record.K), strict=True):
            boxes[k] = list(sil.bbox_obj)
        return GroundTruthRender(out.rgb, out.instance, boxes)


def render_agreement(record: Any, image_rgb: np.ndarray, render: GroundTruthRender) -> list[Agreement]:
    """Per instance: NCC of grey levels inside its rendered visible mask, and its box against bbox_obj."""
    grey_photo = image_rgb.astype(np.float64) @ [0.299, 0.587, 0.114]
    grey_render = render.rgb.astype(np.float64) @ [0.299, 0.587, 0.114]
    out = []
    for k, inst in enumerate(record.instances):
        mask = render.instance == k + 1
        n = int(mask.sum())
        ncc = float("nan")
        if n >= 50:
            a = grey_photo[mask] - grey_photo[mask].mean()
            b = grey_render[mask] - grey_render[mask].mean()
            denominator = np.sqrt((a * a).sum() * (b * b).sum())
            ncc = float((a * b).sum() / denominator) if denominator > 0 else float("nan")
        box = render.bbox_obj[k]
        offset = float("inf")
        if box[2] >= 0 and inst.bbox_obj[2] >= 0:
            mine = np.array([box[0], box[1], box[0] + box[2], box[1] + box[3]], dtype=np.float64)
            x, y, w, h = inst.bbox_obj
            theirs = np.array([x, y, x + w, y + h], dtype=np.float64)
            offset = float(np.abs(mine - theirs).max())
        out.append(Agreement(inst.obj_id, n, ncc, offset))
    return out


def write_render_view(
    record: Any, renderer: GroundTruthRenderer, out_dir: Path
) -> tuple[Path, list[Agreement]]:
    """OUT/SPLIT_SCENE_IMAGE.png: the image, the render of its ground truth and their blend, side by side."""
    import cv2

    bgr = cv2.imread(str(record.rgb_path), cv2.IMREAD_COLOR)
    if bgr is None:
        bgr = np.zeros((record.height, record.width, 3), np.uint8)
    image = np.ascontiguousarray(bgr[:, :, ::-1])
    render = renderer.render(record)
    covered = (render.instance > 0)[:, :, None]
    blend = np.where(covered, (0.5 * image + 0.5 * render.rgb).astype(np.uint8), image)
    view = np.hstack([image, render.rgb, blend])
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{record.split}_{record.scene_id:06d}_{record.im_id:06d}.png"
    cv2.imwrite(str(path), view[:, :, ::-1])
    return path, render_agreement(record, image, render)
