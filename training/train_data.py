"""What a training run reads: the datasets of a config, the resumable sampler, multi-scale batches.

Everything random is a function of (seed, epoch, step), so a resumed run sees the same data order and input
sizes: `SkipSampler` drops the micro-batches the killed run had already consumed, `step_input_size` draws a
step's input size from the seed and the step alone.
"""

from __future__ import annotations

import itertools
import math
import random
from collections.abc import Iterator
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from model.errors import ConfigError, DatasetError
from training.config import TrainConfig


@dataclass
class DataBundle:
    train: torch.utils.data.Dataset
    val: torch.utils.data.Dataset | None
    val_records: list
    models: dict
    label_map: dict[int, int]

    @property
    def obj_ids(self) -> list[int]:
        """The BOP object id of each class index, in class order."""
        return sorted(self.label_map, key=self.label_map.__getitem__)


def build_data(config: TrainConfig) -> DataBundle:
    """The BOP training and validation datasets of the config (objects outside `data.objects` ignored)."""
    from training.bop import BopDataset
    from training.data import PoseDataset, label_map_from_obj_ids

    data = config.data
    dataset = BopDataset(data.root)
    all_models = dataset.models(num_points=data.num_points, seed=config.seed)
    obj_ids = list(data.objects) or dataset.obj_ids
    missing = sorted(set(obj_ids) - set(all_models))
    if missing:
        raise ConfigError(f"data.objects: {missing} not in {data.root}/models_info.json")
    models = {obj_id: all_models[obj_id] for obj_id in obj_ids}
    label_map = label_map_from_obj_ids(obj_ids)
    if len(label_map) != config.model.num_classes:
        raise ConfigError(
            f"model.num_classes={config.model.num_classes} but the data has {len(label_map)} object classes "
            "(set model.num_classes and model.class_names, or data.objects)"
        )
    records = []
    for split in data.train_splits:
        records += [
            r
            for r in dataset.records(split, min_visib_fract=data.min_visib_fract, keep_empty=False)
            if any(inst.obj_id in label_map for inst in r.instances)
        ]
    if data.max_train_images:
        records = records[: data.max_train_images]
    if not records:
        raise DatasetError(data.root, f"no training images with objects in splits {list(data.train_splits)}")
    train = PoseDataset(
        records, models, config.model, augment=data.augment, label_map=label_map, seed=config.seed
    )
    val, val_records = None, []
    if data.val_split:
        # Evaluation keeps every instance (the metric decides what counts), like `tinypose eval`.
        val_records = dataset.records(data.val_split, min_visib_fract=-1.0, keep_empty=False)
        val_records = [r for r in val_records if any(i.obj_id in label_map for i in r.instances)]
        if data.max_val_images:
            val_records = val_records[: data.max_val_images]
        val = PoseDataset(
            val_records, models, config.model, augment=None, label_map=label_map, seed=config.seed
        )
    return DataBundle(train, val, val_records, models, label_map)


class SkipSampler(torch.utils.data.Sampler):
    """A sampler that drops its first `skip` indices once (to resume inside an epoch)."""

    def __init__(self, base: torch.utils.data.Sampler, skip: int = 0) -> None:
        self.base = base
        self.skip = skip

    def __iter__(self) -> Iterator[int]:
        skip, self.skip = self.skip, 0
        return itertools.islice(iter(self.base), skip, None)

    def __len__(self) -> int:
        return len(self.base)  # type: ignore[arg-type]


def resize_batch(
    images: torch.Tensor, intrinsics: torch.Tensor, targets: list[dict], size: int
) -> tuple[torch.Tensor, torch.Tensor, list[dict]]:
    """Resize a batch to size x size (multi-scale training); K and the canonical-depth target follow.

    Normalised boxes and centres are unchanged by a resize; K' = diag(sx, sy, 1) K under the continuous pixel
    convention, and log canonical depth shifts by -log(sqrt(sx sy)) since the focal length scales so.
    """
    height, width = images.shape[-2:]
    if (height, width) == (size, size):
        return images, intrinsics, targets
    sx, sy = size / width, size / height
    images = F.interpolate(images, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
    scale = intrinsics.new_tensor([[sx, 0.0, 0.0], [0.0, sy, 0.0], [0.0, 0.0, 1.0]])
    shift = 0.5 * math.log(sx * sy)
    targets = [{**t, "log_depth": t["log_depth"] - shift} for t in targets]
    return images, scale @ intrinsics, targets


def step_input_size(config: TrainConfig, step: int) -> int | None:
    """The square input size of an optimiser step (the same on every process), None for the model's own."""
    if not config.sizes:
        return None
    return random.Random(config.seed * 1_000_003 + step).choice(config.sizes)


def targets_to(targets: list[dict], device: torch.device) -> list[dict]:
    return [{k: v.to(device, non_blocking=True) for k, v in t.items()} for t in targets]
