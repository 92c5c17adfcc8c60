"""TinyDETR-Pose: LW-DETR-tiny with per-query pose heads (rotation, projected centre, depth).

The module tree mirrors LW-DETR so that its state-dict keys carry over unchanged: `backbone.0.encoder`,
`backbone.0.projector`, `transformer.*`, `class_embed`, `bbox_embed`, `refpoint_embed`, `query_feat`.
Only the pose heads (`pose_heads.*`) are new. In training all `group_detr` query groups run (group-separated
self-attention); in eval only group 0, which is all that inference ever needs.
"""

from __future__ import annotations

import torch
from torch import nn

from model import geometry
from model.config import ModelConfig
from model.heads import PoseHeads, make_box_head, make_class_head, matched_rows_head, reparam_boxes
from model.projector import Projector
from model.two_stage import Transformer
from model.vit import ViTEncoder

# The per-query embeddings: `num_queries` rows per query group, group 0 first.
QUERY_TABLES = ("refpoint_embed.weight", "query_feat.weight")


class Backbone(nn.Module):
    """ViT encoder + projector: (B, 3, H, W) -> (B, 256, H/16, W/16)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.encoder = ViTEncoder(config.encoder)
        self.projector = Projector(
            config.encoder.embed_dim, len(config.encoder.out_feature_indexes), config.decoder.hidden_dim
        )

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.projector(self.encoder(images))


class TinyDETRPose(nn.Module):
    """`forward(images, intrinsics)` -> the output dict of docs/architecture.md."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if config.projector_scale != "P4":
            raise ValueError(f"only the P4 projector is implemented, got {config.projector_scale!r}")
        self.config = config
        dim = config.decoder.hidden_dim
        total_queries = config.num_queries * config.group_detr
        # A one-element ModuleList keeps LW-DETR's `backbone.0.` prefix (its Joiner is a Sequential).
        self.backbone = nn.ModuleList([Backbone(config)])
        self.class_embed = make_class_head(dim, config.num_classes)
        self.bbox_embed = make_box_head(dim)
        self.transformer = Transformer(config, self.class_embed, self.bbox_embed)
        self.refpoint_embed = nn.Embedding(total_queries, 4)
        nn.init.zeros_(self.refpoint_embed.weight)
        self.query_feat = nn.Embedding(total_queries, dim)
        self.pose_heads = PoseHeads(config)

    @property
    def num_groups(self) -> int:
        """Query groups that run: all in training, group 0 at inference."""
        return self.config.group_detr if self.training else 1

    def forward(self, images: torch.Tensor, intrinsics: torch.Tensor) -> dict:
        """images (B, 3, H, W) normalised RGB, H and W multiples of 64; intrinsics (B, 3, 3) input pixels."""
        height, width = int(images.shape[-2]), int(images.shape[-1])
        memory_map = self.backbone[0](images)
        h, w = int(memory_map.shape[-2]), int(memory_map.shape[-1])
        memory = memory_map.flatten(2).transpose(1, 2)
        num_queries = self.config.num_queries * self.num_groups
        hs, references, enc_logits, enc_boxes = self.transformer(
            memory,
            [(h, w)],
            self.query_feat.weight[:num_queries],
            self.refpoint_embed.weight[:num_queries],
            self.num_groups,
        )
        layers = [self._predict(layer, references, intrinsics, (height, width)) for layer in hs]
        outputs = dict(layers[-1])
        outputs["aux_outputs"] = layers[:-1]
        outputs["enc_outputs"] = {"pred_logits": enc_logits, "pred_boxes": enc_boxes}
        return outputs

    def _predict(
        self, hs: torch.Tensor, references: torch.Tensor, intrinsics: torch.Tensor, input_hw: tuple[int, int]
    ) -> dict[str, torch.Tensor]:
        rot6d, centers, depth_output = self.pose_heads(hs, references)
        boxes = reparam_boxes(matched_rows_head(self.bbox_embed, hs), references)
        pose_config = self.config.pose
        log_depth = (
            geometry.log_depth_from_box(depth_output, boxes.detach(), input_hw, pose_config.canonical_focal)
            if pose_config.depth_from_box
            else depth_output
        )
        rotations, translations = geometry.decode_pose(
            rot6d,
            centers,
            log_depth,
            intrinsics.to(hs.dtype),
            input_hw,
            self.config.pose.canonical_focal,
            self.config.pose.allocentric,
        )
        return {
            "pred_logits": self.class_embed(hs),
            "pred_boxes": boxes,
            "pred_rot6d": rot6d,
            "pred_rotations": rotations,
            "pred_centers": centers,
            "pred_log_depth": log_depth,
            "pred_translations": translations,
        }


def build_model(config: ModelConfig | None = None) -> TinyDETRPose:
    """The network for a config (the tiny preset when omitted), freshly initialised."""
    return TinyDETRPose(config if config is not None else ModelConfig())
