"""What an evaluation needs from a BOP dataset: records with every GT instance, models, targets, depth.

Records keep all instances (no visibility filter) so that GT ids match scene_gt.json and BOP19 can decide
validity itself. With a targets file only its images are read.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from model.errors import DatasetError

LOG = logging.getLogger(__name__)


@dataclass
class EvaluationData:
    dataset: Any  # training.bop.BopDataset
    split: str
    records: list[Any]  # training.bop.BopImage
    models: dict[int, Any]  # training.bop.BopObject
    targets: list[Any] | None  # restricts the evaluated triples (from --targets)
    bop_targets: list[Any] | None  # targets of BOP19 (None = enumerate from the records)

    @property
    def obj_ids(self) -> list[int]:
        return sorted(self.models)


def load_evaluation_data(
    data: str | Path, split: str, targets_path: str | Path | None = None, models_dir: str | Path | None = None
) -> EvaluationData:
    """Read a split. `targets_path` restricts AUC and BOP19 to its triples; without it the AUC covers every
    GT instance and BOP19 uses ROOT/test_targets_bop19.json when present (else bop_toolkit's enumeration).
    `models_dir` (a folder inside or outside the root) replaces ROOT/models_eval or ROOT/models."""
    from training.bop import BopDataset, load_targets

    dataset = BopDataset(data, None if models_dir is None else str(models_dir))
    models = dataset.models()
    targets = None
    images = None
    if targets_path is not None:
        targets = load_targets(Path(targets_path))
        images = sorted({(t.scene_id, t.im_id) for t in targets})
    records = dataset.records(split, images=images, min_visib_fract=-1.0)
    if not records:
        raise DatasetError(Path(data) / split, "no images to evaluate (check --split and --targets)")
    present = {(r.scene_id, r.im_id) for r in records}
    bop_targets = targets
    default_targets = Path(data) / "test_targets_bop19.json"
    if bop_targets is None and default_targets.is_file():
        bop_targets = [t for t in load_targets(default_targets) if (t.scene_id, t.im_id) in present] or None
    if targets is not None:
        missing = sorted({(t.scene_id, t.im_id) for t in targets} - present)
        if missing:
            raise DatasetError(targets_path, f"{len(missing)} target images are not in split {split!r}, "
                               f"e.g. scene {missing[0][0]} image {missing[0][1]}")  # fmt: skip
    unknown = sorted({i.obj_id for r in records for i in r.instances} - set(models))
    if unknown:
        raise DatasetError(dataset.models_path / "models_info.json", f"GT objects {unknown} have no model")
    return EvaluationData(dataset, split, records, models, targets, bop_targets)


def load_depth_mm(record: Any) -> np.ndarray | None:
    """The record's depth image in millimetres (png value x depth_scale), None when it has none."""
    if record.depth_path is None or not Path(record.depth_path).is_file():
        return None
    import cv2

    depth = cv2.imread(str(record.depth_path), cv2.IMREAD_UNCHANGED)
    if depth is None:
        raise DatasetError(record.depth_path, "cannot read depth image")
    return depth.astype(np.float64) * float(record.depth_scale)


def renderer_factory() -> Callable[[int, int], Any] | None:
    """`training.synthesis.renderer.Renderer` if it can be imported, else None (AR_VSD is then left out)."""
    try:
        from training.synthesis.renderer import Renderer
    except ImportError as err:
        LOG.warning("no depth renderer (%s): AR_VSD and AR are left out", err)
        return None
    return Renderer
