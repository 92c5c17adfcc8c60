"""The training/evaluation `Dataset`: BOP image records in, network-ready tensors and targets out.

Each item is `(image (3, H, W) float32 normalised with the ModelConfig mean/std, K' (3, 3) network-input
intrinsics, target dict, meta dict)`; the target keys are exactly those of docs/architecture.md. Boxes are the
*visible* boxes after augmentation and letterbox, clipped to the input; instances whose box becomes empty
are dropped. `collate` batches a varying number of objects per image.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from model import camera
from model.config import ModelConfig
from model.errors import DatasetError
from model.image_tensor import to_network_tensor
from training.augment import AugmentConfig, prepare_view, warp_mask
from training.bop import BopImage, BopObject, Instance

TARGET_KEYS = (
    "labels",
    "obj_ids",
    "boxes",
    "rotations",
    "translations",
    "centers",
    "log_depth",
    "points",
    "visib_fract",
)
MIN_BOX_SIDE_PX = 1.0


def label_map_from_obj_ids(obj_ids: Iterable[int]) -> dict[int, int]:
    """obj_id -> class index 0..C-1 in ascending obj_id order (YCB-V: obj i -> class i - 1)."""
    return {obj_id: index for index, obj_id in enumerate(sorted(set(int(i) for i in obj_ids)))}


def read_rgb(path: Path) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB (grey images are repeated to three channels)."""
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DatasetError(path, "cannot read image")
    return np.ascontiguousarray(image[:, :, ::-1])


def read_mask(path: Path) -> np.ndarray:
    """A BOP mask png as a bool array."""
    import cv2

    mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if mask is None:
        raise DatasetError(path, "mask file not found or unreadable")
    return mask > 0


def _box_of_mask(mask: np.ndarray) -> np.ndarray | None:
    """xyxy in continuous pixels (a pixel (i, j) spans [i, i + 1)), None when empty."""
    ys = np.flatnonzero(mask.any(axis=1))
    if len(ys) == 0:
        return None
    xs = np.flatnonzero(mask.any(axis=0))
    return np.array([xs[0], ys[0], xs[-1] + 1, ys[-1] + 1], dtype=np.float64)


class PoseDataset(torch.utils.data.Dataset):
    """BOP records -> (image, K', target, meta) for TinyDETR-Pose.

    `augment=None` (evaluation) applies only the letterbox, exactly like the service does.
    Randomness comes from `seed`, the item index and an epoch counter (`set_epoch`), so runs are reproducible
    and DataLoader workers do not repeat each other's draws.
    """

    def __init__(
        self,
        records: Sequence[BopImage],
        models: dict[int, BopObject],
        config: ModelConfig,
        augment: AugmentConfig | None = None,
        label_map: dict[int, int] | None = None,
        seed: int = 0,
    ) -> None:
        self.records = list(records)
        self.models = models
        self.config = config
        self.augment = augment
        self.label_map = label_map if label_map is not None else label_map_from_obj_ids(models)
        if len(set(self.label_map.values())) != len(self.label_map):
            raise DatasetError("label_map", "two object ids share one class index")
        if max(self.label_map.values(), default=-1) >= config.num_classes:
            raise DatasetError(
                "label_map", f"class index {max(self.label_map.values())} >= num_classes {config.num_classes}"
            )
        self.input_hw = (config.input_height, config.input_width)
        self.mean = tuple(config.image_mean)
        self.std = tuple(config.image_std)
        self.seed = int(seed)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor], dict]:
        record = self.records[index]
        rng = np.random.default_rng([self.seed, self.epoch, index])
        image = read_rgb(record.rgb_path)
        if image.shape[:2] != (record.height, record.width):
            raise DatasetError(
                record.rgb_path,
                f"image is {image.shape[1]}x{image.shape[0]} but its scene's images are "
                f"{record.width}x{record.height}",
            )
        view = prepare_view(image, record.K, self.input_hw, self.augment, rng)
        kept, boxes = self._visible_boxes(record, view.transform)
        target = self._targets(kept, boxes, view.K)
        tensor = torch.from_numpy(to_network_tensor(view.image, self.mean, self.std))
        meta = {
            "split": record.split,
            "scene_id": record.scene_id,
            "im_id": record.im_id,
            "rgb_path": str(record.rgb_path),
            "orig_size": (record.height, record.width),
            "orig_K": torch.from_numpy(record.K.astype(np.float32)),
            "transform": torch.from_numpy(view.transform.astype(np.float32)),
            "gt_ids": [inst.gt_id for inst in kept],
        }
        return tensor, torch.from_numpy(view.K.astype(np.float32)), target, meta

    def _visible_boxes(self, record: BopImage, A: np.ndarray) -> tuple[list[Instance], list[np.ndarray]]:
        """Visible xyxy boxes in network-input pixels, clipped; exact even when the crop cuts the object."""
        height, width = self.input_hw
        kept, boxes = [], []
        for inst in record.instances:
            if inst.obj_id not in self.label_map:
                continue  # objects outside the label map are not trained on
            if inst.bbox_visib[2] <= 0 or inst.bbox_visib[3] <= 0 or inst.t_m[2] <= 0:
                continue
            x, y, w, h = inst.bbox_visib
            box = camera.transform_boxes_xyxy(np.array([x, y, x + w, y + h], dtype=np.float64), A)
            inside = box[0] >= 0 and box[1] >= 0 and box[2] <= width and box[3] <= height
            if not inside:
                # The crop cuts the visible region: the box of the cropped mask can be tighter than the
                # clipped box, so take it from the warped mask itself.
                warped = _box_of_mask(warp_mask(read_mask(inst.mask_visib_path), A, self.input_hw))
                if warped is None:
                    continue
                box = warped
            box = np.clip(box, [0, 0, 0, 0], [width, height, width, height])
            if box[2] - box[0] < MIN_BOX_SIDE_PX or box[3] - box[1] < MIN_BOX_SIDE_PX:
                continue
            kept.append(inst)
            boxes.append(box)
        return kept, boxes

    def _targets(self, instances: list[Instance], boxes: list[np.ndarray], K: np.ndarray) -> dict:
        height, width = self.input_hw
        n = len(instances)
        num_points = next(iter(self.models.values())).points_m.shape[0] if self.models else 0
        target: dict[str, torch.Tensor] = {
            "labels": torch.zeros(n, dtype=torch.int64),
            "obj_ids": torch.zeros(n, dtype=torch.int64),
            "boxes": torch.zeros(n, 4, dtype=torch.float32),
            "rotations": torch.zeros(n, 3, 3, dtype=torch.float32),
            "translations": torch.zeros(n, 3, dtype=torch.float32),
            "centers": torch.zeros(n, 2, dtype=torch.float32),
            "log_depth": torch.zeros(n, dtype=torch.float32),
            "points": torch.zeros(n, num_points, 3, dtype=torch.float32),
            "visib_fract": torch.zeros(n, dtype=torch.float32),
        }
        scale = np.array([width, height, width, height], dtype=np.float64)
        for i, (inst, box) in enumerate(zip(instances, boxes, strict=True)):
            pose = camera.encode_pose(
                inst.R, inst.t_m, K, self.input_hw, self.config.pose.canonical_focal, allocentric=False
            )
            cxcywh = np.array(
                [(box[0] + box[2]) / 2, (box[1] + box[3]) / 2, box[2] - box[0], box[3] - box[1]]
            )
            target["labels"][i] = self.label_map[inst.obj_id]
            target["obj_ids"][i] = inst.obj_id
            target["boxes"][i] = torch.from_numpy(cxcywh / scale)
            target["rotations"][i] = torch.from_numpy(inst.R)
            target["translations"][i] = torch.from_numpy(inst.t_m)
            target["centers"][i] = torch.from_numpy(pose.center)
            target["log_depth"][i] = pose.log_canonical_depth
            target["points"][i] = torch.from_numpy(self.models[inst.obj_id].points_m)
            target["visib_fract"][i] = inst.visib_fract
        return target


def collate(
    batch: Sequence[tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor], dict[str, Any]]],
) -> tuple[torch.Tensor, torch.Tensor, list[dict[str, torch.Tensor]], list[dict[str, Any]]]:
    """Stack images (B, 3, H, W) and intrinsics (B, 3, 3); keep per-image targets and metas as lists."""
    images = torch.stack([item[0] for item in batch])
    intrinsics = torch.stack([item[1] for item in batch])
    return images, intrinsics, [item[2] for item in batch], [item[3] for item in batch]
