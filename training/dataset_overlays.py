"""`tinypose check-dataset DIR --overlays OUT`: the annotations drawn over the photos.

Each instance's model points, 3D box and axes (x red, y green, z blue) at its ground-truth pose through the
image's K, on a darkened copy of the image, so a person sees at a glance whether the annotations sit on the
objects.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from training.bop import BopImage, BopObject


def draw_overlay(record: BopImage, models: dict[int, BopObject], out_dir: Path) -> Path:
    """Draw model points, the 3D box and the axes (x red, y green, z blue) of every instance."""
    import cv2

    from model import camera
    from model.drawing import draw_box_and_axes

    image = cv2.imread(str(record.rgb_path), cv2.IMREAD_COLOR)
    if image is None:
        image = np.zeros((record.height, record.width, 3), np.uint8)
    canvas = (image * 0.6).astype(np.uint8)
    palette = [(255, 200, 0), (0, 200, 255), (200, 0, 255), (0, 255, 128), (255, 255, 255)]
    for index, inst in enumerate(record.instances):
        model = models.get(inst.obj_id)
        if model is None or inst.t_m[2] <= 0:
            continue
        colour = palette[index % len(palette)]
        points = camera.project(model.points_m @ inst.R.T + inst.t_m, record.K)
        for u, v in np.floor(points).astype(np.int64):
            if 0 <= u < record.width and 0 <= v < record.height:
                canvas[v, u] = colour
        origin = draw_box_and_axes(
            canvas, inst.R, inst.t_m, record.K, model.bbox_corners_m(), colour, 0.5 * model.diameter_m,
            thickness=1, axis_thickness=2,
        )  # fmt: skip
        if origin is not None:
            label_at = (origin[0] + 4, origin[1] + 4)
            cv2.putText(canvas, str(inst.obj_id), label_at, cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{record.split}_{record.scene_id:06d}_{record.im_id:06d}.png"
    cv2.imwrite(str(path), canvas)
    return path
