"""The calibration frames of `tinypose export --quantize int8 --calibration DATA`: a BOP split's images as
network inputs.

INT8 activation ranges are only as good as the frames they are measured on, so calibration sees exactly what
the engine will see in service: the split's RGB frames letterboxed with their K (`model.camera.letterbox`)
and normalised by `model.image_tensor.to_network_tensor` with the engine's mean and std. The BOP reader is
the training room's, which is why this lives here and `model/quantize.py` only receives the feeds.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from model.errors import DatasetError


def pick_evenly(count: int, total: int) -> list[int]:
    """`count` indices spread evenly over `total` items (all of them when count >= total): the frames of
    every scene of the split, not the first scene's only."""
    if count >= total:
        return list(range(total))
    return sorted({int(round(i * (total - 1) / max(count - 1, 1))) for i in range(count)})


class CalibrationFrames:
    """`count` frames of ROOT/split, spread over it; called with the engine's input size, mean and std, it
    yields them as batch-1 feeds {"images", "intrinsics"}.

    The split is read when this is built, so a missing dataset or split, or one without images, is a
    DatasetError before any export work.
    """

    def __init__(self, root: str | Path, split: str, count: int) -> None:
        from training.bop import BopDataset

        if count < 1:
            raise DatasetError(Path(root) / split, f"{count} calibration frames: need at least 1")
        records = BopDataset(root).records(split, min_visib_fract=-1.0)
        if not records:
            raise DatasetError(Path(root) / split, "no images to calibrate on (check --calibration-split)")
        self.records = [records[i] for i in pick_evenly(count, len(records))]

    def __call__(
        self, input_hw: tuple[int, int], mean: Sequence[float], std: Sequence[float]
    ) -> Iterator[dict[str, np.ndarray]]:
        from model.camera import letterbox
        from model.image_tensor import to_network_tensor
        from training.data import read_rgb

        for record in self.records:
            boxed = letterbox(read_rgb(record.rgb_path), record.K, input_hw)
            yield {
                "images": to_network_tensor(boxed.image, mean, std)[None],
                "intrinsics": boxed.intrinsics.astype(np.float32)[None],
            }
