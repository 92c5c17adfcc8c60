"""Typed model configuration with the LW-DETR presets.

A `ModelConfig` is plain data: it is serialised into every checkpoint and into the ONNX metadata, and the
network is built from it alone. `tiny` is the default; `small` is LW-DETR's next size up.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from model.errors import ConfigError
from model.typed_config import deep_merge, from_mapping, to_mapping

YCBV_CLASS_NAMES: tuple[str, ...] = (
    "002_master_chef_can", "003_cracker_box", "004_sugar_box", "005_tomato_soup_can",
    "006_mustard_bottle", "007_tuna_fish_can", "008_pudding_box", "009_gelatin_box",
    "010_potted_meat_can", "011_banana", "019_pitcher_base", "021_bleach_cleanser",
    "024_bowl", "025_mug", "035_power_drill", "036_wood_block", "037_scissors",
    "040_large_marker", "051_large_clamp", "052_extra_large_clamp", "061_foam_brick",
)  # fmt: skip


@dataclass(frozen=True)
class EncoderConfig:
    """CAE-style ViT encoder (LW-DETR `vit_tiny`)."""

    embed_dim: int = 192
    depth: int = 6
    num_heads: int = 12
    mlp_ratio: float = 4.0
    patch_size: int = 16
    pretrain_img_size: int = 224
    window_block_indexes: tuple[int, ...] = (0, 2, 4)
    out_feature_indexes: tuple[int, ...] = (1, 3, 5)
    num_windows_side: int = 4
    layer_scale_init: float = 0.1
    drop_path_rate: float = 0.0


@dataclass(frozen=True)
class DecoderConfig:
    """Deformable decoder with two-stage query selection (LW-DETR)."""

    hidden_dim: int = 256
    num_layers: int = 3
    self_attn_heads: int = 8
    cross_attn_heads: int = 16
    num_levels: int = 1
    num_points: int = 2
    ffn_dim: int = 2048
    dropout: float = 0.0


@dataclass(frozen=True)
class PoseHeadConfig:
    """Per-query pose heads: MLP(hidden -> hidden -> k), one hidden layer, shared across decoder layers."""

    hidden_layers: int = 1
    # Depth is regressed for this canonical focal length (pixels of the network input); see model/camera.py.
    canonical_focal: float = 1000.0
    # Predict the rotation relative to the viewing ray through the projected centre (allocentric), which is
    # what the image appearance determines; decoding turns it into the camera-frame (egocentric) rotation.
    allocentric: bool = True
    # Box-relative depth: the depth head predicts the log of the object's size S (metres) across its predicted
    # box of b pixels, and log canonical depth = log S + log canonical_focal - log b (pinhole: t_z = f S / b).
    # Apparent size then enters depth exactly instead of being re-estimated from features, so the head's
    # task becomes the object's size at this view (class, orientation, occlusion). False: the paper's
    # direct regression of log depth. The box is detached: depth errors do not move the box.
    depth_from_box: bool = False


@dataclass(frozen=True)
class ModelConfig:
    """Everything needed to build the network. Serialisable with `to_dict` / `from_dict`."""

    name: str = "tiny"
    num_classes: int = 21
    class_names: tuple[str, ...] = YCBV_CLASS_NAMES
    num_queries: int = 100
    group_detr: int = 13
    input_height: int = 640
    input_width: int = 640
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    pose: PoseHeadConfig = field(default_factory=PoseHeadConfig)
    projector_scale: str = "P4"
    two_stage_proposal_size: float = 0.05
    # ImageNet statistics, RGB in [0, 1]; the service reads them from the ONNX metadata.
    image_mean: tuple[float, float, float] = (0.485, 0.456, 0.406)
    image_std: tuple[float, float, float] = (0.229, 0.224, 0.225)
    num_select: int = 100

    def __post_init__(self) -> None:
        multiple = self.encoder.patch_size * self.encoder.num_windows_side
        for side_name in ("input_height", "input_width"):
            side = getattr(self, side_name)
            if side <= 0 or side % multiple:
                raise ConfigError(f"{side_name}={side} must be a positive multiple of {multiple}")
        if len(self.class_names) != self.num_classes:
            raise ConfigError(
                f"class_names has {len(self.class_names)} entries but num_classes={self.num_classes}"
            )
        if self.group_detr < 1 or self.num_queries < 1:
            raise ConfigError("group_detr and num_queries must be >= 1")

    def replace(self, **changes: Any) -> ModelConfig:
        """A copy with some fields changed (a nested config may be given as a mapping of its changes)."""
        return ModelConfig.from_dict(deep_merge(self.to_dict(), changes))

    def to_dict(self) -> dict[str, Any]:
        return to_mapping(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ModelConfig:
        """Build from a mapping (a checkpoint's `config`, the ONNX metadata's `tinypose.config`), rejecting
        unknown keys so typos do not pass silently."""
        return from_mapping(cls, data)

    @classmethod
    def from_json(cls, text: str) -> ModelConfig:
        return cls.from_dict(json.loads(text))


def tiny(**changes: Any) -> ModelConfig:
    """LW-DETR-tiny: ViT-T with 6 blocks, P4 projector, 3 decoder layers, 100 queries."""
    return ModelConfig().replace(**changes) if changes else ModelConfig()


def small(**changes: Any) -> ModelConfig:
    """LW-DETR-small: ViT-T with 10 blocks, 300 queries."""
    base = ModelConfig(
        name="small",
        num_queries=300,
        num_select=300,
        encoder=EncoderConfig(
            depth=10, window_block_indexes=(0, 1, 3, 6, 7, 9), out_feature_indexes=(2, 4, 5, 9)
        ),
    )
    return base.replace(**changes) if changes else base


PRESETS = {"tiny": tiny, "small": small}


def preset(name: str, **changes: Any) -> ModelConfig:
    """Look up a preset by name."""
    try:
        return PRESETS[name](**changes)
    except KeyError:
        raise ConfigError(f"unknown model preset {name!r}; choose from {', '.join(PRESETS)}") from None
