"""YCB-V's protocol presets on the BOP reader: the split, scenes and images of a training or test set.

`test_keyframe` is PoseCNN's 2,949 test keyframes (its list is not part of BOP's download), `test_bop19` the
BOP19 targets; training presets drop targets below 10% visibility like BOP's own target definition.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from model.errors import DatasetError
from training.bop import BopDataset, BopImage


@dataclass(frozen=True)
class YcbvPreset:
    """Which split folder, scenes and images a YCB-V training or test set uses."""

    split: str
    scenes: tuple[int, ...] | None
    images: str | None  # "keyframes", "bop19" or None for all images
    min_visib_fract: float


YCBV_TRAIN_REAL_SCENES = tuple(range(0, 48)) + tuple(range(60, 92))
YCBV_TEST_SCENES = tuple(range(48, 60))
# Training targets below 10% visibility are dropped, like BOP's own target definition (visib_fract >= 0.1);
# test presets keep every GT instance, and the evaluation decides which ones count.
YCBV_PRESETS: dict[str, YcbvPreset] = {
    "train_real": YcbvPreset("train_real", YCBV_TRAIN_REAL_SCENES, None, 0.1),
    "train_synt": YcbvPreset("train_synt", None, None, 0.1),
    "train_pbr": YcbvPreset("train_pbr", None, None, 0.1),
    "test_keyframe": YcbvPreset("test", YCBV_TEST_SCENES, "keyframes", -1.0),
    "test_bop19": YcbvPreset("test", YCBV_TEST_SCENES, "bop19", -1.0),
}


# PoseCNN's keyframe list is not part of BOP's YCB-V download: it comes with YCB_Video_toolbox, and the
# `test_keyframe` preset reads it from the dataset root unless given another path.
YCBV_KEYFRAMES_FILE = "keyframe.txt"
YCBV_KEYFRAMES_SOURCE = "https://github.com/yuxng/YCB_Video_toolbox (keyframe.txt)"


def ycbv_keyframes(path: str | Path) -> list[tuple[int, int]]:
    """The 2,949 PoseCNN test keyframes as (scene_id, im_id), from YCB_Video_toolbox's `keyframe.txt`."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(
            path,
            f"PoseCNN's keyframe list not found: get it from {YCBV_KEYFRAMES_SOURCE} and put it there, "
            "or give its path",
        )
    pairs = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line:
            continue
        try:
            scene, frame = line.split("/")
            pairs.append((int(scene), int(frame)))
        except ValueError:
            raise DatasetError(path, f"expected SSSS/FFFFFF, got {line!r}", f"line {number}") from None
    return pairs


def ycbv_records(
    dataset: BopDataset,
    preset: str,
    min_visib_fract: float | None = None,
    targets_path: Path | None = None,
    keyframes_path: str | Path | None = None,
) -> list[BopImage]:
    """Records of a YCB-V preset: train_real, train_synt, train_pbr, test_keyframe or test_bop19.

    `test_keyframe` reads PoseCNN's keyframe list from `keyframes_path`, by default `ROOT/keyframe.txt`.
    """
    if preset not in YCBV_PRESETS:
        raise DatasetError(
            dataset.root, f"unknown YCB-V preset {preset!r}; choose from {', '.join(YCBV_PRESETS)}"
        )
    spec = YCBV_PRESETS[preset]
    images: list[tuple[int, int]] | None = None
    if spec.images == "keyframes":
        images = ycbv_keyframes(keyframes_path or dataset.root / YCBV_KEYFRAMES_FILE)
    elif spec.images == "bop19":
        images = sorted({(t.scene_id, t.im_id) for t in dataset.targets_bop19(targets_path)})
    available = set(dataset.scene_ids(spec.split))
    scenes = [s for s in spec.scenes if s in available] if spec.scenes is not None else None
    visib = spec.min_visib_fract if min_visib_fract is None else min_visib_fract
    return dataset.records(spec.split, scenes=scenes, images=images, min_visib_fract=visib)
